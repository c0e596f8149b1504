"""Exact (model-based) tabular computations, float64, batched over leading run dimensions.

Every function takes the transition law ``P[S, A, S']`` unbatched and rewards / policies with
any leading batch shape ``[*, S, A]``. These are the quantities that score every algorithm.

Soft quantities follow the max-entropy convention of §2.1.2 and eq. (2.12)-(2.13) with the
entropy term kept, as in the thesis's ``soft.pi_values``:

* ``V^pi(s) = sum_a pi(a|s) [Q^pi(s, a) - beta log pi(a|s)]``
* ``Q^pi(s, a) = r(s, a) + gamma sum_s' P(s'|s, a) V^pi(s')``
* optimal: ``V*(s) = beta log sum_a exp(Q*(s, a) / beta)`` (eq. (2.7)), ``pi* = softmax(Q*/beta)`` (eq. (2.5)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = [
    "PolicySystem",
    "SoftSolution",
    "as64",
    "constraint_values",
    "expected_costs",
    "occupancy",
    "policy_entropy",
    "policy_transition",
    "regularised_return",
    "soft_bellman_q",
    "soft_policy_evaluation",
    "soft_policy_iteration",
    "soft_value",
    "soft_value_iteration",
    "softmax_policy",
    "state_occupancy",
]

_DT = torch.float64


def as64(x) -> torch.Tensor:
    return x.to(_DT) if isinstance(x, torch.Tensor) else torch.as_tensor(x, dtype=_DT)


@dataclass
class SoftSolution:
    """Result of a soft Bellman solve: ``Q[*, S, A]``, ``V[*, S]``, ``pi[*, S, A]``, iterations used."""

    Q: torch.Tensor
    V: torch.Tensor
    pi: torch.Tensor
    iterations: int


def policy_transition(P: torch.Tensor, pi: torch.Tensor) -> torch.Tensor:
    """``P_pi[*, S, S'] = sum_a pi(a|s) P(s'|s, a)``."""
    return torch.einsum("...sa,sat->...st", as64(pi), as64(P))


def policy_entropy(pi: torch.Tensor) -> torch.Tensor:
    """Per-state entropy ``H_s = -sum_a pi(a|s) log pi(a|s)``, ``[*, S]`` (0 log 0 = 0)."""
    pi = as64(pi)
    return -torch.special.xlogy(pi, pi).sum(-1)


def soft_value(Q: torch.Tensor, beta: float) -> torch.Tensor:
    """``V(s) = beta logsumexp(Q(s, .) / beta)`` (eq. (2.7)); ``max_a Q`` when ``beta == 0``."""
    if beta == 0:
        return Q.max(-1).values
    return beta * torch.logsumexp(Q / beta, dim=-1)


def softmax_policy(Q: torch.Tensor, beta: float) -> torch.Tensor:
    """``pi(a|s) ∝ exp(Q(s, a) / beta)`` (eq. (2.5)); a uniform-over-argmax greedy policy if ``beta == 0``."""
    if beta == 0:
        best = Q >= Q.max(-1, keepdim=True).values - 1e-12
        return best.to(Q.dtype) / best.sum(-1, keepdim=True)
    return torch.softmax(Q / beta, dim=-1)


def soft_bellman_q(P: torch.Tensor, r: torch.Tensor, V: torch.Tensor, gamma: float) -> torch.Tensor:
    """``Q(s, a) = r(s, a) + gamma sum_s' P(s'|s, a) V(s')`` (eq. (2.6) / (2.12))."""
    return as64(r) + gamma * torch.einsum("sat,...t->...sa", as64(P), as64(V))


def soft_value_iteration(P, r, gamma: float, beta: float, tol: float = 1e-12,
                         max_iter: int = 100_000) -> SoftSolution:
    """Soft value iteration to the soft Bellman optimality fixed point (eq. (2.5)-(2.7)).

    Stops when the sup-norm error bound ``gamma / (1 - gamma) * ||V_k+1 - V_k||_inf`` falls below
    ``tol * max(1, ||V||_inf)`` (relative to the value scale, floored at the rounding error) for every run.

    Args:
        P: ``[S, A, S']``. r: ``[*, S, A]``. gamma: discount. beta: temperature (0: hard max).
    """
    P, r = as64(P), as64(r)
    V = torch.zeros(r.shape[:-1], dtype=_DT)
    floor = 64 * torch.finfo(_DT).eps / (1 - gamma)  # rounding floor of the fixed point
    for k in range(1, max_iter + 1):
        Q = soft_bellman_q(P, r, V, gamma)
        V_new = soft_value(Q, beta)
        err = (V_new - V).abs().max().item() * gamma / (1 - gamma)
        V = V_new
        if err <= max(tol, floor) * max(1.0, V.abs().max().item()):
            break
    else:
        raise RuntimeError(f"soft_value_iteration: no convergence to tol={tol} (relative) in {max_iter} iterations "
                           f"at gamma={gamma:g}; raise max_iter or use soft_policy_iteration")
    Q = soft_bellman_q(P, r, V, gamma)
    return SoftSolution(Q=Q, V=soft_value(Q, beta), pi=softmax_policy(Q, beta), iterations=k)


def soft_policy_evaluation(P, r, pi, gamma: float, beta: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact soft policy evaluation by one linear solve (eq. (2.12)-(2.13) at their fixed point).

    ``V = (I - gamma P_pi)^{-1} (r_pi + beta H)``, ``Q = r + gamma P V``.

    Returns:
        ``(Q[*, S, A], V[*, S])``.
    """
    P, r, pi = as64(P), as64(r), as64(pi)
    S = P.shape[0]
    batch = torch.broadcast_shapes(r.shape[:-2], pi.shape[:-2])
    r = r.expand(*batch, *r.shape[-2:])
    pi = pi.expand(*batch, *pi.shape[-2:])
    rhs = (pi * r).sum(-1) + beta * policy_entropy(pi)
    A = torch.eye(S, dtype=_DT) - gamma * policy_transition(P, pi)
    V = torch.linalg.solve(A, rhs.unsqueeze(-1)).squeeze(-1)
    return soft_bellman_q(P, r, V, gamma), V


def soft_policy_iteration(P, r, gamma: float, beta: float, tol: float = 1e-12,
                          max_iter: int = 1_000, pi0: torch.Tensor | None = None) -> SoftSolution:
    """Soft policy iteration: exact evaluation, then ``pi <- softmax(Q / beta)``, to a tolerance.

    This is NPG (eq. (2.10)) with step ``eta = (1 - gamma) / beta`` (footnote 2 of §2.3), i.e. Newton's
    method on the soft Bellman equation: quadratic convergence near the fixed point, for every ``beta > 0``.

    Stopping is relative to the value scale, so that it holds across temperatures (``|Q|`` grows like
    ``beta log A / (1 - gamma)``): ``||Q_k+1 - Q_k||_inf <= max(tol, eps_floor) * max(1, ||Q||_inf)``,
    where ``eps_floor = 64 eps / (1 - gamma)`` is the rounding floor of the linear solve (its condition
    number is at most ``(1 + gamma) / (1 - gamma)``). Requires ``beta > 0``.

    Args:
        pi0: ``[*, S, A]`` policy to start from (a warm start, e.g. the solution for nearby duals);
            default uniform.
    """
    if not beta > 0:
        raise ValueError("soft_policy_iteration needs beta > 0; use soft_value_iteration(beta=0) for the hard max")
    P, r = as64(P), as64(r)
    pi = torch.full_like(r, 1.0 / r.shape[-1]) if pi0 is None else as64(pi0).expand_as(r).clone()
    rel = max(float(tol), 64 * torch.finfo(_DT).eps / (1 - gamma))
    Q_old, change = None, math.inf
    for k in range(1, max_iter + 1):
        Q, V = soft_policy_evaluation(P, r, pi, gamma, beta)
        pi = softmax_policy(Q, beta)
        if Q_old is not None:
            change = (Q - Q_old).abs().max().item()
            if change <= rel * max(1.0, Q.abs().max().item()):
                break
        Q_old = Q
    else:
        raise RuntimeError(f"soft_policy_iteration: no convergence in {max_iter} iterations at beta={beta:g} "
                           f"(last change of Q {change:.3g}, |Q| up to {Q.abs().max().item():.3g}); raise max_iter, "
                           f"or use soft_value_iteration")
    Q, V = soft_policy_evaluation(P, r, pi, gamma, beta)
    return SoftSolution(Q=Q, V=V, pi=pi, iterations=k)


def state_occupancy(P, nu0, pi, gamma: float) -> torch.Tensor:
    """Normalised state occupancy ``sigma[*, S] = (1 - gamma) (I - gamma P_pi^T)^{-1} nu0`` (eq. (2.2))."""
    P, nu0, pi = as64(P), as64(nu0), as64(pi)
    S = P.shape[0]
    A = torch.eye(S, dtype=_DT) - gamma * policy_transition(P, pi).transpose(-1, -2)
    rhs = (1 - gamma) * nu0.expand(*A.shape[:-2], S)
    return torch.linalg.solve(A, rhs.unsqueeze(-1)).squeeze(-1)


def occupancy(P, nu0, pi, gamma: float) -> torch.Tensor:
    """Normalised state-action occupancy ``mu[*, S, A] = sigma(s) pi(a|s)`` (eq. (2.2)); sums to 1."""
    pi = as64(pi)
    return state_occupancy(P, nu0, pi, gamma).unsqueeze(-1) * pi


def constraint_values(mu, Psi) -> torch.Tensor:
    """``Psi^T mu``, ``[*, K]``, in occupancy units: feasible iff ``<= (1 - gamma) b``."""
    return torch.einsum("...sa,sak->...k", as64(mu), as64(Psi))


def expected_costs(mu, Psi, gamma: float) -> torch.Tensor:
    """Expected discounted cumulative costs ``E[sum_t gamma^t psi_k] = Psi^T mu / (1 - gamma)``, ``[*, K]``.

    Directly comparable to the thresholds ``b``.
    """
    return constraint_values(mu, Psi) / (1 - gamma)


def regularised_return(mu, r, pi, beta: float) -> torch.Tensor:
    """The objective of eq. (2.1): ``r^T mu + beta H(pi)``, ``H = E_mu[-log pi]``, ``[*]``."""
    mu, r, pi = as64(mu), as64(r), as64(pi)
    H = -(mu * torch.where(pi > 0, torch.log(pi.clamp_min(1e-300)), torch.zeros_like(pi))).sum((-1, -2))
    return (mu * r).sum((-1, -2)) + beta * H


class PolicySystem:
    """One LU factorisation of ``I - gamma P_pi`` serving both exact evaluation and occupancy.

    Soft evaluation solves ``(I - gamma P_pi) V = r_pi + beta H`` (eq. (2.12)-(2.13)); the
    occupancy solves the transposed system ``(I - gamma P_pi)^T sigma = (1 - gamma) nu0``
    (eq. (2.2)). GDA-CIRL needs both for the same policy (the occupancy of ``pi_{t+1}`` for the
    dual step, then ``Q^{pi_{t+1}}`` at the next iteration), so the trainer factors once.

    Args:
        P: ``[S, A, S']``. pi: ``[*, S, A]``. gamma: discount. All in ``pi``'s dtype.
    """

    def __init__(self, P: torch.Tensor, pi: torch.Tensor, gamma: float):
        self.P, self.pi, self.gamma = P, pi, gamma
        S = P.shape[0]
        # P_pi[r, s, :] = pi[r, s, :] @ P[s]: one batched matmul over states
        lead = pi.shape[:-2]
        pi_s = pi.reshape(-1, S, P.shape[1]).transpose(0, 1)          # [S, B, A]
        P_pi = torch.bmm(pi_s, P).transpose(0, 1).reshape(*lead, S, S)  # [*, S, S']
        M = torch.eye(S, dtype=pi.dtype) - gamma * P_pi
        self.LU, self.piv, _ = torch.linalg.lu_factor_ex(M)
        self._P_flat = P.reshape(-1, S)                                # [S*A, S']

    def soft_q(self, r: torch.Tensor, beta: float) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Q[*, S, A], V[*, S])`` of ``pi`` for reward ``r[*, S, A]`` (same as :func:`soft_policy_evaluation`)."""
        pi = self.pi
        rhs = (pi * r).sum(-1) - beta * torch.special.xlogy(pi, pi).sum(-1)
        V = torch.linalg.lu_solve(self.LU, self.piv, rhs.unsqueeze(-1)).squeeze(-1)
        PV = torch.matmul(V.unsqueeze(-2), self._P_flat.transpose(0, 1)).squeeze(-2)  # [*, S*A]
        return r + self.gamma * PV.view(r.shape), V

    def occupancy(self, nu0: torch.Tensor) -> torch.Tensor:
        """``mu[*, S, A]`` of ``pi`` (same as :func:`occupancy`)."""
        rhs = ((1 - self.gamma) * nu0).expand(*self.LU.shape[:-1]).unsqueeze(-1)
        sigma = torch.linalg.lu_solve(self.LU, self.piv, rhs, adjoint=True).squeeze(-1)
        return sigma.unsqueeze(-1) * self.pi
