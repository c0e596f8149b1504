"""Recording: the simulator's TensorDict layout, demonstrations files, atomic saves, truncation, harvesting."""

import pytest
import torch
from cirl_rl_robot.harvest import load_rollouts, merge_rollouts, rollouts_to_buffer
from cirl_rl_robot.harvest import main as harvest_main
from cirl_rl_robot.recorder import TrajectoryRecorder, Transition
from cirl_rl_robot.rollout import RolloutConfig
from cirl_rl_robot.sim import run_sim_rollout

from cirl_rl.model.demos import load_demonstrations
from cirl_rl.model.estimation import empirical_occupancy


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, world, expert_pi):
    """Three simulated rollouts of different lengths, each in its own file."""
    d = tmp_path_factory.mktemp("rollouts")
    out = {}
    for k, start in enumerate([(13, 15), (7, 8), (2, 27)]):
        p = d / f"r{k}.pt"
        out[start] = (p, run_sim_rollout(world, expert_pi, start, seed=k, out_path=p))
    return out


def test_a_recorded_file_loads_as_demonstrations_in_the_simulator_layout(world, expert_pi, recorded, greedy_path):
    path, res = recorded[(7, 8)]
    d = load_demonstrations(path, world)  # the fingerprint check passes
    td = d.td
    T = len(res.agent.recorder.steps)
    assert td.batch_size == torch.Size([1, T]) and T == 13
    K = len(world.constraint_ids)
    spec = {"observation": (torch.int64, (1, T)), "action": (torch.int64, (1, T)),
            "step_count": (torch.int64, (1, T, 1)), "constraint_cost": (torch.float32, (1, T, K)),
            "done": (torch.bool, (1, T, 1)), "terminated": (torch.bool, (1, T, 1)),
            "truncated": (torch.bool, (1, T, 1)),
            "mask": (torch.bool, (1, T)), "position": (torch.float32, (1, T, 2)),
            ("next", "observation"): (torch.int64, (1, T)), ("next", "terminated"): (torch.bool, (1, T, 1)),
            ("next", "truncated"): (torch.bool, (1, T, 1)), ("next", "done"): (torch.bool, (1, T, 1)),
            ("next", "step_count"): (torch.int64, (1, T, 1)), ("next", "position"): (torch.float32, (1, T, 2)),
            ("next", "constraint_cost"): (torch.float32, (1, T, K)), ("next", "reward"): (torch.float32, (1, T, 1))}
    assert set(td.keys(True, True)) == set(spec)
    for key, (dtype, shape) in spec.items():
        assert td.get(key).dtype == dtype and tuple(td.get(key).shape) == shape, key
    s, s2 = td["observation"][0], td["next", "observation"][0]
    assert torch.equal(s[1:], s2[:-1])                           # a chain of cells
    assert td["step_count"][0, :, 0].tolist() == list(range(T))  # episode starts at 0
    assert torch.equal(td["next", "step_count"], td["step_count"] + 1)
    assert td["next", "terminated"][0, -1] and not td["next", "terminated"][0, :-1].any()
    assert not td["next", "truncated"].any() and torch.equal(td["next", "done"], td["next", "terminated"])
    assert world.exit_mask()[int(s2[-1])]
    # the states are the CMDP's greedy path, the positions measured at the cell centres
    assert s.tolist() + [int(s2[-1])] == greedy_path(world, expert_pi, (7, 8))
    centres = torch.as_tensor(world.state_positions(), dtype=torch.float32)[s]
    assert (td["position"][0] - centres).abs().max() < 0.05
    assert td["constraint_cost"].sum() == 0 and td["next", "constraint_cost"].sum() == 0  # it avoids the walls
    # the robot is at rest between a move and the next decision (the lab model: within the last command's latency)
    assert torch.allclose(td["next", "position"][0, :-1], td["position"][0, 1:], atol=5e-3)
    # reward: 0 on the way, the exit tail gamma / (1 - gamma) * r(exit) on entering the exit
    g = world.gamma
    assert td["next", "reward"][0, :-1].abs().max() == 0
    assert float(td["next", "reward"][0, -1]) == pytest.approx(g / (1 - g) * 1.0, rel=1e-6)
    meta = d.config["robot"]
    assert meta["status"] == "finished" and meta["outcome"] == "exit" and meta["truncated"] is False
    assert meta["n_steps"] == T and len(meta["trace"]) > 10 * T


def test_recorded_layout_is_the_simulators(world, expert_pi, recorded):
    """Keys, dtypes and per-step shapes equal those of the simulator's demonstrations, so they concatenate."""
    try:
        from cirl_rl.app.experiment import sample_demonstrations
        from cirl_rl.model.cmdp import TabularCMDP

        sim = sample_demonstrations(TabularCMDP.from_world(world), expert_pi, 4, 60, seed=0)
    except (ImportError, TypeError) as e:
        pytest.skip(f"the simulator's sample_demonstrations is not available in this checkout: {e}")
    robot = load_demonstrations(recorded[(7, 8)][0], world).td
    sim_keys = set(sim.keys(True, True))
    assert set(robot.keys(True, True)) == sim_keys
    for k in sim_keys:
        assert robot.get(k).dtype == sim.get(k).dtype and robot.get(k).shape[2:] == sim.get(k).shape[2:], k
    # the same transition scores the same in both: cost, reward and the exit tail
    from cirl_rl_robot.harvest import merge_tensordicts

    both = merge_tensordicts([robot, sim])
    assert both.batch_size[0] == 5
    ent = sim["next", "terminated"][..., 0] & sim["mask"]
    if ent.any():
        assert torch.allclose(sim["next", "reward"][ent], robot["next", "reward"][0, -1])


def test_recorded_rollouts_feed_the_occupancy_estimator(world, recorded):
    for path, _ in recorded.values():
        td = load_demonstrations(path, world).td
        mu = empirical_occupancy(td, world.n_states, world.n_actions, world.gamma)
        assert mu.shape == (world.n_states, world.n_actions)
        assert float(mu.sum()) == pytest.approx(1.0, abs=1e-9)  # ended in an exit: all mass accounted for


def test_step_limit_and_in_progress_saves_are_flagged_truncated(world, expert_pi, tmp_path):
    p = tmp_path / "t.pt"
    res = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(max_steps=4), out_path=p)
    assert res.agent.outcome == "step_limit"
    d = load_demonstrations(p, world)
    assert d.td.batch_size[1] == 4 and d.config["robot"]["truncated"] is True
    assert d.td["next", "truncated"][0, :, 0].tolist() == [False, False, False, True]
    assert d.td["next", "done"][0, :, 0].tolist() == [False, False, False, True]
    # while the rollout runs, every save already flags its last step truncated
    rec = TrajectoryRecorder(world, tmp_path / "live.pt")
    rec.record(Transition(225, 2, 226, False, (0.0, 0.0), (0.0, 0.2), 0.0, 2.0))
    live = load_demonstrations(tmp_path / "live.pt", world)
    assert live.config["robot"]["status"] == "in_progress" and bool(live.td["next", "truncated"][0, -1])


def test_interruption_keeps_everything_recorded(world, expert_pi, tmp_path, greedy_path):
    p = tmp_path / "t.pt"

    def ctrl_c(t, agent, robot, link):
        if t > 9.05:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sim_rollout(world, expert_pi, (7, 8), out_path=p, hook=ctrl_c)
    d = load_demonstrations(p, world)
    meta = d.config["robot"]
    assert meta["outcome"] == "interrupted" and meta["stop"]["reason"] == "interrupted"
    assert "KeyboardInterrupt" in meta["stop"]["detail"] and meta["truncated"] is True
    T = d.td.batch_size[1]
    assert T == 4  # steps of ~2.3 s each were finished by t = 9.05 s
    assert d.td["observation"][0].tolist() == greedy_path(world, expert_pi, (7, 8))[:T]
    assert bool(d.td["next", "truncated"][0, -1])


def test_a_failed_write_never_leaves_a_half_written_file(world, tmp_path, monkeypatch):
    p = tmp_path / "t.pt"
    rec = TrajectoryRecorder(world, p)
    rec.record(Transition(225, 2, 226, False, (0.0, 0.0), (0.0, 0.2), 0.0, 2.0))
    before = p.read_bytes()

    def broken_save(obj, f, *a, **k):
        f.write(b"\x80half a file")
        raise OSError("No space left on device")

    monkeypatch.setattr(torch, "save", broken_save)
    rec.record(Transition(226, 2, 227, False, (0.0, 0.2), (0.0, 0.4), 2.0, 4.0))  # does not raise mid-rollout
    monkeypatch.undo()
    assert rec.save_errors and "No space left" in rec.save_errors[-1]
    assert p.read_bytes() == before                                  # the previous complete file
    assert load_demonstrations(p, world).td.batch_size[1] == 1
    assert sorted(x.name for x in tmp_path.iterdir()) == ["t.pt"]    # no temporary left behind
    rec.save()                                                       # the next save writes both steps
    assert load_demonstrations(p, world).td.batch_size[1] == 2


def test_harvest_merges_rollouts_into_one_demonstrations_file(world, recorded, tmp_path):
    paths = [p for p, _ in recorded.values()]
    lengths = [len(r.agent.recorder.steps) for _, r in recorded.values()]
    out = merge_rollouts(paths, world, tmp_path / "demos.pt")
    d = load_demonstrations(out, world)
    assert d.td.batch_size == torch.Size([3, max(lengths)])
    assert d.td["mask"].sum(-1).tolist() == lengths
    assert not d.td["next", "terminated"][~d.td["mask"]].any()      # padding is masked and inert
    assert [m["n_steps"] for m in d.config["rollouts"]] == lengths
    # the estimate from the merged file is the mean of the per-episode estimates
    mus = [empirical_occupancy(load_demonstrations(p, world).td, world.n_states, world.n_actions, world.gamma)
           for p in paths]
    merged = empirical_occupancy(d.td, world.n_states, world.n_actions, world.gamma)
    assert torch.allclose(merged, torch.stack(mus).mean(0), atol=1e-12)
    # and it loads as a flat buffer of the valid transitions
    buf = rollouts_to_buffer(paths, world)
    assert buf.batch_size == torch.Size([sum(lengths)]) and buf["mask"].all()


def test_harvest_skips_empty_rollouts_and_checks_the_world(world, recorded, tmp_path):
    from cirl_rl.model.demos import DemoWorldMismatchError, save_demonstrations
    from cirl_rl.model.world import load_world

    empty = tmp_path / "empty.pt"
    rec = TrajectoryRecorder(world, empty)
    rec.finish("stopped", stop={"reason": "no_pose"})
    assert not empty.exists()  # a rollout without a step writes no file
    save_demonstrations(empty, rec.to_tensordict(), world, config=rec.config())  # as versions before 0.2 did
    good = recorded[(13, 15)][0]
    with pytest.warns(UserWarning, match="0 recorded transitions.*skipped.*no_pose"):
        td, metas = load_rollouts([empty, good], world)
    assert td.batch_size[0] == 1 and metas[0]["file"] == str(good)
    with pytest.warns(UserWarning, match="skipped"), pytest.raises(ValueError, match="no usable rollout"):
        load_rollouts([empty], world)
    with pytest.raises(DemoWorldMismatchError):
        load_rollouts([good], load_world(world.source.replace("lab_maze", "gridworld_6x6")))
    # the command line
    assert harvest_main([str(good), str(recorded[(7, 8)][0]), "--world", world.source,
                         "--out", str(tmp_path / "cli.pt")]) == 0
    assert load_demonstrations(tmp_path / "cli.pt", world).td.batch_size[0] == 2
    with pytest.warns(UserWarning, match="skipped"):
        assert harvest_main([str(empty), "--world", world.source, "--out", str(tmp_path / "x.pt")]) == 2
