# Q-CIRL with the thesis's own hyperparameters (appendix B, Table B.1).
base: q_cirl_implicit
config_name: q_cirl_table_b1
beta: 0.01
expert:
  target: empirical
  calibrate: none            # the demonstrations as they are, as the thesis (no tilt to the budget)
  batch: 20                  # expert transitions sampled per iteration: 20 trajectories per run
loss:
  q_normalise: batch
  q_kwargs:
    divergence: chi2
    alpha: 0.5
    second_term: value_expert
    use_targets: true
optim:
  schedule: constant
  eta_q: 0.001               # eta_qr
  eta_qc: 0.000001           # eta_qc
  eta_xi: 0.01
collector:
  max_steps: 10              # Table B.1: 10-step trajectories, each from s0
  explore_batch: 0
