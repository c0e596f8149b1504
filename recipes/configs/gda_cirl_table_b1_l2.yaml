# GDA-CIRL with Table B.1's L2-ball column (beta 0.1, eta_w 1e-3, eta_xi 1e-2, eta_pi 5e-4).
base: gda_cirl
config_name: gda_cirl_table_b1_l2
max_iter: 200000
optim:
  eta_w: 0.001
  eta_xi: 0.01
  eta_pi: 0.0005
reward:
  features: states           # "Everywhere" (Table B.1)
expert:
  target: empirical          # eq. (2.9), as the thesis
  calibrate: none            # the demonstrations as they are, as the thesis (no tilt to the budget)
