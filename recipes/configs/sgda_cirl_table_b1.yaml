# SGDA-CIRL with the thesis's own hyperparameters (appendix B, Table B.1).
base: sgda_cirl
config_name: sgda_cirl_table_b1
beta: 0.01
average: 0.0
loss:
  q_normalise: batch
optim:
  schedule: constant
  eta_q: 0.05
  eta_w: 0.001
  eta_xi: 0.01
  eta_pi: 0.0005
projection:
  kind: l2_ball
  radius: 1.4142135623730951
reward:
  features: states
expert:
  target: empirical          # eq. (2.9), as the thesis
  calibrate: none            # the demonstrations as they are, as the thesis (no tilt to the budget)
collector:
  max_steps: 10              # Table B.1: 10-step trajectories, each from s0
  explore_batch: 0           # the thesis's Q step sees the on-policy batch alone
