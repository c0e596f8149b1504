# SGDA-CIRL with non-negative rewards in the L1 ball (a goal-reaching reward class): on the 6x6
# world, 10 runs x 200k, reward distance 0.085 and occupancy L1 0.011 (docs/results.md).
base: sgda_cirl
config_name: sgda_cirl_l1_nonneg
projection:
  kind: l1_ball_nonneg
