# SAC-CIRL in the Sycamore lab maze (0.2 m cells, 16x31): the measured walls are solid and their cells are
# the constraint 'walls'; five exits.  python recipes/sac_cirl.py config=sac_cirl_lab
base: sac_cirl
config_name: sac_cirl_lab
world: envs/lab_maze.json
max_iter: 100000
env:
  solid: [walls]
  max_steps: 400
projection:
  radius: 5.0                # ||r_E||_1 of the lab maze (five exits of reward 1)
