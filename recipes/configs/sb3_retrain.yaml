# Retrain a new agent with Stable-Baselines3 on a learned reward in a target world (issue #12).
#   python recipes/sb3_retrain.py                                     # PPO, SGDA-CIRL reward, the moved-obstacles world
#   python recipes/sb3_retrain.py algo=dqn world=envs/transfer/gridworld_6x6_onpath.json
#   python recipes/sb3_retrain.py reward=outputs/x/reward.npz run=3   # an exported table (python -m cirl_rl.export)
config_name: sb3_retrain
reward: null                 # a checkpoint.pt or an exported reward .npz/.json; null: the longest run of
                             # config `reward_config` under `search` (recipes/sgda_cirl.py config=sgda_cirl_l1_nonneg)
reward_config: sgda_cirl_l1_nonneg
search: outputs
train:                       # when no checkpoint is found: train reward_config first (a fresh checkout)
  recipe: recipes/sgda_cirl.py
  world: envs/gridworld_6x6.json   # the source world, on the target's grid
  max_iter: 20000
  runs: 1
run: 0                       # which run's reward (checkpoints hold R runs)
world: envs/transfer/gridworld_6x6_moved.json   # the target world (same grid as the reward's)
algo: ppo                    # ppo | dqn
total_timesteps: 50000
seed: 0
beta: 0.1                    # the target expert's temperature (the reference is its constrained soft expert)
max_episode_steps: 100       # TimeLimit of the env (gamma^100 ~ 3e-5 of the mass left out)
lagrange:
  eta_xi: 2.0                # dual step on xi between rollouts: xi <- max(0, xi + eta_xi (c_hat - b))
  xi0: 0.0                   # initial multiplier (every constraint)
  min_episodes: 20           # episodes that must end before a dual step (DQN ends a rollout every train_freq steps)
ppo:
  n_steps: 1024
  batch_size: 128
  n_epochs: 10
  learning_rate: 0.001
  ent_coef: 0.01
dqn:
  learning_rate: 0.001
  buffer_size: 50000
  learning_starts: 1000
  exploration_fraction: 0.3
  train_freq: 4
  target_update_interval: 500
progress: true               # SB3's progress bar
tensorboard: true            # events under <output>/tensorboard
threads: 1
output:
  dir: null                  # null: outputs/sb3_retrain/<timestamp>
