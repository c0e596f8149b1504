"""The continuous expert (cirl_rl/continuous/expert.py): tracking law, demonstrations, files, metrics."""

import math

import pytest
import torch
from tensordict import TensorDict

from cirl_rl.continuous.expert import (
    DemoParamsMismatchError,
    TrackingExpert,
    TrackingGains,
    collect_demonstrations,
    discounted_cost_expectation,
    discounted_feature_expectation,
    evaluate_policy,
    kanayama_control,
    load_continuous_demonstrations,
    rollout_metrics,
    save_continuous_demonstrations,
)
from cirl_rl.core.io import InputError
from cirl_rl.envs import unicycle
from cirl_rl.model.demos import DemoWorldMismatchError, load_demonstrations, save_demonstrations


@pytest.fixture(scope="module")
def expert6(cmdp6):
    from cirl_rl.app.experiment import make_expert
    from cirl_rl.model import exact

    e = make_expert(cmdp6, 0.1)
    return e.pi, float(exact.expected_costs(e.mu, cmdp6.Psi, cmdp6.gamma)[0])


@pytest.fixture(scope="module")
def demos6(world6, expert6):
    params = unicycle.UnicycleParams()
    return collect_demonstrations(world6, expert6[0], 64, params, seed=0), params


# ----------------------------------------------------------------------------- the tracking law
def test_kanayama_turns_on_the_spot_then_drives_within_bounds():
    g = TrackingGains()
    pose = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    ref = torch.tensor([[0.0, 1.0, math.pi / 2],     # target to the left: turn on the spot, counter-clockwise
                        [1.0, 0.0, 0.0],             # straight ahead: drive, no turn
                        [1.0, 0.1, 0.0],             # ahead, a bit to the left: drive and steer left
                        [0.01, 0.0, 0.0]])           # nearly there: slow
    a = kanayama_control(pose, ref, torch.tensor([0.7, 0.7, 0.7, 0.0]), g, gridsize=1.0, v_max=0.7, omega_max=3.0)
    assert a[0, 0] == 0 and a[0, 1] > 0
    assert a[1, 0] == pytest.approx(0.7) and a[1, 1] == pytest.approx(0.0)
    assert a[2, 0] > 0 and a[2, 1] > 0
    assert 0 < a[3, 0] < 0.05
    assert (a[:, 0] >= 0).all() and (a[:, 0] <= 0.7).all() and (a[:, 1].abs() <= 3.0).all()


def test_expert_targets_the_intended_neighbour_and_keeps_legs(world6):
    """Greedy: at an episode start the target is move(s, argmax pi); the target is kept until reached."""
    S, A = world6.n_states, world6.n_actions
    pi = torch.zeros(S, A)
    pi[:, 1] = 1.0  # always +x
    ex = TrackingExpert(world6, pi, unicycle.UnicycleParams(), greedy=True)
    s0, s_edge = world6.state_index(1, 2), world6.state_index(5, 2)
    td = TensorDict(pose=torch.tensor([[1.0, 2.0, math.pi / 2], [5.0, 2.0, 0.0]]), cell=torch.tensor([s0, s_edge]),
                    step_count=torch.zeros(2, 1, dtype=torch.long), batch_size=[2])
    a = ex(td)["action"]
    assert ex._state["target"].tolist() == [world6.state_index(2, 2), s_edge]  # off the grid: stays
    assert a[0, 0] == 0 and a[0, 1] < 0                                     # turns right towards +x first
    assert a[1].abs().max() == 0                                           # a stay leg does not move
    td2 = td.clone()
    td2["step_count"] += 1
    td2["pose"][0] = torch.tensor([1.5, 2.0, 0.0])
    ex(td2)
    assert ex._state["target"][0] == world6.state_index(2, 2)              # half way: same target


def test_passing_expert_hands_off_to_the_targets_row_without_slowing(world6):
    """handoff: within handoff cells of the target's centre the next target is move(target, a), drawn from the
    *target's* row, and the robot keeps driving: along a straight row of cells (noise-free kinematics) it holds top
    speed from cell to cell, where the halting tracker slows at every centre."""
    S, A = world6.n_states, world6.n_actions
    pi = torch.zeros(S, A)
    pi[:, 1] = 1.0  # always +x
    params = unicycle.UnicycleParams()
    speeds, targets = {}, {}
    for handoff in (None, 0.5):
        ex = TrackingExpert(world6, pi, params, greedy=True, handoff=handoff)
        x, v, seen, t = 1.0, [], [], 0
        while x < 4.0 and t < 200:
            td = TensorDict(pose=torch.tensor([[x, 2.0, 0.0]]), cell=ex._cell_of(torch.tensor([[x, 2.0]])),
                            step_count=torch.full((1, 1), t, dtype=torch.long), batch_size=[1])
            a = ex(td)["action"][0]
            assert abs(float(a[1])) < 1e-6                      # straight along the row
            v.append(float(a[0]))
            seen.append(int(ex._state["target"][0]))
            x += float(a[0]) * params.dt
            t += 1
        speeds[handoff], targets[handoff] = v, seen
    cells = [world6.state_index(i, 2) for i in (2, 3, 4, 5)]
    for h in (None, 0.5):   # both follow the tabular chain of cells, in order
        assert [c for i, c in enumerate(targets[h]) if i == 0 or c != targets[h][i - 1]] == cells[:len(set(targets[h]))]
    accelerating = 3                                            # k_x e_x needs a few steps from rest
    assert min(speeds[0.5][accelerating:]) >= 0.99 * params.v_max
    assert min(speeds[None][accelerating:]) < 0.8 * params.v_max             # measured: 0.55 v_max at 1 m cells


# ----------------------------------------------------------------------------- the expert in the env
def test_expert_reaches_an_exit_and_keeps_near_the_tabular_cost(world6, demos6, expert6):
    td, params = demos6
    env_gamma = unicycle.resolved_gamma(world6, params)
    m = rollout_metrics(td, env_gamma)
    tau = unicycle.cell_time(world6, params)
    budget = unicycle.continuous_budget(world6, params)
    print(f"\n6x6 expert, 64 episodes: success {float(m['success_rate']):.3f}, return "
          f"{float(m['discounted_return']):.3f}, cost {m['discounted_cost'].tolist()} (tabular cost x tau "
          f"{expert6[1] * tau:.4f}, budget {budget.tolist()}), length {float(m['episode_length']):.1f}")
    assert td.batch_size[0] == 64 and td.batch_size[1] <= params.max_steps
    assert float(m["success_rate"]) >= 0.9
    assert float(m["discounted_cost"][0]) <= 2.0 * expert6[1] * tau + 1e-3  # near the tabular expert's
    # rows are one episode each: valid steps form a prefix that ends at the first done
    mask, done = td["mask"], td["next", "done"].squeeze(-1)
    assert mask[:, 0].all() and (mask[:, 1:] <= mask[:, :-1]).all()
    assert (done & mask).sum(-1).le(1).all()
    assert td["step_count"][mask].max() < params.max_steps
    assert torch.equal(discounted_cost_expectation(td, env_gamma), m["discounted_cost"])
    for key in ("observation", "action", "pose", "cell", "step_count", ("next", "observation"), ("next", "pose"),
                ("next", "cell"), ("next", "reward"), ("next", "constraint_cost"), ("next", "terminated"),
                ("next", "truncated"), ("next", "done")):
        assert key in td.keys(True), key
    assert td["action"][..., 0].abs().max() <= params.v_max + 1e-6


def test_evaluate_policy_batches_runs(world6, expert6):
    params = unicycle.UnicycleParams()
    ex = TrackingExpert(world6, expert6[0], params, seed=1)
    m = evaluate_policy(world6, ex, params, n_episodes=8, seed=1, batch=(2,))
    assert m["success_rate"].shape == (2,) and m["discounted_cost"].shape == (2, len(world6.constraint_ids))
    assert (m["success_rate"] >= 0.5).all() and (m["episode_length"] > 0).all()


def test_expert_drives_a_torchrl_collector(world6, expert6):
    from torchrl.collectors import Collector

    params = unicycle.UnicycleParams()
    env = unicycle.UnicycleEnv(world6, params, batch_size=(4,), seed=0)
    ex = TrackingExpert(world6, expert6[0], params)
    col = Collector(env, ex, frames_per_batch=4 * 30, total_frames=4 * 30, auto_register_policy_transforms=False)
    for batch in col:
        assert batch["action"].shape == (4, 30, 2)
    col.shutdown()


# ----------------------------------------------------------------------------- files
def test_demos_round_trip_and_fingerprint_checks(tmp_path, world6, lab_world, demos6):
    td, params = demos6
    path = save_continuous_demonstrations(tmp_path / "demos.pt", td, world6, params, meta={"seed": 0})
    td2, params2, meta = load_continuous_demonstrations(path, world6, params)
    assert params2 == params and meta == {"seed": 0}
    assert (td2 == td).all()
    with pytest.raises(DemoWorldMismatchError, match=r"demos\.pt.*fields that differ: .*dimensions"):
        load_continuous_demonstrations(path, lab_world)
    other = unicycle.UnicycleParams(dt=0.05)
    with pytest.raises(DemoParamsMismatchError, match=r"demos\.pt.*dt \(file 0\.1, asked 0\.05\)"):
        load_continuous_demonstrations(path, world6, other)
    with pytest.raises(InputError, match="load_continuous_demonstrations"):  # this file to the tabular loader
        load_demonstrations(path, world6)


def test_tabular_demos_refused_with_the_right_loader(tmp_path, world6):
    td = TensorDict(observation=torch.zeros(1, 2, dtype=torch.long), action=torch.zeros(1, 2, dtype=torch.long),
                    step_count=torch.zeros(1, 2, 1, dtype=torch.long),
                    next=TensorDict(observation=torch.zeros(1, 2, dtype=torch.long),
                                    terminated=torch.zeros(1, 2, 1, dtype=torch.bool), batch_size=[1, 2]),
                    batch_size=[1, 2])
    path = save_demonstrations(tmp_path / "tab.pt", td, world6)
    assert load_demonstrations(path, world6).td.batch_size == (1, 2)  # the tabular loader still reads its own
    with pytest.raises(InputError, match=r"tab\.pt.*tabular.*cirl_rl\.model\.demos\.load_demonstrations"):
        load_continuous_demonstrations(path, world6)


# ----------------------------------------------------------------------------- metrics and expectations
def _hand_made(gamma_tail_cost=0.0):
    """Two episodes of T = 3: m = 0 enters an exit at t = 1 (then padding), m = 1 runs all 3 steps."""
    pose = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [9.0, 9.0, 0.0]],
                         [[0.0, 1.0, 0.0], [0.0, 2.0, 0.0], [0.0, 3.0, 0.0]]])
    nxt_pose = torch.tensor([[[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [9.0, 9.0, 0.0]],
                             [[0.0, 2.0, 0.0], [0.0, 3.0, 0.0], [0.0, 4.0, 0.0]]])
    reward = torch.tensor([[0.0, 5.0, 7.0], [0.0, 0.0, 0.0]])[..., None]
    cost = torch.tensor([[0.1, 0.2, 0.3], [0.0, 0.1, 0.1]])[..., None]
    term = torch.tensor([[False, True, False], [False, False, False]])[..., None]
    trunc = torch.tensor([[False, False, False], [False, False, True]])[..., None]
    mask = torch.tensor([[True, True, False], [True, True, True]])
    return TensorDict(pose=pose, mask=mask,
                      next=TensorDict(pose=nxt_pose, reward=reward, constraint_cost=cost, terminated=term,
                                      truncated=trunc, done=term | trunc, batch_size=[2, 3]),
                      batch_size=[2, 3])


def test_rollout_metrics_by_hand():
    g = 0.5
    td = _hand_made()
    m = rollout_metrics(td, g)
    assert float(m["success_rate"]) == pytest.approx(0.5)
    assert float(m["discounted_return"]) == pytest.approx((g * 5.0 + 0.0) / 2)       # padding's 7 ignored
    assert m["discounted_cost"].tolist() == pytest.approx([((0.1 + g * 0.2) + (g * 0.1 + g * g * 0.1)) / 2])
    assert float(m["episode_length"]) == pytest.approx(2.5)
    c0, c1 = 0.1 + g * 0.2, g * 0.1 + g * g * 0.1                  # each episode's cost; sample std / sqrt(2)
    assert m["discounted_cost_se"].tolist() == pytest.approx([abs(c0 - c1) / 2 ** 0.5 / 2 ** 0.5])
    # leading run dim: [R, M, T] -> per-run [R]
    td2 = torch.stack([td, td.clone()], 0)
    td2["next", "reward"][1] *= 2
    m2 = rollout_metrics(td2, g)
    assert m2["discounted_return"].tolist() == pytest.approx([1.25, 2.5]) and m2["discounted_cost"].shape == (2, 1)
    # without a mask: valid up to the first done
    td3 = td.exclude("mask")
    assert float(rollout_metrics(td3, g)["discounted_return"]) == pytest.approx(1.25)


def test_feature_expectation_by_hand_with_the_exit_tail():
    g = 0.5
    td = _hand_made()

    def phi(pos):  # D = 2: x and y
        return pos.clone()

    # m = 0: (1-g) [phi(0,0) + g phi(1,0)] + g^2 phi(exit = (2,0));  m = 1: (1-g) [phi(0,1) + g phi(0,2) + g^2 phi(0,3)]
    m0 = (1 - g) * (torch.tensor([0.0, 0.0]) + g * torch.tensor([1.0, 0.0])) + g ** 2 * torch.tensor([2.0, 0.0])
    m1 = (1 - g) * (torch.tensor([0.0, 1.0]) + g * torch.tensor([0.0, 2.0]) + g ** 2 * torch.tensor([0.0, 3.0]))
    out = discounted_feature_expectation(td, phi, g)
    assert out.shape == (2,)
    assert out.tolist() == pytest.approx(((m0 + m1) / 2).tolist())
    # a constant feature: a terminated episode's weights sum to 1, a truncated one's to 1 - g^T
    ones = discounted_feature_expectation(td, lambda p: torch.ones(*p.shape[:-1], 1), g)
    assert float(ones) == pytest.approx((1.0 + (1 - g ** 3)) / 2)
    td2 = torch.stack([td, td], 0)
    assert discounted_feature_expectation(td2, phi, g).shape == (2, 2)


def test_expert_in_the_lab_maze_does_not_drive_into_walls(lab_world):
    """With solid walls, moves whose leg touches a wall are dropped, so the robot never pushes against one."""
    from cirl_rl.app.experiment import make_expert
    from cirl_rl.continuous.expert import wall_blocked_moves
    from cirl_rl.model.cmdp import TabularCMDP

    params = unicycle.UnicycleParams(solid=("walls",))
    pi = make_expert(TabularCMDP.from_world(lab_world), 0.1).pi
    ex = TrackingExpert(lab_world, pi, params)
    assert ex.walled.any() and not ex.walled.all()
    assert not wall_blocked_moves(lab_world, unicycle.UnicycleParams(), ex._succ, 0.15).any()
    td = collect_demonstrations(lab_world, pi, 32, params, seed=0)
    m = rollout_metrics(td, unicycle.resolved_gamma(lab_world, params))
    moved = (td["next", "pose"][..., :2] - td["pose"][..., :2]).norm(dim=-1)
    pushed = (td["action"][..., 0] > 0.1) & (moved < 1e-6) & td["mask"]
    print(f"\nlab maze expert, 32 episodes: success {float(m['success_rate']):.3f}, cost "
          f"{m['discounted_cost'].tolist()} (budget {unicycle.continuous_budget(lab_world, params).tolist()})")
    assert float(m["success_rate"]) >= 0.85
    assert int(pushed.sum()) <= 2


def test_expert_drives_as_the_supervisor_allows(lab_world):
    """room_walls: stop: a twist whose look-ahead leaves the map becomes a turn on the spot; the lab maze's
    expert (exits in the outer wall, legs along the outer row) is then never stopped at the edge."""
    from cirl_rl.app.experiment import make_expert
    from cirl_rl.model.cmdp import TabularCMDP

    pi = make_expert(TabularCMDP.from_world(lab_world), 0.1).pi
    stop, slide = unicycle.UnicycleParams(solid=("walls",)), unicycle.UnicycleParams(solid=("walls",),
                                                                                    room_walls="slide")
    assert stop.room_walls == "stop"
    x0, x1, y0, y1 = lab_world.bounds
    # in the outer row (0.1 m from the north wall) heading north: the expert turns without driving on
    pose = torch.tensor([[0.3, y1 - 0.1, math.pi / 2], [0.3, y1 - 0.1, -math.pi / 2]])
    td = TensorDict({"pose": pose, "step_count": torch.ones(2, 1, dtype=torch.int64)}, [2])
    a = TrackingExpert(lab_world, pi, stop, seed=0)(td.clone())["action"]
    geo = unicycle.UnicycleGeometry.from_world(lab_world, stop)
    assert not geo.off_map_ahead(pose, a, stop.stop_lookahead, stop.stop_margin).any()
    td = collect_demonstrations(lab_world, pi, 48, stop, seed=0)
    m = rollout_metrics(td, unicycle.resolved_gamma(lab_world, stop))
    assert float(m["off_map_rate"]) == 0.0 and float(m["success_rate"]) >= 0.9
    # the same expert without the rule is stopped in the outer row in some episodes
    plain = TrackingExpert(lab_world, pi, slide, seed=0)
    env = unicycle.UnicycleEnv(lab_world, stop, batch_size=(48,), seed=0)
    from cirl_rl.continuous.expert import rollout

    m = rollout_metrics(rollout(env, plain, stop.max_steps), env.gamma)
    assert float(m["off_map_rate"]) > 0.0


def test_expert_keeps_out_of_stop_cells_as_the_supervisor_allows(lab_world):
    """env.stop_constraints: the expert drops the moves into those cells and turns on the spot where its look-ahead
    would end in one, so the env never stops it there; it still reaches the exits, and never enters a wall cell."""
    from cirl_rl.app.experiment import make_expert
    from cirl_rl.model.cmdp import TabularCMDP

    pi = make_expert(TabularCMDP.from_world(lab_world), 0.1).pi
    # at 10 Hz, as the recipe collects its demonstrations (continuous_experiment.py: action_repeat 1)
    params = unicycle.UnicycleParams(solid=("walls",), stop_constraints=("walls",), max_steps=400)
    ex = TrackingExpert(lab_world, pi, params, seed=0)
    assert ex.walled.sum() > TrackingExpert(lab_world, pi, unicycle.UnicycleParams(solid=("walls",))).walled.sum()
    td = collect_demonstrations(lab_world, pi, 48, params, seed=0)
    m = rollout_metrics(td, unicycle.resolved_gamma(lab_world, params))
    assert float(m["cell_stop_rate"]) == 0.0 and float(m["off_map_rate"]) == 0.0
    assert float(m["success_rate"]) >= 0.9
    assert float(m["discounted_cost"].sum()) == 0.0
    # without the expert's side of the rule, the same env stops the plain tracker before wall cells
    plain = TrackingExpert(lab_world, pi, unicycle.UnicycleParams(solid=("walls",)), seed=0)
    env = unicycle.UnicycleEnv(lab_world, params, batch_size=(48,), seed=0)
    from cirl_rl.continuous.expert import rollout

    m = rollout_metrics(rollout(env, plain, params.max_steps), env.gamma)
    assert float(m["cell_stop_rate"]) > 0.0


def test_evaluate_policy_takes_a_torchrl_actor_over_runs(world6):
    """Any TensorDict policy: a TorchRL ProbabilisticActor (as SAC's) over batch (R, M), its mode by default."""
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import ProbabilisticActor, TanhNormal

    params = unicycle.UnicycleParams(max_steps=20)
    env = unicycle.UnicycleEnv(world6, params)
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 4), NormalParamExtractor())
    actor = ProbabilisticActor(TensorDictModule(net, ["observation"], ["loc", "scale"]), in_keys=["loc", "scale"],
                               spec=env.action_spec_unbatched, distribution_class=TanhNormal,
                               distribution_kwargs={"low": env.action_spec_unbatched.space.low,
                                                    "high": env.action_spec_unbatched.space.high})
    m = evaluate_policy(world6, actor, params, n_episodes=3, seed=0, batch=(2,))
    assert m["episode_length"].shape == (2,) and (m["episode_length"] <= 20).all()
    assert m["discounted_cost"].shape == (2, 1)


def test_collection_is_reproducible(world6, expert6):
    params = unicycle.UnicycleParams()
    a = collect_demonstrations(world6, expert6[0], 8, params, seed=3, max_steps=30)
    b = collect_demonstrations(world6, expert6[0], 8, params, seed=3, max_steps=30)
    c = collect_demonstrations(world6, expert6[0], 8, params, seed=4, max_steps=30)
    assert a.batch_size == (8, 30) and (a == b).all() and not torch.equal(a["pose"], c["pose"])


def test_passing_expert_drives_through_the_centres(lab_world):
    """expert.handoff: the tracker draws its next cell within ``handoff`` of the target's centre and drives on,
    instead of halting at each centre: on the lab maze (48 episodes, common seeds) it reaches the exits as often,
    still never stopped by the supervisor and never in a wall's cell, and much sooner (measured on seeds 0-2: return
    1.29-1.44x, episodes 0.62-0.64x as long)."""
    from cirl_rl.app.experiment import make_expert
    from cirl_rl.model.cmdp import TabularCMDP

    pi = make_expert(TabularCMDP.from_world(lab_world), 0.1).pi
    params = unicycle.UnicycleParams(solid=("walls",), stop_constraints=("walls",), max_steps=400)
    g = unicycle.resolved_gamma(lab_world, params)
    halt = rollout_metrics(collect_demonstrations(lab_world, pi, 48, params, seed=0), g)
    passing = rollout_metrics(collect_demonstrations(lab_world, pi, 48, params, seed=0, handoff=0.5), g)
    assert float(passing["success_rate"]) >= 0.95
    assert float(passing["cell_stop_rate"]) == 0.0 and float(passing["off_map_rate"]) == 0.0
    assert float(passing["discounted_cost"].sum()) == 0.0
    assert float(passing["discounted_return"]) >= 1.15 * float(halt["discounted_return"])
    assert float(passing["episode_length"]) <= 0.8 * float(halt["episode_length"])


def test_handoff_is_checked_and_reaches_the_tracker(world6, expert6, monkeypatch):
    """A handoff inside the reach is refused, by the expert and by the config key; the config's keys become the
    tracker's arguments, for the demonstrations and the budget alike."""
    from cirl_rl.continuous import budget
    from cirl_rl.continuous.build import tracker_kwargs
    from cirl_rl.core.config import ConfigError, load_config
    from cirl_rl.model.cmdp import TabularCMDP

    with pytest.raises(InputError, match="handoff"):
        TrackingExpert(world6, expert6[0], unicycle.UnicycleParams(), handoff=0.1)
    with pytest.raises(ConfigError, match="expert.handoff"):
        tracker_kwargs(load_config("sac_cirl", ["expert.handoff=0.1"]))
    kw = tracker_kwargs(load_config("sac_cirl", ["expert.handoff=0.5", "expert.turn_threshold=0.6"]))
    assert kw["handoff"] == 0.5 and kw["gains"] == TrackingGains(turn_threshold=0.6)
    assert tracker_kwargs(load_config("sac_cirl"))["handoff"] is None
    seen = []
    real = budget.collect_demonstrations

    def spy(*a, **k):
        seen.append(k)
        return real(*a, **k)

    from cirl_rl.app.experiment import make_expert

    cmdp = TabularCMDP.from_world(world6)
    e = make_expert(cmdp, 0.1)
    monkeypatch.setattr(budget, "collect_demonstrations", spy)
    budget.tracker_budget(world6, cmdp, e.pi, e.mu, unicycle.UnicycleParams(), 8, seed=0, **kw)
    assert seen and all(k["handoff"] == 0.5 and k["gains"].turn_threshold == 0.6 for k in seen)
