# SAC-CIRL in the Sycamore lab maze (0.2 m cells, 16x31): the measured walls are solid and their cells are
# the constraint 'walls'; five exits.  python recipes/sac_cirl.py config=sac_cirl_lab
# docs/results.md, "The lab maze learns (issue #22)", has what each setting below contributes, and what the base's
# sac.fourier: 1 (8 + 16 frequencies here: the networks can draw a 0.2 m exit cell; plain SAC at 20 000 iterations:
# success 0.16 -> 0.60) and sac.cell_embedding: true (the walls' cost is constant on each cell) do in the maze.
base: sac_cirl
config_name: sac_cirl_lab
world: envs/lab_maze.json
max_iter: 60000
env:
  solid: [walls]
  stop_constraints: [walls]  # the supervisor's stop before a wall's cell, in the env too: worst run's success
                             # 0.61 -> 0.69 (seed 0), 0.67 -> 0.71 (seed 1); Jetbot exits per run 5.6 -> 7.4 of 12
  shield: deploy             # the evaluations and the robot slow a twist the supervisor would stop (v x 1/2, 1/4,
                             # then a turn on the spot; continuous/shield.py): Jetbot 9-12 -> 11-12 of 12 per run.
                             # Trained with it too (all): success 0.99 but reward distance 0.5-0.95 -> 1.3-1.5
  action_repeat: 2           # 0.2 s per decision: 15 cm at top speed, under one 0.2 m cell
  max_steps: 200             # 40 s
optim:                       # w's step faster early and slower late (0.01 / (1 + t / 2500), against the base's
  eta_w: 0.01                # 0.005 / (1 + t / 10000)): the learner outruns the tracker, so phi_pi > phi_E on
  schedule_t0: 2500          # the exits and w's exit weights sink for as long as w moves; reward distance
                             # 1.92 -> 1.39 (seed 0), 1.91 -> 1.36 (seed 1), worst run's success 0.69 -> 0.71, 0.70 -> 0.78
expert:                      # docs/equations.md, "The demonstrator's speed and the demonstrations' count, per exit"
  handoff: 0.5               # the tracker passes through the cell centres instead of halting at each, and turns while
  turn_threshold: 0.6        # driving up to 0.6 rad: return 6.29 -> 9.83 at the same success (0.99); worst run's
                             # success 0.71 -> 0.80, reward distance 1.39 -> 1.16 (seed 0, 200 demonstrations)
  n_trajectories: 2000       # phi_E per exit: 200 demonstrations put 7.5 % of their starts in the bottom corridor
                             # (1000: 15-18 %), and the learner learned that exit's weight near 0.2 and timed out
                             # there; with 2000: worst run's success 0.80 -> 0.96, reward distance 1.16 -> 0.55
hooks:
  converge_min_iter: 45000   # w settles by 24 000-36 000 iterations, while the actor still improves
dual:
  constraint_kwargs:
    start: 15000             # xi held at 0 until the policy reaches exits (0.53 at 15 000 with xi = 0): from the
                             # start, xi wound up past 20 on a policy that had found no exit, and success fell to 0.05
                             # (measured without the stop rule; with it the cost is 0 and xi stays at 0 anyway)
projection:
  radius: 5.0                # ||r_E||_1 of the lab maze (five exits of reward 1)
