"""The exact solvers of the CMDP (eq. (2.1)) as optimisation programs: :func:`solve_lp`, the unregularised
LP (``beta = 0``, the §3.4.1 sanity check; an optimal vertex by HiGHS), and :func:`solve_entropy_cmdp`, the
entropy-regularised convex program in ``mu`` (Clarabel, an exponential cone); and the policy
``mu / sigma`` of an occupancy, with the Lagrangian reward's (eq. (2.3)) policy on unreached states.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch

from . import exact
from .cmdp import TabularCMDP
from .constrained_feasibility import _DT, _TIGHT, _check_solution, _flow, _psi, _reward, _solve, cp
from .constrained_results import _RESID_TOL, EntropyCMDPSolution, LPSolution

__all__ = ["solve_entropy_cmdp", "solve_lp"]

_SIGMA_TOL = 1e-9  # states with sigma(s) <= this are treated as unreached by the solution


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
