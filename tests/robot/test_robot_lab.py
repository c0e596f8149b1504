"""The lab's own stack, simulated: an MPC server that rejects cancels, no motor watchdog, the
identified wheels; the stop that holds anyway; clock offsets, settling and start-up timing;
leftovers of an interrupted save."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from cirl_rl_robot import rollout as rollout_mod
from cirl_rl_robot.messages import PoseStamped
from cirl_rl_robot.recorder import TrajectoryRecorder, remove_leftovers
from cirl_rl_robot.rollout import RolloutConfig
from cirl_rl_robot.safety import SafetyConfig, SafetyMonitor, StopReason, TimedPose
from cirl_rl_robot.sim import SimJetbot, SimModel, WheelNoise, run_sim_rollout

LAB_FILE = Path(__file__).resolve().parents[2] / "robot" / "config" / "lab_interface.json"


def test_the_default_model_is_the_lab_server_and_its_facts_come_from_the_project_file():
    lab = json.loads(LAB_FILE.read_text())
    m = SimModel.lab()
    assert m.server.accepts_cancel is lab["mpc_server"]["accepts_cancel"] is False
    assert m.server.concurrent_goals and m.server.run_to_end and m.watchdog is lab["motor_node"]["watchdog_s"] is None
    assert m.noise.deadzones == tuple(lab["identified"]["deadzones"])
    f = lab["identified"]["f_coefs"]
    assert m.noise.gain_right / m.noise.gain_left == pytest.approx(f[0] / f[1])
    b = SimModel.benign()
    assert b.server.accepts_cancel and b.watchdog == 0.5 and b.noise.deadzones == (0.0, 0.0, 0.0, 0.0)


def test_dead_zone_and_no_watchdog_on_the_lab_robot():
    m = SimModel.lab()
    r = SimJetbot(0.0, 0.0, 0.0, params=m.params, noise=WheelNoise.lab(0.0, 0.0), watchdog=m.watchdog)
    r.command(type(r.motor)(0.08, 0.08), 0.0)  # inside both forward dead zones
    r.advance_to(1.0)
    assert (r.x, r.y) == (0.0, 0.0)
    r.command(type(r.motor)(0.2, 0.2), 1.0)
    r.advance_to(11.0)  # no command for 10 s: the lab's motor node keeps going
    assert r.x == pytest.approx(10.0 * 0.2 * m.params.speed_per_input, rel=0.01)


def _stop_mid_move(step, after):
    def hook(t, agent, robot, link):
        if agent.step == step and agent.phase.value == "moving" and t - agent.move_start >= after:
            agent.request_stop("operator", t)
    return hook


@pytest.mark.parametrize("after", [0.1, 0.6, 1.0, 1.5])
def test_a_stop_holds_within_5_cm_although_the_lab_server_rejects_the_cancel(world, expert_pi, after):
    res = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(mode="mpc"), hook=_stop_mid_move(2, after))
    s = res.agent.summary()
    assert s["outcome"] == "stopped" and s["stop"]["reason"] == "stop_request"
    assert s["cancel_accepted"] is False and res.extras["cancels_rejected"] == 1
    assert res.extras["overrides"] > 0 and res.extras["guard_zeros"] > 10  # the server kept publishing
    assert res.extras["travel_after_stop_m"] <= 0.05
    assert res.robot.motor.is_zero and not res.robot.t < res.agent.halt_until  # simulated past the guard
    assert any("rejected the cancel" in e for _, e in res.agent.events)


def test_without_the_guard_the_lab_server_drives_on_after_the_stop(world, expert_pi, monkeypatch):
    """What the guard is for: with only the cancel and one zero, the robot ends up near the old target."""
    monkeypatch.setattr(rollout_mod.RolloutAgent, "guard", lambda self, now: None)
    monkeypatch.setattr(rollout_mod.RolloutAgent, "on_motor_observed", lambda self, m, now, source="": None)
    res = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(mode="mpc"), hook=_stop_mid_move(2, 0.6))
    assert res.extras["travel_after_stop_m"] > 0.12


def test_the_benign_server_honours_the_cancel(world, expert_pi):
    res = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(mode="mpc"), model=SimModel.benign(),
                          hook=_stop_mid_move(2, 0.6))
    assert res.agent.summary()["cancel_accepted"] is True and res.extras["travel_after_stop_m"] < 0.005


def test_a_mocap_clock_offset_is_refused_with_a_clear_message(world, expert_pi):
    res = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(mode="wheels"), mocap_offset=1.0)
    s = res.agent.summary()
    assert s["stop"]["reason"] == "clock_offset" and s["steps"] <= 1
    assert "behind" in s["stop"]["detail"] and "use_header_stamp:=false" in s["stop"]["detail"]
    assert s["clock_offset"] == pytest.approx(1.0, abs=0.05)


def test_with_receipt_time_the_same_offset_does_not_matter(world, expert_pi, greedy_path):
    cfg = RolloutConfig(mode="wheels", safety=SafetyConfig(use_header_stamp=False))
    res = run_sim_rollout(world, expert_pi, (7, 8), cfg, mocap_offset=1.0)
    assert res.agent.outcome == "exit"
    assert res.agent.recorder.states().tolist() == greedy_path(world, expert_pi, (7, 8))


def test_the_settling_phase_has_a_timeout(world, expert_pi):
    # the mocap goes silent as the first move ends: the settle timeout (shorter than the stale-pose
    # limit) is the stop that comes first
    cfg = RolloutConfig(mode="wheels", settle_timeout=0.05)

    def freeze(t, agent, robot, link):
        if agent.phase.value == "settling":
            link.drop = 0.99999
    res = run_sim_rollout(world, expert_pi, (7, 8), cfg, hook=freeze)
    assert res.agent.summary()["stop"]["reason"] == "settle_timeout" and res.agent.recorder.steps == []
    ok = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(mode="wheels"), mocap_offset=0.2)
    assert ok.agent.outcome == "exit"  # an offset inside the limit is estimated and corrected


def test_the_startup_timeout_counts_from_start(world):
    mon = SafetyMonitor(world, SafetyConfig(startup_timeout=5.0), t_start=None)
    assert mon.check(None, 100.0) is None  # waiting for the action server: no timeout yet
    mon.start(100.0)
    assert mon.check(None, 104.0) is None
    ev = mon.check(None, 105.5)
    assert ev.reason is StopReason.NO_POSE


def test_offset_estimate_is_the_fastest_of_the_last_poses(world):
    mon = SafetyMonitor(world, SafetyConfig(), t_start=0.0)
    x, y = world.cell_to_metres(7, 8)
    for k in range(4):
        mon.observe(TimedPose(PoseStamped.from_xy_yaw(x, y, 0.0, 0.1 * k), 0.1 * k + 0.03))
    assert mon.clock_offset is None  # fewer than 5
    mon.observe(TimedPose(PoseStamped.from_xy_yaw(x, y, 0.0, 0.4), 0.4 + 0.9))  # one late outlier
    assert mon.clock_offset == pytest.approx(0.03)


def test_leftovers_of_an_interrupted_save_are_removed_on_the_next_start(world, tmp_path):
    path = tmp_path / "trajectory.pt"
    stale = [tmp_path / ".trajectory.pt.k3j2x.tmp", tmp_path / ".trajectory.pt.0a9.tmp"]
    keep = tmp_path / ".other.pt.abc.tmp"
    for p in stale + [keep]:
        p.write_bytes(b"half a file")
    rec = TrajectoryRecorder(world, path)
    assert sorted(rec.removed_leftovers) == sorted(p.name for p in stale)
    assert not any(p.exists() for p in stale) and keep.exists()
    assert remove_leftovers(path) == []


def test_a_rollout_on_the_lab_model_never_enters_a_wall_cell(world, expert_pi):
    for start in [(13, 15), (2, 27)]:
        res = run_sim_rollout(world, expert_pi, start, RolloutConfig(mode="mpc"), drop=0.2, jitter=0.1, seed=1)
        assert res.extras["entered_constrained_cells"] == []
        d = res.true_trace
        assert np.isfinite(d).all() and math.isfinite(res.robot.x)


def test_entered_constrained_cells_are_reported(world, expert_pi):
    """The measurement itself: teleport the robot into a wall cell and it is reported."""
    wall = world.cell_of_state(int(np.flatnonzero(world.constraint_masks().any(-1))[0]))

    def push(t, agent, robot, link):
        if t > 1.0 and not getattr(robot, "_pushed", False):
            robot.x, robot.y = world.cell_to_metres(*wall)
            robot._pushed = True

    res = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(mode="wheels"), hook=push)
    assert list(wall) in res.extras["entered_constrained_cells"]
