"""SAC-CIRL (issue #13): the continuous learner in the one CIRL loop.

The learning check is a small problem with a known answer (a 3x3 open room of 0.25 m cells, one exit): the
actor must learn to reach the exit from the learned reward alone."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from learning_checks import SAC_ARGS, TINY_ROOM, assert_margins, merged, sac_margins, sac_trainer, train_sac_tiny
from tensordict import TensorDict

from cirl_rl.core.config import ConfigError, load_config
from cirl_rl.core.dual import ConstraintDualStep, NoDualStep, RewardDualStep

ROOT = Path(__file__).resolve().parent.parent

TINY, ARGS = TINY_ROOM, SAC_ARGS


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("world") / "tiny_open.json"
    p.write_text(json.dumps(TINY))
    return p


def _trainer(world: Path, out: Path, *extra: str):
    return sac_trainer(world, out, *extra)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The learning check's run (``learning_checks.train_sac_tiny``, seed 0): the checkpoint tests share it."""
    tr, info, out, _ = train_sac_tiny(0, tmp_path_factory.mktemp("sac"))
    return tr, info, out


def test_learns_to_reach_the_exit(trained):
    """Every run reaches the exit in each of its last five evaluations (``learning_checks.sac_margins``; seeds 0-9
    and 1 or 2 threads in ``bench/bench_seeds.py``)."""
    tr, info, _ = trained
    assert_margins(sac_margins(tr, info))


def test_dual_steps_are_the_tabular_classes(trained):
    tr = trained[0]
    assert type(tr.parts.reward_step) is RewardDualStep
    assert type(tr.parts.constraint_step) is ConstraintDualStep
    from cirl_rl.continuous.sac import SACActorStep, SACCritic

    assert isinstance(tr.critic, SACCritic) and isinstance(tr.parts.policy_update, SACActorStep)
    assert tr.name == "SAC-CIRL" and tr.reward_is_state_only
    assert tr.parts.phi_E.shape == tr.reward.w.shape                                  # [R, D]
    assert tr.parts.budget.shape == (1,)                                             # [K]


def test_checkpoint_actor_drives_the_same_as_the_trainer(trained):
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from cirl_rl.continuous.policy_io import is_continuous_checkpoint, load_continuous_policy
    from cirl_rl.continuous.unicycle import observation_from_pose

    tr, _, out = trained
    ck = out / "checkpoint.pt"
    assert is_continuous_checkpoint(ck)
    poses = torch.tensor([[0.1, 0.05, 0.3], [0.4, 0.2, -2.0]])
    for run in range(tr.R):
        pol = load_continuous_policy(ck, run=run)
        obs = observation_from_pose(poses).expand(tr.R, 2, 4).contiguous()
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            a = tr.policy(TensorDict({"observation": obs}, [tr.R, 2]))["action"][run]
        np.testing.assert_allclose(pol.act(poses.numpy()), a.double().numpy(), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="run=5 out of range"):
        load_continuous_policy(ck, run=5)


def test_resume_restores_actor_critic_and_duals(trained, tiny_world, tmp_path):
    tr, _, out = trained
    st = torch.load(out / "checkpoint.pt", weights_only=False)["state"]
    fresh, _ = _trainer(tiny_world, tmp_path, "max_iter=2500")
    fresh.load_state_dict(st)
    assert fresh.iteration == tr.iteration
    torch.testing.assert_close(fresh.reward.w, tr.reward.w)
    torch.testing.assert_close(fresh.constraint.xi, tr.constraint.xi)
    for (k, a), b in zip(tr.policy.state_dict().items(), fresh.policy.state_dict().values()):
        torch.testing.assert_close(a, b, msg=k)
    for a, b in zip(tr.critic.q_params, fresh.critic.q_params):
        torch.testing.assert_close(a, b)
    # sac.select: the checkpoint's actor is the deployed one; a resume trains on from the last iterate
    fresh.hooks[0].on_start(fresh)
    want = tr.parts.state.last_iterate or tr.policy.state_dict()
    for k, a in fresh.policy.state_dict().items():
        torch.testing.assert_close(a, want[k], msg=k)


def test_relabel_is_the_lagrangian_reward_with_the_exit_tail():
    from cirl_rl.continuous.features import ContinuousReward, PositionFeatures
    from cirl_rl.continuous.sac import LagrangianRelabel
    from cirl_rl.continuous.unicycle import UnicycleGeometry, UnicycleParams
    from cirl_rl.model.cmdp import TabularCMDP
    from cirl_rl.model.modules import ConstraintTerm
    from cirl_rl.model.world import world_from_dict

    world = world_from_dict(TINY)
    cmdp = TabularCMDP.from_world(world)
    params = UnicycleParams()
    geo = UnicycleGeometry.from_world(world, params)
    feats = PositionFeatures("states", cmdp, geo)
    reward, con = ContinuousReward(feats, 1, cmdp.n_actions), ConstraintTerm(cmdp.Psi, 1)
    with torch.no_grad():
        reward.w.copy_(torch.arange(9.0).reshape(1, 9))                          # r_w(cell s) = s
        con.xi.fill_(2.0)
    gamma = 0.95
    xy = geo.centres[[0, 4]].unsqueeze(0)                                        # cells 0 and 4
    nxt = geo.centres[[1, 8]].unsqueeze(0)                                       # then 1, and 8 (the exit)
    td = TensorDict({"observation": torch.cat([xy, torch.zeros(1, 2, 2)], -1),
                     ("next", "observation"): torch.cat([nxt, torch.zeros(1, 2, 2)], -1),
                     ("next", "constraint_cost"): torch.tensor([[[0.1], [0.0]]]),
                     ("next", "terminated"): torch.tensor([[[False], [True]]])}, [1, 2])
    LagrangianRelabel(feats, reward, con, gamma, dt=0.1)(td)
    want = torch.tensor([0.0 - 2.0 * 1.0, 4.0 + gamma / (1 - gamma) * 8.0])   # psi = cost / dt = 1 in the region
    torch.testing.assert_close(td["next", "reward"].squeeze(), want)


def test_episode_estimator_is_the_discounted_average_with_the_exit_tail():
    from cirl_rl.continuous.estimator import EpisodeExpectations
    from cirl_rl.continuous.expert import discounted_feature_expectation
    from cirl_rl.continuous.features import PositionFeatures
    from cirl_rl.continuous.unicycle import UnicycleGeometry, UnicycleParams
    from cirl_rl.model.cmdp import TabularCMDP
    from cirl_rl.model.world import world_from_dict

    world = world_from_dict(TINY)
    cmdp = TabularCMDP.from_world(world)
    geo = UnicycleGeometry.from_world(world, UnicycleParams())
    feats = PositionFeatures("states", cmdp, geo)
    g, dt = 0.9, 0.1
    c = geo.centres
    # two envs of one run, 3 steps: env 0 walks 0 -> 1 -> 2 -> exit 8 (terminated), env 1 stays in cell 3
    pos = torch.stack([c[[0, 1, 2]], c[[3, 3, 3]]]).unsqueeze(0)                           # [1, 2, 3, 2]
    npos = torch.stack([c[[1, 2, 8]], c[[3, 3, 3]]]).unsqueeze(0)
    term = torch.tensor([[[False, False, True], [False, False, False]]]).unsqueeze(-1)
    done = torch.tensor([[[False, False, True], [False, False, True]]]).unsqueeze(-1)
    cost = torch.tensor([[[0.0, 0.1, 0.0], [0.1, 0.1, 0.1]]]).unsqueeze(-1)
    z = torch.zeros(1, 2, 3, 2)
    batch = TensorDict({"observation": torch.cat([pos, z], -1),
                        "next": {"observation": torch.cat([npos, z], -1), "constraint_cost": cost,
                                 "terminated": term, "done": done}}, [1, 2, 3])
    est = EpisodeExpectations(feats, g, 1, 2, torch.zeros(1, 9), torch.zeros(1), dt=dt, window=1)
    out = est(None, batch)
    phi0 = torch.zeros(9)
    phi0[0], phi0[1], phi0[2], phi0[8] = 1.0, g, g ** 2, g ** 3 / (1 - g)              # the exit keeps the rest
    phi1 = torch.zeros(9)
    phi1[3] = 1 + g + g ** 2                                                          # truncated: no tail
    want = (1 - g) * (phi0 + phi1) / 2
    torch.testing.assert_close(out.phi[0].double(), want.double(), rtol=1e-5, atol=1e-6)
    want_c = (1 - g) / dt * (0.1 * g + 0.1 * (1 + g + g ** 2)) / 2
    torch.testing.assert_close(out.c[0, 0].double(), torch.tensor(want_c, dtype=torch.float64), rtol=1e-5, atol=1e-6)
    # env 1 starting anywhere (env.explore_starts): its episode is not the policy's from nu0 and never enters
    est = EpisodeExpectations(feats, g, 1, 2, torch.zeros(1, 9), torch.zeros(1), dt=dt, window=1,
                              counted=torch.tensor([[True, False]]))
    out = est(None, batch)
    torch.testing.assert_close(out.phi[0].double(), ((1 - g) * phi0).double(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out.c[0, 0].double(), torch.tensor((1 - g) / dt * 0.1 * g, dtype=torch.float64),
                               rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="explore_starts"):
        EpisodeExpectations(feats, g, 1, 2, torch.zeros(1, 9), torch.zeros(1), dt=dt, counted=torch.zeros(1, 2))
    # the batch function of the expert's side agrees on the same two episodes
    td = TensorDict({"pose": torch.cat([pos[0], z[0, ..., :1]], -1),
                     "next": {"pose": torch.cat([npos[0], z[0, ..., :1]], -1), "terminated": term[0],
                              "done": done[0]}}, [2, 3])
    torch.testing.assert_close(discounted_feature_expectation(td, feats, g).double(), want.double(),
                               rtol=1e-5, atol=1e-6)


def test_ensemble_runs_are_independent():
    from cirl_rl.continuous.networks import EnsembleMLP

    net = EnsembleMLP(3, 4, 2, hidden=8, depth=2)
    x = torch.randn(3, 5, 4)
    y = net(x)
    with torch.no_grad():
        net.layers[0].weight[1].add_(1.0)                                          # change run 1 only
    y2 = net(x)
    torch.testing.assert_close(y[[0, 2]], y2[[0, 2]])
    assert not torch.allclose(y[1], y2[1])
    x.requires_grad_(True)
    net(x)[0].sum().backward()                                                       # run 0's output
    assert x.grad[1:].abs().sum() == 0 and x.grad[0].abs().sum() > 0


def test_plain_sac_uses_the_env_reward_and_no_dual_steps(tiny_world, tmp_path):
    tr, _ = _trainer(tiny_world, tmp_path, "sac.reward=env", "max_iter=60", "sac.init_random_frames=20",
                     "sac.batch_size=16", "hooks.eval_every=1000", "output.figures=false")
    assert isinstance(tr.parts.reward_step, NoDualStep) and isinstance(tr.parts.constraint_step, NoDualStep)
    tr.run()
    mb = tr.critic.minibatch
    torch.testing.assert_close(mb["next", "reward"], mb["next", "env_reward"])
    assert float(tr.reward.w.abs().sum()) == 0.0


@pytest.mark.parametrize("override, match", [
    ("reward.features=state_actions", "reward.features"),
    ("optim.eta_pi=[0.1,0.2]", "optim.eta_pi"),
    ("dual.reward=iq_chi2", "dual.reward"),
    ("sac.batch_size=500000", "sac.batch_size"),
    ("env.dt=-1", "env.dt"),
    ("dual.constraint=pid dual.constraint_kwargs.xi_mx=5", "dual.constraint_kwargs.xi_max"),
    ("dual.reward=pid dual.reward_kwargs.kp=-2", "dual.reward_kwargs.kp"),
])
def test_config_errors_name_the_key(override, match):
    from cirl_rl.app.registry import check_config

    with pytest.raises(ConfigError, match=match):
        cfg = load_config("sac_cirl", override.split())
        check_config(cfg)


def test_recipe_writes_its_outputs(tiny_world, tmp_path):
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("sac_cirl_recipe", ROOT / "recipes" / "sac_cirl.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["sac_cirl_recipe"] = mod
    spec.loader.exec_module(mod)
    out = tmp_path / "run"
    summary = mod.main(merged([f"world={tiny_world}", *ARGS], ["max_iter=300", "hooks.eval_every=150",
                                                               "sac.init_random_frames=100", f"output.dir={out}",
                                                               "env.final_eval_episodes=40"]))
    for f in ("summary.json", "config.yaml", "checkpoint.pt", "reward_map.png", "trajectories.png",
              "training_curves.png"):
        assert (out / f).exists(), f
    s = json.loads((out / "summary.json").read_text())
    assert s["algorithm"] == "SAC-CIRL" and s["iterations"] == 300 == summary["iterations"]
    assert set(s["final"]) >= {"success_rate", "discounted_return", "discounted_cost", "reward_distance"}
    assert s["expert"]["success_rate"] == 1.0 and s["frames_per_run"] == 300 * 4
    # the final verdict is a fresh, larger evaluation (40 episodes here, not the periodic 16), the last periodic one
    # beside it; the periodic one's cost standard error is what the larger one shrinks
    assert s["final_evaluation"]["episodes"] == 40 and "fresh" in s["final_evaluation"]["source"]
    assert set(s["last_evaluation"]) >= {"success_rate", "discounted_cost", "cost_standard_error"}
    assert len(s["final"]["cost_standard_error"]["per_run"]) == s["runs"]
    assert all(x >= 0 for x in s["final"]["cost_standard_error"]["per_run"])
    sel = s["selection"]                                       # sac.select: feasible, the default
    assert sel["rule"] == "feasible" and len(sel["iteration"]) == len(sel["feasible"]) == s["runs"]
    assert all(it in (0, 150, 300) for it in sel["iteration"])           # an evaluated iterate of each run
    # every run, not the mean: the worst run's success, return and cost, and which run it is
    for key, pick in (("success_rate", min), ("discounted_return", min), ("discounted_cost", max)):
        w, per = s["worst_run"][key], s["final"][key]["per_run"]
        assert w["worst"] == pick(per) and per[w["worst_run"]] == w["worst"]
    v = s["vs_expert"]
    assert v["cost_vs_budget"]["worst"] == max(v["cost_vs_budget"]["per_run"])
    assert v["success_vs_expert"]["worst"] == min(v["success_vs_expert"]["per_run"])
    ex = s["expert"]
    assert len(ex["cost_vs_budget"]) == len(ex["budget"]) == len(ex["cost_standard_error"])
    assert ex["cost_vs_budget"][0] == pytest.approx(ex["discounted_cost"][0] / ex["budget"][0])


def test_macro_steps_group_the_demonstrations_like_action_repeat():
    from cirl_rl.continuous.sac import macro_steps

    n, T, k, g = 1, 5, 2, 0.9
    obs = torch.arange(T, dtype=torch.float32).view(1, T, 1).expand(1, T, 4).clone()
    td = TensorDict({"observation": obs, "action": torch.arange(T, dtype=torch.float32).view(1, T, 1).expand(1, T, 2),
                     "mask": torch.tensor([[True, True, True, True, False]]),
                     "next": {"observation": obs + 1, "constraint_cost": torch.full((1, T, 1), 0.1),
                              "reward": torch.tensor([[[0.0], [0.0], [0.0], [5.0], [0.0]]]),
                              "terminated": torch.tensor([[[False], [False], [False], [True], [False]]]),
                              "done": torch.tensor([[[False], [False], [False], [True], [False]]])}}, [n, T])
    out = macro_steps(td, k, g)
    assert out.shape == (1, 3)
    assert out["observation"][0, :, 0].tolist() == [0.0, 2.0, 4.0]                 # the first state of each block
    assert out["action"][0, :, 0].tolist() == [0.0, 2.0, 4.0]
    assert out["next", "observation"][0, :2, 0].tolist() == [2.0, 4.0]             # the last valid next state
    torch.testing.assert_close(out["next", "constraint_cost"][0, :2, 0], torch.tensor([0.1 + g * 0.1] * 2))
    torch.testing.assert_close(out["next", "reward"][0, 1, 0], torch.tensor(g * 5.0))
    assert out["next", "terminated"][0, :, 0].tolist() == [False, True, False]
    assert out["mask"][0].tolist() == [True, True, False]


def test_rbf_features_are_gaussian_bumps_at_the_cell_centres(tiny_world, tmp_path):
    from cirl_rl.continuous.features import PositionFeatures
    from cirl_rl.continuous.unicycle import UnicycleGeometry, UnicycleParams
    from cirl_rl.model.cmdp import TabularCMDP
    from cirl_rl.model.world import world_from_dict

    world = world_from_dict(TINY)
    geo = UnicycleGeometry.from_world(world, UnicycleParams())
    f = PositionFeatures("rbf", TabularCMDP.from_world(world), geo)
    phi = f(geo.centres)                                                             # [S, S]
    torch.testing.assert_close(torch.diagonal(phi), torch.ones(9))
    # neighbours one cell apart: exp(-g^2 / (2 (g/2)^2)) = exp(-2)
    torch.testing.assert_close(phi[0, 1], torch.tensor(float(np.exp(-2.0))))
    w = torch.randn(2, 9)
    torch.testing.assert_close(f.reward(w, geo.centres.expand(2, 9, 2)), f.table(w), rtol=1e-5, atol=1e-5)
    tr, _ = _trainer(tiny_world, tmp_path, "reward.features=rbf", "max_iter=40", "sac.init_random_frames=20",
                     "sac.batch_size=16", "hooks.eval_every=1000", "output.figures=false")
    tr.run()
    assert tr.reward.w.shape == (2, 9) and torch.isfinite(tr.reward.w).all()


def test_jetbot_bench_spreads_the_starts_and_drives_every_run(trained, tmp_path, capsys):
    """bench/bench_jetbot_starts.py: farthest-point start cells (free, distinct, spread), and one simulated Jetbot
    rollout per run and start with its outcome counted."""
    import importlib.util
    import json

    from cirl_rl.model.world import load_world

    spec = importlib.util.spec_from_file_location("bench_jetbot_starts", ROOT / "bench" / "bench_jetbot_starts.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    w6 = load_world(ROOT / "envs" / "gridworld_6x6.json")
    cells = bench.spread_cells(w6, 12)
    assert len(set(cells)) == 12
    ex, con = w6.exit_mask(), w6.constraint_masks()
    assert not any(ex[w6.state_index(i, j)] or any(con[w6.state_index(i, j)]) for i, j in cells)
    xy = np.array([w6.cell_to_metres(i, j) for i, j in cells])
    d = np.sqrt(((xy[:, None] - xy[None]) ** 2).sum(-1))
    assert d[d > 0].min() >= 1.4                                        # no two starts in neighbouring cells
    _, _, out = trained
    bench.main([str(out / "checkpoint.pt"), "--cells", "2", "--max-steps", "40", "--out", str(tmp_path)])
    text = capsys.readouterr().out
    assert "run 0: exit" in text and "run 1: exit" in text and "the worst run reached" in text
    got = json.loads((tmp_path / "summary.json").read_text())
    assert len(got["rollouts"]) == 4 and len(got["exits_per_run"]) == 2
    assert all(r["outcome"] for r in got["rollouts"])


def test_edge_stop_bench_counts_every_episode_and_draws_them(trained, tmp_path, capsys):
    """bench/bench_edge_stops.py: per run, exits + stops + time-outs are every episode, and the stops by start
    cell add up to the stopped share."""
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("bench_edge_stops", ROOT / "bench" / "bench_edge_stops.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    _, _, out = trained
    res = bench.main([str(out / "checkpoint.pt"), "--episodes", "16", "--out", str(tmp_path)])
    assert [r["run"] for r in res] == [0, 1] and "most stops" in capsys.readouterr().out
    for r in res:
        assert r["success"] + r["off_map"] + r["timeout"] == pytest.approx(1.0)
        assert sum(s["n"] for s in r["stops"]) == round(16 * r["off_map"]) == len(r["paths"])
    assert (tmp_path / "edge_stops.png").stat().st_size > 0
    assert len(json.loads((tmp_path / "summary.json").read_text())) == 2
    with pytest.raises(SystemExit) as err:                                        # a bad run: exit 2, one line
        bench.main([str(out / "checkpoint.pt"), "--runs", "5"])
    assert err.value.code == 2 and "run=5 out of range" in capsys.readouterr().err


def test_mode_envs_act_with_the_actors_mode_and_alone_give_the_cost_estimate(tiny_world, tmp_path):
    """sac.mode_envs: the last envs of each run act with the deterministic mode (what the robot runs); the cost
    estimate reads only their episodes, the feature estimate only the sampling ones."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from cirl_rl.continuous.networks import ModeEnvsActor

    tr, _ = _trainer(tiny_world, tmp_path, "sac.mode_envs=1", "env.explore_starts=0.25", "max_iter=30",
                     "sac.init_random_frames=8", "sac.batch_size=16", "hooks.eval_every=1000", "output.figures=false")
    est = tr.parts.estimator
    N = int(tr.cfg.env.num_envs)
    assert est.counted.tolist() == [[False, True, True, False]] * tr.R          # explore env 0, mode env 3
    assert est.cost_counted.tolist() == [[False, False, False, True]] * tr.R
    actor = tr.policy
    low, high = tr.parts.state.env.action_spec.space.low[0, 0], tr.parts.state.env.action_spec.space.high[0, 0]
    mix = ModeEnvsActor(actor, est.cost_counted, low, high)
    obs = torch.randn(tr.R, N, 4)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        a = mix(TensorDict({"observation": obs}, [tr.R, N]))["action"]
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        mode = actor(TensorDict({"observation": obs}, [tr.R, N]))["action"]
    torch.testing.assert_close(a[:, 3], mode[:, 3])                          # the mode env: the mode
    assert not torch.allclose(a[:, :3], mode[:, :3])                         # the others: samples
    tr.run()                                                                 # the collector drives the mixed policy
    with pytest.raises(ConfigError, match="mode_envs"):
        _trainer(tiny_world, tmp_path / "bad", "sac.mode_envs=3", "env.explore_starts=0.25")


def test_feasible_selection_deploys_each_runs_best_feasible_iterate():
    """sac.select: feasible keeps, per run, the evaluated iterate that meets b by z standard errors and reaches an
    exit most often (the later on a tie); a run with no feasible evaluation keeps its last iterate; a resume trains
    on from the last iterate."""
    from types import SimpleNamespace

    from cirl_rl.continuous.selection import FeasibleSelection

    policy = torch.nn.Linear(1, 3, bias=False)                # weight [3, 1]: one row per run (R = 3)
    tr = SimpleNamespace(policy=policy, history={}, R=3, iteration=0)
    sel = FeasibleSelection("feasible", z=1.0, budget=torch.tensor([1.0]))
    evals = [  # (iteration, weight per run, success, cost, se)
        (10, [1.0, 1.0, 1.0], [0.9, 0.5, 1.0], [0.5, 0.5, 2.0], [0.1, 0.1, 0.1]),
        (20, [2.0, 2.0, 2.0], [0.8, 0.7, 1.0], [0.5, 0.95, 3.0], [0.1, 0.1, 0.1]),    # run 1: 0.95 + 0.1 > 1
        (30, [3.0, 3.0, 3.0], [0.9, 0.6, 1.0], [0.2, 0.1, 2.5], [0.1, 0.1, 0.1]),     # run 0: a tie, the later
    ]
    for it, w, succ, cost, se in evals:
        with torch.no_grad():
            policy.weight.copy_(torch.tensor(w).unsqueeze(-1))
        for k, v in (("iteration", it), ("success_rate", succ), ("discounted_cost", cost),
                     ("cost_standard_error", se)):
            tr.history.setdefault(k, []).append(np.asarray(v))
        sel.consider(tr)
    tr.iteration = 40
    with torch.no_grad():
        policy.weight.copy_(torch.tensor([[4.0], [4.0], [4.0]]))
    st = sel.state_dict()
    rep = sel.deploy(tr)
    assert rep["iteration"] == [30, 30, 40] and rep["feasible"] == [True, True, False]
    assert policy.weight.squeeze(-1).tolist() == [3.0, 3.0, 4.0]
    assert sel.last["weight"].squeeze(-1).tolist() == [4.0, 4.0, 4.0]
    sel.resume(tr)                                               # a resume: back to the last iterate
    assert policy.weight.squeeze(-1).tolist() == [4.0, 4.0, 4.0]
    again = FeasibleSelection("feasible", z=1.0, budget=torch.tensor([1.0]))
    again.load_state_dict(st)
    assert again.deploy(tr)["iteration"] == [30, 30, 40]
    # z = 0 admits run 1's second evaluation (0.95 <= 1), more successful than its third
    sel0 = FeasibleSelection("feasible", z=0.0, budget=torch.tensor([1.0]))
    for i in range(3):
        h = {k: v[: i + 1] for k, v in tr.history.items()}
        with torch.no_grad():
            policy.weight.copy_(torch.tensor(evals[i][1]).unsqueeze(-1))
        sel0.consider(SimpleNamespace(policy=policy, history=h, R=3, iteration=0))
    assert sel0.iteration.tolist() == [30, 20, -1]
    # last: nothing is kept, nothing swapped
    keep = FeasibleSelection("last", z=1.0, budget=torch.tensor([1.0]))
    keep.consider(tr)
    assert keep.deploy(tr)["iteration"] == [40, 40, 40] and keep.last is None


def test_shield_deploy_reaches_the_evaluations_and_the_checkpoint_not_the_training_env(trained, tiny_world, tmp_path):
    """env.shield: deploy slows stopped twists in the evaluations and on the robot (the checkpoint's env params), while
    the training env runs without it; all puts it in the training env too."""
    from cirl_rl.continuous.policy_io import load_continuous_policy
    from cirl_rl.core.io import torch_load

    for value, train in (("deploy", False), ("all", True)):
        tr, _ = _trainer(tiny_world, tmp_path / value, f"env.shield={value}", "max_iter=1", "output.figures=false")
        assert tr.parts.state.env.params.shield is train and tr.parts.state.params.shield is True
    _, _, out = trained
    data = torch_load(out / "checkpoint.pt", "training checkpoint")
    assert load_continuous_policy(out / "checkpoint.pt").params.shield is False          # written without the key
    data["config"]["env"]["shield"] = "deploy"
    torch.save(data, tmp_path / "shielded.pt")
    assert load_continuous_policy(tmp_path / "shielded.pt").params.shield is True
