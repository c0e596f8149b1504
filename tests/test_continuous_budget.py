"""The continuous budget derived from the tabular CMDP and the tracker (``env.budget``, ``continuous/budget.py``)."""

import dataclasses

import pytest
import torch

from cirl_rl.core.config import ConfigError, load_config
from cirl_rl.model import exact


@pytest.fixture(scope="module")
def expert6(cmdp6):
    from cirl_rl.app.experiment import make_expert

    return make_expert(cmdp6, beta=0.1)


def test_the_tracker_budget_is_what_the_expert_pays(world6, cmdp6, expert6):
    """Where the tabular constraint binds (the 6x6 expert pays b), the derived budget is the tracker's own mean cost:
    the expert meets it in expectation. It is not the cell-time rule, which the tracker is far from."""
    from cirl_rl.continuous.budget import tracker_budget
    from cirl_rl.continuous.expert import collect_demonstrations, rollout_metrics
    from cirl_rl.continuous.unicycle import UnicycleParams, continuous_budget, resolved_gamma

    params = UnicycleParams()
    budget, info = tracker_budget(world6, cmdp6, expert6.pi, expert6.mu, params, episodes=300, seed=11)
    c_tab = exact.expected_costs(expert6.mu, cmdp6.Psi, cmdp6.gamma)
    assert c_tab.item() == pytest.approx(world6.b["1"], rel=1e-3)                 # binding in the tabular CMDP
    assert budget[0] == pytest.approx(info["tracker_cost_seconds"][0], rel=2e-3)
    td = collect_demonstrations(world6, expert6.pi, 300, params, seed=11)      # the same episodes, scored apart
    assert budget[0] == pytest.approx(float(rollout_metrics(td, resolved_gamma(world6, params))["discounted_cost"][0]),
                                      rel=1e-9)
    cell_time = continuous_budget(world6, params)[0].item()
    assert info["cell_time_budget_seconds"][0] == pytest.approx(cell_time)
    assert budget[0] < 0.8 * cell_time                                         # the tracker pays 0.5-0.6 of it
    assert 0 < info["tracker_cost_standard_error"][0] < 0.4 * budget[0] and info["derived"] == [True]
    # the env reads the thresholds from its params
    env_budget = continuous_budget(world6, dataclasses.replace(params, budget=budget))
    torch.testing.assert_close(env_budget, torch.tensor(budget, dtype=torch.float64))


def test_a_constraint_the_expert_never_pays_keeps_the_cell_time_rule(world6, cmdp6, expert6):
    from cirl_rl.continuous.budget import tracker_budget
    from cirl_rl.continuous.unicycle import UnicycleParams

    budget, info = tracker_budget(world6, cmdp6, expert6.pi, torch.zeros_like(expert6.mu), UnicycleParams(),
                                  episodes=4, seed=0)
    assert info["derived"] == [False] and budget[0] == pytest.approx(info["cell_time_budget_seconds"][0])


def test_the_stop_rule_leaves_the_budget_as_the_map_sets_it(world6, cmdp6, expert6):
    """env.stop_constraints is the supervisor's layer: the budget is measured without it (a tracker kept out of the
    cells would measure 0 s per cell-step, a budget of 0), so it equals the one without the rule."""
    from cirl_rl.continuous.budget import tracker_budget
    from cirl_rl.continuous.unicycle import UnicycleParams

    plain, _ = tracker_budget(world6, cmdp6, expert6.pi, expert6.mu, UnicycleParams(), episodes=200, seed=5)
    stop, info = tracker_budget(world6, cmdp6, expert6.pi, expert6.mu, UnicycleParams(stop_constraints=("1",)),
                                episodes=200, seed=5)
    assert stop == plain and stop[0] > 0 and info["derived"] == [True]

def test_params_budget_validates_and_round_trips(world6):
    from cirl_rl.continuous.unicycle import UnicycleParams, continuous_budget

    p = UnicycleParams(budget=[0.03])
    assert p.budget == (0.03,) and UnicycleParams.from_dict(p.to_dict()) == p
    assert UnicycleParams.from_dict({k: v for k, v in p.to_dict().items() if k != "budget"}).budget is None
    with pytest.raises(ValueError, match="UnicycleParams.budget"):
        UnicycleParams(budget=(-1.0,))
    with pytest.raises(ValueError, match="2 values for 1 constraints"):
        continuous_budget(world6, UnicycleParams(budget=(0.1, 0.2)))


def test_the_recipe_derives_and_keeps_the_budget(tmp_path):
    """prepare_continuous writes the derived thresholds into env.budget_seconds (so config.yaml, the checkpoint and a
    resume carry them); the builder refuses the tracker rule without them, and a bad list names the key."""
    from cirl_rl.app.continuous_experiment import prepare_continuous
    from cirl_rl.continuous.build import build_sac, env_params

    cfg = load_config("sac_cirl", ["expert.n_trajectories=8", "env.budget_episodes=40"])
    cmdp, expert, demos, info = prepare_continuous(cfg)
    assert cfg.env.budget_seconds == info["budget"]["budget_seconds"] and len(cfg.env.budget_seconds) == 1
    assert env_params(cfg).budget == tuple(cfg.env.budget_seconds)
    assert info["expert"]["budget"] == pytest.approx(cfg.env.budget_seconds)
    fresh = load_config("sac_cirl", [])
    with pytest.raises(ConfigError, match="env.budget_seconds"):
        build_sac(fresh, cmdp, demos)
    with pytest.raises(ConfigError, match="env.budget_seconds"):
        env_params(load_config("sac_cirl", ["env.budget_seconds=fast"]))
    cell = load_config("sac_cirl", ["env.budget=cell_time", "expert.n_trajectories=4"])
    _, _, _, info = prepare_continuous(cell)
    assert cell.env.budget_seconds is None and info["budget"] is None
