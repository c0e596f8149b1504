# GDA-CIRL with the L1 ball of radius ||r_E||_1 = 2 (sparse rewards) and a larger reward step:
# reward distance 0.28 at 20k iterations on the 6x6 world (docs/results.md).
base: gda_cirl
config_name: gda_cirl_l1
optim:
  eta_w: 0.3
projection:
  kind: l1_ball
  radius: 2.0
