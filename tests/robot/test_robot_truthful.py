"""Truthful recordings (issue #21): a move is recorded only where the robot arrived, a world whose cells cannot be
driven in the move's time is refused, a bag starts when the rollout did, a rollout without a step leaves no file."""

from pathlib import Path

import numpy as np
import pytest
from cirl_rl_robot.geometry import MoveTiming
from cirl_rl_robot.rollout import RolloutConfig
from cirl_rl_robot.sim import WheelNoise, run_sim_rollout

ROOT = Path(__file__).resolve().parents[2]


def test_moves_that_do_not_arrive_are_never_recorded(world, expert_pi):
    """Wheels at a tenth of their speed: the lab MPC still reports success at its last timestamp, but the robot is
    short of the target. Before, such a move was recorded as a false stay (s -> s)."""
    weak = WheelNoise(0.1, 0.1, 0.0, 0.0)
    res = run_sim_rollout(world, expert_pi, (13, 15), RolloutConfig(mode="mpc"), noise=weak, max_sim_time=60)
    s = res.agent.summary()
    assert s["moves_not_arrived"], s  # the misses are listed ...
    for miss in s["moves_not_arrived"]:
        assert miss["ended_in"] != miss["target"]
    trace = res.true_trace
    for st in res.agent.recorder.steps:  # ... and every recorded s' is where the robot truly was
        k = min(len(trace) - 1, int(np.searchsorted(trace[:, 0], st.t_end)))
        assert world.state_index(*world.metres_to_cell(*trace[k, 1:3])) == st.s2
        assert st.s2 != st.s  # no false stay (the expert never chooses a stay here)
    if s["outcome"] == "stopped":
        assert s["stop"]["reason"] == "not_arrived" and "t_arrive" in s["stop"]["detail"]


def test_the_normal_robot_arrives_every_move(world, expert_pi):
    res = run_sim_rollout(world, expert_pi, (13, 15), RolloutConfig(mode="mpc"))
    assert res.outcome == "exit" and res.agent.summary()["moves_not_arrived"] == []


def test_a_world_whose_cells_cannot_be_driven_in_the_moves_time_is_refused(expert_pi):
    from cirl_rl.model.world import load_world

    grid = load_world(ROOT / "envs" / "gridworld_6x6.json")  # 1 m cells in 1.5 s: the robot cannot
    pi = np.full((grid.n_states, grid.n_actions), 1.0 / grid.n_actions)
    for mode in ("mpc", "wheels"):
        with pytest.raises(ValueError, match=r"gridsize 1.*t_arrive - t_turn = 1\.5 s.*Raise t_arrive to at least"):
            run_sim_rollout(grid, pi, (0, 0), RolloutConfig(mode=mode))
    # the time it names is enough
    import re

    try:
        run_sim_rollout(grid, pi, (0, 0), RolloutConfig(mode="mpc"))
    except ValueError as e:
        need = float(re.search(r"at least ([0-9.]+) s", str(e)).group(1))
    run_sim_rollout(grid, pi, (0, 0), RolloutConfig(mode="mpc", timing=MoveTiming(0.5, need + 0.01), max_steps=1))


def test_the_bag_starts_when_the_rollout_did(tmp_path, world, expert_pi):
    from cirl_rl_robot.bag import RolloutBag
    from rosbags.rosbag2 import Reader

    bag = RolloutBag(tmp_path / "bag", 1, {"world": world.source})  # no start given: the first message's time
    res = run_sim_rollout(world, expert_pi, (13, 15), bag=bag)
    bag.close()
    with Reader(tmp_path / "bag") as r:
        assert r.duration * 1e-9 == pytest.approx(res.sim_time, abs=2.0)  # seconds, not 57 years
    bag2 = RolloutBag(tmp_path / "bag2", 1, {}, t0=1.8e9)
    bag2.event("x", 1.8e9 + 3.0)
    bag2.close()
    with Reader(tmp_path / "bag2") as r:
        assert r.start_time == int(1.8e18) and r.duration == pytest.approx(3e9, rel=1e-6)


def test_a_rollout_without_a_step_leaves_no_file(tmp_path, world, expert_pi):
    from cirl_rl_robot.safety import SafetyConfig

    out = tmp_path / "t.pt"
    cfg = RolloutConfig(mode="mpc", safety=SafetyConfig(startup_timeout=0.5))
    res = run_sim_rollout(world, expert_pi, (13, 15), cfg, out_path=out, drop=0.999)  # no pose ever arrives
    s = res.agent.summary()
    assert s["steps"] == 0 and s["file"] is None and not out.exists() and s["outcome"] == "stopped"


@pytest.mark.parametrize("value,mode", [(False, "off"), (True, "topic"), ("both", "both"), ("off", "off")])
def test_display_off_arrives_as_a_boolean_and_is_read(value, mode):
    from cirl_rl_robot.node import display_mode

    assert display_mode(value) == mode


def test_a_bad_display_value_names_the_choices():
    from cirl_rl_robot.node import display_mode

    with pytest.raises(ValueError, match="'display'.*'fullscreen'"):
        display_mode("projector")
