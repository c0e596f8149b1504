"""Exact soft solvers against closed forms, against each other, batched vs looped; TabularCMDP validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from cirl_rl.model import exact
from cirl_rl.model.cmdp import CMDPError, TabularCMDP
from cirl_rl.model.world import load_world

ROOT = Path(__file__).resolve().parents[1]
DT = torch.float64


@pytest.fixture(scope="module")
def grid() -> TabularCMDP:
    return TabularCMDP.from_world(load_world(ROOT / "envs" / "gridworld_6x6.json"))


def chain(gamma=0.9):
    """0 -> 1 -> 2 (absorbing), one action, start in 0, cost 1 in state 1."""
    P = np.zeros((3, 1, 3))
    P[0, 0, 1] = P[1, 0, 2] = P[2, 0, 2] = 1
    return TabularCMDP.from_arrays(P=P, nu0=[1, 0, 0], r=[[1.0], [2.0], [3.0]], Psi=np.array([[0.0], [1.0], [0.0]]),
                                   b=[1.0], gamma=gamma)


# ------------------------------------------------------------------------------------------ closed forms
@pytest.mark.parametrize("beta", [0.05, 0.5, 2.0])
def test_one_state_two_actions_closed_form(beta):
    gamma, r = 0.8, torch.tensor([[1.0, 0.3]], dtype=DT)
    P = torch.ones(1, 2, 1, dtype=DT)
    V_star = beta * math.log(math.exp(1.0 / beta) + math.exp(0.3 / beta)) / (1 - gamma)
    pi_star = torch.softmax(r / beta, -1)  # eq. (2.5): Q* = r + gamma V*, the constant cancels
    for sol in (exact.soft_value_iteration(P, r, gamma, beta), exact.soft_policy_iteration(P, r, gamma, beta)):
        assert sol.V.item() == pytest.approx(V_star, abs=1e-9)
        torch.testing.assert_close(sol.pi, pi_star, atol=1e-12, rtol=0)


def test_hard_value_iteration_one_state():
    P = torch.ones(1, 2, 1, dtype=DT)
    sol = exact.soft_value_iteration(P, torch.tensor([[1.0, 0.3]], dtype=DT), 0.8, beta=0.0)
    assert sol.V.item() == pytest.approx(1.0 / 0.2, abs=1e-9)
    assert sol.pi.tolist() == [[1.0, 0.0]]


def test_deterministic_chain_occupancy_and_costs():
    m, g = chain(), 0.9
    pi = torch.ones(3, 1, dtype=DT)
    sigma = exact.state_occupancy(m.P, m.nu0, pi, g)
    torch.testing.assert_close(sigma, torch.tensor([1 - g, (1 - g) * g, g ** 2], dtype=DT), atol=1e-15, rtol=0)
    mu = exact.occupancy(m.P, m.nu0, pi, g)
    assert mu.sum().item() == pytest.approx(1.0, abs=1e-15)
    # cost 1 paid once, at t = 1: expected discounted cost gamma, occupancy form (1 - gamma) gamma
    assert exact.constraint_values(mu, m.Psi).item() == pytest.approx((1 - g) * g, abs=1e-15)
    assert exact.expected_costs(mu, m.Psi, g).item() == pytest.approx(g, abs=1e-15)
    # value: 1 + 2 g + 3 g^2 / (1 - g)
    _, V = exact.soft_policy_evaluation(m.P, m.r, pi, g, beta=0.0)
    assert V[0].item() == pytest.approx(1 + 2 * g + 3 * g ** 2 / (1 - g), abs=1e-12)


# ------------------------------------------------------------------------------------------ solvers agree
@pytest.mark.parametrize("beta", [0.1, 1.0])
def test_vi_pi_and_linear_evaluation_agree_on_6x6(grid, beta):
    vi = exact.soft_value_iteration(grid.P, grid.r, grid.gamma, beta)
    pi = exact.soft_policy_iteration(grid.P, grid.r, grid.gamma, beta)
    Q_ev, V_ev = exact.soft_policy_evaluation(grid.P, grid.r, vi.pi, grid.gamma, beta)
    torch.testing.assert_close(vi.V, pi.V, atol=1e-9, rtol=0)
    torch.testing.assert_close(vi.Q, pi.Q, atol=1e-9, rtol=0)
    torch.testing.assert_close(vi.pi, pi.pi, atol=1e-9, rtol=0)
    torch.testing.assert_close(V_ev, vi.V, atol=1e-9, rtol=0)
    torch.testing.assert_close(Q_ev, vi.Q, atol=1e-9, rtol=0)


def test_batched_equals_loop(grid):
    g = torch.Generator().manual_seed(0)
    R, S, A = 3, grid.n_states, grid.n_actions
    r = torch.randn(R, S, A, generator=g, dtype=DT)
    pis = torch.softmax(torch.randn(R, S, A, generator=g, dtype=DT), -1)
    vi = exact.soft_value_iteration(grid.P, r, grid.gamma, 0.3)
    spi = exact.soft_policy_iteration(grid.P, r, grid.gamma, 0.3)
    Q_ev, V_ev = exact.soft_policy_evaluation(grid.P, r, pis, grid.gamma, 0.3)
    mu = exact.occupancy(grid.P, grid.nu0, pis, grid.gamma)
    assert vi.Q.shape == spi.Q.shape == Q_ev.shape == mu.shape == (R, S, A)
    for i in range(R):
        torch.testing.assert_close(vi.V[i], exact.soft_value_iteration(grid.P, r[i], grid.gamma, 0.3).V,
                                   atol=1e-10, rtol=0)
        torch.testing.assert_close(spi.Q[i], exact.soft_policy_iteration(grid.P, r[i], grid.gamma, 0.3).Q,
                                   atol=1e-10, rtol=0)
        Qi, Vi = exact.soft_policy_evaluation(grid.P, r[i], pis[i], grid.gamma, 0.3)
        torch.testing.assert_close(Q_ev[i], Qi, atol=1e-12, rtol=0)
        torch.testing.assert_close(mu[i], exact.occupancy(grid.P, grid.nu0, pis[i], grid.gamma), atol=1e-14, rtol=0)


def test_occupancy_is_normalised(grid):
    pis = torch.softmax(torch.randn(4, 2, grid.n_states, grid.n_actions, dtype=DT), -1)  # [R1, R2, S, A]
    mu = exact.occupancy(grid.P, grid.nu0, pis, grid.gamma)
    assert (mu >= 0).all()
    torch.testing.assert_close(mu.sum((-1, -2)), torch.ones(4, 2, dtype=DT), atol=1e-12, rtol=0)


@pytest.mark.parametrize("beta", [0.0, 0.1, 1.0])
def test_regularised_return_is_normalised_value(grid, beta):
    """r^T mu + beta H(pi) = (1 - gamma) nu0^T V (eq. (2.1) in occupancy form)."""
    sol = exact.soft_value_iteration(grid.P, grid.r, grid.gamma, beta)
    mu = exact.occupancy(grid.P, grid.nu0, sol.pi, grid.gamma)
    lhs = exact.regularised_return(mu, grid.r, sol.pi, beta)
    assert lhs.item() == pytest.approx((1 - grid.gamma) * (grid.nu0 @ sol.V).item(), abs=1e-10)


def test_regularised_return_any_policy(grid):
    pi = torch.softmax(torch.randn(grid.n_states, grid.n_actions, dtype=DT), -1)
    _, V = exact.soft_policy_evaluation(grid.P, grid.r, pi, grid.gamma, 0.4)
    mu = exact.occupancy(grid.P, grid.nu0, pi, grid.gamma)
    assert exact.regularised_return(mu, grid.r, pi, 0.4).item() == pytest.approx(
        (1 - grid.gamma) * (grid.nu0 @ V).item(), abs=1e-12)


# ------------------------------------------------------------------------------------------ validation
def _arrays():
    P = np.zeros((2, 2, 2))
    P[0, :, 1] = 1
    P[1, :, 1] = 1
    return dict(P=P, nu0=[1.0, 0.0], r=np.zeros((2, 2)), Psi=np.ones((2, 2)), b=[0.5], gamma=0.9)


def test_valid_arrays_build():
    m = TabularCMDP.from_arrays(**_arrays())
    assert (m.n_states, m.n_actions, m.n_constraints) == (2, 2, 1)
    assert m.budget.item() == pytest.approx(0.05)


def test_row_stochastic_within_1e9():
    a = _arrays()
    a["P"][0, 1, 1] += 1e-10                    # within tolerance: accepted
    TabularCMDP.from_arrays(**a)
    a["P"][0, 1, 1] += 1e-8
    with pytest.raises(CMDPError, match=r"field 'P'.*P\[0, 1, :\].*1e-9"):
        TabularCMDP.from_arrays(**a)


@pytest.mark.parametrize("fld,value", [("r", np.zeros((2, 3))), ("nu0", [1.0, 0.0, 0.0]), ("b", [0.1, 0.2]),
                                       ("P", np.zeros((2, 2)))])
def test_shape_mismatch_names_field(fld, value):
    a = _arrays()
    a[fld] = value
    with pytest.raises(CMDPError, match=f"field '{fld}'"):
        TabularCMDP.from_arrays(**a)


def test_negative_b_names_field_and_constraint():
    a = _arrays()
    a["b"] = [-0.1]
    with pytest.raises(CMDPError, match=r"field 'b'.*constraint '0'.*negative"):
        TabularCMDP.from_arrays(**a)


@pytest.mark.parametrize("gamma", [0.0, 1.0, -0.5, 1.5])
def test_gamma_outside_open_unit_interval(gamma):
    a = _arrays()
    a["gamma"] = gamma
    with pytest.raises(CMDPError, match=r"field 'gamma'.*0 < gamma < 1"):
        TabularCMDP.from_arrays(**a)
