"""The LP data of a CMDP and the feasibility check (§3.4.1): the flow rows ``M mu = (1 - gamma) nu0`` and
the cost rows ``Psi^T mu <= (1 - gamma) b`` of eq. (2.1), the Clarabel solve (cvxpy, imported on first use),
:func:`min_expected_costs`, :func:`check_feasible` and the acceptance of a solver's answer (an infeasible
CMDP raises :class:`~cirl_rl.model.constrained_results.ConstraintInfeasibleError` naming the thresholds).
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
import torch

from . import exact
from .cmdp import TabularCMDP
from .constrained_results import _RESID_TOL, ConstraintInfeasibleError

__all__ = ["check_feasible", "min_expected_costs"]


class _LazyModule:
    """cvxpy, imported on first use (1-2 s): only a command that runs an LP or a convex solve pays for it."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr):
        import importlib

        return getattr(importlib.import_module(self._name), attr)


cp = _LazyModule("cvxpy")

_DT = torch.float64
# Clarabel settings for the exponential-cone program: tight enough for occupancies to ~1e-8 (the
# tighter iterative refinement matters when a constraint is far from binding).
_TIGHT = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10, iterative_refinement_reltol=1e-14,
              iterative_refinement_abstol=1e-14, max_iter=500)


def _reward(cmdp: TabularCMDP, reward) -> torch.Tensor:
    r = cmdp.r if reward is None else exact.as64(reward)
    if r.shape != (cmdp.n_states, cmdp.n_actions):
        raise ValueError(f"argument 'reward': expected shape [{cmdp.n_states}, {cmdp.n_actions}] (one reward per "
                         f"state-action, unbatched), got {tuple(r.shape)}")
    return r


def _flow(cmdp: TabularCMDP) -> tuple[sp.csr_matrix, np.ndarray]:
    """Flow constraints ``M mu_flat = (1 - gamma) nu0`` with ``M[S, S*A] = E - gamma P_flat^T``."""
    S, A = cmdp.n_states, cmdp.n_actions
    E = sp.kron(sp.eye(S), np.ones((1, A)))
    P = sp.csr_matrix(cmdp.P.numpy().reshape(S * A, S))
    return (E - cmdp.gamma * P.T).tocsr(), (1 - cmdp.gamma) * cmdp.nu0.numpy()


def _psi(cmdp: TabularCMDP) -> np.ndarray:
    return cmdp.Psi.numpy().reshape(cmdp.n_states * cmdp.n_actions, cmdp.n_constraints)


def _solve(problem: cp.Problem, **settings) -> str:
    """Solve with Clarabel; a solver failure is reported as status ``"solver_error"``."""
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            problem.solve(solver=cp.CLARABEL, **settings)
    except cp.error.SolverError:
        return "solver_error"
    return problem.status


def min_expected_costs(cmdp: TabularCMDP) -> torch.Tensor:
    """The minimum achievable expected discounted cost of each constraint on its own, ``[K]``.

    One LP per constraint: ``min_mu Psi_k^T mu / (1 - gamma)`` over the flow constraints alone.
    The CMDP is feasible only if ``b >= min_expected_costs(cmdp)`` (necessary; sufficient for ``K = 1``).
    """
    M, rhs = _flow(cmdp)
    Psi = _psi(cmdp)
    out = []
    for k in range(cmdp.n_constraints):
        x = cp.Variable(M.shape[1], nonneg=True)
        prob = cp.Problem(cp.Minimize(Psi[:, k] @ x), [M @ x == rhs])
        status = _solve(prob)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            raise RuntimeError(f"min_expected_costs: Clarabel returned '{status}' for constraint "
                               f"'{cmdp.constraint_ids[k]}'; is P a valid transition law?")
        out.append(max(float(prob.value), 0.0) / (1 - cmdp.gamma))
    return torch.tensor(out, dtype=_DT)


def _raise_infeasible(cmdp: TabularCMDP, status: str) -> None:
    """Raise :class:`ConstraintInfeasibleError` (with the minimum costs) or, when the solver merely
    failed on a CMDP whose constraints are each achievable, a ``RuntimeError``."""
    mins = min_expected_costs(cmdp)
    below = [k for k in range(cmdp.n_constraints) if mins[k].item() > cmdp.b[k].item() + 1e-12]
    lines = []
    for k, cid in enumerate(cmdp.constraint_ids):
        mark = "  <- below the minimum" if k in below else ""
        lines.append(f"constraint '{cid}' (k={k}): threshold b={cmdp.b[k].item():.6g}, minimum achievable "
                     f"expected discounted cost {mins[k].item():.6g}{mark}")
    if below:
        fix = "raise " + ", ".join(f"b['{cmdp.constraint_ids[k]}'] to at least {mins[k].item():.6g}" for k in below)
    elif status == cp.INFEASIBLE:
        fix = ("each constraint is achievable on its own but not all together (or only at the boundary); "
               "raise some of the thresholds b")
    else:
        raise RuntimeError(f"Clarabel returned '{status}' on a CMDP whose constraints are each achievable "
                           f"({'; '.join(lines)}); if K > 1 they may be jointly infeasible, else report this")
    raise ConstraintInfeasibleError(
        f"the CMDP constraints are infeasible (solver status '{status}'): no policy has expected discounted "
        f"costs E[sum_t gamma^t psi_k] <= b_k (occupancy form Psi^T mu <= (1 - gamma) b). " + "; ".join(lines)
        + f". Fix: {fix} (world file 'b_values', or TabularCMDP.with_thresholds).",
        constraint_ids=cmdp.constraint_ids, b=cmdp.b.clone(), min_costs=mins)


def _check_solution(cmdp: TabularCMDP, status: str, x: np.ndarray | None, what: str) -> np.ndarray:
    """Accept an optimal (or accurate-enough inaccurate) solution; raise on infeasibility or failure."""
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, "solver_error"):
        _raise_infeasible(cmdp, status)
    if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or x is None:
        raise RuntimeError(f"{what}: Clarabel returned '{status}'")
    M, rhs = _flow(cmdp)
    res = np.abs(M @ x - rhs).max()
    if res > _RESID_TOL:
        raise RuntimeError(f"{what}: Clarabel returned '{status}' with flow residual {res:.2e} > {_RESID_TOL:g}")
    if cmdp.n_constraints and (_psi(cmdp).T @ x - cmdp.budget.numpy()).max() > _RESID_TOL:
        _raise_infeasible(cmdp, status + " (cost constraints violated at the returned point)")
    return x


def check_feasible(cmdp: TabularCMDP) -> None:
    """The sanity check of §3.4.1: raise :class:`ConstraintInfeasibleError` unless some policy is feasible."""
    if cmdp.n_constraints == 0:
        return
    M, rhs = _flow(cmdp)
    Psi = _psi(cmdp)
    x = cp.Variable(M.shape[1], nonneg=True)
    # A zero objective lets Clarabel report "optimal" at an infeasible point; minimise the total cost.
    prob = cp.Problem(cp.Minimize(cp.sum(Psi.T @ x)), [M @ x == rhs, Psi.T @ x <= cmdp.budget.numpy()])
    _check_solution(cmdp, _solve(prob), x.value, "check_feasible")
