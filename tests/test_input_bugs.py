"""The real bugs of issue #11 on valid input, and the start-up pieces that fix the time to the first iteration:
simulated_occupancy on a world whose exits are hard to reach, the exact solvers across the whole valid
temperature range, the size check before any allocation, and the on-disk cache of prepare()."""

import json
import math
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import torch

from cirl_rl.core import cache
from cirl_rl.model import constrained, exact
from cirl_rl.model.cmdp import TabularCMDP
from cirl_rl.model.world import WorldError, load_world, world_from_dict
from cirl_rl.tabular.collectors import simulated_occupancy

ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------------------ simulated_occupancy
def _corridor(n: int) -> TabularCMDP:
    """A 1 x n corridor, start at one end, the exit at the other: no episode reaches it in fewer than n - 1 steps."""
    w = world_from_dict({"gridsize": 1, "dimensions": [0, n - 1], "offset": [0, (n - 1) / 2], "noise": 0.05,
                         "actions": [[0, -1], [1, 0], [0, 1], [-1, 0]], "exits": [[[0, n - 1], [0, n - 1]]],
                         "obstacles": {}, "nu0": [[0, 0]], "gamma": 0.9}, source="corridor")
    return TabularCMDP.from_world(w)


def _truncated_occupancy(cmdp: TabularCMDP, pi: torch.Tensor, T: int) -> torch.Tensor:
    """Exact ``(1 - gamma) sum_{t < T} gamma^t Pr(s_t, a_t)`` when no episode reaches an exit within T steps."""
    P_pi = exact.policy_transition(cmdp.P, pi)
    d, mu = cmdp.nu0.expand(pi.shape[:-1]).clone(), torch.zeros_like(pi)  # [R, S]
    for t in range(T):
        mu += (1 - cmdp.gamma) * cmdp.gamma ** t * d.unsqueeze(-1) * pi
        d = (d.unsqueeze(-2) @ P_pi).squeeze(-2)
    return mu


def test_simulated_occupancy_when_batches_hold_no_episode_start():
    # the default sampling (max_steps 100, 10-step batches) on a world whose exit is 109 steps away: every
    # episode is truncated at step 100, all envs restart together, and 9 batches in 10 hold no start. The
    # renewal ratio only needs the starts summed over batches (this raised "a run has no episode start").
    cmdp = _corridor(110)
    pi = torch.full((2, cmdp.n_states, cmdp.n_actions), 0.25, dtype=torch.float64)
    pi[1, :, 2] = 0.7                                  # run 1 walks towards the exit (still > 100 steps)
    pi[1, :, [0, 1, 3]] = 0.1
    mu = simulated_occupancy(cmdp, pi, n_transitions=1000 * 10 * 20, max_steps=100, n_envs=1000, frames=10,
                             cache=False)
    exact_mu = _truncated_occupancy(cmdp, pi, 100)
    assert mu.shape == (2, cmdp.n_states, cmdp.n_actions)
    assert torch.allclose(mu.sum((-1, -2)), exact_mu.sum((-1, -2)), atol=1e-9)  # 1 - gamma^100 in every run
    assert (mu - exact_mu).abs().sum((-1, -2)).max() < 0.03


# ------------------------------------------------------------------------------ solvers across beta
@pytest.fixture(scope="module")
def cmdps():
    return {name: TabularCMDP.from_world(load_world(ROOT / "envs" / f"{name}.json"))
            for name in ("gridworld_6x6", "lab_maze")}


@pytest.mark.parametrize("world", ["gridworld_6x6", "lab_maze"])
@pytest.mark.parametrize("beta", [1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0])
def test_the_expert_converges_for_every_temperature(cmdps, world, beta):
    torch.set_num_threads(1)
    cmdp = cmdps[world]
    sol = constrained.dual_ascent_expert(cmdp, beta)
    assert sol.converged
    costs = exact.expected_costs(sol.mu, cmdp.Psi, cmdp.gamma)
    # the solver's promise (ExpertSolution.cost_tolerance): KKT residual <= max(tol, rounding of softmax(Q/beta))
    # in occupancy units, so violation and, where xi_k is above it, slack are within that / (1 - gamma)
    tol = sol.cost_tolerance
    assert (costs <= cmdp.b + tol).all() and (sol.xi >= 0).all()
    assert ((sol.xi > tol * (1 - cmdp.gamma)) <= ((cmdp.b - costs).abs() <= tol)).all()  # complementary slackness
    # the policy is the soft-optimal one of its Lagrangian reward (the fixed point, to the value scale)
    r_xi = cmdp.r - torch.einsum("sak,k->sa", cmdp.Psi, sol.xi)
    again = exact.soft_policy_iteration(cmdp.P, r_xi, cmdp.gamma, beta, pi0=sol.pi)
    assert (again.pi - sol.pi).abs().max() < 1e-8
    Q, _ = exact.soft_policy_evaluation(cmdp.P, r_xi, again.pi, cmdp.gamma, beta)
    assert (exact.softmax_policy(Q, beta) - again.pi).abs().max() < 1e-8


def test_soft_solvers_stop_at_a_tolerance_relative_to_the_value_scale(cmdps):
    cmdp = cmdps["lab_maze"]
    r = 1e4 * cmdp.r  # |Q| ~ 1e5: an absolute 1e-12 is below the rounding of the solve
    pi = exact.soft_policy_iteration(cmdp.P, r, cmdp.gamma, beta=100.0).pi
    vi = exact.soft_value_iteration(cmdp.P, r, cmdp.gamma, beta=100.0)
    assert (pi - vi.pi).abs().max() < 1e-6


def test_make_expert_recipe_with_a_large_temperature(tmp_path):
    sys.path.insert(0, str(ROOT / "recipes"))
    from make_expert import main

    out = main(["world=envs/lab_maze.json", "beta=100", "n=10", "horizon=10", f"out={tmp_path / 'e'}"])
    meta = json.loads((out / "expert.json").read_text())
    assert meta["expected_costs"][0] <= meta["b"][0] + 1e-6 and (out / "demos.pt").stat().st_size > 0


# ------------------------------------------------------------------------------ size before allocation
def test_a_world_too_large_fails_before_any_allocation():
    spec = json.loads((ROOT / "envs" / "gridworld_6x6.json").read_text())
    spec.update(dimensions=[4999, 4999], offset=[2499.5, 2499.5])
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(WorldError, match=r"field 'dimensions': a 5000 x 5000 grid .* largest square grid that fits"):
        world_from_dict(spec, source="big.json")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert time.perf_counter() - t0 < 1 and peak < 5 * 2 ** 20


def test_the_size_limit_follows_the_memory_budget(monkeypatch):
    spec = json.loads((ROOT / "envs" / "gridworld_6x6.json").read_text())
    monkeypatch.setenv("CIRL_RL_MAX_MEMORY", str(3 * 8 * 36 * 36 * 4))  # exactly the 6x6 world's P, 3 copies
    world_from_dict(spec, source="6x6")
    monkeypatch.setenv("CIRL_RL_MAX_MEMORY", str(3 * 8 * 36 * 36 * 4 - 1))
    with pytest.raises(WorldError, match=r"largest square grid that fits is 5 x 5 \(dimensions \[4, 4\]"):
        world_from_dict(spec, source="6x6")


def test_vectorised_transition_law_matches_the_moves(lab_world):
    w = world_from_dict({**lab_world.to_dict(), "actions": [[0, 1], [2, 0], [0, 0], [-1, -3]],
                        "allow_jumps": True}, source="moves")
    P = w.transition_matrix()
    exits = w.exit_mask()
    for s in range(w.n_states):
        for a in range(w.n_actions):
            if not exits[s]:
                expected = np.zeros(w.n_states)
                for a2 in range(w.n_actions):
                    expected[w.move(s, a2)] += (1 - w.noise) if a2 == a else w.noise / (w.n_actions - 1)
                assert np.allclose(P[s, a], expected)
            else:
                assert P[s, a, s] == 1


# ------------------------------------------------------------------------------ the cache
@pytest.fixture()
def cache_dir(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("CIRL_RL_CACHE", str(d))
    return d


def test_cached_computes_once_per_key(cache_dir):
    calls = []

    def compute():
        calls.append(1)
        return {"x": torch.arange(3.0), "n": torch.tensor(len(calls))}

    a = cache.cached("t", {"fingerprint": "abc", "beta": 0.1}, compute)
    b = cache.cached("t", {"beta": 0.1, "fingerprint": "abc"}, compute)
    assert len(calls) == 1 and torch.equal(a["x"], b["x"]) and int(b["n"]) == 1
    cache.cached("t", {"fingerprint": "abc", "beta": 0.2}, compute)
    cache.cached("other", {"fingerprint": "abc", "beta": 0.1}, compute)
    assert len(calls) == 3 and len(list(cache_dir.glob("*.pt"))) == 3


def test_a_corrupt_entry_is_recomputed(cache_dir):
    key = {"fingerprint": "abc"}
    cache.cached("t", key, lambda: {"x": torch.ones(2)})
    path = cache.cache_path("t", key)
    path.write_bytes(path.read_bytes()[:40])
    out = cache.cached("t", key, lambda: {"x": torch.full((2,), 7.0)})
    assert torch.equal(out["x"], torch.full((2,), 7.0))
    assert torch.equal(cache.cached("t", key, lambda: {"x": torch.zeros(2)})["x"], torch.full((2,), 7.0))


def test_the_code_version_is_part_of_the_key(cache_dir, monkeypatch):
    cache.cached("t", {"k": 1}, lambda: {"x": torch.ones(1)})
    monkeypatch.setattr(cache, "_VERSION", ["another-version"])
    assert torch.equal(cache.cached("t", {"k": 1}, lambda: {"x": torch.zeros(1)})["x"], torch.zeros(1))


def test_the_cache_can_be_switched_off_or_unwritable(tmp_path, monkeypatch):
    monkeypatch.setenv("CIRL_RL_CACHE", "off")
    calls = []
    for _ in range(2):
        cache.cached("t", {"k": 1}, lambda: calls.append(1) or {"x": torch.ones(1)})
    assert len(calls) == 2 and cache.cache_dir() is None
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("CIRL_RL_CACHE", str(blocker / "cache"))  # under a file: cannot be created
    assert torch.equal(cache.cached("t", {"k": 1}, lambda: {"x": torch.ones(1)})["x"], torch.ones(1))


def test_prepare_reuses_the_lp_the_expert_and_the_demonstrations(cache_dir, monkeypatch, tiny_world, tmp_path):
    from cirl_rl.app import experiment, setup
    from cirl_rl.core.config import load_config

    wfile = tmp_path / "tiny.json"
    wfile.write_text(json.dumps(tiny_world.to_dict()))
    cfg = load_config("sgda_cirl", [f"world={wfile}", "runs=2", "expert.n_trajectories=30", "expert.horizon=20"])
    cmdp, expert, demos, info = experiment.prepare(cfg)

    def boom(*a, **k):
        raise AssertionError("recomputed although cached")

    monkeypatch.setattr(constrained, "solve_lp", boom)
    monkeypatch.setattr(constrained, "dual_ascent_expert", boom)
    monkeypatch.setattr(setup, "sample_demonstrations", boom)
    t0 = time.perf_counter()
    cmdp2, expert2, demos2, info2 = experiment.prepare(cfg)
    assert time.perf_counter() - t0 < 1.0
    assert math.isclose(info["lp_value"], info2["lp_value"]) and torch.equal(expert.pi, expert2.pi)
    assert torch.equal(expert.xi, expert2.xi) and torch.equal(expert.mu, expert2.mu)
    assert demos2.batch_size == demos.batch_size == torch.Size([2, 30, 20])
    for k in demos.keys(include_nested=True, leaves_only=True):
        assert torch.equal(demos[k], demos2[k]), k
    # another seed is another entry
    cfg3 = load_config("sgda_cirl", [f"world={wfile}", "runs=2", "expert.n_trajectories=30", "expert.horizon=20",
                                     "expert.seed=5"])
    with pytest.raises(AssertionError, match="recomputed"):
        experiment.prepare(cfg3)


def test_long_cell_lists_load_in_linear_time(monkeypatch):
    # 10 000 start cells and 100 exit segments on a 100 x 100 grid: membership tests were lists (quadratic)
    monkeypatch.setenv("CIRL_RL_MAX_MEMORY", "1e13")
    n = 100
    exits = [[[float(i), float(n - 1)], [float(i), float(n - 1)]] for i in range(n)]
    nu0 = [[i, j] for i in range(n) for j in range(n - 1)]
    spec = {"gridsize": 1, "dimensions": [n - 1, n - 1], "offset": [(n - 1) / 2, (n - 1) / 2], "noise": 0.05,
            "actions": [[0, -1], [1, 0], [0, 1], [-1, 0]], "exits": exits, "obstacles": {}, "nu0": nu0}
    t0 = time.perf_counter()
    w = world_from_dict(spec, source="big")
    assert time.perf_counter() - t0 < 2.0
    assert len(w.exits) == n and len(w.nu0_cells) == n * (n - 1)


@pytest.mark.parametrize("change", [{"exit_reward": 1000.0}, {"exit_reward": -1000.0},
                                    {"exit_reward": [1000.0, -1000.0]}, {"gamma": 0.995}, {"noise": 0.0}],
                         ids=["reward-1e3", "reward-minus-1e3", "rewards-mixed", "gamma-0.995", "noise-0"])
def test_valid_extremes_solve(change):
    # the edges of every world field's range: the LP (objective scaled to |r| <= 1) and the expert
    # (KKT tolerance floored at the rounding of softmax(Q / beta)) converge, feasible
    torch.set_num_threads(1)
    spec = json.loads((ROOT / "envs" / "gridworld_6x6.json").read_text())
    cmdp = TabularCMDP.from_world(world_from_dict({**spec, **change}, source="edge"))
    lp = constrained.solve_lp(cmdp)
    # each solver's own promise, scaled to the problem: LPSolution / ExpertSolution.cost_tolerance (the accepted
    # occupancy-row residual, and the KKT tolerance that grows with |Q| / beta, over 1 - gamma); plus the rounding
    # of the recomputed costs, a few eps of the largest per-state cost times 1 / (1 - gamma)
    rounding = 16 * torch.finfo(torch.float64).eps * max(1.0, float(cmdp.Psi.abs().max())) / (1 - cmdp.gamma)
    assert (lp.expected_costs <= cmdp.b + lp.cost_tolerance + rounding).all()
    for beta in (1e-3, 100.0):
        sol = constrained.dual_ascent_expert(cmdp, beta, check=False)
        costs = exact.expected_costs(sol.mu, cmdp.Psi, cmdp.gamma)
        assert sol.converged and (costs <= cmdp.b + sol.cost_tolerance + rounding).all(), (costs, sol.cost_tolerance)


def test_a_world_with_one_action_has_a_stochastic_law():
    spec = json.loads((ROOT / "envs" / "gridworld_6x6.json").read_text())
    w = world_from_dict({**spec, "actions": [[0, 1]]}, source="one")
    P = w.transition_matrix()
    assert np.allclose(P.sum(-1), 1) and TabularCMDP.from_world(w).n_actions == 1


def test_simulated_occupancy_is_cached_per_policy_and_seed(cache_dir, monkeypatch, tiny_cmdp):
    import cirl_rl.tabular.collectors as collectors

    pi = torch.full((2, tiny_cmdp.n_states, tiny_cmdp.n_actions), 0.25, dtype=torch.float64)
    a = simulated_occupancy(tiny_cmdp, pi, 20000, 40, seed=3, n_envs=200)

    def boom(*args, **kwargs):
        raise AssertionError("simulated although cached")

    monkeypatch.setattr(collectors, "_simulated_occupancy", boom)
    assert torch.equal(simulated_occupancy(tiny_cmdp, pi, 20000, 40, seed=3, n_envs=200), a)
    for other in ({"seed": 4}, {"cache": False}):
        with pytest.raises(AssertionError, match="simulated"):
            simulated_occupancy(tiny_cmdp, pi, 20000, 40, **{"seed": 3, "n_envs": 200, **other})
    pi2 = pi.clone()
    pi2[0, 0] = torch.tensor([0.7, 0.1, 0.1, 0.1], dtype=torch.float64)
    with pytest.raises(AssertionError, match="simulated"):
        simulated_occupancy(tiny_cmdp, pi2, 20000, 40, seed=3, n_envs=200)
