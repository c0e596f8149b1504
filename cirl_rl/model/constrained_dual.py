"""The thesis's model-based constrained expert (§4.1.2): :func:`dual_ascent_expert`, dual ascent on the
multipliers ``xi`` of eq. (2.1) over exact soft solves of the Lagrangian reward ``r - Psi xi`` (eq. (2.3),
(2.5)-(2.7)); the gradient rule of eq. (2.11) and projected Newton with the exact dual Hessian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from . import exact
from .cmdp import TabularCMDP
from .constrained_feasibility import _DT, _reward, check_feasible
from .constrained_results import ExpertSolution

__all__ = ["dual_ascent_expert"]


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
    lag, it, stop_tol, history = _ascend(cmdp, r, beta, lag, method, eta_xi, tol, max_iter)
    sol = lag.sol
    return ExpertSolution(pi=sol.pi, mu=lag.mu, xi=lag.xi, Q=sol.Q, V=sol.V,
                          value=float(exact.regularised_return(lag.mu, r, sol.pi, beta)),
                          expected_costs=lag.costs / (1 - cmdp.gamma), iterations=it, converged=True,
                          history=history, cost_tolerance=stop_tol / (1 - cmdp.gamma))


def _ascend(cmdp: TabularCMDP, r: torch.Tensor, beta: float, lag: _Lagrangian, method: str,
            eta_xi: float | None, tol: float, max_iter: int) -> tuple[_Lagrangian, int, float, list[dict]]:
    """The dual updates of :func:`dual_ascent_expert` from ``lag`` until the KKT residual is at most
    ``max(tol, 4 eps |Q| / beta)``: ``(last solve, iterations, the tolerance met, history)``; a RuntimeError
    after ``max_iter`` updates (so the returned solve has always converged)."""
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
    return lag, it, stop_tol, history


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
