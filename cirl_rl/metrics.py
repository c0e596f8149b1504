"""Scores of a learned reward and policy, as in the thesis's Table 4.2 (§4.1.4). Batched over ``[*]``.

All occupancies are normalised (eq. (2.2)); constraint values are in occupancy units,
``Psi^T mu`` against the budget ``(1 - gamma) b``.
"""

from __future__ import annotations

import torch

from .exact import as64, constraint_values, occupancy, soft_policy_iteration

__all__ = ["best_response_l1", "constraint_violation", "occupancy_l1", "reward_distance", "reward_gap",
           "state_reward"]


def reward_gap(mu_pi, mu_E, r_E) -> torch.Tensor:
    """``E_{mu^pi}[r_E] - E_{mu_E}[r_E] = r_E^T (mu^pi - mu_E)``, ``[*]``.

    Args:
        mu_pi: ``[*, S, A]`` occupancy of the learned policy. mu_E: ``[S, A]`` or ``[*, S, A]`` expert's.
        r_E: ``[S, A]`` the expert's (true) reward.
    """
    return ((as64(mu_pi) - as64(mu_E)) * as64(r_E)).sum((-1, -2))


def occupancy_l1(mu_pi, mu_E) -> torch.Tensor:
    """``||mu^pi - mu_E||_1`` over all state-action pairs, ``[*]``."""
    return (as64(mu_pi) - as64(mu_E)).abs().sum((-1, -2))


def state_reward(r) -> torch.Tensor:
    """A state reward ``[*, S]`` from ``[*, S, A]`` by averaging over actions (exact for state-only rewards)."""
    return as64(r).mean(-1)


def reward_distance(r, r_E) -> torch.Tensor:
    """Reward distance up to a constant: ``min_k ||r - (r_E + k 1)||_2``, ``[*]``.

    The minimiser is ``k = mean(r - r_E)``, so this is the norm of the centred difference. Pass
    ``[*, S]`` state vectors (for state-only reward features, as the thesis's Figs. 4.3 and 4.6
    show rewards) or ``[*, S, A]`` state-action vectors; the trailing dims are flattened.
    """
    r, r_E = as64(r), as64(r_E)
    nd = r_E.ndim
    d = (r - r_E).flatten(-nd)
    return (d - d.mean(-1, keepdim=True)).norm(dim=-1)


def constraint_violation(mu_pi, Psi, b, gamma: float) -> torch.Tensor:
    """``max_k (Psi_k^T mu^pi - (1 - gamma) b_k)_+``, ``[*]`` (0 when there are no constraints)."""
    c = constraint_values(mu_pi, Psi) - (1 - gamma) * as64(b)
    if c.shape[-1] == 0:
        return torch.zeros(c.shape[:-1], dtype=torch.float64)
    return c.clamp_min(0).max(-1).values


def best_response_l1(P, nu0, r, mu_E, gamma: float, beta: float) -> torch.Tensor:
    """``||mu(pi*_r) - mu_E||_1``, ``[*]``: how far the soft-optimal policy of the learned Lagrangian
    reward ``r = Phi w - Psi xi`` (eq. (2.3); ``pi*`` by eq. (2.5)-(2.7)) is from the expert.

    This is the IRL criterion itself: 0 iff the expert is soft-optimal for what was learned. The
    learned *policy* can match ``mu_E`` while this stays large, when the policy is not the best
    response to the learned reward (a stale critic, ``docs/equations.md``).

    Args:
        P: ``[S, A, S']``. nu0: ``[S]``. r: ``[*, S, A]`` the learned shaped reward.
        mu_E: ``[S, A]`` or ``[*, S, A]``. gamma, beta: discount and the learner's temperature.
    """
    pi = soft_policy_iteration(P, r, gamma, beta).pi
    return occupancy_l1(occupancy(P, nu0, pi, gamma), mu_E)
