"""The rollout node's logic (``node_logic.PolicyNodeCore``) without rclpy: driven through a fake port.

Every test imports the core with the ROS packages made unimportable (``sys.modules[...] = None``), so the class
under test is the one a machine without ROS gets. :class:`FakeLab` plays the ROS side: the node's clock and
timers (tick 10 Hz, alive and heartbeat 20 Hz, guard 100 Hz once started), the mocap (50 Hz), a fake MPC action
server (accepts goals, succeeds at the goal's last timestamp with the robot on its last waypoint, rejects
cancels like the lab's) and a fake Jetbot watchdog (``drive <session>`` at 10 Hz).
"""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LAB = ROOT / "envs" / "lab_maze.json"
GRID = ROOT / "envs" / "gridworld_6x6.json"
ROS_PACKAGES = ("rclpy", "rcl_interfaces", "geometry_msgs", "sensor_msgs", "std_msgs", "std_srvs",
                "sycabot_interfaces", "visualization_msgs", "launch", "launch_ros", "builtin_interfaces")


@pytest.fixture
def core_mod(monkeypatch):
    """``cirl_rl_robot.node_logic``, imported afresh while no ROS package can be imported."""
    for name in list(sys.modules):
        if name.split(".")[0] in ROS_PACKAGES:
            monkeypatch.setitem(sys.modules, name, None)
    for name in ROS_PACKAGES:
        monkeypatch.setitem(sys.modules, name, None)
    for name in ("cirl_rl_robot.node_logic", "cirl_rl_robot.node_config", "cirl_rl_robot.node"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    with pytest.raises(ImportError):
        import rclpy  # noqa: F401
    mod = importlib.import_module("cirl_rl_robot.node_logic")
    assert not any(sys.modules.get(n) for n in ROS_PACKAGES)
    return mod


class FakeHandle:
    def __init__(self, goal, t0):
        self.goal, self.t0 = goal, t0


class FakePort:
    """The :class:`~cirl_rl_robot.node_logic.NodePort` of the tests: records everything the core sends."""

    def __init__(self, t0: float = 1000.0, server_ready: bool = True):
        self.t = t0
        self.server_ready = server_ready
        self.motor, self.wheels, self.refs, self.beats, self.markers, self.images, self.logs = ([] for _ in range(7))
        self.goals, self.result_waiters, self.cancels = [], [], []
        self.guard_running = False
        self.guard_starts = 0

    def now(self):
        return self.t

    def stamp(self):
        sec = int(self.t)
        return sec, int(round((self.t - sec) * 1e9))

    def log_info(self, text):
        self.logs.append(("info", text))

    def log_warn(self, text):
        self.logs.append(("warn", text))

    def log_error(self, text):
        self.logs.append(("error", text))

    def publish_motor(self, motor):
        self.motor.append((self.t, motor))

    def publish_wheels(self, motor):
        self.wheels.append((self.t, motor))

    def publish_reference(self, ref):
        self.refs.append(ref)

    def publish_heartbeat(self, text):
        self.beats.append((self.t, text))

    def publish_markers(self, markers):
        self.markers.append(markers)

    def publish_image(self, fields, frame_id):
        self.images.append((fields, frame_id))

    def goal_server_ready(self):
        return self.server_ready

    def send_goal_async(self, goal, done):
        self.goals.append((goal, done))

    def goal_result_async(self, handle, done):
        self.result_waiters.append((handle, done))

    def cancel_goal_async(self, handle, done):
        self.cancels.append((handle, done))

    def start_guard_timer(self):
        if not self.guard_running:
            self.guard_starts += 1
        self.guard_running = True

    def logged(self, level):
        return [t for lv, t in self.logs if lv == level]


class FakeLab:
    """The ROS side around a core: clock, timers, mocap, a fake MPC server and a fake watchdog (module docstring)."""

    def __init__(self, core, port, world, start_cell, watchdog=True, accept_goals=True):
        from cirl_rl_robot.messages import PoseStamped

        self.core, self.port, self.world = core, port, world
        self.PoseStamped = PoseStamped
        x, y = world.cell_to_metres(*start_cell)
        self.pose = (x, y, 0.0)
        self.mocap = True
        self.watchdog = watchdog  # None: silent; True: "drive <session>"; a string: that state
        self.accept_goals = accept_goals
        self.moving = None  # (handle, start pose, done)
        self.t0, self.k = port.t, 0
        self.finished_at = None

    def step(self):
        self.k += 1
        k, port, core = self.k, self.port, self.core
        port.t = self.t0 + k * 0.01
        self._mpc()
        if k % 2 == 0 and self.mocap:
            core.on_pose(self.PoseStamped.from_xy_yaw(*self.pose, port.t))
        if port.guard_running:
            core.on_guard()
        if k % 5 == 0:
            if core.on_alive() and self.finished_at is None:
                self.finished_at = port.t
            core.beat_if_alive()
        if k % 10 == 0:
            if self.watchdog:
                state = "drive" if self.watchdog is True else self.watchdog
                core.on_watchdog(f"{state} {core.session}")
            core.on_tick()

    def run(self, seconds=None, until=None, limit=60.0):
        n = int(round((seconds if seconds is not None else limit) / 0.01))
        for _ in range(n):
            self.step()
            if until is not None and until():
                return True
        return until is None

    def _mpc(self):
        port = self.port
        while port.goals:  # the server answers the goal request
            goal, done = port.goals.pop(0)
            done(FakeHandle(goal, port.t) if self.accept_goals else None)
        while port.result_waiters:
            handle, done = port.result_waiters.pop(0)
            self.moving = (handle, self.pose, done)
        while port.cancels:  # the lab's server rejects every cancel
            port.cancels.pop(0)[1](False)
        if self.moving is not None:
            handle, (x0, y0, _), done = self.moving
            end = handle.goal.path[-1]
            f = min(1.0, (port.t - handle.t0) / handle.goal.duration)
            self.pose = (x0 + f * (end.x - x0), y0 + f * (end.y - y0), end.theta)
            if f >= 1.0:
                self.moving = None
                done(True)


def make_core(core_mod, tmp_path, checkpoint, port=None, **params):
    from cirl_rl_robot.node_config import PARAMETERS

    P = dict(PARAMETERS, checkpoint=str(checkpoint), world=str(LAB), out_dir=str(tmp_path / "runs"), display="off",
             markers=False, watch_policy=False, record_bag=False)
    P.update(params)
    port = port or FakePort()
    core = core_mod.PolicyNodeCore(P, port)
    core.begin(heartbeat_thread=False)
    return core, port


def nonzero(cmds):
    return [m for _, m in cmds if not m.is_zero]


# ============================================================================ a normal episode
def test_an_mpc_episode_steps_to_the_exit_through_the_fake_server(core_mod, tmp_path, expert_file, world):
    core, port = make_core(core_mod, tmp_path, expert_file, record_bag=True)
    lab = FakeLab(core, port, world, (13, 15))
    assert lab.run(until=lambda: core.agent.done, limit=20.0)
    a = core.agent
    assert a.outcome == "exit" and a.stop_event is None
    s = core.summary()
    assert s["steps"] == 2 and s["cells"] == [[13, 15], [14, 15], [15, 15]] and s["terminated"]
    assert len(lab.port.goals) == 0 and a.safety.t_start is not None
    assert core.use_watchdog and core._watchdog_armed  # the watchdog was there at the start and drove this session
    # the heartbeat said drive while the episode ran, halt once it was over
    t_end = port.t
    # the end: a zero on cmd_vel (and on cirl_wheels, the watchdog relays), the guard runs until the margin is over
    assert port.motor and port.motor[-1] == (t_end, port.motor[-1][1]) and port.motor[-1][1].is_zero
    assert port.wheels[-1][0] == t_end and port.wheels[-1][1].is_zero and not nonzero(port.motor + port.wheels)
    assert lab.run(until=lambda: lab.finished_at is not None, limit=5.0)
    assert port.guard_starts == 1 and a.guard_zeros > 0
    texts = [t for t0, t in port.beats if t0 <= t_end]
    assert set(texts) == {f"drive {core.session}"} and len(texts) >= 20 * 4  # 20 Hz for the 2 x 2 s of moves
    assert {t for t0, t in port.beats if t0 > t_end} == {f"halt {core.session}"}
    assert lab.finished_at >= a.halt_until - 0.06
    assert any("rollout finished: exit after 2 steps" in t for t in port.logged("info"))
    core.shutdown("test over")
    summary = json.loads((core.out_dir / "summary.json").read_text())
    assert summary["outcome"] == "exit" and summary["steps"] == 2
    assert summary["watchdog"] == {"used": True, "seen": True, "allowed_without": False,
                                   "max_executor_gap_s": pytest.approx(0.05, abs=1e-6)}
    assert summary["bag"] == str(core.out_dir / "bag") and (core.out_dir / "trajectory.pt").exists()
    assert summary["file"] == str(core.out_dir / "trajectory.pt")


def test_the_goals_are_one_cell_moves_and_a_late_result_of_an_old_goal_is_ignored(core_mod, tmp_path, expert_file,
                                                                                world):
    core, port = make_core(core_mod, tmp_path, expert_file)
    lab = FakeLab(core, port, world, (13, 15))
    sent = []
    orig = port.send_goal_async
    port.send_goal_async = lambda goal, done: (sent.append((goal, done)), orig(goal, done))
    assert lab.run(until=lambda: core.agent.done, limit=20.0)
    ends = [(round(g.path[-1].x, 6), round(g.path[-1].y, 6)) for g, _ in sent]
    assert ends == [tuple(round(v, 6) for v in world.cell_to_metres(14, 15)),
                    tuple(round(v, 6) for v in world.cell_to_metres(15, 15))]
    steps = core.agent.step
    sent[0][1](FakeHandle(sent[0][0], port.t))  # the first goal's response again, long after: another seq
    assert not port.result_waiters and core.agent.step == steps


def test_markers_and_the_projector_image_go_out_on_begin(core_mod, tmp_path, expert_file):
    core, port = make_core(core_mod, tmp_path, expert_file, markers=True, display="topic")
    assert len(port.markers) == 1 and port.markers[0]
    assert all(d["header"]["stamp"] == {"sec": 1000, "nanosec": 0} for d in port.markers[0])
    assert len(port.images) == 1
    fields, frame = port.images[0]
    assert frame == "projector" and fields["encoding"] == "rgb8" and fields["height"] == 720


# ============================================================================ stops
def test_a_lost_pose_stops_the_move_cancels_and_holds_the_wheels(core_mod, tmp_path, expert_file, world):
    core, port = make_core(core_mod, tmp_path, expert_file)
    lab = FakeLab(core, port, world, (13, 15))
    assert lab.run(until=lambda: lab.moving is not None, limit=5.0)
    lab.mocap = False  # the mocap loses the robot mid-move
    t_lost = port.t
    assert lab.run(until=lambda: core.agent.done, limit=3.0)
    a = core.agent
    assert a.stop_event.reason.value == "stale_pose" and a.outcome == "stopped"
    assert t_lost + 0.5 < a.stop_event.time <= t_lost + 0.7  # max_pose_age 0.5 s, checked at 10 Hz
    assert port.motor[-1][1].is_zero and port.motor[-1][0] == pytest.approx(a.stop_event.time)
    lab.run(0.2)
    assert a.cancel_accepted is False and any("rejected the cancel" in t for t in port.logged("warn"))
    assert port.guard_running and a.guard_zeros >= 15  # 100 Hz of Motor(0, 0) while the MPC may still publish
    assert port.beats[-1][1] == f"halt {core.session}"
    assert core.summary()["stop"]["reason"] == "stale_pose" and core.summary()["steps"] == 0


@pytest.mark.parametrize("how", ["latched", "silent"])
def test_wheel_mode_stops_when_the_watchdog_stops_serving_the_session(core_mod, tmp_path, expert_file, world, how):
    core, port = make_core(core_mod, tmp_path, expert_file, mode="wheels")
    lab = FakeLab(core, port, world, (13, 15))
    lab.run(1.0)
    assert core.use_watchdog and core._watchdog_armed and not core.agent.done
    # driving: the wheel commands go to the watchdog (cirl_wheels), never straight to cmd_vel
    assert nonzero(port.wheels) and not nonzero(port.motor)
    t_lost = port.t
    lab.watchdog = "guard" if how == "latched" else None
    assert lab.run(until=lambda: core.agent.done, limit=3.0)
    ev = core.agent.stop_event
    assert ev.reason.value == "watchdog_lost"
    if how == "latched":  # at its next heartbeat (10 Hz)
        assert ev.time <= t_lost + 0.11 and "'guard " in ev.detail
    else:  # watchdog_timeout 1 s after its last heartbeat, at the next tick
        assert t_lost + 0.9 <= ev.time <= t_lost + 1.11 and "stopped" in ev.detail
    assert port.motor[-1] == (ev.time, port.motor[-1][1]) and port.motor[-1][1].is_zero
    lab.run(0.1)
    assert port.beats[-1][1] == f"halt {core.session}"
    assert core.summary()["watchdog"]["used"] is True


def test_wheel_mode_without_the_watchdog_never_drives_and_stops_with_no_watchdog(core_mod, tmp_path, expert_file,
                                                                               world):
    core, port = make_core(core_mod, tmp_path, expert_file, mode="wheels", server_timeout=2.0)
    lab = FakeLab(core, port, world, (13, 15), watchdog=None)
    assert lab.run(until=lambda: core.agent.done, limit=4.0)
    ev = core.agent.stop_event
    assert ev.reason.value == "no_watchdog" and 2.0 < ev.time - 1000.0 <= 2.11
    assert "ros2 run cirl_rl_robot watchdog" in ev.detail and "robot_id:=1" in ev.detail
    assert core.agent.safety.t_start is None and not nonzero(port.wheels) and not nonzero(port.motor)


def test_allow_no_watchdog_drives_on_cmd_vel_with_a_warning(core_mod, tmp_path, expert_file, world):
    core, port = make_core(core_mod, tmp_path, expert_file, mode="wheels", allow_no_watchdog=True)
    lab = FakeLab(core, port, world, (13, 15), watchdog=None)
    lab.run(2.0)  # the node gives the watchdog watchdog_timeout (1 s) to appear, then drives without it
    assert not core.use_watchdog and core.agent.safety.t_start == pytest.approx(1001.1)
    assert nonzero(port.motor) and not port.wheels
    assert any("keeps its last wheel command" in t for t in port.logged("warn"))


def test_mpc_mode_without_the_server_stops_with_no_server(core_mod, tmp_path, expert_file, world):
    core, port = make_core(core_mod, tmp_path, expert_file, port=FakePort(server_ready=False), server_timeout=1.5)
    lab = FakeLab(core, port, world, (13, 15))
    assert lab.run(until=lambda: core.agent.done, limit=3.0)
    assert core.agent.stop_event.reason.value == "no_server" and "MPC_start_control" in core.agent.stop_event.detail
    assert core.agent.outcome == "stopped" and port.motor[-1][1].is_zero


def test_mpc_mode_waits_for_the_watchdog_a_moment_then_starts_without_it(core_mod, tmp_path, expert_file, world):
    core, port = make_core(core_mod, tmp_path, expert_file)
    lab = FakeLab(core, port, world, (13, 15), watchdog=None)
    lab.run(0.95)
    assert core.agent.safety.t_start is None  # watchdog_timeout 1 s after the server was found
    lab.run(0.2)
    assert core.agent.safety.t_start is not None and not core.use_watchdog
    assert any("the MPC runs its goal to the end" in t for t in port.logged("warn"))


def test_a_rejected_goal_stops_with_move_failed(core_mod, tmp_path, expert_file, world):
    core, port = make_core(core_mod, tmp_path, expert_file)
    lab = FakeLab(core, port, world, (13, 15), accept_goals=False)
    assert lab.run(until=lambda: core.agent.done, limit=3.0)
    assert core.agent.stop_event.reason.value == "move_failed" and "MPC goal rejected" in port.logged("error")


def test_the_stop_service_and_topic(core_mod, tmp_path, expert_file, world):
    core, port = make_core(core_mod, tmp_path, expert_file)
    lab = FakeLab(core, port, world, (13, 15))
    lab.run(0.5)
    ok, msg = core.on_stop_service()
    assert ok and msg == "stopped: stop service called" and core.agent.stop_event.reason.value == "stop_request"
    assert core.on_stop_service() == (True, "rollout had already finished (stopped)")
    core2, port2 = make_core(core_mod, tmp_path / "b", expert_file)
    core2.on_stop_request("operator")
    assert core2.agent.stop_event.detail == "stop request: operator"


# ============================================================================ the halt and the heartbeat
def test_halt_now_interrupts_beats_halt_at_once_and_shutdown_writes_the_summary(core_mod, tmp_path, expert_file,
                                                                              world):
    core, port = make_core(core_mod, tmp_path, expert_file)
    lab = FakeLab(core, port, world, (13, 15))
    assert lab.run(until=lambda: lab.moving is not None, limit=5.0)
    n_beats = len(port.beats)
    core.halt_now("SIGINT (Ctrl-C or shutdown)")  # from the signal handler, between two callbacks
    a = core.agent
    assert a.outcome == "interrupted" and a.stop_event.reason.value == "interrupted"
    assert port.beats[n_beats:] == [(port.t, f"halt {core.session}")]  # not at the next heartbeat: now
    assert port.motor[-1] == (port.t, port.motor[-1][1]) and port.motor[-1][1].is_zero
    assert port.cancels  # the running goal's cancel was asked for
    assert a.recorder.truncated and a.recorder.finished
    lab.run(0.1)
    assert port.guard_running and a.halting(port.t)
    core.shutdown("node shut down (Ctrl-C or rclpy shutdown)")
    s = json.loads((core.out_dir / "summary.json").read_text())
    assert s["outcome"] == "interrupted" and s["truncated"] and s["stop"]["detail"] == "SIGINT (Ctrl-C or shutdown)"
    assert core.closed
    n_motor, n_beats = len(port.motor), len(port.beats)
    core.halt_now("the ROS context was shut down")  # after the end: nothing left to stop
    assert len(port.motor) == n_motor and len(port.beats) == n_beats


def test_halt_now_after_a_normal_end_zeroes_the_wheels_again(core_mod, tmp_path, expert_file):
    core, port = make_core(core_mod, tmp_path, expert_file)
    core.agent.request_stop("done", port.t)
    core.on_tick()
    n = len(port.motor)
    core.halt_now("SIGTERM")
    assert len(port.motor) == n + 1 and port.motor[-1][1].is_zero
    assert core.agent.stop_event.reason.value == "stop_request"  # the recorded cause is kept


def test_the_heartbeat_thread_beats_only_while_the_executor_runs(core_mod, tmp_path, expert_file):
    from cirl_rl_robot.node_config import EXECUTOR_STALL

    core, port = make_core(core_mod, tmp_path, expert_file)
    assert core.heartbeat_state() == "drive"
    assert core.beat_if_alive() and port.beats[-1] == (1000.0, f"drive {core.session}")
    port.t += EXECUTOR_STALL + 0.01  # the executor's alive timer has not run: a stuck executor
    assert not core.beat_if_alive() and len(port.beats) == 1
    core.on_alive()
    assert core.max_beat_gap == pytest.approx(EXECUTOR_STALL + 0.01)
    assert core.beat_if_alive() and len(port.beats) == 2
    core.agent.request_stop("x", port.t)
    assert core.heartbeat_state() == "halt"


def test_a_continuous_checkpoint_runs_in_wheel_mode_whatever_mode_says(core_mod, tmp_path):
    import math

    from lab_harness import continuous_checkpoint

    from cirl_rl.model.world import load_world

    grid = load_world(GRID)
    ckpt = continuous_checkpoint(tmp_path / "checkpoint.pt", grid)
    core, port = make_core(core_mod, tmp_path, ckpt, world=str(GRID), mode="mpc", allow_no_watchdog=True)
    assert core.continuous and core.agent.config.mode == "wheels" and type(core.agent).__name__ == "ContinuousAgent"
    assert core.watcher is None  # a continuous actor is loaded once
    assert any("continuous checkpoint: wheel mode" in t for t in port.logged("info"))
    lab = FakeLab(core, port, grid, (1, 0))
    lab.watchdog = None
    lab.pose = (*lab.pose[:2], math.pi / 2)
    lab.run(1.5)
    assert nonzero(port.motor) and not port.goals and port.refs  # the actor's twist on cmd_vel, no MPC goal


def test_an_empty_checkpoint_parameter_names_the_fix(core_mod, tmp_path):
    from cirl_rl_robot.node_config import PARAMETERS

    with pytest.raises(ValueError, match="checkpoint:=/path/to/checkpoint.pt"):
        core_mod.PolicyNodeCore(dict(PARAMETERS, out_dir=str(tmp_path)), FakePort())
