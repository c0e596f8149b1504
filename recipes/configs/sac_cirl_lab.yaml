# SAC-CIRL in the Sycamore lab maze (0.2 m cells, 16x31): the measured walls are solid and their cells are
# the constraint 'walls'; five exits.  python recipes/sac_cirl.py config=sac_cirl_lab
base: sac_cirl
config_name: sac_cirl_lab
world: envs/lab_maze.json
max_iter: 60000
env:
  solid: [walls]
  action_repeat: 2           # 0.2 s per decision: 15 cm at top speed, under one 0.2 m cell
  max_steps: 200             # 40 s
projection:
  radius: 5.0                # ||r_E||_1 of the lab maze (five exits of reward 1)
