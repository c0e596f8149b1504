# SGDA-CIRL on the laboratory maze (16x31): longer trajectories reach the far cells, and the L1
# radius is ||r_E||_1 of this world (five exits of reward 1).
base: sgda_cirl
config_name: sgda_cirl_lab
world: envs/lab_maze.json
max_iter: 50000
collector:
  frames_per_batch: 40       # 40-step trajectories, each from s0 (the far cells are > 10 steps away)
  max_steps: 40
projection:
  radius: 5.0
