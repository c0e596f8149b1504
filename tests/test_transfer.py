"""Reward transfer (issue #12): target worlds, exact target solves, regret against the target expert."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from cirl_rl.model import constrained, exact, transfer
from cirl_rl.model.cmdp import TabularCMDP
from cirl_rl.model.world import WorldError, load_world, world_from_dict

ROOT = Path(__file__).resolve().parent.parent
TARGETS = sorted((ROOT / "envs" / "transfer").glob("*.json"))
GRID_TARGETS = [p for p in TARGETS if p.name.startswith("gridworld_6x6")]
BETA = 0.1


@pytest.fixture(scope="module")
def source():
    return load_world(ROOT / "envs" / "gridworld_6x6.json")


@pytest.fixture(scope="module")
def moved():
    return transfer.load_target(ROOT / "envs" / "transfer" / "gridworld_6x6_moved.json", BETA)


def _learned_like(r_true: torch.Tensor, runs: int = 3, scale: float = 0.05, seed: int = 0) -> torch.Tensor:
    """A noisy state reward around r_true, as a learner would give: [runs, S, A]."""
    g = torch.Generator().manual_seed(seed)
    noise = scale * torch.randn(runs, r_true.shape[0], 1, generator=g, dtype=torch.float64)
    return r_true.unsqueeze(0) + noise.expand(-1, -1, r_true.shape[1])


def test_shipped_targets_cover_the_issue(source):
    names = {p.stem for p in TARGETS}
    assert {"gridworld_6x6_moved", "gridworld_6x6_removed", "gridworld_6x6_onpath", "gridworld_6x6_tight",
            "gridworld_6x6_loose", "gridworld_6x6_noise15", "gridworld_6x6_windy", "lab_maze_region",
            "lab_maze_blocked"} <= names
    kinds = {p.stem: transfer.world_kind(source, load_world(p)) for p in GRID_TARGETS}
    assert kinds["gridworld_6x6_noise15"] == kinds["gridworld_6x6_windy"] == "new_dynamics"
    for n in ("moved", "removed", "onpath", "tight", "loose"):
        assert kinds[f"gridworld_6x6_{n}"] == "new_constraints"
    tight, loose = (load_world(ROOT / "envs" / "transfer" / f"gridworld_6x6_{n}.json") for n in ("tight", "loose"))
    assert tight.b["1"] < source.b["1"] < loose.b["1"]
    lab = load_world(ROOT / "envs" / "lab_maze.json")
    for n in ("lab_maze_region", "lab_maze_blocked"):
        t = load_world(ROOT / "envs" / "transfer" / f"{n}.json")
        transfer.check_same_grid(lab, t)
        assert t.constraint_masks().sum() > lab.constraint_masks().sum()  # more constrained cells


@pytest.mark.parametrize("path", TARGETS, ids=lambda p: p.stem)
def test_true_reward_has_zero_regret(path):
    """The true reward, solved by another exact method (the convex program / Clarabel's LP), scores regret 0."""
    t = transfer.load_target(path, BETA)
    cm = t.cmdp
    # J_true of the reference, independently: nu0^T V with V the unregularised evaluation of pi_E'
    _, V = exact.soft_policy_evaluation(cm.P, cm.r, t.reference["entropy"], cm.gamma, beta=0.0)
    assert t.J_expert["entropy"] == pytest.approx(float(cm.nu0 @ V), abs=1e-9)
    # the solvers' own promises: costs within sol.cost_tolerance (the accepted occupancy-row residual 1e-7 over
    # 1 - gamma); the value within ten such residuals on the return's scale |r|max / (1 - gamma) (1e-5 here)
    value_tol = 10 * 1e-7 * float(cm.r.abs().max()) / (1 - cm.gamma)
    cvx = constrained.solve_entropy_cmdp(cm, BETA)
    s = transfer.score(t, cvx.pi.unsqueeze(0), "entropy")
    assert abs(float(s["regret"][0])) < value_tol and float(s["violation"][0]) < cvx.cost_tolerance
    lp = constrained.solve_lp(cm, vertex=False)
    s = transfer.score(t, lp.pi.unsqueeze(0), "lp")
    assert abs(float(s["regret"][0])) < value_tol and float(s["violation"][0]) < lp.cost_tolerance
    # and the LP optimum is the best feasible true return, so the soft expert's is below it
    assert t.J_expert["lp"] >= t.J_expert["entropy"] - 1e-9


def test_zero_reward_is_the_ceiling(source, moved):
    cm = moved.cmdp
    res = transfer.evaluate({"noisy": _learned_like(cm.r)}, source, moved, solvers=("entropy",))["entropy"]
    ceiling = float(res["zero_reward"]["scores"]["regret"][0])
    # the max-entropy constrained policy, from the convex program: what a reward that says nothing gives
    pi0 = constrained.solve_entropy_cmdp(cm, BETA, reward=torch.zeros_like(cm.r)).pi
    J0 = float(transfer.true_return(cm, pi0))
    assert ceiling == pytest.approx(moved.J_expert["entropy"] - J0, abs=1e-4)  # Clarabel: ~1e-5 on a flat reward
    assert ceiling > 1.0                                                       # a real gap to close
    assert float(res["noisy"]["scores"]["regret"].max()) < 0.1 * ceiling       # informative rewards beat it
    assert float(res["true_reward"]["scores"]["regret"].abs().max()) < 1e-9


def test_constant_shift_keeps_the_regret(source, moved):
    """Exits are absorbing and keep paying: (r + c)^T mu = r^T mu + c for every policy, so a shift of the
    whole table (exits included) leaves the solved policy and the regret unchanged, with both solvers."""
    cm = moved.cmdp
    r = _learned_like(cm.r, runs=2, seed=1)
    for solver in ("entropy", "lp"):
        base = transfer.score(moved, transfer.solve_policies(cm, r, BETA, solver), solver)["regret"]
        for c in (-3.0, 5.0):
            shifted = transfer.score(moved, transfer.solve_policies(cm, r + c, BETA, solver), solver)["regret"]
            torch.testing.assert_close(shifted, base, atol=1e-6, rtol=0)
    # the episodic reading (shift the non-exit states only, exits keep their value) is not a constant:
    # a +1 per step outside the exits makes lingering pay, and the regret jumps
    exit_mask = torch.as_tensor(moved.world.exit_mask())
    episodic = r + 1.0 * (~exit_mask).to(r.dtype)[None, :, None]
    reg = transfer.score(moved, transfer.solve_policies(cm, episodic, BETA, "entropy"), "entropy")["regret"]
    assert float(reg.min()) > float(base.max()) + 0.5


def test_potential_shaping_transfers_to_new_constraints_but_not_to_new_dynamics(source, moved):
    """r + gamma P Phi - Phi (the source's P) shifts every occupancy of that P by -(1 - gamma) nu0^T Phi: the
    moved-obstacles target (same P) sees no change, the windy target (other P) does."""
    P = torch.as_tensor(source.transition_matrix())
    phi = 3.0 * torch.as_tensor(np.random.default_rng(3).standard_normal(source.n_states))
    phi[torch.as_tensor(source.exit_mask())] = 0.0
    r = _learned_like(moved.cmdp.r, runs=2, seed=2)
    shaped = r + 0.9 * torch.einsum("sat,t->sa", P, phi) - phi[:, None]
    windy = transfer.load_target(ROOT / "envs" / "transfer" / "gridworld_6x6_windy.json", BETA, ("entropy",))
    for target, same in ((moved, True), (windy, False)):
        base = transfer.score(target, transfer.solve_policies(target.cmdp, r, BETA), "entropy")["regret"]
        new = transfer.score(target, transfer.solve_policies(target.cmdp, shaped, BETA), "entropy")["regret"]
        if same:
            torch.testing.assert_close(new, base, atol=1e-6, rtol=0)
        else:
            assert float((new - base).abs().max()) > 1e-3


def test_learned_rewards_map_by_cell_and_other_grids_are_refused(source):
    lab = load_world(ROOT / "envs" / "lab_maze.json")
    r = torch.arange(source.n_states, dtype=torch.float64)                     # state-only [S]
    mapped = transfer.map_reward(r, source, load_world(GRID_TARGETS[0]))
    assert mapped.shape == (1, source.n_states, source.n_actions)
    assert torch.equal(mapped[0, :, 2], r)
    with pytest.raises(transfer.TransferError, match=r"lab_maze.json: field 'dimensions'.*same grid"):
        transfer.map_reward(r, source, lab)
    d = source.to_dict()
    d["actions"] = d["actions"][::-1]
    with pytest.raises(transfer.TransferError, match="field 'actions'"):
        transfer.check_same_grid(source, world_from_dict(d, source="reordered.json"))


def test_infeasible_target_is_rejected_naming_the_constraint(tmp_path):
    d = json.loads((ROOT / "envs" / "transfer" / "gridworld_6x6_onpath.json").read_text())
    d["b_values"] = {"default": 0.005, "2": 1e-5}                              # constraint '2' below its minimum
    p = tmp_path / "too_tight.json"
    p.write_text(json.dumps(d))
    with pytest.raises(constrained.ConstraintInfeasibleError) as e:
        transfer.load_target(p, BETA)
    msg = str(e.value)
    assert str(p) in msg and "field 'b_values'" in msg
    assert "constraint '2' (k=1)" in msg and "below the minimum" in msg and "raise b['2']" in msg
    assert "b['1']" not in msg.split("Fix:")[1]                                # only the culprit is named in the fix


def test_drift_field_is_the_wind_and_is_validated(source):
    windy = load_world(ROOT / "envs" / "transfer" / "gridworld_6x6_windy.json")
    assert windy.drift == ((-1, 0), 0.1)
    P, P0 = windy.transition_matrix(), source.transition_matrix()
    np.testing.assert_allclose(P.sum(-1), 1.0, atol=1e-12)
    s = source.state_index(3, 2)                                                # a free cell, west is (2, 2)
    west = source.state_index(2, 2)
    np.testing.assert_allclose(P[s, :, west], 0.9 * P0[s, :, west] + 0.1)
    assert windy.fingerprint() != source.fingerprint()
    assert "drift" not in source.spec                                           # old files: same spec, same hash
    bad = source.to_dict()
    for drift, fld in (({"move": [1, 0], "probability": 1.0}, "drift.probability"),
                       ({"move": [0.5, 0], "probability": 0.1}, "drift.move"), ({"move": [1, 0]}, "drift")):
        bad["drift"] = drift
        with pytest.raises(WorldError, match=rf"w.json: field '{fld}'"):
            world_from_dict(bad, source="w.json")


def _fake_checkpoint(path: Path, world, reward: torch.Tensor, config_name: str, iteration: int) -> Path:
    """A file in the training-checkpoint format with only what transfer reads (the trainer is not needed)."""
    R, S, A = reward.shape
    state = {"iteration": iteration, "Q": torch.zeros(R, S, A), "policy_log_probs": torch.full((R, S, A), -np.log(A)),
             "w": torch.zeros(R, S), "xi": torch.zeros(R, 1), "reward": reward.float(), "history": {}}
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": "cirl_rl.checkpoint/1", "config": {"config_name": config_name, "expert": {"beta": BETA},
                                                             "beta": BETA, "average": 0.0},
                "world": world.to_dict(), "state": state, "expert": {}}, path)
    return path


def test_find_checkpoint_takes_the_longest_run_of_the_config(tmp_path, source):
    r = _learned_like(TabularCMDP.from_world(source).r, runs=2)
    _fake_checkpoint(tmp_path / "a" / "checkpoint.pt", source, r, "sgda_cirl_l1_nonneg", 200_000)
    _fake_checkpoint(tmp_path / "b" / "checkpoint.pt", source, r, "sgda_cirl_l1_nonneg", 20_000)   # newer, shorter
    _fake_checkpoint(tmp_path / "c" / "checkpoint.pt", source, r, "gda_cirl_l1", 500_000)
    lab = load_world(ROOT / "envs" / "lab_maze.json")
    _fake_checkpoint(tmp_path / "d" / "checkpoint.pt", lab, torch.zeros(1, lab.n_states, 4), "sgda_cirl_l1_nonneg",
                     900_000)                                                   # another grid: not a candidate
    assert transfer.find_checkpoint(tmp_path, "sgda_cirl_l1_nonneg", source) == tmp_path / "a" / "checkpoint.pt"
    assert transfer.find_checkpoint(tmp_path, "q_cirl", source) is None


def test_find_checkpoint_prefers_the_configs_own_sizes_to_a_smoke_run(tmp_path, source):
    """A smoke run (runs=2 max_iter=500 on the command line) is taken only when nothing else of the config is
    there, and the choice says so; a run with the config's own runs, max_iter and seed wins, even if it stopped
    earlier (converged)."""
    from cirl_rl.core.config import load_config

    r = _learned_like(TabularCMDP.from_world(source).r, runs=2)
    own = load_config("sgda_cirl_l1_nonneg").to_dict()
    smoke = _fake_checkpoint(tmp_path / "smoke" / "checkpoint.pt", source, r, "sgda_cirl_l1_nonneg", 500)
    data = torch.load(smoke, weights_only=True)
    data["config"].update(runs=2, max_iter=500, seed=own["seed"])
    torch.save(data, smoke)
    assert transfer.find_checkpoint(tmp_path, "sgda_cirl_l1_nonneg", source) == smoke       # the only one
    assert set(transfer.overridden_sizes(data["config"], "sgda_cirl_l1_nonneg")) == {"runs", "max_iter"}
    full = _fake_checkpoint(tmp_path / "full" / "checkpoint.pt", source, r, "sgda_cirl_l1_nonneg", 300)
    data = torch.load(full, weights_only=True)
    data["config"].update(runs=own["runs"], max_iter=own["max_iter"], seed=own["seed"])
    torch.save(data, full)
    assert transfer.find_checkpoint(tmp_path, "sgda_cirl_l1_nonneg", source) == full
    assert transfer.overridden_sizes(data["config"], "sgda_cirl_l1_nonneg") == {}


def test_recipe_writes_summary_table_and_figures(tmp_path, source):
    sys.path.insert(0, str(ROOT / "recipes"))
    import transfer as recipe  # recipes/transfer.py

    r_true = TabularCMDP.from_world(source).r
    good = _fake_checkpoint(tmp_path / "good" / "checkpoint.pt", source, _learned_like(r_true, 3, 0.01), "x", 1)
    bad = _fake_checkpoint(tmp_path / "bad" / "checkpoint.pt", source, _learned_like(r_true, 3, 0.3), "y", 1)
    worlds = "[envs/transfer/gridworld_6x6_moved.json,envs/transfer/gridworld_6x6_windy.json]"
    s = recipe.main([f"checkpoints={{sgda_cirl: {good}, gda_cirl: {bad}}}", f"worlds={worlds}",
                     f"output.dir={tmp_path / 'out'}"])
    out = tmp_path / "out"
    for f in ("summary.json", "transfer_table.md", "regret_entropy.png", "regret_lp.png", "regret_vs_distance.png",
              "policies_gridworld_6x6_moved.png", "policies_gridworld_6x6_windy.png"):
        assert (out / f).is_file(), f
    assert json.loads((out / "summary.json").read_text())["targets"] == s["targets"]
    res = s["results"]["entropy"]["gridworld_6x6_moved"]
    assert abs(res["true_reward"]["regret"]["mean"]) < 1e-9
    assert res["sgda_cirl"]["regret"]["mean"] < res["gda_cirl"]["regret"]["mean"] < res["zero_reward"]["regret"]["mean"]
    assert s["worlds"]["gridworld_6x6_windy"]["kind"] == "new_dynamics"
    assert len(res["sgda_cirl"]["regret"]["per_run"]) == 3
    assert s["targets"]["violation_le_1e-3"] is True
    assert "| sgda_cirl |" in (out / "transfer_table.md").read_text()
    # EPIC beside the thesis's distance: the less noisy reward is the closer one on both
    assert s["epic"]["sgda_cirl"]["mean"] < s["epic"]["gda_cirl"]["mean"] < 0.7
    assert s["reward_distance"]["sgda_cirl"]["mean"] < s["reward_distance"]["gda_cirl"]["mean"]
    assert "regret_vs_epic_spearman" in s and "| reward | EPIC | thesis distance |" in (out / "transfer_table.md").read_text()
    with pytest.raises(Exception, match="no key 'worldz'"):
        recipe.main(["worldz=[]"])


def test_recipe_trains_briefly_when_no_checkpoint_is_found(tmp_path):
    """A fresh checkout: no checkpoint under `search`, so each algorithm whose recipe exists is trained
    for train.max_iter iterations first, and the summary says so; a missing recipe is skipped."""
    sys.path.insert(0, str(ROOT / "recipes"))
    import transfer as recipe  # recipes/transfer.py

    (tmp_path / "empty").mkdir()
    s = recipe.main([f"search={tmp_path / 'empty'}", "train.max_iter=50", "train.runs=2",
                     "algorithms={gda_cirl: {recipe: recipes/gda_cirl.py, config: gda_cirl_l1}, "
                     "later: {recipe: recipes/not_there_yet.py, config: x}}",
                     "worlds=[envs/transfer/gridworld_6x6_tight.json]", "solvers=[entropy]", "output.figures=false",
                     f"output.dir={tmp_path / 'out'}"])
    ck = s["checkpoints"]
    assert list(ck) == ["gda_cirl"] and ck["gda_cirl"]["found"].startswith("trained now")
    assert ck["gda_cirl"]["iterations"] == 50 and ck["gda_cirl"]["runs"] == 2
    assert (tmp_path / "out" / "train" / "gda_cirl" / "checkpoint.pt").is_file()
    assert len(s["results"]["entropy"]["gridworld_6x6_tight"]["gda_cirl"]["regret"]["per_run"]) == 2
