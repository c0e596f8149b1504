"""Exact solvers of the constrained MDP (eq. (2.1)): the LP sanity check, the entropy-regularised
convex program and the thesis's dual-ascent expert (§3.4.1, §4.1.2).

All three work in normalised occupancy measures (eq. (2.2), ``mu`` sums to one) over the set

    F = { mu[S, A] >= 0 :  sum_a mu(s', a) = (1 - gamma) nu0(s') + gamma sum_{s, a} P(s'|s, a) mu(s, a)  (flow)
                           Psi^T mu <= (1 - gamma) b }                                                  (costs)

where ``b[K]`` bounds the expected discounted cumulative cost ``E[sum_t gamma^t psi_k(s_t, a_t)]``
(``cmdp.budget`` is ``(1 - gamma) b``).

Units of the duals ``xi[K]``: every solver returns the multiplier of the occupancy-form constraint
in the Lagrangian ``r^T mu + beta H(mu) + xi^T ((1 - gamma) b - Psi^T mu)``, so that the
Lagrangian reward of eq. (2.3) is ``r_xi = r - Psi xi``. Because the objective ``r^T mu`` and the
budget ``(1 - gamma) b`` carry the same factor ``(1 - gamma)``, this one ``xi`` is *both* the
sensitivity ``d(r^T mu*) / d((1 - gamma) b)`` and the sensitivity of the expected discounted
return ``d(r^T mu* / (1 - gamma)) / db``: there is no unit conversion to make.

Solvers are cvxpy + Clarabel (imported when a solve first runs). Exact side only: these functions read ``P``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import torch

from . import exact
from .cmdp import TabularCMDP


class _LazyModule:
    """cvxpy, imported on first use (1-2 s): only a command that runs an LP or a convex solve pays for it."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr):
        import importlib

        return getattr(importlib.import_module(self._name), attr)


cp = _LazyModule("cvxpy")

__all__ = [
    "ConstraintInfeasibleError",
    "EntropyCMDPSolution",
    "ExpertSolution",
    "LPSolution",
    "check_feasible",
    "dual_ascent_expert",
    "min_expected_costs",
    "solve_entropy_cmdp",
    "solve_lp",
]

_DT = torch.float64
_SIGMA_TOL = 1e-9  # states with sigma(s) <= this are treated as unreached by the solution
_RESID_TOL = 1e-7   # largest flow or cost-constraint residual accepted from a solver (occupancy units)
# Clarabel settings for the exponential-cone program: tight enough for occupancies to ~1e-8 (the
# tighter iterative refinement matters when a constraint is far from binding).
_TIGHT = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10, iterative_refinement_reltol=1e-14,
              iterative_refinement_abstol=1e-14, max_iter=500)


class ConstraintInfeasibleError(ValueError):
    """No policy satisfies ``Psi^T mu <= (1 - gamma) b``.

    Attributes:
        constraint_ids: names of the K constraints.
        b: ``[K]`` the thresholds, expected discounted cost units.
        min_costs: ``[K]`` the minimum achievable expected discounted cost of each constraint alone.
    """

    def __init__(self, message: str, constraint_ids=(), b=None, min_costs=None):
        super().__init__(message)
        self.constraint_ids = tuple(constraint_ids)
        self.b = b
        self.min_costs = min_costs


# ---------------------------------------------------------------------------------------------- results
@dataclass
class LPSolution:
    """Result of :func:`solve_lp`, the unregularised CMDP (eq. (2.1), ``beta = 0``).

    Attributes:
        mu: ``[S, A]`` optimal occupancy measure (sums to 1).
        pi: ``[S, A]`` the exact, possibly randomised, optimal policy ``mu(s, a) / sum_a mu(s, a)``.
        pi_det: ``[S, A]`` one-hot deterministic policy, ``argmax_a mu(s, a)``. Optimal when no
            reached state is randomised; otherwise its own value and costs are ``det_*``.
        value: ``r^T mu`` (occupancy units: ``(1 - gamma)`` times the expected discounted return).
        xi: ``[K]`` constraint duals (see the module docstring for units), ``>= 0``.
        expected_costs: ``[K]`` ``Psi^T mu / (1 - gamma)``, comparable to ``b``.
        randomised_states: states reached by ``mu`` where ``pi`` mixes actions that differ in effect
            (``P``, ``r`` or ``Psi``); at most ``K`` at an LP vertex.
        det_value: ``r^T mu^{pi_det}``.
        det_expected_costs: ``[K]`` expected discounted costs of ``pi_det``.
        det_feasible: whether ``pi_det`` satisfies every constraint (within 1e-9).
        status: the cvxpy status string.
        cost_tolerance: what the solve promises on ``expected_costs <= b``, expected-cost units: the
            residual :func:`_check_solution` accepts on the occupancy row ``Psi^T mu <= (1 - gamma) b``
            (``1e-7``, HiGHS's own primal feasibility tolerance), divided by ``1 - gamma``.
    """

    mu: torch.Tensor
    pi: torch.Tensor
    pi_det: torch.Tensor
    value: float
    xi: torch.Tensor
    expected_costs: torch.Tensor
    randomised_states: list[int]
    det_value: float
    det_expected_costs: torch.Tensor
    det_feasible: bool
    status: str
    cost_tolerance: float = _RESID_TOL


@dataclass
class EntropyCMDPSolution:
    """Result of :func:`solve_entropy_cmdp`, the entropy-regularised CMDP of eq. (2.1).

    Attributes:
        mu: ``[S, A]`` optimal occupancy measure.
        pi: ``[S, A]`` optimal policy ``mu / sigma``; on states with ``sigma <= 1e-9`` (unreached),
            the soft-optimal policy of the Lagrangian reward ``r - Psi xi`` (eq. (2.3)).
        value: the regularised objective ``r^T mu + beta H(pi)``.
        reward_value: ``r^T mu`` alone.
        xi: ``[K]`` constraint duals (module docstring for units).
        expected_costs: ``[K]`` ``Psi^T mu / (1 - gamma)``.
        status: the cvxpy status string (``"optimal"`` or ``"optimal_inaccurate"``, the latter only
            accepted when the flow residual is below 1e-7).
        cost_tolerance: what the solve promises on ``expected_costs <= b``, expected-cost units: the
            accepted occupancy-row residual ``1e-7`` divided by ``1 - gamma`` (as :class:`LPSolution`).
    """

    mu: torch.Tensor
    pi: torch.Tensor
    value: float
    reward_value: float
    xi: torch.Tensor
    expected_costs: torch.Tensor
    status: str
    cost_tolerance: float = _RESID_TOL


@dataclass
class ExpertSolution:
    """Result of :func:`dual_ascent_expert`.

    Attributes:
        pi: ``[S, A]`` soft-optimal policy for ``r - Psi xi`` (eq. (2.3), (2.5)).
        mu: ``[S, A]`` its occupancy measure.
        xi: ``[K]`` the duals (module docstring for units).
        Q: ``[S, A]`` soft-optimal Q of the Lagrangian reward ``r - Psi xi`` (eq. (2.6)).
        V: ``[S]`` its soft value (eq. (2.7)).
        value: the regularised objective ``r^T mu + beta H(pi)`` with the true reward.
        expected_costs: ``[K]`` ``Psi^T mu / (1 - gamma)``.
        iterations: dual updates made.
        converged: whether the KKT residual reached ``tol``.
        cost_tolerance: what the solve promises on ``expected_costs <= b``, expected-cost units: the KKT
            tolerance it stopped at, ``max(tol, 4 eps max(1, |Q| / beta))`` (occupancy units; the floor is
            the rounding of ``softmax(Q / beta)``), divided by ``1 - gamma``. It grows with ``|r| / beta``:
            an exit reward of 1e3 at ``beta = 1e-3`` gives about 1e-7.
        history: one dict per iterate: ``xi``, ``dual`` (``g(xi)``), ``kkt_residual``, ``objective``
            (the unregularised ``r^T mu``, the thesis's criterion), ``objective_change``,
            ``expected_costs``, ``step``.
    """

    pi: torch.Tensor
    mu: torch.Tensor
    xi: torch.Tensor
    Q: torch.Tensor
    V: torch.Tensor
    value: float
    expected_costs: torch.Tensor
    iterations: int
    converged: bool
    history: list[dict] = field(default_factory=list, repr=False)
    cost_tolerance: float = 0.0


# ---------------------------------------------------------------------------------------------- LP data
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


# ---------------------------------------------------------------------------------------------- policies
def _effective_randomised(cmdp: TabularCMDP, r: torch.Tensor, pi: torch.Tensor, pi_det: torch.Tensor,
                          reached: torch.Tensor) -> list[int]:
    """Reached states where the mixture ``pi`` differs in effect from the argmax action."""
    feats = torch.cat([cmdp.P, r.unsqueeze(-1), cmdp.Psi], dim=-1)  # [S, A, S + 1 + K]
    mix = torch.einsum("sa,saf->sf", pi, feats)
    det = torch.einsum("sa,saf->sf", pi_det, feats)
    differs = (mix - det).abs().amax(-1) > 1e-7
    return torch.nonzero(differs & reached).flatten().tolist()


def _ratio_policy(mu: torch.Tensor, fallback) -> tuple[torch.Tensor, torch.Tensor]:
    """``pi = mu / sigma`` on reached states (``sigma > 1e-9``), ``fallback()`` ``[S, A]`` elsewhere.

    ``fallback`` is only called when some state is unreached.
    """
    sigma = mu.sum(-1)
    reached = sigma > _SIGMA_TOL
    pi = mu / sigma.clamp_min(_SIGMA_TOL).unsqueeze(-1)
    if not reached.all():
        pi = torch.where(reached.unsqueeze(-1), pi, fallback())
    return pi / pi.sum(-1, keepdim=True), reached


# ---------------------------------------------------------------------------------------------- LP
def solve_lp(cmdp: TabularCMDP, reward=None, vertex: bool = True) -> LPSolution:
    """Solve the unregularised CMDP (eq. (2.1) with ``beta = 0``) as a linear program, the §3.4.1 sanity check.

    ``max_mu r^T mu`` subject to ``mu[S, A] >= 0``, the flow constraints
    ``sum_a mu(s', a) = (1 - gamma) nu0(s') + gamma sum_{s,a} P(s'|s, a) mu(s, a)`` and
    ``Psi^T mu <= (1 - gamma) b``; cvxpy with Clarabel gives the status, the value and the duals.

    Policies: constrained optima may need randomisation; an optimal LP *vertex* mixes actions in
    at most ``K`` states. Clarabel is an interior-point method and returns the centre of the
    optimal face, which mixes every tie, so with ``vertex=True`` (default) the same LP is re-solved
    by the HiGHS dual simplex (``scipy.optimize.linprog``), whose basic solution is a vertex, and
    ``mu`` / ``pi`` / ``pi_det`` come from it. ``pi`` is the exact optimal policy ``mu / sigma``;
    ``pi_det`` is its argmax: optimal when ``randomised_states`` is empty, and otherwise reported with
    its own value and costs (``det_value``, ``det_expected_costs``, ``det_feasible``). On states the
    solution never reaches (``sigma <= 1e-9``) both take the greedy action of the optimal Q of the
    Lagrangian reward ``r - Psi xi`` (eq. (2.3) with ``beta = 0``).

    Args:
        cmdp: the CMDP.
        reward: ``[S, A]`` reward to use instead of ``cmdp.r``.
        vertex: take ``mu`` from an optimal vertex (HiGHS) instead of Clarabel's interior solution.

    Returns:
        :class:`LPSolution`.

    Raises:
        ConstraintInfeasibleError: no policy meets the thresholds; the message names each constraint
            id, its threshold ``b`` and the minimum achievable expected cost, and the ``b`` to raise.

    Examples:
        >>> import numpy as np
        >>> P = np.zeros((3, 2, 3)); P[0, 0, 1] = P[0, 1, 2] = 1; P[1, :, 1] = P[2, :, 2] = 1
        >>> r = [[0, 0], [1, 1], [4, 4]]; Psi = np.zeros((3, 2)); Psi[2] = 2
        >>> m = TabularCMDP.from_arrays(P=P, nu0=[1, 0, 0], r=r, Psi=Psi, b=[5.4], gamma=0.9)
        >>> sol = solve_lp(m)
        >>> round(sol.pi[0, 1].item(), 6), round(sol.xi.item(), 6)   # p* = (1-g) b / (2 g), xi = (4-1)/2
        (0.3, 1.5)
    """
    r = _reward(cmdp, reward)
    S, A, K = cmdp.n_states, cmdp.n_actions, cmdp.n_constraints
    M, rhs = _flow(cmdp)
    x = cp.Variable(S * A, nonneg=True)
    cons = [M @ x == rhs]
    if K:
        cons.append(_psi(cmdp).T @ x <= cmdp.budget.numpy())
    # the optimum does not change when the objective is scaled: solve with |r| <= 1, so the interior-point
    # tolerances mean the same for an exit reward of 1 or of 1e6; the duals scale back
    scale = max(1.0, float(r.abs().max()))
    rs = r / scale
    prob = cp.Problem(cp.Maximize(rs.numpy().reshape(-1) @ x), cons)
    status = _solve(prob)
    xv = _check_solution(cmdp, status, x.value, "solve_lp")
    if vertex:
        xv = _vertex(cmdp, rs, float(prob.value), M, rhs)
    mu = torch.as_tensor(xv, dtype=_DT).reshape(S, A).clamp_min(0)
    xi = (scale * torch.as_tensor(np.atleast_1d(cons[1].dual_value), dtype=_DT).clamp_min(0) if K
          else torch.zeros(0, dtype=_DT))

    def greedy():  # unreached states: greedy on the hard-optimal Q of the Lagrangian reward
        r_xi = r - torch.einsum("sak,k->sa", cmdp.Psi, xi)
        Q = exact.soft_value_iteration(cmdp.P, r_xi, cmdp.gamma, beta=0.0).Q
        return torch.nn.functional.one_hot(Q.argmax(-1), A).to(_DT)

    pi, reached = _ratio_policy(mu, greedy)
    pi_det = torch.nn.functional.one_hot(pi.argmax(-1), A).to(_DT)

    mu_det = exact.occupancy(cmdp.P, cmdp.nu0, pi_det, cmdp.gamma)
    det_costs = exact.expected_costs(mu_det, cmdp.Psi, cmdp.gamma)
    return LPSolution(
        mu=mu, pi=pi, pi_det=pi_det, value=float((r * mu).sum()), xi=xi,
        expected_costs=exact.expected_costs(mu, cmdp.Psi, cmdp.gamma),
        randomised_states=_effective_randomised(cmdp, r, pi, pi_det, reached),
        det_value=float((r * mu_det).sum()), det_expected_costs=det_costs,
        det_feasible=bool((det_costs <= cmdp.b + 1e-9).all()), status=status,
        cost_tolerance=_RESID_TOL / (1 - cmdp.gamma))


def _vertex(cmdp: TabularCMDP, r: torch.Tensor, value: float, M, rhs) -> np.ndarray:
    """An optimal vertex of the LP by the HiGHS dual simplex; checked against Clarabel's value."""
    from scipy.optimize import linprog

    K = cmdp.n_constraints
    res = linprog(-r.numpy().reshape(-1), A_eq=M, b_eq=rhs, bounds=(0, None), method="highs-ds",
                  A_ub=_psi(cmdp).T if K else None, b_ub=cmdp.budget.numpy() if K else None)
    if res.status != 0 or abs(-res.fun - value) > 1e-7 * (1 + abs(value)):
        raise RuntimeError(f"solve_lp: the HiGHS vertex solve disagrees with Clarabel (status {res.status}, "
                           f"value {-res.fun if res.x is not None else float('nan'):.10g} vs {value:.10g}); "
                           f"pass vertex=False")
    return _check_solution(cmdp, cp.OPTIMAL, res.x, "solve_lp (vertex)")


# ---------------------------------------------------------------------------------------------- convex program
def solve_entropy_cmdp(cmdp: TabularCMDP, beta: float, reward=None) -> EntropyCMDPSolution:
    """Solve the entropy-regularised CMDP of eq. (2.1) exactly as a convex program in ``mu``.

    ``max_mu r^T mu - beta sum_{s,a} mu(s, a) log(mu(s, a) / sigma(s))``, ``sigma(s) = sum_a mu(s, a)``,
    i.e. ``r^T mu + beta H(mu)`` with the conditional entropy ``H = E_mu[-log pi]`` (written with
    ``cp.rel_entr``, an exponential cone), subject to the flow constraints and
    ``Psi^T mu <= (1 - gamma) b``. Clarabel with gap and feasibility tolerances 1e-10, which gives
    occupancies to about 1e-9 on the 6x6 world. Entropy is paid in every state, absorbing exits
    included, exactly as in :mod:`cirl_rl.model.exact`, so with non-binding constraints the solution is
    the soft-optimal policy of :func:`cirl_rl.model.exact.soft_value_iteration`.

    Args:
        cmdp: the CMDP.
        beta: temperature, ``> 0``.
        reward: ``[S, A]`` reward to use instead of ``cmdp.r``.

    Returns:
        :class:`EntropyCMDPSolution`; ``pi`` on unreached states (``sigma <= 1e-9``) is the
        soft-optimal policy of ``r - Psi xi`` (eq. (2.3)).

    Raises:
        ValueError: ``beta <= 0`` (use :func:`solve_lp` for ``beta = 0``).
        ConstraintInfeasibleError: as :func:`solve_lp`.
    """
    if not beta > 0:
        raise ValueError(f"argument 'beta': solve_entropy_cmdp needs beta > 0, got {beta}; use solve_lp for beta = 0")
    r = _reward(cmdp, reward)
    S, A, K = cmdp.n_states, cmdp.n_actions, cmdp.n_constraints
    M, rhs = _flow(cmdp)
    B = sp.kron(sp.eye(S), np.ones((A, A))).tocsr()  # (B mu_flat)[s, a] = sigma(s)
    x = cp.Variable(S * A, nonneg=True)
    cons = [M @ x == rhs]
    if K:
        cons.append(_psi(cmdp).T @ x <= cmdp.budget.numpy())
    obj = r.numpy().reshape(-1) @ x - beta * cp.sum(cp.rel_entr(x, B @ x))
    prob = cp.Problem(cp.Maximize(obj), cons)
    status = _solve(prob, **_TIGHT)
    xv = _check_solution(cmdp, status, x.value, "solve_entropy_cmdp")
    mu = torch.as_tensor(xv, dtype=_DT).reshape(S, A).clamp_min(0)
    xi = torch.as_tensor(np.atleast_1d(cons[1].dual_value), dtype=_DT).clamp_min(0) if K else torch.zeros(0, dtype=_DT)

    r_xi = r - torch.einsum("sak,k->sa", cmdp.Psi, xi)
    pi, _ = _ratio_policy(mu, lambda: exact.soft_value_iteration(cmdp.P, r_xi, cmdp.gamma, beta).pi)
    return EntropyCMDPSolution(
        mu=mu, pi=pi, value=float(exact.regularised_return(mu, r, pi, beta)), reward_value=float((r * mu).sum()),
        xi=xi, expected_costs=exact.expected_costs(mu, cmdp.Psi, cmdp.gamma), status=status,
        cost_tolerance=_RESID_TOL / (1 - cmdp.gamma))


# ---------------------------------------------------------------------------------------------- dual ascent
@dataclass
class _Lagrangian:
    xi: torch.Tensor
    sol: exact.SoftSolution
    mu: torch.Tensor
    sigma: torch.Tensor
    costs: torch.Tensor  # [K] Psi^T mu, occupancy units
    g: float             # dual function g(xi)
    grad: torch.Tensor   # [K] gradient of g: (1 - gamma) b - Psi^T mu


def _lagrangian(cmdp: TabularCMDP, r: torch.Tensor, beta: float, xi: torch.Tensor,
                warm: _Lagrangian | None = None) -> _Lagrangian:
    """Exact soft solve of ``r - Psi xi`` (eq. (2.3)) and the dual function ``g(xi) = max_pi L(pi, xi)``.

    ``warm``: the solve at nearby duals; its policy starts soft policy iteration (fewer Newton steps)."""
    sol = exact.soft_policy_iteration(cmdp.P, r - torch.einsum("sak,k->sa", cmdp.Psi, xi), cmdp.gamma, beta,
                                      pi0=None if warm is None else warm.sol.pi)
    sigma = exact.state_occupancy(cmdp.P, cmdp.nu0, sol.pi, cmdp.gamma)
    mu = sigma.unsqueeze(-1) * sol.pi
    costs = exact.constraint_values(mu, cmdp.Psi)
    budget = cmdp.budget
    g = (1 - cmdp.gamma) * float(cmdp.nu0 @ sol.V) + float(xi @ budget)
    return _Lagrangian(xi=xi, sol=sol, mu=mu, sigma=sigma, costs=costs, g=g, grad=budget - costs)


def _dual_hessian(cmdp: TabularCMDP, beta: float, lag: _Lagrangian) -> torch.Tensor:
    """Hessian ``[K, K]`` of the dual function, ``H[k, l] = d(Psi_l^T mu) / d(reward along +Psi_k)``.

    Exact directional derivatives of the soft-optimal occupancy: with ``pi = softmax(Q / beta)``,
    ``dV = (I - gamma P_pi)^{-1} <pi, dr>`` (envelope theorem), ``dQ = dr + gamma P dV``,
    ``dpi = pi (dQ - <pi, dQ>) / beta``, ``dsigma = gamma (I - gamma P_pi^T)^{-1} dP_pi^T sigma`` and
    ``dmu = dsigma pi + sigma dpi``.
    """
    P, gamma, pi, sigma = cmdp.P, cmdp.gamma, lag.sol.pi, lag.sigma
    S = cmdp.n_states
    I = torch.eye(S, dtype=_DT)
    Ppi = exact.policy_transition(P, pi)
    dr = cmdp.Psi.permute(2, 0, 1)                                               # [K, S, A]
    dV = torch.linalg.solve(I - gamma * Ppi, (pi * dr).sum(-1).T).T             # [K, S]
    dQ = dr + gamma * torch.einsum("sat,kt->ksa", P, dV)
    dpi = pi * (dQ - (pi * dQ).sum(-1, keepdim=True)) / beta
    flow = torch.einsum("ksa,sat,s->kt", dpi, P, sigma)                          # dP_pi^T sigma
    dsigma = gamma * torch.linalg.solve(I - gamma * Ppi.T, flow.T).T            # [K, S]
    dmu = dsigma.unsqueeze(-1) * pi + sigma.unsqueeze(-1) * dpi
    H = torch.einsum("ksa,sal->kl", dmu, cmdp.Psi)
    return (H + H.T) / 2


def _kkt_residual(xi: torch.Tensor, grad: torch.Tensor) -> float:
    """``||xi - max(0, xi - grad)||_inf``: zero iff ``xi >= 0``, ``grad >= 0``, ``xi * grad = 0``."""
    return float((xi - (xi - grad).clamp_min(0)).abs().max()) if xi.numel() else 0.0


def dual_ascent_expert(cmdp: TabularCMDP, beta: float, reward=None, method: str = "newton",
                       eta_xi: float | None = None, tol: float = 1e-10, max_iter: int | None = None,
                       check: bool = True) -> ExpertSolution:
    """The thesis's model-based constrained expert (§4.1.2): dual ascent on ``xi`` over exact soft solves.

    Each iteration solves the unconstrained soft MDP of eq. (2.3) for ``r_xi = r - Psi xi`` exactly
    (:func:`cirl_rl.model.exact.soft_policy_iteration`, eq. (2.5)-(2.7)), takes its occupancy ``mu_xi``
    and updates the duals. The dual function ``g(xi) = max_pi [r^T mu + beta H + xi^T ((1 - gamma) b
    - Psi^T mu)] = (1 - gamma) nu0^T V_xi + (1 - gamma) b^T xi`` is convex and smooth for ``beta > 0``,
    with gradient ``(1 - gamma) b - Psi^T mu_xi``, and is minimised over ``xi >= 0`` ("dual ascent"
    on ``-g``). Two update rules:

    * ``method="gradient"``: the thesis's rule (eq. (2.11)),
      ``xi <- max(0, xi + eta_xi (Psi^T mu_xi - (1 - gamma) b))``, safeguarded: a step that fails the
      sufficient-decrease test ``g(xi+) <= g(xi) + grad^T (xi+ - xi) + ||xi+ - xi||^2 / (2 eta_xi)`` is
      retried with ``eta_xi / 2`` (and the halved step is kept). With ``eta_xi=None`` the first step is
      ``1 / lambda_max`` of the dual Hessian at ``xi = 0`` (``1`` if that is ~0). Linear convergence:
      157 soft solves on the 6x6 world, thousands on the lab maze.
    * ``method="newton"`` (default): projected Newton on ``g`` with the exact dual Hessian (the
      derivative of the soft-optimal occupancy, two linear solves per constraint), an active set
      for constraints at ``xi_k = 0`` and an Armijo backtracking line search on ``g``. Converges
      quadratically: 7 iterations, 8 soft solves, on the 6x6 world and on the lab maze (more
      line-search solves when the dual is nearly flat at ``xi = 0``, i.e. a saturated policy).

    Stopping: the KKT residual ``||xi - max(0, xi - grad g)||_inf <= max(tol, 4 eps |Q| / beta)`` (the
    floor is the rounding of the soft-optimal occupancy; occupancy units: constraint
    violation, and slack of the constraints with ``xi_k > 0``). The thesis stopped when the change of
    the unregularised objective ``r^T mu`` fell below 1e-5; that criterion is recorded in
    ``history`` (``objective_change``) but is too loose for occupancies accurate to 1e-5.

    Args:
        cmdp: the CMDP. beta: temperature ``> 0``. reward: ``[S, A]`` instead of ``cmdp.r``.
        method: ``"newton"`` or ``"gradient"``.
        eta_xi: step of the gradient rule (ignored by Newton).
        tol: KKT residual tolerance.
        max_iter: dual updates allowed (default 100 for Newton, 100_000 for gradient).
        check: run the LP feasibility check (§3.4.1) first.

    Returns:
        :class:`ExpertSolution`.

    Raises:
        ConstraintInfeasibleError: from the LP check, naming the constraints and the thresholds.
        RuntimeError: no convergence within ``max_iter`` (the message gives the residual reached).
    """
    if not beta > 0:
        raise ValueError(f"argument 'beta': dual_ascent_expert needs beta > 0, got {beta}")
    if method not in ("newton", "gradient"):
        raise ValueError(f"argument 'method': unknown {method!r}; valid: 'newton', 'gradient'")
    r = _reward(cmdp, reward)
    if check:
        check_feasible(cmdp)
    if max_iter is None:
        max_iter = 100 if method == "newton" else 100_000
    K = cmdp.n_constraints
    lag = _lagrangian(cmdp, r, beta, torch.zeros(K, dtype=_DT))
    if method == "gradient" and eta_xi is None and K:
        lam = float(torch.linalg.eigvalsh(_dual_hessian(cmdp, beta, lag)).max())
        eta_xi = 1.0 / lam if lam > 1e-8 else 1.0

    history: list[dict] = []
    prev_obj, step, converged, it, stop_tol = math.nan, 0.0, False, 0, tol
    for it in range(max_iter + 1):
        res = _kkt_residual(lag.xi, lag.grad)
        # the occupancy is only known to the rounding of softmax(Q / beta): eps |Q| / beta
        floor = 4 * torch.finfo(_DT).eps * max(1.0, float(lag.sol.Q.abs().max()) / beta)
        stop_tol = max(tol, floor)
        obj = float((r * lag.mu).sum())
        history.append({"iteration": it, "xi": lag.xi.tolist(), "dual": lag.g, "kkt_residual": res,
                        "objective": obj, "objective_change": abs(obj - prev_obj),
                        "expected_costs": (lag.costs / (1 - cmdp.gamma)).tolist(), "step": step})
        prev_obj = obj
        if res <= stop_tol:
            converged = True
            break
        if it == max_iter:
            break
        if method == "gradient":
            new, eta_xi = _gradient_step(cmdp, r, beta, lag, eta_xi)
        else:
            new = _newton_step(cmdp, r, beta, lag)
        step = float((new.xi - lag.xi).abs().max())
        lag = new
    if not converged:
        raise RuntimeError(f"dual_ascent_expert ({method}): KKT residual {res:.3e} > tol={tol:g} after {it} "
                           f"iterations (xi={lag.xi.tolist()}); raise max_iter, or use method='newton'")
    sol = lag.sol
    return ExpertSolution(pi=sol.pi, mu=lag.mu, xi=lag.xi, Q=sol.Q, V=sol.V,
                          value=float(exact.regularised_return(lag.mu, r, sol.pi, beta)),
                          expected_costs=lag.costs / (1 - cmdp.gamma), iterations=it, converged=converged,
                          history=history, cost_tolerance=stop_tol / (1 - cmdp.gamma))


def _gradient_step(cmdp: TabularCMDP, r: torch.Tensor, beta: float, lag: _Lagrangian,
                   eta: float) -> tuple[_Lagrangian, float]:
    """The thesis's projected step ``xi <- max(0, xi - eta grad g)``, halving ``eta`` until ``g`` decreases enough."""
    slack = 1e-13 * (1 + abs(lag.g))
    for _ in range(60):
        new = _lagrangian(cmdp, r, beta, (lag.xi - eta * lag.grad).clamp_min(0), warm=lag)
        dx = new.xi - lag.xi
        if new.g <= lag.g + float(lag.grad @ dx) + float(dx @ dx) / (2 * eta) + slack:
            break
        eta /= 2
    return new, eta


def _newton_step(cmdp: TabularCMDP, r: torch.Tensor, beta: float, lag: _Lagrangian) -> _Lagrangian:
    """One projected Newton step on ``g`` with an active set and Armijo backtracking."""
    xi, grad = lag.xi, lag.grad
    free = ~((xi <= 0) & (grad > 0))           # constraints at xi = 0 with slack stay there
    H = _dual_hessian(cmdp, beta, lag)
    d = torch.zeros_like(xi)
    if free.any():
        Hf = H[free][:, free]
        Hf = Hf + 1e-12 * (1 + Hf.diagonal().abs().max()) * torch.eye(int(free.sum()), dtype=_DT)
        d[free] = -torch.linalg.solve(Hf, grad[free])
    if not float(grad @ d) < 0:                # not a descent direction (numerically flat): gradient
        d = -grad / max(float(H.diagonal().max()), 1e-12)
    slack = 1e-13 * (1 + abs(lag.g))           # g is only known to rounding
    t = 1.0
    for _ in range(60):
        new = _lagrangian(cmdp, r, beta, (xi + t * d).clamp_min(0), warm=lag)
        if new.g <= lag.g + 1e-4 * float(grad @ (new.xi - xi)) + slack:
            return new
        t /= 2
    return new
