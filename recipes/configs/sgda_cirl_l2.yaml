# SGDA-CIRL with the thesis's L2 ball of radius sqrt(2) (Table B.1's projection), default steps otherwise.
base: sgda_cirl
config_name: sgda_cirl_l2
projection:
  kind: l2_ball
  radius: 1.4142135623730951
