"""TD evaluation of the constraint Q-function ``Q_Psi[R, S, A, K]`` under ``pi`` (Q-CIRL), as a TorchRL
``LossModule``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule

from ..modules import TabularCostQ

__all__ = ["ConstraintQLoss"]


class ConstraintQLoss(LossModule):
    """TD loss of the constraint Q-function, eq. (2.29)-(2.31).

    ``J = sum_{(s, a, s') in B} w 1/2 ||Q_Psi(s, a) - y(s, a, s')||^2`` (summed over the ``K`` costs and
    the runs) with the target

    ``y = Psi(s, a) + gamma [(1 - d) V_Psi(s') + d V_Psi_exit(s')]``, ``V_Psi(s) = sum_a pi(a|s) Q_Psi(s, a)``,

    held fixed (no gradient), where ``d`` marks a transition into an absorbing exit, whose exact value
    ``V_Psi_exit(s') = sum_a pi(a|s') Psi(s', a) / (1 - gamma)`` is used (as :class:`SoftQLoss`'s
    ``V_exit``). No entropy term: only ``Q_r`` is regularised (§2.5). One SGD step
    ``Q_Psi <- Q_Psi - eta * grad`` is eq. (2.31).

    The target averages over ``pi`` at ``s'``, so any behaviour that visits ``(s, a)`` has the same fixed
    point ``Q_Psi = Q_Psi^pi`` there: the batch may mix the policy's transitions with exploring ones
    (``(1 - eps) pi + eps / A``). Weights: ``normalise="batch"`` gives every valid transition
    ``1 / |B|`` (as eq. (2.17); eq. (2.30)'s ``(1 - gamma) gamma^t`` would starve late steps and has the same
    fixed point on visited pairs), ``"visits"`` gives ``1 / n(s, a)``, so one step with ``eta`` moves each
    visited pair a fraction ``eta`` of the way to its mean target. ``Q_Psi`` at the exits themselves is
    never sampled and not needed (their value is exact).

    Args:
        cost_q: the :class:`~cirl_rl.modules.TabularCostQ` ``Q_Psi[R, S, A, K]``.
        log_policy: callable returning ``log pi[R, S, A]``.
        Psi: ``[S, A, K]`` constraint costs.
        normalise: ``"batch"`` or ``"visits"``.
        terminal: ``[S]`` bool exits; default: read ``("next", "terminated")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from cirl_rl.modules import TabularCostQ
        >>> q = TabularCostQ(1, 2, 1, 1)
        >>> Psi = torch.tensor([[[1.0]], [[0.0]]])
        >>> loss = ConstraintQLoss(q, lambda: torch.zeros(1, 2, 1), Psi).make_value_estimator(gamma=0.5)
        >>> td = TensorDict({"observation": torch.tensor([[0]]), "action": torch.tensor([[0]]),
        ...                  ("next", "observation"): torch.tensor([[1]]),
        ...                  ("next", "terminated"): torch.tensor([[[False]]])}, batch_size=[1, 1])
        >>> loss(td)["loss_qvalue"].item()  # 1/2 (0 - 1)^2
        0.5
    """

    @dataclass
    class _AcceptedKeys:
        observation: str = "observation"
        action: str = "action"
        next_observation: tuple = ("next", "observation")
        terminated: tuple = ("next", "terminated")
        mask: str = "mask"

    default_keys = _AcceptedKeys
    default_value_estimator = None

    def __init__(self, cost_q: TabularCostQ, log_policy: Callable[[], torch.Tensor], Psi: torch.Tensor, *,
                 normalise: str = "batch", terminal: torch.Tensor | None = None):
        super().__init__()
        if normalise not in ("batch", "visits"):
            raise ValueError(f"ConstraintQLoss: normalise={normalise!r}; choose 'batch' (1/|B|) or 'visits' "
                             f"(1/n(s, a): each visited pair moves towards its mean target)")
        R, S, A, K = cost_q.Q.shape
        if tuple(Psi.shape) != (S, A, K):
            raise ValueError(f"ConstraintQLoss: Psi must have shape [{S}, {A}, {K}] to match Q_Psi, "
                             f"got {tuple(Psi.shape)}")
        if terminal is not None and tuple(terminal.shape) != (S,):
            raise ValueError(f"ConstraintQLoss: terminal must have shape [{S}], got {tuple(terminal.shape)}")
        self._tensor_keys = self._AcceptedKeys()
        self.cost_q = cost_q
        self._log_policy = log_policy
        self.register_buffer("Psi", Psi.detach().to(cost_q.Q.dtype).clone())
        self.normalise = normalise
        self._terminal = None if terminal is None else terminal.detach().bool().clone()
        self.gamma = 0.9

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def make_value_estimator(self, value_type=None, gamma: float = 0.9, **hyperparams) -> ConstraintQLoss:
        """Set the discount of the TD target (eq. (2.29))."""
        if not 0 < gamma < 1:
            raise ValueError(f"gamma must satisfy 0 < gamma < 1, got {gamma}")
        self.gamma = float(gamma)
        return self

    @torch.no_grad()
    def targets(self, td: TensorDictBase):
        """``(state_action_index[R, n], y[R, n, K], weight[R, n])`` for the flattened batch of each run."""
        Q = self.cost_q.Q
        R, S, A, K = Q.shape
        keys = self.tensor_keys
        s = td.get(keys.observation).reshape(R, -1)
        a = td.get(keys.action).reshape(R, -1)
        s2 = td.get(keys.next_observation).reshape(R, -1)
        pi = self._log_policy().detach().to(Q.dtype).exp()
        Psi = self.Psi
        V = torch.einsum("rsa,rsak->rsk", pi, Q.detach())                      # [R, S, K]
        V_exit = torch.einsum("rsa,sak->rsk", pi, Psi) / (1 - self.gamma)
        idx = s2.unsqueeze(-1).expand(-1, -1, K)
        if self._terminal is not None:
            d = self._terminal[s2]
        else:
            d = td.get(keys.terminated).reshape(R, -1).bool()
        V_next = torch.where(d.unsqueeze(-1), V_exit.gather(1, idx), V.gather(1, idx))
        sa = s * A + a
        y = Psi.reshape(S * A, K)[sa] + self.gamma * V_next                    # [R, n, K]
        mask = td.get(keys.mask, None)
        ones = torch.ones(sa.shape, dtype=Q.dtype) if mask is None else mask.reshape(R, -1).to(Q.dtype)
        if self.normalise == "visits":
            n = torch.zeros(R, S * A, dtype=Q.dtype).scatter_add_(1, sa, ones)
            w = n.gather(1, sa).clamp_min_(1).reciprocal_() * ones
        else:
            w = ones / ones.sum(1, keepdim=True).clamp_min(1)
        return sa, y, w

    def forward(self, td: TensorDictBase) -> TensorDict:
        sa, y, w = self.targets(td)
        Q = self.cost_q.Q
        R, S, A, K = Q.shape
        q_sa = Q.reshape(R, S * A, K).gather(1, sa.unsqueeze(-1).expand(-1, -1, K))
        err = q_sa - y
        loss = (0.5 * w.unsqueeze(-1) * err.pow(2)).sum()
        td_error = (w.unsqueeze(-1) * err.abs()).sum(1).mean().detach()
        return TensorDict({"loss_qvalue": loss, "td_error": td_error}, batch_size=[])

    def grad_(self, td: TensorDictBase) -> torch.Tensor:
        """Write ``d loss_qvalue / d Q_Psi`` into ``Q_Psi.grad`` in closed form (eq. (2.30)) on numpy views;
        returns the TD errors ``[R, n, K]``. Equals autograd through :meth:`forward` (tested)."""
        Qp = self.cost_q.Q
        R, S, A, K = Qp.shape
        keys = self.tensor_keys
        s = td.get(keys.observation).numpy().reshape(R, -1)
        a = td.get(keys.action).numpy().reshape(R, -1)
        s2 = td.get(keys.next_observation).numpy().reshape(R, -1)
        q = Qp.detach().numpy()
        pi = np.exp(self._log_policy().detach().numpy())
        Psi = self.Psi.numpy()
        V = np.einsum("rsa,rsak->rsk", pi, q)
        V_exit = np.einsum("rsa,sak->rsk", pi, Psi) / (1 - self.gamma)
        term = self._terminal.numpy() if self._terminal is not None else None
        row = np.arange(R).reshape(R, 1) * S
        if term is not None:
            V_next = np.where(term[None, :, None], V_exit, V).reshape(R * S, K)[row + s2]
        else:
            d = td.get(keys.terminated).numpy().reshape(R, -1)
            g2 = row + s2
            V_next = np.where(d[..., None], V_exit.reshape(R * S, K)[g2], V.reshape(R * S, K)[g2])
        sa = s * A + a
        idx = row * A + sa                                                     # r * S * A + s * A + a
        err = q.reshape(R * S * A, K)[idx] - Psi.reshape(S * A, K)[sa] - self.gamma * V_next
        mask = td.get(keys.mask, None)
        m = None if mask is None else mask.numpy().reshape(R, -1).astype(err.dtype)
        if self.normalise == "visits":
            n = np.bincount(idx.ravel(), None if m is None else m.ravel(), minlength=R * S * A)
            w = 1.0 / np.maximum(n[idx], 1)
        else:
            w = np.full(idx.shape, 1.0 / idx.shape[1]) if m is None else \
                np.broadcast_to(1.0 / np.maximum(m.sum(1, keepdims=True), 1), idx.shape)
        if m is not None:
            w = w * m
        werr = err * w[..., None]
        flat = (idx[..., None] * K + np.arange(K)).ravel()
        g = np.bincount(flat, werr.ravel(), minlength=R * S * A * K).astype(q.dtype, copy=False)
        Qp.grad = torch.from_numpy(g).view(R, S, A, K)
        return torch.from_numpy(err)
