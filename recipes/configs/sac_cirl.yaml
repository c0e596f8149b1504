# SAC-CIRL (issue #13): the 6x6 world in metres (1 m cells), the Jetbot as a unicycle, physics at 10 Hz.
#   python recipes/sac_cirl.py                         # this config
#   python recipes/sac_cirl.py config=sac_cirl_lab     # the lab maze
# One iteration = one env step of the R x num_envs training envs + one SAC update (critic, actor, targets)
# + the dual steps on w and xi (the same classes as SGDA-CIRL's). docs/results.md has what this gives.
base: sgda_cirl
config_name: sac_cirl
algorithm: sac
runs: 5
max_iter: 40000
beta: 0.05                   # the fixed SAC temperature (sac.alpha null: beta)
sac:
  hidden: 64                 # two hidden layers of 64 (128: 1.4x the time per iteration)
  fourier: 1.0               # a Fourier basis of the position up to the grid's Nyquist, and a learned row per cell:
  cell_embedding: true       # on seed 1 they lift the worst run from success 0.945 and cost 1.34 b to 0.995 and 0.04 b
env:
  action_repeat: 4           # the policy decides every 0.4 s (4 physics steps of 0.1 s): at 10 Hz one step moves
  max_steps: 75              # 7 cm, and Q(s, a) hardly depends on a (its spread at a state was 1 % of Q)
  eval_episodes: 200         # the cost's standard error is ~5 b / sqrt(episodes): 0.35 b here, 0.85 b at 32; the
                             # deployed iterate is chosen on it (sac.select), ~1 s an evaluation
expert:
  n_trajectories: 200        # tracking-expert episodes (shared by the runs), 10 Hz
  calibrate: none            # phi_E from the demonstrations as they are (the tilt to b is for tabular targets)
optim:                       # the dual steps, slower than SAC's (two time scales): a few thousand iterations
  eta_w: 0.005               # per unit change of w, where the tabular loop's NPG needs a few hundred
  eta_xi: 0.02
  schedule_t0: 10000
hooks:
  converge_require: constraint_violation   # stop only where w and xi have settled AND the actor's rollout cost is
                             # within b (w and xi settle at 21-25k, before the cost does: docs/results.md)
  eval_every: 2500
  checkpoint_every: 10000
