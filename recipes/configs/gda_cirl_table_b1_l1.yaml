# GDA-CIRL with Table B.1's L1-ball column (beta 1, eta_w 1e-3, eta_xi 10, soft policy iteration, radius 2).
base: gda_cirl
config_name: gda_cirl_table_b1_l1
beta: 1.0
max_iter: 200000
loss:
  policy: soft_policy_iteration
optim:
  eta_w: 0.001
  eta_xi: 10.0
projection:
  kind: l1_ball
  radius: 2.0
reward:
  features: states           # "Everywhere" (Table B.1)
expert:
  target: empirical          # eq. (2.9), as the thesis
  calibrate: none            # the demonstrations as they are, as the thesis (no tilt to the budget)
