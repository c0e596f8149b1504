"""Faults: 20 % of the pose messages dropped and up to 100 ms of jitter.

Every simulated rollout must either complete (reach an exit) or stop safely with a recorded
reason, and nothing recorded may be lost: the file on disk holds exactly the transitions the
rollout recorded, consistent with where the robot really went.
"""

import numpy as np
import pytest
import torch
from cirl_rl_robot.rollout import RolloutConfig
from cirl_rl_robot.sim import run_sim_rollout

from cirl_rl.demos import load_demonstrations

SEEDS = range(12)
SAFE_STOPS = {"stale_pose"}  # the only stop these faults may cause; a wall or off-map stop would be a bug


def _starts(world, n):
    free = np.flatnonzero(world.free_mask())
    return [world.cell_of_state(int(s)) for s in np.random.default_rng(123).choice(free, n, replace=False)]


@pytest.mark.parametrize("mode", ["mpc", "wheels"])
def test_dropped_and_jittered_poses_complete_or_stop_safely(world, expert_pi, tmp_path, mode, greedy_path):
    outcomes = []
    for seed, start in zip(SEEDS, _starts(world, len(SEEDS))):
        path = tmp_path / f"{mode}_{seed}.pt"
        res = run_sim_rollout(world, expert_pi, start, RolloutConfig(mode=mode, max_steps=60), drop=0.2, jitter=0.1,
                              seed=seed, out_path=path)
        s = res.agent.summary()
        outcomes.append(s["outcome"])
        assert 0.1 < res.link.dropped / res.link.sent < 0.3
        assert s["outcome"] in ("exit", "stopped"), s
        if s["outcome"] == "stopped":
            assert s["stop"]["reason"] in SAFE_STOPS and s["stop"]["detail"]
            assert res.robot.motor.is_zero
        # nothing recorded is lost: the file equals what the rollout recorded
        d = load_demonstrations(path, world)
        rec = res.agent.recorder
        assert d.td.batch_size[1] == len(rec.steps) == s["steps"]
        mem = rec.to_tensordict()
        assert set(d.td.keys(True, True)) == set(mem.keys(True, True))
        for k in mem.keys(True, True):
            assert torch.equal(d.td.get(k), mem.get(k)), k
        assert d.config["robot"]["stop"] == s["stop"] and d.config["robot"]["outcome"] == s["outcome"]
        assert d.config["robot"]["truncated"] is (s["outcome"] != "exit")
        # the record is consistent with the robot's true motion: the greedy path, prefix by prefix
        states = rec.states().tolist()
        assert states == greedy_path(world, expert_pi, start)[:len(states)] or not states
        if s["outcome"] == "exit":
            assert world.exit_mask()[states[-1]]
    assert outcomes.count("exit") >= len(outcomes) * 2 // 3  # the faults are survivable, not fatal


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
