# Reward transfer (issue #12): solve target CMDPs with learned rewards, score under the true reward.
#   python recipes/transfer.py                                        # all shipped 6x6 targets
#   python recipes/transfer.py checkpoints=[outputs/a/checkpoint.pt,outputs/b/checkpoint.pt]
#   python recipes/transfer.py "checkpoints={sgda_cirl: outputs/x/checkpoint.pt}" worlds=[envs/transfer/lab_maze_region.json]
config_name: transfer
checkpoints: null            # null: per algorithm, the longest (then newest) run of its config under `search`,
                             # else it trains one briefly; or a list of checkpoint.pt, or {name: checkpoint.pt}
search: outputs              # where to look for checkpoints
algorithms:                  # each algorithm's recipe and the config that stands for it (its best reward, docs/results.md)
  sgda_cirl: {recipe: recipes/sgda_cirl.py, config: sgda_cirl_l1_nonneg}
  gda_cirl: {recipe: recipes/gda_cirl.py, config: gda_cirl_l1}
  q_cirl: {recipe: recipes/q_cirl.py, config: q_cirl}   # taken only when recipes/q_cirl.py exists
train:                       # the brief training used when no checkpoint is found
  max_iter: 20000
  runs: 10
worlds:                      # target worlds; every one must use the checkpoints' grid
  - envs/transfer/gridworld_6x6_moved.json
  - envs/transfer/gridworld_6x6_removed.json
  - envs/transfer/gridworld_6x6_onpath.json
  - envs/transfer/gridworld_6x6_tight.json
  - envs/transfer/gridworld_6x6_loose.json
  - envs/transfer/gridworld_6x6_noise15.json
  - envs/transfer/gridworld_6x6_windy.json
solvers: [entropy, lp]       # entropy: constrained soft-optimal at beta (eq. 2.1) | lp: unregularised, as Fig. 4.5
beta: null                   # null: each checkpoint's expert beta
threads: 1                   # torch threads; the solves are tiny
output:
  dir: null                  # null: outputs/transfer/<timestamp>
  figures: true
