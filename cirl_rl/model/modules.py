"""Tabular learnable pieces with a leading run dimension ``R``.

* :class:`TabularSoftQ` -- ``Q[R, S, A]``, the soft Q-function of eq. (2.14)-(2.16);
* :class:`LinearReward` -- ``r_w = Phi w`` with ``w[R, D]`` (eq. (2.8));
* :class:`ConstraintTerm` -- ``Psi xi`` with ``xi[R, K] >= 0`` (eq. (2.3));

the policy lives in :mod:`cirl_rl.tabular.policy` (:class:`~cirl_rl.tabular.policy.TabularPolicy`). Together they
give the shaped reward of Algorithm 1 and 2, ``r = Phi w - Psi xi``.

Tensors are float32 by default (sampled training), float64 on request (model-based GDA-CIRL).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["ConstraintTerm", "LinearReward", "TabularCostQ", "TabularSoftQ", "soft_state_value"]


def soft_state_value(Q: torch.Tensor, log_pi: torch.Tensor, beta: float) -> torch.Tensor:
    """``V^pi(s) = sum_a pi(a|s) [Q(s, a) - beta log pi(a|s)]`` (eq. (2.16) with the entropy term), ``[R, S]``."""
    pi = log_pi.exp()
    return (pi * (Q - beta * log_pi)).sum(-1)


class TabularSoftQ(nn.Module):
    """A tabular soft Q-function ``Q[R, S, A]`` (a parameter, so any torch optimiser can step it).

    Examples:
        >>> q = TabularSoftQ(runs=2, n_states=3, n_actions=4)
        >>> q.Q.shape
        torch.Size([2, 3, 4])
    """

    def __init__(self, runs: int, n_states: int, n_actions: int, dtype: torch.dtype = torch.float32):
        super().__init__()
        self.Q = nn.Parameter(torch.zeros(runs, n_states, n_actions, dtype=dtype))

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``Q[r, state, action]`` for index tensors ``[R, ...]``."""
        R = self.Q.shape[0]
        flat = self.Q.flatten(1)  # [R, S*A]
        idx = (state * self.Q.shape[2] + action).reshape(R, -1)
        return flat.gather(1, idx).reshape(state.shape)


class LinearReward(nn.Module):
    """Linear reward ``r_w(s, a) = Phi(s, a)^T w`` with ``w[R, D]`` and fixed features ``Phi[S, A, D]``
    (the reward class of eq. (2.8))."""

    def __init__(self, features: torch.Tensor, runs: int, dtype: torch.dtype = torch.float32):
        super().__init__()
        self.register_buffer("Phi", features.to(dtype))
        self.w = nn.Parameter(torch.zeros(runs, features.shape[-1], dtype=dtype))
        # one-hot state features (possibly with zeroed columns) make Phi w a broadcast: keep that fast path
        S, A, D = features.shape
        eye = torch.eye(S, dtype=features.dtype).unsqueeze(1).expand(S, A, S)
        col = features[torch.arange(S), 0, torch.arange(S)] if D == S else None  # [S] diagonal
        self._state_onehot = bool(D == S and torch.equal(features, eye * col))
        self.register_buffer("_col", (col if col is not None else torch.ones(D)).to(dtype))
        self._all_cols = bool(self._state_onehot and (self._col == 1).all())

    def forward(self, w: torch.Tensor | None = None) -> torch.Tensor:
        """``r[R, S, A] = Phi w`` for the module's ``w`` (or the given ``w[R, D]``, e.g. an averaged iterate)."""
        w = self.w if w is None else w
        if self._state_onehot:
            w = w if self._all_cols else w * self._col
            return w.unsqueeze(-1).expand(-1, -1, self.Phi.shape[1])
        S, A, D = self.Phi.shape
        return (w @ self.Phi.reshape(S * A, D).T).view(-1, S, A)

    def numpy_ops(self):
        """``(table, expectation)``: numpy versions of :meth:`forward` (``w[R, D] -> r[R, S*A]``) and
        :meth:`feature_expectation` (``mu[R, S*A] -> [R, D]``) for the CPU hot path; one-hot state
        features use broadcasts and sums instead of dense ``[D, S*A]`` matmuls (a 496-state world
        would spend milliseconds in those)."""
        import numpy as np

        S, A, D = self.Phi.shape
        if self._state_onehot:
            col = None if self._all_cols else self._col.numpy()

            def table(w):
                wc = w if col is None else w * col
                return np.repeat(wc, A, axis=-1)

            def expectation(mu):
                m = mu.reshape(mu.shape[0], S, A).sum(-1)
                return m if col is None else m * col
            return table, expectation
        PhiT = self.Phi.reshape(S * A, D).T.contiguous().numpy()
        return (lambda w: w @ PhiT), (lambda mu: mu @ PhiT.T)

    def feature_expectation(self, mu: torch.Tensor) -> torch.Tensor:
        """``Phi^T mu``, ``[R, D]`` for an occupancy ``mu[R, S, A]`` (or ``[S, A]``)."""
        mu = mu.to(self.Phi.dtype)
        if self._state_onehot:
            return mu.sum(-1) if self._all_cols else mu.sum(-1) * self._col
        S, A, D = self.Phi.shape
        return mu.reshape(*mu.shape[:-2], S * A) @ self.Phi.reshape(S * A, D)


class ConstraintTerm(nn.Module):
    """The constraint term ``Psi xi`` of eq. (2.3), ``xi[R, K] >= 0``, ``Psi[S, A, K]`` fixed."""

    def __init__(self, Psi: torch.Tensor, runs: int, dtype: torch.dtype = torch.float32):
        super().__init__()
        self.register_buffer("Psi", Psi.to(dtype))
        self.xi = nn.Parameter(torch.zeros(runs, Psi.shape[-1], dtype=dtype))

    def forward(self) -> torch.Tensor:
        """``(Psi xi)[R, S, A]``."""
        S, A, K = self.Psi.shape
        return (self.xi @ self.Psi.reshape(S * A, K).T).view(-1, S, A)

    def constraint_values(self, mu: torch.Tensor) -> torch.Tensor:
        """``Psi^T mu``, ``[R, K]``."""
        S, A, K = self.Psi.shape
        return mu.to(self.Psi.dtype).reshape(*mu.shape[:-2], S * A) @ self.Psi.reshape(S * A, K)


class TabularCostQ(nn.Module):
    """A tabular constraint Q-function ``Q_Psi[R, S, A, K]`` (eq. (2.23), learned by eq. (2.29)-(2.31)).

    ``Q_Psi(s, a)[k]`` is the expected discounted cumulative cost ``psi_k`` of taking ``a`` in ``s`` and
    following ``pi`` after (unregularised). Q-CIRL's policy is ``softmax((Q_r - xi^T Q_Psi) / beta)`` (eq. (2.24)).

    Examples:
        >>> q = TabularCostQ(runs=2, n_states=3, n_actions=4, n_constraints=1)
        >>> q.Q.shape
        torch.Size([2, 3, 4, 1])
    """

    def __init__(self, runs: int, n_states: int, n_actions: int, n_constraints: int,
                 dtype: torch.dtype = torch.float32):
        super().__init__()
        self.Q = nn.Parameter(torch.zeros(runs, n_states, n_actions, n_constraints, dtype=dtype))

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``Q_Psi[r, state, action, :]`` for index tensors ``[R, ...]``, shape ``[*state.shape, K]``."""
        R, S, A, K = self.Q.shape
        flat = self.Q.reshape(R, S * A, K)
        idx = (state * A + action).reshape(R, -1, 1).expand(-1, -1, K)
        return flat.gather(1, idx).reshape(*state.shape, K)

    def combined(self, Q_r: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
        """The overall soft Q of eq. (2.24), ``Q_r - xi^T Q_Psi``, ``[R, S, A]`` for ``xi[R, K]``."""
        return Q_r - torch.einsum("rsak,rk->rsa", self.Q, xi.to(self.Q.dtype))


class RewardRelabel:
    """Writes the current learned Lagrangian reward ``r_w(s, a) - xi^T psi(s, a)`` (eq. (2.3)) into a
    batch's ``("next", "reward")`` ``[..., 1]``, so that a stock TorchRL loss or value estimator can
    consume it (``collector.write_reward``). ``table()`` returns ``r[R, S, A]``; the batch is ``[R, ...]``.

    Exits are absorbing (the Gamma vector of eq. (3.1)): a transition into an exit also carries the
    exit's discounted tail ``gamma max_a r(s', a) / (1 - gamma)``, so a loss that stops bootstrapping at
    ``("next", "terminated")`` sees the same return as one that keeps the exit.
    """

    def __init__(self, table, gamma: float | None = None):
        self.table, self.gamma = table, gamma

    def __call__(self, td):
        r = self.table().detach()
        R, S, A = r.shape
        s, a = td.get("observation").long(), td.get("action").long()
        flat = (s * A + a).reshape(R, -1)
        val = r.reshape(R, S * A).gather(1, flat).reshape(s.shape)
        if self.gamma is not None:
            term = td.get(("next", "terminated")).reshape(s.shape)
            s2 = td.get(("next", "observation")).long().reshape(R, -1)
            tail = r.max(-1).values.gather(1, s2).reshape(s.shape) * (self.gamma / (1 - self.gamma))
            val = torch.where(term, val + tail, val)
        td.set(("next", "reward"), val.unsqueeze(-1))
        return td
