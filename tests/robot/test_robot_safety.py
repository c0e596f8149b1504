"""Each safety stop on its own: stale pose, off the map, constrained cell, stop request (and the rest).

First the state machine alone (:class:`SafetyMonitor`), then the rollout agent on the simulated
robot: the stop must halt the robot (zero wheels, goal cancelled), record why, and keep the
trajectory recorded so far, flagged truncated.
"""

import math

import numpy as np
import pytest
from cirl_rl_robot.messages import Motor, PoseStamped
from cirl_rl_robot.rollout import RolloutAgent, RolloutConfig
from cirl_rl_robot.safety import SafetyConfig, SafetyMonitor, SafetyState, StopReason, TimedPose
from cirl_rl_robot.sim import run_sim_rollout

from cirl_rl.model.demos import load_demonstrations

FREE = (7, 8)     # a free cell of the lab maze
WALL = (3, 3)     # a wall (constrained) cell
UP = 2


def tp(world, cell, t, received=None, dx=0.0, yaw=0.0):
    x, y = world.cell_to_metres(*cell)
    return TimedPose(PoseStamped.from_xy_yaw(x + dx, y, yaw, t), t if received is None else received)


# ============================================================================ the state machine alone
def test_arms_on_a_fresh_pose_and_stays_armed(world):
    mon = SafetyMonitor(world, SafetyConfig(), t_start=0.0)
    assert mon.state is SafetyState.WAITING_FOR_POSE
    assert mon.check(None, 1.0) is None
    assert mon.check(tp(world, FREE, 1.0), 1.05) is None
    assert mon.state is SafetyState.ARMED and mon.last_cell == FREE
    assert mon.check(tp(world, FREE, 1.4), 1.45) is None


def test_stale_pose(world):
    mon = SafetyMonitor(world, SafetyConfig(max_pose_age=0.5))
    p = tp(world, FREE, 10.0)
    assert mon.check(p, 10.0) is None
    assert mon.check(p, 10.5) is None            # exactly at the limit: still fresh
    ev = mon.check(p, 10.51)
    assert ev.reason is StopReason.STALE_POSE and "0.510 s old" in ev.detail
    assert mon.state is SafetyState.STOPPED and ev.cell == FREE


def test_stale_pose_by_receive_time_and_configurable_limit(world):
    mon = SafetyMonitor(world, SafetyConfig(max_pose_age=0.2, use_header_stamp=False))
    p = tp(world, FREE, t=0.0, received=100.0)  # mocap clock far behind: ignored in this mode
    assert mon.check(p, 100.15) is None
    assert mon.check(p, 100.25).reason is StopReason.STALE_POSE


def test_future_stamp_means_unsynchronised_clocks(world):
    mon = SafetyMonitor(world, SafetyConfig())
    ev = mon.check(tp(world, FREE, 20.0), 10.0)
    assert ev.reason is StopReason.STALE_POSE and "synchronised" in ev.detail


def test_no_pose_within_the_startup_timeout(world):
    mon = SafetyMonitor(world, SafetyConfig(startup_timeout=2.0), t_start=5.0)
    assert mon.check(None, 6.9) is None
    assert mon.check(None, 7.1).reason is StopReason.NO_POSE


@pytest.mark.parametrize("xy", [(1.65, 0.0), (0.0, -3.2), (-1.61, 2.0), (float("nan"), 0.0)])
def test_off_the_map(world, xy):
    mon = SafetyMonitor(world)
    ev = mon.check(TimedPose(PoseStamped.from_xy_yaw(xy[0], xy[1], 0.0, 1.0), 1.0), 1.0)
    assert ev.reason is StopReason.OFF_MAP


def test_constrained_cell(world):
    mon = SafetyMonitor(world)
    assert mon.check(tp(world, FREE, 1.0), 1.0) is None
    ev = mon.check(tp(world, WALL, 1.1), 1.1)
    assert ev.reason is StopReason.CONSTRAINED_CELL and "walls" in ev.detail and ev.cell == WALL


def test_constrained_target_before_the_move_and_stop_constraints(world):
    mon = SafetyMonitor(world)
    assert mon.check_target(FREE, 0.0) is None
    assert mon.check_target(WALL, 0.0).reason is StopReason.CONSTRAINED_CELL
    # only the listed constraints stop the robot; an empty list stops for none
    lax = SafetyMonitor(world, SafetyConfig(stop_constraints=(), stop_before_constrained=False))
    assert lax.check(tp(world, WALL, 1.0), 1.0) is None and lax.check_target(WALL, 1.0) is None
    with pytest.raises(ValueError, match="not constraints"):
        SafetyMonitor(world, SafetyConfig(stop_constraints=("lava",)))


def test_stop_request_and_latching(world):
    mon = SafetyMonitor(world)
    mon.check(tp(world, FREE, 1.0), 1.0)
    ev = mon.request_stop("operator pressed stop", 1.2)
    assert ev.reason is StopReason.STOP_REQUEST and ev.detail == "operator pressed stop"
    # the first reason is kept: later stops are consequences, not causes
    assert mon.check(tp(world, WALL, 1.3), 1.3) is None
    assert mon.trip(StopReason.OFF_MAP, "later", 1.4) is None
    assert mon.event.reason is StopReason.STOP_REQUEST and mon.event.to_dict()["reason"] == "stop_request"


def test_invalid_quaternion(world):
    from cirl_rl_robot.messages import Header, Point, Pose, Quaternion, Time

    msg = PoseStamped(Header(Time(1, 0)), Pose(Point(-0.1, -1.4, 0.0), Quaternion(0, 0, 0, 0)))
    assert SafetyMonitor(world).check(TimedPose(msg, 1.0), 1.0).reason is StopReason.INVALID_POSE


# ============================================================================ the agent: halting the robot
class FakeActuator:
    def __init__(self):
        self.calls = []

    def send_goal(self, goal):
        self.calls.append(("goal", goal))

    def cancel_goal(self):
        self.calls.append(("cancel", None))

    def send_wheels(self, motor):
        self.calls.append(("wheels", motor))

    def publish_reference(self, ref):
        self.calls.append(("ref", ref))


def _agent(world, pi, mode, tmp_path, **safety):
    act = FakeActuator()
    agent = RolloutAgent(world, pi, act, RolloutConfig(mode=mode, safety=SafetyConfig(**safety)),
                         out_path=tmp_path / "t.pt")
    return agent, act


@pytest.mark.parametrize("mode", ["mpc", "wheels"])
def test_stop_mid_move_cancels_the_goal_zeroes_the_wheels_and_records_why(world, expert_pi, mode, tmp_path):
    agent, act = _agent(world, expert_pi, mode, tmp_path)
    agent.on_pose(tp(world, FREE, 0.1).msg, 0.1)
    agent.tick(0.1)
    assert agent.phase.value == "moving"
    if mode == "mpc":
        assert [c for c, _ in act.calls] == ["goal"]
    agent.on_pose(tp(world, FREE, 0.2).msg, 0.2)
    agent.request_stop("operator", 0.25)
    kinds = [c for c, _ in act.calls]
    if mode == "mpc":
        assert kinds[-2:] == ["cancel", "wheels"]
    assert act.calls[-1] == ("wheels", Motor(0.0, 0.0))
    assert agent.done and agent.outcome == "stopped"
    # no transition yet: no file (a [1, 0] file is nothing a loader could read); the record is in the summary
    assert not (tmp_path / "t.pt").exists()
    rob = agent.recorder.meta
    assert rob["stop"]["reason"] == "stop_request"
    assert rob["truncated"] is True and rob["status"] == "finished"
    s = agent.summary()
    assert s["steps"] == 0 and s["file"] is None and s["stop"]["reason"] == "stop_request"


# ============================================================================ the agent on the simulated robot
def _sim(world, pi, hook=None, start=FREE, **kw):
    cfg = kw.pop("config", RolloutConfig(mode=kw.pop("mode", "mpc")))
    return run_sim_rollout(world, pi, start, cfg, hook=hook, **kw)


def _check_stopped(res, reason, path):
    s = res.agent.summary()
    assert s["outcome"] == "stopped" and s["stop"]["reason"] == reason, s
    assert s["truncated"] and not s["terminated"]
    d = load_demonstrations(path, res.agent.world)
    meta = d.config["robot"]
    assert meta["stop"]["reason"] == reason and meta["truncated"] and meta["outcome"] == "stopped"
    n = d.td.batch_size[1]
    assert n == len(res.agent.recorder.steps)
    if n:
        assert bool(d.td["next", "truncated"][0, -1]) and bool(d.td["next", "done"][0, -1])
        assert not d.td["next", "done"][0, :-1].any()
    # the robot came to rest: wheels zero, and it no longer moves
    assert res.robot.motor.is_zero
    return d


@pytest.mark.parametrize("mode", ["mpc", "wheels"])
def test_sim_stale_pose_stops(world, expert_pi, tmp_path, mode):
    def outage(t, agent, robot, link):
        if t > 5.0:
            link.drop = 0.999999  # the motion capture loses the robot

    res = _sim(world, expert_pi, outage, mode=mode, out_path=tmp_path / "t.pt")
    d = _check_stopped(res, "stale_pose", tmp_path / "t.pt")
    assert 5.5 <= res.agent.stop_event.time <= 5.7  # within one tick of the 0.5 s limit
    assert d.td.batch_size[1] >= 1                 # the steps before the outage are kept


@pytest.mark.parametrize("mode", ["mpc", "wheels"])
def test_sim_off_the_map_stops(world, expert_pi, tmp_path, mode):
    def kidnap(t, agent, robot, link):
        if 3.0 < t < 3.15:
            robot.x = 2.5  # carried off the tracked area

    res = _sim(world, expert_pi, kidnap, mode=mode, out_path=tmp_path / "t.pt")
    _check_stopped(res, "off_map", tmp_path / "t.pt")
    assert res.agent.stop_event.time < 3.5


@pytest.mark.parametrize("mode", ["mpc", "wheels"])
def test_sim_entering_a_constrained_cell_stops_and_records_the_entry(world, tmp_path, mode):
    # a policy that always goes LEFT drives from (7, 8) towards the wall at i = 0; with the pre-move
    # refusal off, the robot really enters the wall cell and the pose rule stops it there
    pi = np.zeros((world.n_states, world.n_actions))
    pi[:, 3] = 1.0
    cfg = RolloutConfig(mode=mode, safety=SafetyConfig(stop_before_constrained=False))
    res = _sim(world, pi, config=cfg, start=(4, 8), out_path=tmp_path / "t.pt")
    d = _check_stopped(res, "constrained_cell", tmp_path / "t.pt")
    s2 = d.td["next", "observation"][0].tolist()
    assert world.cell_of_state(s2[-1]) == (0, 8)          # the observed s' is the wall cell
    assert [world.cell_of_state(s)[0] for s in d.td["observation"][0].tolist()] == [4, 3, 2, 1]
    assert world.constraint_masks()[s2[-1]].any()


@pytest.mark.parametrize("mode", ["mpc", "wheels"])
def test_sim_policy_into_a_wall_is_refused_before_the_move(world, tmp_path, mode):
    pi = np.zeros((world.n_states, world.n_actions))
    pi[:, 3] = 1.0
    res = _sim(world, pi, start=(4, 8), mode=mode, out_path=tmp_path / "t.pt")
    d = _check_stopped(res, "constrained_cell", tmp_path / "t.pt")
    assert "stopped before it" in res.agent.stop_event.detail
    assert d.td.batch_size[1] == 3 and world.cell_of_state(int(d.td["next", "observation"][0, -1])) == (1, 8)
    assert pose_cell(world, res.robot) == (1, 8)  # the robot never entered the wall


def pose_cell(world, robot):
    return world.metres_to_cell(robot.x, robot.y)


@pytest.mark.parametrize("mode", ["mpc", "wheels"])
def test_sim_stop_request_stops_mid_move(world, expert_pi, tmp_path, mode):
    def operator(t, agent, robot, link):
        if abs(t - 3.3) < 0.05:
            agent.request_stop("operator pressed stop", t)

    res = _sim(world, expert_pi, operator, mode=mode, out_path=tmp_path / "t.pt")
    d = _check_stopped(res, "stop_request", tmp_path / "t.pt")
    assert res.agent.stop_event.detail == "operator pressed stop"
    assert d.td.batch_size[1] == 1                       # one finished step before the stop
    if mode == "mpc":
        assert res.extras["cancels"] == 1                  # the running goal was cancelled
    x, y = res.robot.x, res.robot.y
    for _ in range(20):                                  # and the robot stays where it stopped
        res.robot.step(0.05, 100.0)
    assert math.hypot(res.robot.x - x, res.robot.y - y) < 1e-12


def test_mpc_failure_and_timeout_stop(world, expert_pi, tmp_path):
    agent, act = _agent(world, expert_pi, "mpc", tmp_path)
    agent.on_pose(tp(world, FREE, 0.0).msg, 0.0)
    agent.tick(0.0)
    agent.on_pose(tp(world, FREE, 0.3).msg, 0.3)
    agent.on_move_result(False, 0.3)
    agent.tick(0.3)
    assert agent.stop_event.reason is StopReason.MOVE_FAILED
    agent, act = _agent(world, expert_pi, "mpc", tmp_path)
    for k in range(60):  # poses keep coming, the MPC never answers
        t = 0.1 * k
        agent.on_pose(tp(world, FREE, t).msg, t)
        agent.tick(t)
    assert agent.stop_event.reason is StopReason.MOVE_TIMEOUT and ("cancel", None) in act.calls


def test_no_pose_at_all(world, expert_pi, tmp_path):
    agent, act = _agent(world, expert_pi, "mpc", tmp_path, startup_timeout=1.0)
    for k in range(15):
        agent.tick(0.1 * k)
    assert agent.done and agent.stop_event.reason is StopReason.NO_POSE
    assert not [c for c in act.calls if c[0] == "goal"]
