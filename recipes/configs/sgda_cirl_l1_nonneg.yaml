# SGDA-CIRL with non-negative rewards in the L1 ball (a goal-reaching reward class): recovers the
# expert's reward exactly in half the runs on the 6x6 world, at a slightly higher occupancy error.
base: sgda_cirl
config_name: sgda_cirl_l1_nonneg
projection:
  kind: l1_ball_nonneg
  radius: 2.0
