"""Launch a cirl-rl rollout on one SycaBot.

    ros2 launch cirl_rl_robot rollout.launch.py checkpoint:=/path/ckpt.pt robot_id:=1 \
        world:=/path/lab_maze.json mode:=mpc greedy:=true max_steps:=100 out_dir:=robot_runs \
        rmw:=rmw_fastrtps_cpp discovery_server:=192.168.1.<x>:11811

The middleware arguments set the node's environment: ``rmw`` is ``RMW_IMPLEMENTATION`` (the lab
runs ``rmw_fastrtps_cpp``; ``rmw_cyclonedds_cpp`` for a graph without a discovery server), and a
non-empty ``discovery_server`` is ``ROS_DISCOVERY_SERVER`` (the lab's Fast DDS discovery server,
``<ip>:11811``; Fast DDS only). ``domain_id`` is ``ROS_DOMAIN_ID``.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.conditions import UnlessCondition
from launch.substitutions import EqualsSubstitution, LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

ARGS = {
    # name: (default, type, description) -- the node's parameters, with the node's defaults
    "robot_id": ("1", int, "SycaBot id W{id}"),
    "checkpoint": ("", str, "training checkpoint or demonstrations file with an expert policy"),
    "run": ("0", int, "run of a multi-run checkpoint"),
    "world": ("", str, "world file (empty: the checkpoint's world)"),
    "greedy": ("true", bool, "argmax action instead of sampling"),
    "mode": ("mpc", str, "mpc (Control action) or wheels (built-in controller on cmd_vel)"),
    "max_steps": ("100", int, "step limit"),
    "max_pose_age": ("0.5", float, "stale-pose limit, s"),
    "use_header_stamp": ("true", bool, "pose age from the header stamp (synced clocks) or receive time"),
    "startup_timeout": ("5.0", float, "s to wait for the first pose, once the MPC server is found"),
    "stop_before_constrained": ("true", bool, "stop instead of stepping into a constrained cell"),
    "t_turn": ("0.5", float, "the one-cell move: turn by t_turn, s"),
    "t_arrive": ("2.0", float, "the one-cell move: arrive by t_arrive, s"),
    "move_timeout": ("3.0", float, "s after t_arrive without a result -> stop"),
    "rate_hz": ("10.0", float, "control loop rate, Hz"),
    "stop_guard_hz": ("100.0", float, "zero-Motor rate after a stop, Hz (above the MPC's 10 Hz)"),
    "stop_guard_margin": ("0.5", float, "s the zero-Motor guard goes on after the goal's last timestamp"),
    "settle_timeout": ("1.5", float, "s to wait for a pose after a move"),
    "server_timeout": ("10.0", float, "s to wait for the MPC action server"),
    "max_clock_offset": ("0.25", float, "s of mocap clock offset refused with use_header_stamp"),
    "out_dir": ("robot_runs", str, "where trajectories are written"),
    "display": ("topic", str, "projector: topic | fullscreen | both | off"),
    "display_height": ("720", int, "projector image height, px"),
    "watch_policy": ("true", bool, "reload the checkpoint when it changes, redraw the display"),
    "watch_period": ("2.0", float, "s between checks of the checkpoint file"),
    "seed": ("0", int, "seed of the action sampling"),
    "record_bag": ("true", bool, "record the rollout as a ROS 2 bag beside trajectory.pt"),
    "markers": ("true", bool, "publish the policy, constraints and exits as RViz markers"),
    "allow_no_watchdog": ("false", bool, "wheels mode without the Jetbot's watchdog (logged as a warning)"),
    "heartbeat_hz": ("20.0", float, "rate of the heartbeat the watchdog listens to, Hz"),
    "watchdog_timeout": ("1.0", float, "s without the watchdog's heartbeat before wheels mode stops"),
}

MIDDLEWARE = {
    # name: (default, environment variable, description) -- set for the node's process
    "rmw": ("rmw_fastrtps_cpp", "RMW_IMPLEMENTATION", "the lab's rmw_fastrtps_cpp, or rmw_cyclonedds_cpp"),
    "discovery_server": ("", "ROS_DISCOVERY_SERVER", "Fast DDS discovery server <ip>:11811; empty: none"),
    "domain_id": ("0", "ROS_DOMAIN_ID", "the lab's ROS domain"),
}


def generate_launch_description():
    decls = [DeclareLaunchArgument(n, default_value=d, description=h) for n, (d, _, h) in ARGS.items()]
    decls += [DeclareLaunchArgument(n, default_value=d, description=h) for n, (d, _, h) in MIDDLEWARE.items()]
    env = [SetEnvironmentVariable("RMW_IMPLEMENTATION", LaunchConfiguration("rmw")),
           SetEnvironmentVariable("ROS_DOMAIN_ID", LaunchConfiguration("domain_id")),
           SetEnvironmentVariable("ROS_DISCOVERY_SERVER", LaunchConfiguration("discovery_server"),
                                  condition=UnlessCondition(EqualsSubstitution(LaunchConfiguration("discovery_server"),
                                                                               "")))]
    params = {n: ParameterValue(LaunchConfiguration(n), value_type=t) for n, (_, t, _) in ARGS.items()}
    node = Node(package="cirl_rl_robot", executable="rollout", name="cirl_rollout",
                namespace=["cirl_W", LaunchConfiguration("robot_id")], output="screen", emulate_tty=True,
                parameters=[params])
    return LaunchDescription(decls + env + [node])
