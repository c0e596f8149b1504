"""Temporal-difference soft policy evaluation on a tabular Q, as a TorchRL ``LossModule``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from ...model.modules import TabularSoftQ, soft_state_value
from ._discount import DiscountedLoss

__all__ = ["SoftQLoss"]


class SoftQLoss(DiscountedLoss):
    """Soft Q-learning loss for policy evaluation, eq. (2.14)-(2.17).

    ``J_Q = 1/|B| sum_{(s, a, s') in B} 1/2 (Q(s, a) - y(s, a, s'))^2`` with the target (eq. (2.15))

    ``y = r(s, a) + gamma [(1 - d) V^pi(s') + d V_exit(s')]``,
    ``V^pi(s) = sum_a pi(a|s) (Q(s, a) - beta log pi(a|s))`` (eq. (2.16)),

    where ``d`` is ``("next", "terminated")`` and ``V_exit(s') = V_r^pi(s') / (1 - gamma)`` is the
    exact value of the absorbing exit the episode entered (its reward ``r(s', .)`` collected
    forever). The target is held fixed (no gradient), so one SGD step with learning rate
    ``eta_Q`` is the thesis's update (2.17)/(2.19): ``Q <- Q - eta_Q * grad``. The sum over runs
    keeps each run's gradient its own. :meth:`grad_` writes that gradient in closed form without
    autograd (the fast path the trainer uses); both give the same ``Q.grad``.

    ``normalise="visits"`` weighs each transition by ``1 / n(s, a)`` (its pair's visit count in the
    batch) instead of ``1 / |B|``: one step with ``eta_Q = alpha`` then moves every visited pair a
    fraction ``alpha`` of the way to its mean target, whatever its visit rate (a sample-average
    tabular TD; same fixed point ``Q = Q^pi`` on visited pairs).

    Gamma is set by :meth:`make_value_estimator` (TorchRL convention), default 0.9.

    Args:
        qvalue: the :class:`~cirl_rl.model.modules.TabularSoftQ` ``Q[R, S, A]``.
        log_policy: callable returning the policy's log-probabilities ``[R, S, A]``.
        reward: callable returning the current reward table ``r[R, S, A]`` (``Phi w - Psi xi``).
        beta: temperature, a float or one value per run ``[R]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from cirl_rl.model.modules import TabularSoftQ
        >>> q = TabularSoftQ(1, 2, 1)
        >>> r = torch.tensor([[[1.0], [0.0]]])
        >>> loss = SoftQLoss(q, lambda: torch.zeros(1, 2, 1), lambda: r, beta=0.0)
        >>> loss = loss.make_value_estimator(gamma=0.5)
        >>> td = TensorDict({"observation": torch.tensor([[0]]), "action": torch.tensor([[0]]),
        ...                  ("next", "observation"): torch.tensor([[1]]),
        ...                  ("next", "terminated"): torch.tensor([[[False]]])}, batch_size=[1, 1])
        >>> float(loss(td)["loss_qvalue"])  # 1/2 (0 - 1)^2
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

    def __init__(self, qvalue: TabularSoftQ, log_policy: Callable[[], torch.Tensor],
                 reward: Callable[[], torch.Tensor], beta: float, normalise: str = "batch"):
        super().__init__()
        if normalise not in ("batch", "visits"):
            raise ValueError(f"loss.q_normalise: {normalise!r}; choose 'batch' (eq. (2.17): 1/|B|) or 'visits' "
                             f"(1/n(s, a): each visited pair moves towards its mean target)")
        self.normalise = normalise
        self._terminal = None  # optional [S] bool: exits, so V_exit is looked up by state (set_terminal)
        self._tensor_keys = self._AcceptedKeys()
        self.qvalue = qvalue
        self._log_policy = log_policy
        self._reward = reward
        self.beta = float(beta) if np.ndim(beta) == 0 else np.asarray(beta, dtype=np.float64)
        self._beta_cache: dict = {}
        self.gamma = 0.9

    def set_terminal(self, terminal: torch.Tensor | None) -> SoftQLoss:
        """Declare the absorbing exits ``[S]``: a transition into one bootstraps from ``V_exit`` (same
        targets as reading ``("next", "terminated")``, one lookup fewer on the hot path)."""
        self._terminal = None if terminal is None else terminal.bool()
        return self

    @torch.no_grad()
    def targets(self, td: TensorDictBase):
        """``(state_action_index[R, B], y[R, B], weight[R, B])`` for the flattened batch of each run."""
        Q = self.qvalue.Q
        R, S, A = Q.shape
        keys = self.tensor_keys
        s = td.get(keys.observation).reshape(R, -1)
        a = td.get(keys.action).reshape(R, -1)
        s2 = td.get(keys.next_observation).reshape(R, -1)
        log_pi = self._log_policy().detach()
        r = self._reward().detach().to(Q.dtype)
        pi = log_pi.exp()
        H = (pi * log_pi).sum(-1).mul_(self._beta_as(pi))                     # beta * sum pi log pi, [R, S]
        V = (pi * Q.detach()).sum(-1).sub_(H)                                 # eq. (2.16), [R, S]
        if self._terminal is not None and self._terminal.shape[0] == S:
            # exits: V_exit = V_r^pi / (1 - gamma), looked up in the same table
            V_exit = (pi * r).sum(-1).sub_(H).div_(1 - self.gamma)
            V_next = torch.where(self._terminal, V_exit, V).gather(1, s2)
        else:
            d = td.get(keys.terminated).reshape(R, -1)
            beta = self._beta_as(pi)
            beta = beta if isinstance(beta, float) else beta[..., None]                # [R, 1, 1]
            V_exit = soft_state_value(r, log_pi, beta) / (1 - self.gamma)
            V_next = torch.where(d, V_exit.gather(1, s2), V.gather(1, s2))
        sa = s * A + a
        y = r.flatten(1).gather(1, sa).add_(V_next, alpha=self.gamma)
        mask = td.get(keys.mask, None)
        if self.normalise == "visits":
            ones = torch.ones_like(y) if mask is None else mask.reshape(R, -1).to(y.dtype)
            n = torch.zeros(R, S * A, dtype=y.dtype).scatter_add_(1, sa, ones)
            w = n.gather(1, sa).clamp_min_(1).reciprocal_()
            if mask is not None:
                w.mul_(ones)
        else:
            w = torch.full_like(y, 1.0 / y.shape[1]) if mask is None else _mask_weights(mask.reshape(R, -1), y.dtype)
        return sa, y, w

    def forward(self, td: TensorDictBase) -> TensorDict:
        sa, y, w = self.targets(td)
        q_sa = self.qvalue.Q.flatten(1).gather(1, sa)
        err = q_sa - y
        loss = (0.5 * w * err.pow(2)).sum()
        return TensorDict({"loss_qvalue": loss, "td_error": (w * err.abs()).sum(1).mean().detach()}, batch_size=[])

    def grad_(self, td: TensorDictBase) -> torch.Tensor:
        """Write ``d loss_qvalue / d Q`` into ``Q.grad`` in closed form (eq. (2.17)); returns the TD errors.

        On CPU with declared exits (:meth:`set_terminal`) this runs on numpy views of the tables
        (:meth:`_grad_numpy`, the training hot path); the result equals autograd through
        :meth:`forward` (tested).
        """
        Q = self.qvalue.Q
        if Q.device.type == "cpu" and self._terminal is not None and self._terminal.shape[0] == Q.shape[1]:
            return self._grad_numpy(td)
        with torch.no_grad():
            return self._grad_torch(td)

    def _grad_torch(self, td: TensorDictBase) -> torch.Tensor:
        sa, y, w = self.targets(td)
        Q = self.qvalue.Q
        err = Q.detach().flatten(1).gather(1, sa).sub_(y)
        g = torch.zeros_like(Q).flatten(1).scatter_add_(1, sa, w * err)
        Q.grad = g.view_as(Q)
        return err


    def _grad_numpy(self, td: TensorDictBase) -> torch.Tensor:
        """:meth:`grad_` with numpy: the same targets (eq. (2.15)-(2.16)) and weights, a third of the
        per-op overhead of torch on tables of a few hundred entries. The gathers are ``np.take`` without bounds
        checks (the same values as fancy indexing, ~2x faster on the ``[R, N * T]`` batch at ``R = 1000``)."""
        import numpy as np

        Qp = self.qvalue.Q
        R, S, A = Qp.shape
        k_obs, k_act, k_next, k_mask, term = self._np_keys()
        s = td.get(k_obs).numpy().reshape(R, -1)
        a = td.get(k_act).numpy().reshape(R, -1)
        s2 = td.get(k_next).numpy().reshape(R, -1)
        q = Qp.detach().numpy()
        log_pi = self._log_policy().detach().numpy()
        r = self._reward().detach().numpy().astype(q.dtype, copy=False)
        pi = np.exp(log_pi)
        H = self._beta_as(pi) * np.einsum("rsa,rsa->rs", pi, log_pi)               # beta sum pi log pi
        V = np.einsum("rsa,rsa->rs", pi, q) - H                                      # eq. (2.16)
        V_exit = (np.einsum("rsa,rsa->rs", pi, r) - H) / (1 - self.gamma)           # exits: V_r^pi / (1 - gamma)
        V_next = np.where(term, V_exit, V)
        row = self._row_offsets(R, S)
        idx = np.multiply(s, A, dtype=np.int64)
        idx += a
        idx += row * A                                                               # r * S * A + s * A + a
        # lookups by np.take without bounds checks (the indices are in range): ~2x fancy indexing at R = 1000
        y = np.take(r, idx, mode="clip") + self.gamma * np.take(V_next, row + s2, mode="clip")  # eq. (2.15)
        err = np.take(q, idx, mode="clip") - y
        mask = td.get(k_mask, None)
        m = None if mask is None else mask.numpy().reshape(R, -1).astype(err.dtype)
        n_bins = R * S * A
        if self.normalise == "visits":  # 1 / n(s, a): each visited pair moves to its mean target
            n = np.bincount(idx.ravel(), None if m is None else m.ravel(), minlength=n_bins)
            werr = err / np.maximum(np.take(n, idx, mode="clip"), 1)
        else:                           # 1 / |B|, eq. (2.17)
            werr = err / (err.shape[1] if m is None else np.maximum(m.sum(1, keepdims=True), 1))
        if m is not None:
            werr *= m
        g = np.bincount(idx.ravel(), werr.ravel(), minlength=n_bins).astype(q.dtype, copy=False)
        Qp.grad = torch.from_numpy(g).view(R, S, A)
        return torch.from_numpy(err)

    def _beta_as(self, like):
        """``beta``: the float, or the per-run ``[R, 1]`` in ``like``'s dtype (numpy array or tensor), cached."""
        if isinstance(self.beta, float):
            return self.beta
        key = (type(like), str(like.dtype))
        b = self._beta_cache.get(key)
        if b is None:
            b = self.beta.astype(like.dtype).reshape(-1, 1) if isinstance(like, np.ndarray) else \
                torch.from_numpy(self.beta).to(like.dtype).reshape(-1, 1)
            self._beta_cache[key] = b
        return b

    def _row_offsets(self, R: int, S: int):
        """``[R, 1]`` offsets ``r * S`` of each run's rows in the flattened tables (cached per shape)."""
        import numpy as np

        cache = self.__dict__.setdefault("_row_cache", {})
        off = cache.get((R, S))
        if off is None:
            off = cache[(R, S)] = np.arange(R).reshape(R, 1) * S
        return off

    def _np_keys(self):
        """``(observation, action, next observation, mask, terminal[S] numpy)``, cached: attribute
        lookups through ``LossModule`` cost as much as a numpy op on the hot path."""
        c = self.__dict__.get("_np_key_cache")
        if c is None or c[-1] is not self._terminal:
            k = self.tensor_keys
            c = self.__dict__["_np_key_cache"] = (k.observation, k.action, k.next_observation, k.mask,
                                                  self._terminal.numpy(), self._terminal)
        return c[:5]


def _mask_weights(mask: torch.Tensor, dtype) -> torch.Tensor:
    m = mask.to(dtype)
    return m / m.sum(1, keepdim=True).clamp_min(1)
