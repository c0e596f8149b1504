"""The dual target's calibration to the budget (``expert.calibrate``, ``cirl_rl/model/calibration.py``)."""

import pytest
import torch

from cirl_rl.app.experiment import sample_demonstrations
from cirl_rl.model import exact
from cirl_rl.model.calibration import binding_constraints, solve_tilt, tilt_weights, trajectory_costs
from cirl_rl.model.estimation import cloned_policy, empirical_occupancy
from cirl_rl.tabular.expert_data import expert_target


def _cost(cmdp, mu):
    return (mu.reshape(mu.shape[0], -1) @ cmdp.Psi.reshape(-1, cmdp.n_constraints).double()) / cmdp.budget.double()


@pytest.fixture(scope="module")
def few_demos(tiny_setup):
    """200 demonstrations per run for 4 runs: their costs scatter around b (one standard error about 0.3 b)."""
    cmdp, expert, _ = tiny_setup
    return cmdp, expert, sample_demonstrations(cmdp, expert.pi, 200, horizon=60, seed=5, runs=4)


def test_trajectory_costs_average_to_the_occupancy_cost(few_demos):
    cmdp, _, demos = few_demos
    C = trajectory_costs(demos, cmdp.Psi, cmdp.gamma)                       # [R, N, K]
    mu = empirical_occupancy(demos, cmdp.n_states, cmdp.n_actions, cmdp.gamma)
    torch.testing.assert_close(C.mean(1) / cmdp.budget.double(), _cost(cmdp, mu))
    assert (C >= 0).all() and (C > 0).any() and (C == 0).any()


def test_weights_tilt_the_estimators(few_demos):
    cmdp, _, demos = few_demos
    S, A = cmdp.n_states, cmdp.n_actions
    C = trajectory_costs(demos, cmdp.Psi, cmdp.gamma)
    ones = tilt_weights(C, torch.zeros(4, 1, dtype=torch.float64))
    torch.testing.assert_close(ones, torch.ones(4, 200, dtype=torch.float64))
    torch.testing.assert_close(empirical_occupancy(demos, S, A, cmdp.gamma, weights=ones),
                               empirical_occupancy(demos, S, A, cmdp.gamma))
    torch.testing.assert_close(cloned_policy(demos, S, A, weights=ones), cloned_policy(demos, S, A))
    # all the weight on one trajectory: its own occupancy
    one = torch.zeros(4, 200, dtype=torch.float64)
    one[:, 7] = 200.0
    torch.testing.assert_close(empirical_occupancy(demos, S, A, cmdp.gamma, weights=one),
                               empirical_occupancy(demos[:, 7:8], S, A, cmdp.gamma))
    q = tilt_weights(C, torch.full((4, 1), 20.0, dtype=torch.float64))
    torch.testing.assert_close(q.mean(1), torch.ones(4, dtype=torch.float64))
    assert ((q * C[..., 0]).mean(1) > C[..., 0].mean(1)).all()   # a positive tilt raises the mean cost


@pytest.mark.parametrize("target", ["empirical", "cloned"])
def test_calibrated_target_costs_b(few_demos, target):
    cmdp, _, demos = few_demos
    kw = dict(sampled=False, max_steps=60, cloned_transitions=1, seed=0)
    before, none = expert_target(target, demos, cmdp, **kw)
    assert none is None
    mu, cal = expert_target(target, demos, cmdp, calibrate="budget", calibrate_tol=0.002, **kw)
    c0, c1 = _cost(cmdp, before)[:, 0], _cost(cmdp, mu)[:, 0]
    assert cal.active.all(), cal.demo_cost / cmdp.budget
    assert (c0 - 1).abs().max() > 0.05                              # the demonstrations are off b ...
    assert torch.allclose(c1, torch.ones_like(c1), atol=0.002)      # ... and the calibrated target is at b
    torch.testing.assert_close(cal.target_cost[:, 0] / cmdp.budget.double()[0], c1)
    torch.testing.assert_close(cal.target_cost_before[:, 0] / cmdp.budget.double()[0], c0)
    assert mu.sum((-1, -2)).sub(1).abs().max() < 1e-9                 # still a distribution
    if target == "cloned":   # still an occupancy of a policy under the dynamics: the exact solve of its own policy
        pi = mu / mu.sum(-1, keepdim=True)
        torch.testing.assert_close(exact.occupancy(cmdp.P, cmdp.nu0, pi, cmdp.gamma), mu)


def test_a_slack_constraint_is_left_alone(few_demos):
    """Demonstrations that cost far below b (a slack constraint, xi_E = 0) are not tilted up to b."""
    cmdp, _, demos = few_demos
    C = trajectory_costs(demos, cmdp.Psi, cmdp.gamma)
    b = cmdp.budget.double()
    active, mean, se = binding_constraints(C, b * 3, z=3.0)
    assert not active.any() and (se > 0).all()
    calls = []

    def target_of(q):
        calls.append(q)
        return q, (q.unsqueeze(-1) * C).mean(1)

    _, cal = solve_tilt(target_of, C, b * 3, z=3.0)
    assert len(calls) == 1 and not cal.active.any() and (cal.lam == 0).all()
    # a cost no demonstration pays cannot be tilted either
    active, _, _ = binding_constraints(torch.zeros_like(C), b, z=3.0)
    assert not active.any()


def test_the_null_standard_error_scales_with_the_cost():
    """The binding test's standard error is the one of a mean cost of b: a set short of costly trajectories is not
    called certain because it has fewer of them (score test, variance about proportional to the mean)."""
    C = torch.zeros(1, 1000, 1, dtype=torch.float64)
    C[0, :25, 0] = 1.0                      # mean 0.025, sample se 0.0049
    b = torch.tensor([0.04], dtype=torch.float64)
    active, mean, se = binding_constraints(C, b, z=3.0)
    sample_se = C.std(1) / 1000 ** 0.5
    torch.testing.assert_close(se, sample_se * (0.04 / 0.025) ** 0.5)
    assert active.all()                      # 2.4 null standard errors below b (3.0 by the sample's own)


def test_calibrate_from_the_config(tiny_setup, tmp_path):
    from cirl_rl.app.registry import make_trainer
    from cirl_rl.core.config import ConfigError, load_config

    cmdp, expert, demos = tiny_setup

    def trainer(*over):
        cfg = load_config("gda_cirl", ["runs=2", "max_iter=10", "hooks.eval_every=10", *over])
        return make_trainer(cfg, cmdp, expert, demos, tmp_path)

    on, off = trainer(), trainer("expert.calibrate=none")
    cal = on.parts.state.calibration
    assert off.parts.state.calibration is None and cal is not None
    c_on = _cost(cmdp, on.parts.expert_target_mu)[:, 0]
    torch.testing.assert_close(c_on, torch.where(cal.active[:, 0], torch.ones(2, dtype=torch.float64),
                                                 _cost(cmdp, off.parts.expert_target_mu)[:, 0]), atol=0.01, rtol=0)
    torch.testing.assert_close(off.parts.expert_target_mu,
                               exact.occupancy(cmdp.P, cmdp.nu0, cloned_policy(demos, cmdp.n_states, cmdp.n_actions),
                                               cmdp.gamma))
    with pytest.raises(ConfigError, match="expert.calibrate"):
        trainer("expert.calibrate=tilt")
