"""TD evaluation of the constraint Q-function ``Q_Psi[R, S, A, K]`` under ``pi`` (Q-CIRL), as a TorchRL
``LossModule``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from ...model.modules import TabularCostQ
from ._discount import DiscountedLoss

__all__ = ["ConstraintQLoss"]


class ConstraintQLoss(DiscountedLoss):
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
        cost_q: the :class:`~cirl_rl.model.modules.TabularCostQ` ``Q_Psi[R, S, A, K]``.
        log_policy: callable returning ``log pi[R, S, A]``.
        Psi: ``[S, A, K]`` constraint costs.
        normalise: ``"batch"`` or ``"visits"``.
        terminal: ``[S]`` bool exits; default: read ``("next", "terminated")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from cirl_rl.model.modules import TabularCostQ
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
        G, err = self._grad_numpy(td, None, errors=True)
        Qp.grad = torch.from_numpy(G.astype(self._view("q", Qp).dtype, copy=False)).view(R, S, A, K)
        return torch.from_numpy(err)

    def step_(self, td: TensorDictBase, lr: float, pi: np.ndarray | None = None) -> None:
        """One SGD step ``Q_Psi <- Q_Psi - lr grad`` (eq. (2.31)) in place, the gradient of :meth:`grad_`
        without going through ``Q_Psi.grad`` (the training hot path). ``pi``: ``exp(log_policy())`` as a
        numpy ``[R, S, A]`` array, if the caller has it."""
        q = self._view("q", self.cost_q.Q)
        G, _ = self._grad_numpy(td, pi, errors=False)
        G *= lr
        q -= G.reshape(q.shape)

    def _plan(self, R: int, S: int, A: int, K: int, dtype):
        """What does not change between iterations (cached): keys, offsets, ``Psi`` rows, the exits."""
        key = (R, S, A, K, dtype, self.gamma, self.normalise, self.Psi.data_ptr(), self._terminal is None)
        c = self.__dict__.get("_plan_cache")
        if c is not None and c[0] == key:
            return c[1]
        k = self.tensor_keys
        Psi = self.Psi.detach().numpy()
        term = None if self._terminal is None else self._terminal.numpy()
        row = np.arange(R).reshape(R, 1)
        Psi_exit = Psi / (1 - self.gamma)                                       # V at an exit, per action
        plan = {
            "keys": (k.observation, k.action, k.next_observation, k.terminated, k.mask),
            "rowSA": row * (S * A), "rowS": row * S, "Psi": Psi.reshape(S * A, K), "Psi_exit": Psi_exit,
            "kk": np.arange(K), "ones": np.ones(A, dtype=dtype),
            "term": term,
        }
        if term is not None and K == 1:   # Z = Q_Psi with the exits' rows replaced by Psi / (1 - gamma)
            plan["term_full"] = np.ascontiguousarray(np.broadcast_to(term.reshape(S, 1), (R, S, A)))
            plan["Z_exit"] = np.ascontiguousarray(np.broadcast_to(Psi_exit[..., 0], (R, S, A))).astype(dtype)
            plan["Z"] = np.empty((R, S, A), dtype=dtype)
            plan["Psi_flat"] = np.tile(Psi[..., 0].reshape(-1), R).astype(np.float64)  # [R * S * A]
        self.__dict__["_plan_cache"] = (key, plan)
        return plan

    def _grad_numpy(self, td: TensorDictBase, pi: np.ndarray | None, errors: bool):
        """``(d loss_qvalue / d Q_Psi [R*S*A, K] float64, TD errors [R, n, K] or None)``.

        Per pair, with ``n(s, a)`` the (masked) visits, ``B(s, a)`` the sum of their ``gamma V_next(s')``
        and ``N`` the per-run divisor (``n(s, a)`` for ``"visits"``, the batch size for ``"batch"``), the
        sum of the items' ``w (Q_Psi(s, a) - Psi(s, a) - gamma V_next(s'))`` is
        ``(n (Q_Psi - Psi) - B) / N``: two bincounts over the batch, the rest on the table."""
        Qp = self.cost_q.Q
        R, S, A, K = Qp.shape
        q = self._view("q", Qp)
        P = self._plan(R, S, A, K, q.dtype)
        k_obs, k_act, k_next, k_term, k_mask = P["keys"]
        s = td.get(k_obs).numpy().reshape(R, -1)
        a = td.get(k_act).numpy().reshape(R, -1)
        s2 = td.get(k_next).numpy().reshape(R, -1)
        mask = td.get(k_mask, None)
        if pi is None:
            pi = np.exp(self._view("log_pi", self._log_policy()))
        g = self.gamma
        n_bins = R * S * A
        idx = s * A
        idx += a
        idx += P["rowSA"]                                                      # r * S * A + s * A + a
        g2 = s2 + P["rowS"]
        flat = idx.ravel()
        if K == 1 and P["term"] is not None and mask is None and self.normalise == "visits" and not errors:
            # the default: V_next = sum_a pi Z, Z = Q_Psi with the exits' exact values; all in [R * S * A]
            Z = P["Z"]
            np.copyto(Z, q[..., 0])
            np.copyto(Z, P["Z_exit"], where=P["term_full"])
            Z *= pi
            V = Z.reshape(R * S, A) @ P["ones"]
            V *= g
            n = np.bincount(flat, minlength=n_bins).astype(np.float64)
            B = np.bincount(flat, V[g2].ravel(), minlength=n_bins)
            G = q.reshape(n_bins) - P["Psi_flat"]
            G *= n
            G -= B
            np.maximum(n, 1.0, out=n)
            G /= n
            return G.reshape(n_bins, 1), None
        if P["term"] is not None:   # exits take their exact value: V_next = sum_a pi Z, Z = Psi / (1 - gamma) there
            Z = np.where(P["term"].reshape((S, 1) if K == 1 else (S, 1, 1)),
                         P["Psi_exit"][..., 0] if K == 1 else P["Psi_exit"], q[..., 0] if K == 1 else q)
            if K == 1:
                V_next = np.einsum("rsa,rsa->rs", pi, Z).reshape(-1)[g2]       # [R, n]
            else:
                V_next = np.einsum("rsa,rsak->rsk", pi, Z).reshape(R * S, K)[g2]
        else:
            d = td.get(k_term).numpy().reshape(R, -1)
            V = np.einsum("rsa,rsak->rsk", pi, q).reshape(R * S, K)
            V_exit = np.einsum("rsa,sak->rsk", pi, P["Psi_exit"]).reshape(R * S, K)
            V_next = np.where(d[..., None], V_exit[g2], V[g2])
            if K == 1:
                V_next = V_next[..., 0]
        m = None if mask is None else mask.numpy().reshape(R, -1).astype(np.float64)
        n = np.bincount(flat, None if m is None else m.ravel(), minlength=n_bins)
        vm = g * V_next if m is None else g * V_next * (m if K == 1 else m[..., None])
        if K == 1:
            B = np.bincount(flat, vm.ravel(), minlength=n_bins).reshape(n_bins, 1)
        else:
            B = np.bincount((idx[..., None] * K + P["kk"]).ravel(), vm.ravel(), minlength=n_bins * K).reshape(n_bins, K)
        G = q.reshape(R, S * A, K) - P["Psi"]
        G = G.reshape(n_bins, K)
        G *= n[:, None]
        G -= B
        if self.normalise == "visits":
            G /= np.maximum(n, 1)[:, None]
        else:
            N = idx.shape[1] if m is None else np.maximum(m.sum(1), 1).repeat(S * A)[:, None]
            G /= N
        err = None
        if errors:
            sa = idx - P["rowSA"]
            err = q.reshape(n_bins, K)[idx] - P["Psi"][sa] - g * (V_next[..., None] if K == 1 else V_next)
        return G, err
