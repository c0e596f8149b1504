"""The reward of a learned soft Q: :func:`recovered_reward`, the inverse soft Bellman map of eq. (2.23) that turns
the ``Q_r`` of :class:`~cirl_rl.tabular.objectives.iq_learn.IQLearnLoss` back into a reward.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from ...model.modules import soft_state_value

__all__ = ["recovered_reward"]


def recovered_reward(Q_r: torch.Tensor, log_pi: torch.Tensor, beta: float, gamma: float, *,
                     P: torch.Tensor | None = None, transitions: TensorDictBase | None = None,
                     terminal: torch.Tensor | None = None) -> torch.Tensor:
    """The reward of a learned ``Q_r`` under ``pi``, ``r = Q_r - gamma E_{s'~P(.|s,a)} V_r^pi(s')`` (eq. (2.23)).

    ``V_r^pi(s) = sum_a pi(a|s) (Q_r(s, a) - beta log pi(a|s))`` (eq. (2.26)). Exits are absorbing
    (``absorbing="self_loop"`` of :class:`IQLearnLoss`): ``r(exit, a) = Q_r(exit, a) - gamma V_r^pi(exit)``
    and a transition into an exit bootstraps from ``V_r^pi(exit)``.

    Args:
        Q_r: ``[R, S, A]`` (or ``[S, A]``).
        log_pi: ``log pi`` of the same shape.
        beta, gamma: temperature and discount.
        P: ``[S, A, S']`` the exact transition law (evaluation only; exits absorbing in it).
        transitions: instead of ``P``, a TensorDict ``[R, ...]`` of sampled transitions
            (``observation``, ``action``, ``("next", "observation")``, optional ``mask``): the expectation
            is the empirical next-state distribution of each pair; pairs never visited are NaN.
        terminal: ``[S]`` bool exits; with ``transitions``, the exit rows are filled by their self-loop
            (no samples needed there).

    Returns:
        ``r`` with ``Q_r``'s shape and dtype.
    """
    if (P is None) == (transitions is None):
        raise ValueError("recovered_reward: pass exactly one of P (the exact model) or transitions (samples)")
    V = soft_state_value(Q_r, log_pi, beta)                                     # [*, S]
    if P is not None:
        return Q_r - gamma * torch.einsum("sat,...t->...sa", P.to(Q_r.dtype), V)
    squeeze = Q_r.ndim == 2
    Q3, V2 = (Q_r.unsqueeze(0), V.unsqueeze(0)) if squeeze else (Q_r, V)
    R, S, A = Q3.shape
    s = transitions.get("observation").reshape(R, -1)
    a = transitions.get("action").reshape(R, -1)
    s2 = transitions.get(("next", "observation")).reshape(R, -1)
    m = transitions.get("mask", None)
    ones = torch.ones(s.shape, dtype=Q3.dtype) if m is None else m.reshape(R, -1).to(Q3.dtype)
    sa = s * A + a
    n = torch.zeros(R, S * A, dtype=Q3.dtype).scatter_add_(1, sa, ones)
    sv = torch.zeros(R, S * A, dtype=Q3.dtype).scatter_add_(1, sa, ones * V2.detach().gather(1, s2).to(Q3.dtype))
    EV = (sv / n).view(R, S, A)                                                 # NaN where n == 0
    if terminal is not None:
        EV = torch.where(terminal.bool().view(1, S, 1), V2.unsqueeze(-1).expand(R, S, A), EV)
    r = Q3 - gamma * EV
    return r[0] if squeeze else r
