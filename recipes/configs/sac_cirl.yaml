# SAC-CIRL (issue #13): the 6x6 world in metres (1 m cells), the Jetbot as a unicycle at 10 Hz.
#   python recipes/sac_cirl.py                         # this config
#   python recipes/sac_cirl.py config=sac_cirl_lab     # the lab maze
# One iteration = one env step of the R x num_envs training envs + one SAC update (critic, actor, targets)
# + the dual steps on w and xi (the same classes as SGDA-CIRL's).
base: sgda_cirl
config_name: sac_cirl
algorithm: sac
runs: 5
max_iter: 60000
beta: 0.05                   # the fixed SAC temperature (sac.alpha null: beta)
sac:
  hidden: 64                 # two hidden layers of 64 (128: 1.4x the time per iteration)
average: 0.0                 # report the last w
expert:
  n_trajectories: 200        # tracking-expert episodes (shared by the runs)
reward:
  features: states_unconstrained   # the tabular class lifted to metres: r is constant on each cell
optim:                       # the dual steps, slower than SAC's (two time scales): a few thousand iterations
  eta_w: 0.005               # per unit change of w, where the tabular loop's NPG needs a few hundred
  eta_xi: 0.01
  schedule: inverse
  schedule_t0: 20000
hooks:
  eval_every: 5000
  log_every: 500
  checkpoint_every: 20000
