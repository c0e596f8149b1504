"""The rollout node's parameters and the configs they make, without rclpy.

:data:`PARAMETERS` is every ROS parameter of the ``cirl_rollout`` node with its default; the launch file
(``robot/launch/rollout.launch.py``), ``robot/config/rollout.yaml`` and ``docs/robot.md`` list the same
(``tests/robot/test_robot_package.py`` checks it). :func:`rollout_config_from_parameters` turns the values
into the tabular :class:`~cirl_rl_robot.rollout.RolloutConfig`;
:func:`~cirl_rl_robot.continuous.continuous_config_from_parameters` does it for continuous checkpoints.
"""

from __future__ import annotations

from typing import Any

from .controller import RobotParams
from .geometry import MoveTiming
from .rollout import RolloutConfig
from .safety import SafetyConfig

__all__ = ["DISPLAY_MODES", "EXECUTOR_STALL", "PARAMETERS", "display_mode", "rollout_config_from_parameters"]

# name -> default; the launch file and docs/robot.md list the same
PARAMETERS = {
    "robot_id": 1,
    "checkpoint": "",
    "run": 0,
    "world": "",
    "greedy": True,
    "mode": "mpc",
    "max_steps": 100,
    "max_pose_age": 0.5,
    "use_header_stamp": True,
    "startup_timeout": 5.0,
    "stop_before_constrained": True,
    "t_turn": 0.5,
    "t_arrive": 2.0,
    "move_timeout": 3.0,
    "rate_hz": 10.0,
    "stop_guard_hz": 100.0,
    "stop_guard_margin": 0.5,
    "settle_timeout": 1.5,
    "server_timeout": 10.0,
    "max_clock_offset": 0.25,
    "seed": 0,
    "out_dir": "robot_runs",
    "display": "topic",  # topic | fullscreen | both | off
    "display_height": 720,
    "watch_policy": True,
    "watch_period": 2.0,
    "record_bag": True,
    "markers": True,
    "allow_no_watchdog": False,
    "heartbeat_hz": 20.0,
    "watchdog_timeout": 1.0,
}

DISPLAY_MODES = ("topic", "fullscreen", "both", "off")
EXECUTOR_STALL = 0.5  # s: the heartbeat thread stops beating when the executor's timer has not run for this long


def display_mode(value) -> str:
    """The ``display`` parameter: ROS reads ``display:=off`` as the boolean false (and ``on`` as true)."""
    if value is False:
        return "off"
    if value is True:
        return "topic"
    if str(value) not in DISPLAY_MODES:
        raise ValueError(f"parameter 'display' is {value!r}; choose one of {list(DISPLAY_MODES)}")
    return str(value)


def rollout_config_from_parameters(P: dict[str, Any]) -> RolloutConfig:
    """The node's parameter values -> the :class:`~cirl_rl_robot.rollout.RolloutConfig` of a tabular checkpoint."""
    return RolloutConfig(
        mode=str(P["mode"]), greedy=bool(P["greedy"]), max_steps=int(P["max_steps"]),
        timing=MoveTiming(float(P["t_turn"]), float(P["t_arrive"])),
        move_timeout=float(P["move_timeout"]),
        safety=SafetyConfig(max_pose_age=float(P["max_pose_age"]),
                            use_header_stamp=bool(P["use_header_stamp"]),
                            startup_timeout=float(P["startup_timeout"]),
                            stop_before_constrained=bool(P["stop_before_constrained"]),
                            max_clock_offset=float(P["max_clock_offset"])),
        params=RobotParams(rate_hz=float(P["rate_hz"])), stop_guard_hz=float(P["stop_guard_hz"]),
        stop_guard_margin=float(P["stop_guard_margin"]), settle_timeout=float(P["settle_timeout"]))
