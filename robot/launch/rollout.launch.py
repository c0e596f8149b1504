"""Launch a cirl-rl rollout on one SycaBot.

    ros2 launch cirl_rl_robot rollout.launch.py checkpoint:=/path/ckpt.pt robot_id:=1 \
        world:=/path/lab_maze.json mode:=mpc greedy:=true max_steps:=100 out_dir:=robot_runs
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

ARGS = {
    # name: (default, type, description)
    "robot_id": ("1", int, "SycaBot id W{id}"),
    "checkpoint": ("", str, "training checkpoint or demonstrations file with an expert policy"),
    "run": ("0", int, "run of a multi-run checkpoint"),
    "world": ("", str, "world file (empty: the checkpoint's world)"),
    "greedy": ("true", bool, "argmax action instead of sampling"),
    "mode": ("mpc", str, "mpc (Control action) or wheels (built-in controller on cmd_vel)"),
    "max_steps": ("100", int, "step limit"),
    "max_pose_age": ("0.5", float, "stale-pose limit, s"),
    "use_header_stamp": ("true", bool, "pose age from the header stamp (synced clocks) or receive time"),
    "startup_timeout": ("5.0", float, "s to wait for the first pose"),
    "stop_before_constrained": ("true", bool, "stop instead of stepping into a constrained cell"),
    "t_turn": ("0.5", float, "the one-cell move: turn by t_turn, s"),
    "t_arrive": ("2.0", float, "the one-cell move: arrive by t_arrive, s"),
    "move_timeout": ("3.0", float, "s after t_arrive without a result -> stop"),
    "rate_hz": ("10.0", float, "control loop rate, Hz"),
    "out_dir": ("robot_runs", str, "where trajectories are written"),
    "display": ("topic", str, "projector: topic | fullscreen | both | off"),
    "display_height": ("720", int, "projector image height, px"),
    "watch_policy": ("true", bool, "reload the checkpoint when it changes, redraw the display"),
    "watch_period": ("2.0", float, "s between checks of the checkpoint file"),
    "seed": ("0", int, "seed of the action sampling"),
}


def generate_launch_description():
    decls = [DeclareLaunchArgument(n, default_value=d, description=h) for n, (d, _, h) in ARGS.items()]
    params = {n: ParameterValue(LaunchConfiguration(n), value_type=t) for n, (_, t, _) in ARGS.items()}
    node = Node(package="cirl_rl_robot", executable="rollout", name="cirl_rollout",
                namespace=["cirl_W", LaunchConfiguration("robot_id")], output="screen", emulate_tty=True,
                parameters=[params])
    return LaunchDescription(decls + [node])
