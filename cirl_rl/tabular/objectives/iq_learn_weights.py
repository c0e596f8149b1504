"""The occupancy weights of :class:`~cirl_rl.tabular.objectives.iq_learn.IQLearnLoss` (numpy, no gradient).

:class:`IQLearnWeights` turns the ``"expert"`` and ``"policy"`` batches into the items ``(s, a, s')`` of the
loss's expectations and their weights: an expert step at time ``t`` weighs ``(1 - gamma) gamma^t / E``
(eq. (2.28)), a policy step is self-normalised, and the absorbing exits carry the continuation mass
``gamma^(t+1)`` (the Gamma vector of eq. (3.1)) as self-transitions. See the class docstring of
:class:`~cirl_rl.tabular.objectives.iq_learn.IQLearnLoss` for the estimators.
"""

from __future__ import annotations

from typing import Self

import numpy as np
import torch
from tensordict import TensorDictBase

__all__ = ["IQLearnWeights"]

_POW: dict = {}


def _gamma_pow(gamma: float, n: int) -> np.ndarray:
    """``gamma^k`` for ``k = 0 .. n - 1`` at least (float64, cached)."""
    tab = _POW.get(gamma)
    if tab is None or tab.shape[0] < n:
        tab = _POW[gamma] = gamma ** np.arange(max(n, 256), dtype=np.float64)
    return tab


def _flat(x: torch.Tensor, R: int) -> np.ndarray:
    return x.detach().numpy().reshape(R, -1)


class IQLearnWeights:
    """Mixin of :class:`~cirl_rl.tabular.objectives.iq_learn.IQLearnLoss`: the weights of its expectations.

    Reads the loss's ``qvalue``, ``gamma``, ``alpha``, ``divergence``, ``second_term``, ``mixture``,
    ``absorbing``, ``_nu0``, ``_terminal`` and tensor keys; :meth:`weights` is what the loss's ``forward``,
    its ``grad_`` and the fixed expert's plan consume.
    """

    def _sample_weights(self, td: TensorDictBase, R: int, S: int, A: int, expert: bool) -> dict:
        """Per-transition occupancy weights of one batch, flattened per run (see the docstring of IQLearnLoss)."""
        k_obs, k_act, k_next, k_term, k_t, k_mask = self._keys()[:6]
        s = _flat(td.get(k_obs), R)
        s2 = _flat(td.get(k_next), R)
        t = _flat(td.get(k_t), R)
        if self._terminal is not None:
            term = np.take(self._terminal, s2)
        else:
            term = _flat(td.get(k_term), R).astype(bool)
        m = td.get(k_mask, None)
        m = None if m is None else _flat(m, R).astype(bool)
        w = np.take(self._pow_table(int(t.max()) + 1), t)                       # (1 - gamma) gamma^t
        if m is not None:
            w *= m
            term &= m
        loop = self.absorbing == "self_loop"
        # exit mass gamma^(t+1) on exit entries, as (1 - gamma) gamma^t * gamma / (1 - gamma)
        wx = w * term if loop else None
        x_scale = self.gamma / (1 - self.gamma)
        if expert:
            starts = t == 0
            if m is not None:
                starts &= m
            norm = starts.sum(1).astype(np.float64)
            if not norm.all():
                raise ValueError("IQLearnLoss: a run's expert batch has no episode start (step_count == 0); "
                                 "feed whole demonstrations (with mask on the padding)")
        else:
            starts = None
            norm = w.sum(1) + (x_scale * wx.sum(1) if loop else 0.0)
            norm[norm == 0] = 1.0
        w /= norm[:, None]
        off_sa, off_s = self._offsets(R, S, A)
        sa = s * A
        sa += _flat(td.get(k_act), R)
        sa += off_sa
        s2 = s2 + off_s                                                         # (never in place: views of td)
        out = {"sa": sa, "s2": s2, "w": w, "c": None if loop else (~term).astype(np.float64), "D": None, "D0": None}
        if loop:
            out["D"] = np.bincount(s2.ravel(), wx.ravel(), minlength=R * S).reshape(R, S) * (x_scale / norm[:, None])
        if starts is not None and self.second_term == "v0" and self._nu0 is None:
            out["D0"] = np.bincount(sa.ravel(), (w * starts).ravel(), minlength=R * S * A).reshape(R, S, A).sum(-1)
        return out

    def _pow_table(self, n: int) -> np.ndarray:
        """``(1 - gamma) gamma^k`` for ``k < n`` at least (cached)."""
        c = self.__dict__.get("_pow_cache")
        if c is None or c[0] != self.gamma or c[1].shape[0] < n:
            c = self.__dict__["_pow_cache"] = (self.gamma, (1 - self.gamma) * _gamma_pow(self.gamma, n))
        return c[1]

    def _offsets(self, R: int, S: int, A: int):
        """``[R, 1]`` offsets of each run's rows in the flattened ``[R*S*A]`` and ``[R*S]`` tables (cached)."""
        cache = self.__dict__.setdefault("_off_cache", {})
        off = cache.get((R, S, A))
        if off is None:
            r = np.arange(R).reshape(R, 1)
            off = cache[(R, S, A)] = (r * (S * A), r * S)
        return off

    def _keys(self):
        """The tensordict keys (cached: attribute lookups through ``LossModule`` cost as much as a numpy op)."""
        c = self.__dict__.get("_key_cache")
        if c is None:
            k = self.tensor_keys
            c = self.__dict__["_key_cache"] = (k.observation, k.action, k.next_observation, k.terminated,
                                               k.step_count, k.mask, k.expert, k.policy)
        return c

    def set_keys(self, **kwargs) -> Self:
        self.__dict__.pop("_key_cache", None)
        super().set_keys(**kwargs)
        return self

    def weights(self, td: TensorDictBase) -> dict:
        """The items and coefficients of the loss (numpy, float64), built from the batches.

        ``sa, s2 [R, n]``: flat indices of ``(s, a)`` and ``s'`` into the run-stacked tables; ``c``:
        1 where ``V(s')`` bootstraps (None: everywhere); ``wl``, ``wp``, ``wv [R, n]``: the weights of the
        linear term ``x``, of the penalty ``x^2`` (already divided by ``4 alpha``) and of the value term
        ``V(s) - gamma V(s')``; ``Dl``, ``Dp``, ``Dv [R, S]``: the same for the exit self-transitions
        (the state mass, spread over the actions as ``1 / A``); ``D0 [R, S]``: the weight of ``V(s)`` in
        the ``"v0"`` term.
        """
        Q = self.qvalue.Q
        R, S, A = Q.shape
        k_expert, k_policy = self._keys()[6:]
        fixed = self.__dict__.get("_fixed_expert")
        E = fixed if fixed is not None and fixed[0] == (R, S, A) and k_expert not in td.keys() else None
        E = E[1] if E is not None else self._sample_weights(td.get(k_expert), R, S, A, expert=True)
        P = self._sample_weights(td.get(k_policy), R, S, A, expert=False) if self.needs_policy_batch else None
        chi2 = self.divergence == "chi2"
        c4 = 1.0 / (4 * self.alpha) if chi2 else 0.0
        wE = E["w"]
        if P is None:
            out = {k: E[k] for k in ("sa", "s2", "c")}
            out["wl"] = wE
            out["wp"] = wE * c4 if chi2 else None
            out["wv"] = wE if self.second_term == "value_expert" else None
            DE = E["D"]
            out["Dl"] = DE
            out["Dp"] = None if DE is None or not chi2 else DE * c4
            out["Dv"] = DE if self.second_term == "value_expert" else None
        else:
            out = {}
            for k in ("sa", "s2"):
                out[k] = np.concatenate([E[k], P[k]], axis=1)
            out["c"] = None if E["c"] is None else np.concatenate([E["c"], P["c"]], axis=1)
            zP = np.zeros_like(P["w"])
            half = np.concatenate([0.5 * wE, 0.5 * P["w"]], axis=1)
            expert_only = np.concatenate([wE, zP], axis=1)
            out["wl"] = expert_only
            mix = self.mixture and chi2
            out["wp"] = None if not chi2 else (half if mix else expert_only) * c4
            out["wv"] = {"value": half, "value_expert": expert_only}.get(self.second_term)
            DE, DP = E["D"], P["D"]
            Dh = None if DE is None else 0.5 * (DE + DP)
            out["Dl"] = DE
            out["Dp"] = None if DE is None or not chi2 else (Dh if mix else DE) * c4
            out["Dv"] = {"value": Dh, "value_expert": DE}.get(self.second_term)
        out["D0"] = None
        if self.second_term == "v0":
            out["D0"] = (1 - self.gamma) * np.broadcast_to(self._nu0, (R, S)) if self._nu0 is not None else E["D0"]
        return out
