"""LP sanity check, entropy-regularised convex program and the dual-ascent expert (eq. (2.1), (2.3))."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from cirl_rl.model import exact
from cirl_rl.model.cmdp import TabularCMDP
from cirl_rl.model.constrained import (
    ConstraintInfeasibleError,
    _dual_hessian,
    _lagrangian,
    check_feasible,
    dual_ascent_expert,
    min_expected_costs,
    solve_entropy_cmdp,
    solve_lp,
)
from cirl_rl.model.world import load_world

ROOT = Path(__file__).resolve().parents[1]
GAMMA, BETA = 0.9, 0.1
# The thesis's threshold 5e-3 bounds the normalised *occupancy* (Psi^T mu <= b, eq. (2.1) as printed).
# In this repo's convention b bounds the expected discounted cost, so the thesis's setting is
# b = 5e-3 / (1 - gamma) = 0.05. The tests set b explicitly, whatever the world file says.
B_THESIS = 5e-3 / (1 - GAMMA)


@pytest.fixture(scope="module")
def grid() -> TabularCMDP:
    m = TabularCMDP.from_world(load_world(ROOT / "envs" / "gridworld_6x6.json"), gamma=GAMMA)
    return m.with_thresholds([B_THESIS])


@pytest.fixture(scope="module")
def convex(grid):
    return solve_entropy_cmdp(grid, BETA)


@pytest.fixture(scope="module")
def expert(grid):
    return dual_ascent_expert(grid, BETA)


def two_exits(b: float, gamma: float = 0.9) -> TabularCMDP:
    """Start in 0; action 0 -> safe exit 1 (reward 1 per step), action 1 -> risky exit 2 (reward 4, cost 2).

    With p = pi(1|0): r^T mu = gamma (1 + 3 p), expected cost 2 gamma p / (1 - gamma) <= b, so
    p* = min(1, (1 - gamma) b / (2 gamma)) and, while the constraint binds, xi = (4 - 1) / 2.
    """
    P = np.zeros((3, 2, 3))
    P[0, 0, 1] = P[0, 1, 2] = 1
    P[1, :, 1] = P[2, :, 2] = 1
    Psi = np.zeros((3, 2))
    Psi[2] = 2
    return TabularCMDP.from_arrays(P=P, nu0=[1, 0, 0], r=[[0, 0], [1, 1], [4, 4]], Psi=Psi, b=[b], gamma=gamma,
                                   constraint_ids=["risk"])


# ------------------------------------------------------------------------------------------ LP
@pytest.mark.parametrize("vertex", [True, False])
def test_lp_closed_form_binding(vertex):
    g, b = 0.9, 5.4
    p = (1 - g) * b / (2 * g)                                # 0.3
    sol = solve_lp(two_exits(b, g), vertex=vertex)
    assert sol.status == "optimal"
    assert sol.value == pytest.approx(g * (1 + 3 * p), abs=1e-7)
    assert sol.xi.item() == pytest.approx(1.5, abs=1e-6)
    assert sol.expected_costs.item() == pytest.approx(b, abs=1e-6)
    torch.testing.assert_close(sol.pi[0], torch.tensor([1 - p, p], dtype=torch.float64), atol=1e-7, rtol=0)
    assert sol.mu.sum().item() == pytest.approx(1.0, abs=1e-9)
    # the optimum is randomised in state 0; the argmax policy is the safe one and is reported as such
    assert sol.randomised_states == [0]
    assert sol.pi_det[0].tolist() == [1.0, 0.0]
    assert sol.det_value == pytest.approx(g, abs=1e-12)
    assert sol.det_expected_costs.item() == pytest.approx(0.0, abs=1e-12) and sol.det_feasible


def test_lp_closed_form_slack():
    sol = solve_lp(two_exits(100.0))
    assert sol.value == pytest.approx(0.9 * 4, abs=1e-7)
    assert sol.xi.item() == pytest.approx(0.0, abs=1e-7)
    assert sol.randomised_states == [] and sol.pi_det[0].tolist() == [0.0, 1.0]
    assert sol.det_value == pytest.approx(sol.value, abs=1e-7)


def test_lp_zero_budget_unreached_state_policy():
    sol = solve_lp(two_exits(0.0))
    assert sol.value == pytest.approx(0.9, abs=1e-7)
    torch.testing.assert_close(sol.pi.sum(-1), torch.ones(3, dtype=torch.float64))
    assert sol.pi_det[0].tolist() == [1.0, 0.0] and sol.det_feasible


def test_lp_duals_are_sensitivities_in_both_units(grid):
    """xi = d(r^T mu*) / d((1 - gamma) b) = d(expected return) / db (module docstring)."""
    db = 1e-3
    lo, hi = solve_lp(grid), solve_lp(grid.with_thresholds([B_THESIS + db]))
    slope = (hi.value - lo.value) / ((1 - GAMMA) * db)
    assert slope == pytest.approx(lo.xi.item(), rel=1e-3)
    assert lo.xi.item() > 0.1
    assert len(lo.randomised_states) <= grid.n_constraints       # an LP vertex
    assert lo.det_feasible and lo.det_value <= lo.value + 1e-9


def test_lp_infeasible_message_names_ids_thresholds_and_minimum():
    m = two_exits(0.5)
    P = m.P.clone()
    P[0] = 0
    P[0, :, 2] = 1                                            # every action leads to the risky exit
    m = TabularCMDP.from_arrays(P=P, nu0=m.nu0, r=m.r, Psi=m.Psi, b=[0.5], gamma=0.9, constraint_ids=["risk"])
    with pytest.raises(ConstraintInfeasibleError) as e:
        solve_lp(m)
    msg = str(e.value)
    assert "'risk'" in msg and "b=0.5" in msg and "18" in msg and "raise b['risk'] to at least 18" in msg
    assert e.value.min_costs.item() == pytest.approx(2 * 0.9 / 0.1, rel=1e-6)  # cost 2 from t = 1 on


def test_thesis_threshold_read_as_expected_cost_is_infeasible(grid):
    """b = 5e-3 on the expected discounted cost cannot be met in the 6x6 world: the minimum is ~0.0118."""
    grid_file = grid.with_thresholds([5e-3])
    mins = min_expected_costs(grid_file)
    assert mins.item() == pytest.approx(0.011811, abs=1e-5)
    with pytest.raises(ConstraintInfeasibleError, match=r"constraint '1' \(k=0\): threshold b=0.005") as e:
        check_feasible(grid_file)
    assert "0.0118" in str(e.value)
    for fn in (solve_lp, lambda m: solve_entropy_cmdp(m, BETA), lambda m: dual_ascent_expert(m, BETA)):
        with pytest.raises(ConstraintInfeasibleError, match="'1'"):
            fn(grid_file)


# ------------------------------------------------------------------------------------------ convex program
def test_convex_loose_b_equals_unconstrained_soft_vi(grid):
    m = grid.with_thresholds([10.0])
    sol = solve_entropy_cmdp(m, BETA)
    vi = exact.soft_value_iteration(m.P, m.r, m.gamma, BETA)
    mu_vi = exact.occupancy(m.P, m.nu0, vi.pi, m.gamma)
    assert (sol.mu - mu_vi).abs().sum().item() < 1e-7
    assert sol.value == pytest.approx((1 - m.gamma) * (m.nu0 @ vi.V).item(), abs=1e-8)
    assert sol.xi.item() == pytest.approx(0.0, abs=1e-7)


def test_convex_constraint_active_and_satisfied(grid, convex):
    unconstrained = exact.occupancy(grid.P, grid.nu0, exact.soft_value_iteration(grid.P, grid.r, GAMMA, BETA).pi,
                                    GAMMA)
    assert exact.expected_costs(unconstrained, grid.Psi, GAMMA).item() > 0.25     # ~0.267: the constraint binds
    assert convex.expected_costs.item() <= B_THESIS + convex.cost_tolerance        # the solve's own promise
    assert convex.expected_costs.item() == pytest.approx(B_THESIS, abs=convex.cost_tolerance)
    assert convex.xi.item() > 0
    assert convex.mu.sum().item() == pytest.approx(1.0, abs=1e-9)


def test_convex_solution_is_soft_optimal_for_lagrangian_reward(grid, convex):
    """Eq. (2.3): the CMDP optimum is the soft-optimal policy of r - Psi xi."""
    r_xi = grid.r - grid.Psi[..., 0] * convex.xi
    pi = exact.soft_value_iteration(grid.P, r_xi, GAMMA, BETA).pi
    assert (exact.occupancy(grid.P, grid.nu0, pi, GAMMA) - convex.mu).abs().sum().item() < 1e-6


# ------------------------------------------------------------------------------------------ dual ascent
def test_dual_ascent_matches_convex_program(grid, convex, expert):
    assert expert.converged
    assert (expert.mu - convex.mu).abs().sum().item() <= 1e-5
    assert expert.xi.item() == pytest.approx(convex.xi.item(), abs=1e-5)
    assert expert.value == pytest.approx(convex.value, abs=1e-7)
    assert expert.expected_costs.item() <= B_THESIS + expert.cost_tolerance
    assert expert.cost_tolerance == pytest.approx(1e-10 / (1 - GAMMA))              # tol=1e-10 above the floor
    # Q, V are the soft-optimal pair of the Lagrangian reward, pi its softmax (eq. (2.5)-(2.7))
    torch.testing.assert_close(expert.V, exact.soft_value(expert.Q, BETA), atol=1e-10, rtol=0)
    torch.testing.assert_close(expert.pi, exact.softmax_policy(expert.Q, BETA), atol=1e-12, rtol=0)
    assert expert.history[-1]["kkt_residual"] <= 1e-10 and len(expert.history) == expert.iterations + 1


@pytest.mark.parametrize("method", ["newton", "gradient"])
def test_dual_ascent_closed_form(method):
    """two_exits with beta: p = pi(1|0) = sigmoid(gamma (V2 - V1) / beta), V2 - V1 = (3 - 2 xi) / (1 - gamma),
    and the binding constraint fixes p = (1 - gamma) b / (2 gamma),
    so xi = (3 - (1 - gamma) beta logit(p) / gamma) / 2."""
    g, b, beta = 0.9, 1.0, 0.5
    p = (1 - g) * b / (2 * g)
    xi = (3 - (1 - g) * beta * np.log(p / (1 - p)) / g) / 2
    sol = dual_ascent_expert(two_exits(b, g), beta, method=method)
    assert sol.pi[0, 1].item() == pytest.approx(p, abs=1e-10)
    assert sol.xi.item() == pytest.approx(xi, abs=1e-8)
    conv = solve_entropy_cmdp(two_exits(b, g), beta)
    assert conv.xi.item() == pytest.approx(xi, abs=1e-6)
    assert conv.pi[0, 1].item() == pytest.approx(p, abs=1e-8)


def test_gradient_method_agrees_with_newton(grid, expert):
    sol = dual_ascent_expert(grid, BETA, method="gradient", check=False)
    assert (sol.mu - expert.mu).abs().sum().item() <= 1e-6
    assert sol.iterations > expert.iterations


def test_dual_ascent_slack_constraint_gives_zero_dual(grid):
    m = grid.with_thresholds([10.0])
    sol = dual_ascent_expert(m, BETA)
    assert sol.xi.item() == 0.0 and sol.iterations == 0
    vi = exact.soft_value_iteration(m.P, m.r, GAMMA, BETA)
    torch.testing.assert_close(sol.pi, vi.pi, atol=1e-10, rtol=0)


def test_dual_hessian_matches_finite_differences(grid):
    xi, h = torch.tensor([0.7], dtype=torch.float64), 1e-5
    lag = _lagrangian(grid, grid.r, BETA, xi)
    H = _dual_hessian(grid, BETA, lag)
    lo, hi = _lagrangian(grid, grid.r, BETA, xi - h), _lagrangian(grid, grid.r, BETA, xi + h)
    fd = (hi.grad - lo.grad) / (2 * h)
    assert H.item() == pytest.approx(fd.item(), rel=1e-5)


def test_bad_beta():
    with pytest.raises(ValueError, match="beta"):
        solve_entropy_cmdp(two_exits(1.0), 0.0)
    with pytest.raises(ValueError, match="beta"):
        dual_ascent_expert(two_exits(1.0), -1.0)
