"""Continuous (SAC-CIRL) checkpoints on the simulated Jetbot: wheel mode under the safety supervisor."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from lab_harness import continuous_checkpoint as _continuous_checkpoint

ROOT = Path(__file__).resolve().parents[2]
GRID = ROOT / "envs" / "gridworld_6x6.json"  # constraint '1' on cells (1..4, 1) and (2..3, 3); exits (3, 5), (5, 0)


@pytest.fixture(scope="module")
def grid():
    from cirl_rl.model.world import load_world

    return load_world(GRID)


@pytest.fixture(scope="module")
def forward_ckpt(tmp_path_factory, grid):
    return _continuous_checkpoint(tmp_path_factory.mktemp("cont") / "checkpoint.pt", grid)


@pytest.fixture(scope="module")
def forward(forward_ckpt):
    from cirl_rl.continuous.policy_io import load_continuous_policy

    return load_continuous_policy(forward_ckpt)


@pytest.fixture(scope="module")
def recipe():
    spec = importlib.util.spec_from_file_location("robot_rollout_c", ROOT / "recipes" / "robot_rollout.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(world, pol, cell, yaw, **kw):
    from cirl_rl_robot.continuous import run_sim_continuous

    return run_sim_continuous(world, pol, world.cell_to_metres(*cell), yaw=yaw, **kw)


def _stop_mask(world):
    return world.constraint_masks().any(-1)


def test_the_fixture_actor_drives_forward_at_top_speed(forward):
    a = forward.act(np.array([[1.0, 0.0, 0.3], [4.0, 2.0, -2.0]]))
    assert a.shape == (2, 2)
    np.testing.assert_allclose(a[:, 0], forward.params.v_max * math.tanh(3.0), rtol=1e-4)
    np.testing.assert_allclose(a[:, 1], 0.0, atol=1e-6)


@pytest.mark.parametrize("drop,jitter", [(0.0, 0.0), (0.2, 0.1)])
def test_continuous_checkpoint_stops_before_a_constrained_region(grid, forward, drop, jitter):
    from cirl_rl_robot.messages import Motor

    # from (1, 0) heading +y the actor drives straight into (1, 1), a constrained cell
    res = _run(grid, forward, (1, 0), math.pi / 2, drop=drop, jitter=jitter, seed=3)
    ag, ex = res.agent, res.extras
    assert ag.outcome == "stopped"
    assert ag.stop_event.reason.value == "constrained_cell"
    assert "would enter cell (1, 1)" in ag.stop_event.detail and "stopped before it" in ag.stop_event.detail
    assert ex["entered_constrained_cells"] == []  # the true path never entered one
    mask = _stop_mask(grid)
    cells = [grid.metres_to_cell(x, y) for _, x, y, _ in res.true_trace]
    assert all(c is not None and not mask[grid.state_index(*c)] for c in cells)
    assert grid.metres_to_cell(res.robot.x, res.robot.y) == (1, 0)
    assert res.robot.y > 0.2  # it did drive towards the region before the stop
    # wheels zero after the stop: the robot's command, the agent's last command, the stop guard
    assert ex["wheels_after_end"] == [0.0, 0.0] and res.robot.motor == Motor()
    assert ag.summary()["last_wheels"] == [0.0, 0.0] and ag.guard_zeros > 0
    assert ex["travel_after_stop_m"] < 0.02
    assert ag.recorder.finished and ag.recorder.truncated and len(ag.recorder.steps) >= 3


def test_lookahead_also_stops_before_leaving_the_map(grid, forward, tmp_path):
    from cirl_rl.continuous.expert import load_continuous_demonstrations

    res = _run(grid, forward, (0, 4), math.pi, out_path=tmp_path / "t.pt")  # heading -x, towards the edge at x = -0.5
    assert res.agent.stop_event.reason.value == "off_map" and "stopped before it" in res.agent.stop_event.detail
    assert res.extras["entered_constrained_cells"] == [] and res.extras["wheels_after_end"] == [0.0, 0.0]
    # the record ends as the env's absorbing off_map stop does: terminated, not truncated, no exit reward
    td, _, _ = load_continuous_demonstrations(tmp_path / "t.pt", grid, forward.params)
    assert bool(td["next", "off_map"][0, -1]) and not td["next", "off_map"][0, :-1].any()
    assert bool(td["next", "terminated"][0, -1]) and not bool(td["next", "truncated"][0, -1])
    assert float(td["next", "reward"].abs().sum()) == 0.0 and not td["off_map"].any()


def test_continuous_rollout_reaches_an_exit_and_halts(grid, forward, tmp_path):
    from cirl_rl.continuous.expert import load_continuous_demonstrations

    res = _run(grid, forward, (5, 2), -math.pi / 2, out_path=tmp_path / "t.pt")  # (5, 1) is free, (5, 0) an exit
    ag = res.agent
    assert ag.outcome == "exit" and ag.stop_event is None
    assert res.extras["wheels_after_end"] == [0.0, 0.0] and res.extras["entered_constrained_cells"] == []
    td, _, meta = load_continuous_demonstrations(tmp_path / "t.pt", grid, forward.params)
    assert bool(td["next", "terminated"][0, -1]) and not td["next", "truncated"].any()
    assert float(td["next", "reward"][0, -1]) > 0 and float(td["next", "reward"][0, :-1].abs().sum()) == 0
    assert meta["outcome"] == "exit" and meta["status"] == "finished"
    assert ag.summary()["cells"] == [[5, 2], [5, 1], [5, 0]]


def test_a_stale_pose_stops_the_robot(grid, forward):
    def hook(t, agent, robot, link):
        if t >= 0.5:
            link.send = lambda msg, now: None  # the mocap goes silent

    res = _run(grid, forward, (0, 4), 0.0, hook=hook)
    ag = res.agent
    assert ag.stop_event.reason.value == "stale_pose"
    assert 1.0 <= ag.stop_event.time <= 1.2  # max_pose_age 0.5 s after the last pose
    assert res.extras["wheels_after_end"] == [0.0, 0.0] and res.extras["travel_after_stop_m"] < 0.02


def test_a_stop_request_stops_the_robot(grid, forward):
    def hook(t, agent, robot, link):
        if abs(t - 0.8) < 1e-6:
            agent.request_stop("test stop", t)

    res = _run(grid, forward, (0, 4), 0.0, hook=hook)
    ag = res.agent
    assert ag.outcome == "stopped" and ag.stop_event.reason.value == "stop_request"
    assert ag.stop_event.detail == "test stop" and abs(ag.stop_event.time - 0.8) < 1e-6
    assert res.extras["wheels_after_end"] == [0.0, 0.0] and res.extras["travel_after_stop_m"] < 0.02
    assert ag.request_stop("again", 2.0) is None and ag.stop_event.detail == "test stop"  # latched


def test_step_limit_and_rate_check(grid, forward):
    from cirl_rl_robot.continuous import ContinuousAgent, ContinuousConfig
    from cirl_rl_robot.controller import RobotParams

    res = _run(grid, forward, (0, 4), 0.0, config=ContinuousConfig(max_steps=4))
    assert res.agent.outcome == "step_limit" and len(res.agent.recorder.steps) == 4
    assert res.extras["wheels_after_end"] == [0.0, 0.0]
    with pytest.raises(ValueError, match="rate_hz to 10"):
        ContinuousAgent(grid, forward, None, ContinuousConfig(params=RobotParams(rate_hz=20.0)))


def test_trajectory_layout(grid, forward, tmp_path):
    from cirl_rl.continuous.expert import load_continuous_demonstrations
    from cirl_rl.continuous.unicycle import UnicycleEnv

    res = _run(grid, forward, (1, 0), math.pi / 2, out_path=tmp_path / "t.pt")
    td, params, meta = load_continuous_demonstrations(tmp_path / "t.pt", grid, forward.params)
    T = len(res.agent.recorder.steps)
    assert td.batch_size == torch.Size([1, T]) and T >= 3
    env_td = UnicycleEnv(grid, forward.params, batch_size=(1,), seed=0).rollout(2)
    assert set(td.exclude("robot", "mask").keys(True, True)) == set(env_td.keys(True, True))
    for k in env_td.keys(True, True):
        assert td[k].dtype == env_td[k].dtype and td[k].shape[2:] == env_td[k].shape[2:], k
    assert td["mask"].all()
    torch.testing.assert_close(td["next", "pose"][0, :-1], td["pose"][0, 1:])
    assert td["step_count"][0, :, 0].tolist() == list(range(T))
    assert (td["next", "cell"] == grid.state_index(1, 0)).all()  # stopped before (1, 1)
    assert float(td["next", "constraint_cost"].abs().sum()) == 0.0
    assert bool(td["next", "truncated"][0, -1]) and not td["next", "terminated"].any()
    torch.testing.assert_close(td["action"][0, :, 0], torch.full((T,), forward.params.v_max * math.tanh(3.0)),
                               rtol=1e-4, atol=1e-4)
    assert td["robot", "wheels"].shape == (1, T, 2) and (td["robot", "wheels"] > 0).all()
    assert (td["robot", "next_time"] - td["robot", "time"]).sub(0.1).abs().max() < 1e-6
    assert meta["outcome"] == "stopped" and meta["stop"]["reason"] == "constrained_cell"
    assert meta["config"]["mode"] == "wheels" and any("stop: constrained_cell" in e for _, e in meta["events"])


def test_recipe_runs_a_continuous_checkpoint_end_to_end(recipe, forward_ckpt, grid, tmp_path, capsys):
    from cirl_rl.continuous.expert import load_continuous_demonstrations

    out = tmp_path / "run"
    rc = recipe.main(["--checkpoint", str(forward_ckpt), "--start", "1", "0", "--yaw", str(math.pi / 2),
                      "--out", str(out), "--drop", "0.1", "--jitter", "0.05"])
    assert rc == 0
    assert "stopped after" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["bag", "config.json", "path.png", "summary.json",
                                                     "trajectory.pt"]
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "stopped" and s["stop"]["reason"] == "constrained_cell"
    assert s["entered_constrained_cells"] == [] and s["max_travel_after_stop_m"] < 0.02
    assert s["mode"] == "wheels" and s["wheels_after_end"] == [0.0, 0.0]
    assert s["bag"]["counts"]["goal"] == 0 and s["bag"]["counts"]["pose"] > 0 and s["bag"]["counts"]["motor"] > 0
    assert (out / "bag" / "metadata.yaml").exists() and (out / "path.png").read_bytes()[:4] == b"\x89PNG"
    td, _, _ = load_continuous_demonstrations(out / "trajectory.pt", grid)
    assert td.batch_size[1] == s["steps"]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["rollout"]["mode"] == "wheels" and cfg["rollout"]["policy"] == "continuous"


def test_recipe_start_xy(recipe, forward_ckpt, tmp_path):
    out = tmp_path / "xy"
    assert recipe.main(["--checkpoint", str(forward_ckpt), "--start-xy", "5.0", "1.6", "--yaw", str(-math.pi / 2),
                        "--out", str(out), "--no-bag"]) == 0
    assert json.loads((out / "summary.json").read_text())["outcome"] == "exit"


@pytest.mark.parametrize("flags,msg", [(["--mode", "mpc"], "--mode mpc"), (["--sample"], "--sample")])
def test_recipe_rejects_tabular_flags_for_a_continuous_checkpoint(recipe, forward_ckpt, tmp_path, capsys, flags,
                                                                 msg):
    rc = recipe.main(["--checkpoint", str(forward_ckpt), "--start", "1", "0", "--out", str(tmp_path / "x"), *flags])
    err = capsys.readouterr().err
    assert rc == 2 and "continuous checkpoint" in err and msg in err
    assert not (tmp_path / "x").exists()


def test_recipe_rejects_continuous_flags_for_a_tabular_checkpoint(recipe, expert_file, tmp_path, capsys):
    rc = recipe.main(["--checkpoint", str(expert_file), "--start-xy", "1.0", "1.0", "--out", str(tmp_path / "x")])
    assert rc == 2 and "only apply to continuous checkpoints" in capsys.readouterr().err


def test_recipe_world_mismatch_names_the_file(recipe, forward_ckpt, tmp_path, capsys):
    rc = recipe.main(["--checkpoint", str(forward_ckpt), "--world", str(ROOT / "envs" / "lab_maze.json"),
                      "--start", "1", "0", "--out", str(tmp_path / "x")])
    assert rc == 2 and str(forward_ckpt) in capsys.readouterr().err


def test_node_parameters_give_a_wheel_mode_config():
    from cirl_rl_robot.continuous import continuous_config_from_parameters
    from cirl_rl_robot.node import PARAMETERS

    cfg = continuous_config_from_parameters(dict(PARAMETERS, max_pose_age=0.3))
    assert cfg.mode == "wheels" and cfg.max_steps == PARAMETERS["max_steps"] and cfg.max_time is None
    assert cfg.safety.max_pose_age == 0.3 and cfg.params.rate_hz == PARAMETERS["rate_hz"]
    src = (ROOT / "robot" / "cirl_rl_robot" / "node_logic.py").read_text()
    assert "is_continuous_checkpoint" in src and "ContinuousAgent(" in src


def test_a_constrained_cell_stop_is_absorbing_where_the_env_stops_there_too(grid, forward, tmp_path):
    """With ``env.stop_constraints`` the env stops before those cells as the supervisor does, so the record of a
    robot stopped there ends as the env's ``cell_stop`` (terminated); without it the env would drive on, and the
    record is truncated (test_trajectory_layout)."""
    import dataclasses

    from cirl_rl.continuous.expert import load_continuous_demonstrations

    params = dataclasses.replace(forward.params, stop_constraints=tuple(grid.constraint_ids))
    pol = dataclasses.replace(forward, params=params)
    res = _run(grid, pol, (1, 0), math.pi / 2, out_path=tmp_path / "t.pt")
    td, _, meta = load_continuous_demonstrations(tmp_path / "t.pt", grid, params)
    assert meta["stop"]["reason"] == "constrained_cell" and len(res.agent.recorder.steps) >= 3
    nxt = td["next"]
    assert bool(nxt["cell_stop"][0, -1]) and bool(nxt["terminated"][0, -1]) and not nxt["truncated"].any()
    assert not nxt["cell_stop"][0, :-1].any() and not nxt["off_map"].any()


def test_the_envs_cell_stop_is_the_supervisors_look_ahead():
    """``UnicycleGeometry.stop_cell_ahead`` (with ``off_map_ahead``) stops the twists that the robot's supervisor
    stops: the points of ``arc_points`` off the map or in a constrained cell, on random poses and twists in the lab."""
    from cirl_rl_robot.continuous import arc_points
    from cirl_rl_robot.safety import pose_to_cell

    from cirl_rl.continuous.unicycle import JETBOT_V_MAX, UnicycleGeometry, UnicycleParams
    from cirl_rl.model.world import load_world

    lab = load_world(ROOT / "envs" / "lab_maze.json")
    p = UnicycleParams(solid=("walls",), stop_constraints=("walls",))
    geo = UnicycleGeometry.from_world(lab, p)
    mask = torch.as_tensor(lab.constraint_masks()).reshape(lab.n_states, -1).any(-1)
    g = torch.Generator().manual_seed(0)
    n = 3000
    x0, x1, y0, y1 = lab.bounds
    pose = torch.stack([x0 + (x1 - x0) * torch.rand(n, generator=g, dtype=torch.float64),
                        y0 + (y1 - y0) * torch.rand(n, generator=g, dtype=torch.float64),
                        (2 * torch.rand(n, generator=g, dtype=torch.float64) - 1) * math.pi], -1)
    free = ~mask[geo.cell_index(pose[:, :2])]
    pose = pose[free]
    act = torch.stack([(2 * torch.rand(len(pose), generator=g, dtype=torch.float64) - 1) * JETBOT_V_MAX,
                       (2 * torch.rand(len(pose), generator=g, dtype=torch.float64) - 1) * 3.0], -1)
    env = geo.off_map_ahead(pose, act, p.stop_lookahead, p.stop_margin) | \
        geo.stop_cell_ahead(pose, act, p.stop_lookahead, p.stop_margin, mask)
    robot = []
    for q, a in zip(pose.tolist(), act.tolist()):
        pts = arc_points(q[0], q[1], q[2], a[0], a[1], p.stop_lookahead, p.stop_margin)
        cells = [pose_to_cell(lab, x, y) for x, y, _ in pts]
        robot.append(any(c is None or bool(mask[lab.state_index(*c)]) for c in cells))
    robot = torch.tensor(robot)
    agree = (env == robot).double().mean()
    assert 0.05 < float(robot.double().mean()) < 0.95      # the sample holds stops and free twists alike
    assert float(agree) >= 0.999, f"the env and the supervisor agree on {float(agree):.4f} of the twists"


def test_spin_wheels_turn_on_the_spot_where_the_dead_zones_would_pivot():
    """The shield's last resort on the robot: equal and opposite inputs beyond both wheels' dead zones, so the
    supervisor's look-ahead sees v = 0; wheels_from_twist(0, omega) with the lab's unequal dead zones creeps."""
    from cirl_rl_robot.controller import RobotParams, spin_wheels, twist_from_wheels, wheels_from_twist

    p = RobotParams()
    assert twist_from_wheels(wheels_from_twist(0.0, 1.0, p), p)[0] != 0.0           # the pivot it replaces
    for w in (3.0, 1.0, 0.05, -0.05, -1.0, -3.0):
        m = spin_wheels(w, p)
        v, om = twist_from_wheels(m, p)
        assert m.right == -m.left and v == 0.0 and math.copysign(1.0, om) == math.copysign(1.0, w)
        need = max(p.deadzones[0], -p.deadzones[3]) if w > 0 else max(-p.deadzones[2], p.deadzones[1])
        assert need - 1e-12 <= abs(m.right) <= p.input_limit
    assert spin_wheels(0.0, p) == spin_wheels(-0.0, p) and spin_wheels(0.0, p).right == 0.0


@pytest.mark.parametrize("shield", [False, True])
def test_the_shield_slows_the_twist_the_supervisor_would_stop(grid, forward, shield):
    """env.shield in the checkpoint's env params: the forward actor aimed at a constrained cell is slowed and halts
    short of it instead of being stopped, as the shielded env does; ContinuousConfig.shield overrides it."""
    import dataclasses

    from cirl_rl_robot.continuous import ContinuousConfig

    params = dataclasses.replace(forward.params, stop_constraints=tuple(grid.constraint_ids), shield=shield)
    pol = dataclasses.replace(forward, params=params)
    res = _run(grid, pol, (1, 0), math.pi / 2, config=ContinuousConfig(max_steps=40), env_params=params)
    ag = res.agent
    assert res.extras["entered_constrained_cells"] == []
    if not shield:
        assert ag.stop_event.reason.value == "constrained_cell" and ag.shielded_ticks == 0
    else:
        assert ag.stop_event is None and ag.outcome == "step_limit" and ag.summary()["shielded_ticks"] > 10
        assert grid.metres_to_cell(res.robot.x, res.robot.y) == (1, 0) and res.robot.y > 0.15
        assert ag.recorder.steps[-1].action[0] < 0.25 * forward.params.v_max      # slowed, at most a quarter
        assert ag.safety.state.value != "stopped"
    # the override: the same shielded checkpoint with ContinuousConfig(shield=False) is stopped again
    if shield:
        res = _run(grid, pol, (1, 0), math.pi / 2, config=ContinuousConfig(max_steps=40, shield=False),
                   env_params=params)
        assert res.agent.stop_event.reason.value == "constrained_cell"
