"""Faults on the lab model: 20 % of the pose messages dropped and up to 100 ms of jitter, 48 episodes
from 12 start cells, modes mpc and wheels, a greedy expert and a sampled uniform policy.

In every episode: no constrained (wall) or off-map cell entered by the true robot, at most 5 cm of
travel after a stop (the lab's MPC server rejects the cancel), no recorded step lost, and a copy of the
file taken mid-episode (what a kill -9 leaves) readable and marked in progress.
"""

import numpy as np
import pytest
from cirl_rl_robot.faults import fault_starts, run_fault_suite
from cirl_rl_robot.rollout import RolloutConfig
from cirl_rl_robot.sim import run_sim_rollout

from cirl_rl.model.demos import load_demonstrations

# a constrained_cell stop here is one *before* a wall; stop_request is the suite's operator stop
SAFE_STOPS = {"stale_pose", "constrained_cell", "stop_request"}


@pytest.fixture(scope="module")
def suite(world, expert_pi, tmp_path_factory):
    uniform = np.full((world.n_states, world.n_actions), 1.0 / world.n_actions)
    return run_fault_suite(world, {"expert": (expert_pi, True), "uniform": (uniform, False)},
                           tmp_path_factory.mktemp("faults"), n_starts=12)


def test_the_fault_suite_is_big_enough(suite):
    assert len(suite) >= 40 and len({tuple(r["start"]) for r in suite}) >= 8
    assert {r["mode"] for r in suite} == {"mpc", "wheels"} and {r["name"] for r in suite} == {"expert", "uniform"}
    assert all(0.1 < r["dropped"] < 0.3 for r in suite if r["steps"] >= 3)


def test_no_episode_enters_a_wall_or_travels_after_a_stop(suite):
    assert [r for r in suite if r["entered"]] == []
    travel = [r["travel_after_stop_m"] for r in suite if r["travel_after_stop_m"] is not None]
    assert travel and max(travel) <= 0.05
    mpc_stops_mid_move = [r for r in suite if r["mode"] == "mpc" and r["cancel_rejected"]]
    assert len(mpc_stops_mid_move) >= 5  # the suite does exercise the rejected cancel
    for r in suite:
        assert r["outcome"] in ("exit", "stopped", "step_limit"), r
        if r["outcome"] == "stopped":
            assert r["stop"] in SAFE_STOPS, r


def test_no_recorded_step_is_lost_and_a_kill_leaves_an_in_progress_file(suite):
    assert [r for r in suite if r["lost_steps"]] == []
    killed = [r for r in suite if r["killed_ok"] is not None]
    assert len(killed) >= 20 and all(r["killed_ok"] for r in killed)


def test_the_greedy_expert_follows_the_cmdp_path_and_mostly_completes(suite, world, expert_pi, greedy_path):
    ex = [r for r in suite if r["name"] == "expert"]
    for r in ex:
        states = r["states"]
        assert states == greedy_path(world, expert_pi, tuple(r["start"]))[:len(states)] or not states
    free = [r for r in ex if r["operator_stop"] is None]
    assert sum(r["outcome"] == "exit" for r in free) >= len(free) * 2 // 3  # the faults are survivable, not fatal


def test_jitter_reorders_messages_and_old_ones_are_ignored(world, expert_pi):
    res = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(mode="wheels"), jitter=0.25, seed=2)
    assert res.agent.stale_messages > 0  # some arrived after a newer one and were dropped
    stamps = [p[0] for p in res.agent.recorder.trace]
    assert stamps == sorted(stamps)
    assert res.agent.outcome == "exit"


def test_faults_with_an_interruption_keep_the_record(world, expert_pi, tmp_path):
    path = tmp_path / "t.pt"

    def crash(t, agent, robot, link):
        if agent.step == 3:
            raise RuntimeError("laptop battery died")

    with pytest.raises(RuntimeError):
        run_sim_rollout(world, expert_pi, (7, 8), drop=0.2, jitter=0.1, seed=5, out_path=path, hook=crash)
    d = load_demonstrations(path, world)
    assert d.td.batch_size[1] == 3 and d.config["robot"]["outcome"] == "interrupted"
    assert "battery" in d.config["robot"]["stop"]["detail"] and bool(d.td["next", "truncated"][0, -1])


def test_fault_starts_are_distinct_free_cells(world):
    st = fault_starts(world, 12)
    assert len(set(st)) == 12
    blocked = world.constraint_masks().any(-1) | world.exit_mask()
    assert not any(blocked[world.state_index(*c)] for c in st)
