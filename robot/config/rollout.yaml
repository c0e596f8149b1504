# Parameters of the cirl_rollout node (ros2 run cirl_rl_robot rollout --ros-args --params-file rollout.yaml).
# The launch file sets the same names from its arguments.
/**:   # any namespace (the launch file puts the node in /cirl_W{id})
  ros__parameters:
    robot_id: 1
    checkpoint: ""            # training checkpoint or demonstrations file with an expert policy
    run: 0                    # which run of a multi-run checkpoint
    world: ""                 # world file; empty: the checkpoint's own world
    greedy: true              # argmax action; false: sample pi(.|s)
    mode: mpc                 # mpc: Control action goals; wheels: built-in controller on cmd_vel
    max_steps: 100
    max_pose_age: 0.5         # s; an older pose stops the robot
    use_header_stamp: true    # pose age from the header stamp (needs synced clocks) or the receive time
    startup_timeout: 5.0      # s to wait for the first pose
    stop_before_constrained: true
    t_turn: 0.5               # the one-cell move: turn by t_turn, arrive by t_arrive (s)
    t_arrive: 2.0
    move_timeout: 3.0         # s after t_arrive without a result -> stop
    rate_hz: 10.0
    stop_guard_hz: 100.0      # zero Motor after a stop, above the MPC's 10 Hz (the lab's server rejects cancels)
    stop_guard_margin: 0.5    # s the guard goes on after the goal's last timestamp
    settle_timeout: 1.5       # s to wait for a pose after a move
    server_timeout: 10.0      # s to wait for the MPC action server; the start-up timeout counts after it
    max_clock_offset: 0.25    # s; a larger mocap clock offset is refused when use_header_stamp is true
    seed: 0
    out_dir: robot_runs
    display: topic            # topic | fullscreen | both | off
    display_height: 720
    watch_policy: true        # reload the checkpoint when it changes, redraw the display
    watch_period: 2.0
    record_bag: true          # the rollout as a ROS 2 bag beside trajectory.pt
    markers: true             # policy, constraints and exits as RViz MarkerArray
    allow_no_watchdog: false  # wheels mode refuses to drive without the Jetbot's watchdog (watchdog_node.py)
    heartbeat_hz: 20.0        # the heartbeat the watchdog listens to
    watchdog_timeout: 1.0     # s without the watchdog's heartbeat before wheels mode stops
