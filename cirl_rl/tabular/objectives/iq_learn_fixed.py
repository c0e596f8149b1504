"""The fixed expert of :class:`~cirl_rl.tabular.objectives.iq_learn.IQLearnLoss`: its merged items, the constant
part of the gradient, and the fused SGD step on ``Q_r`` (eq. (2.33)), the Q-CIRL training hot path.

:class:`IQLearnFixedExpert` holds the expert expectations of a fixed set of demonstrations
(:meth:`~IQLearnFixedExpert.fix_expert`), precomputes everything of the closed-form gradient (eq. (2.28))
but ``Q_r`` and ``pi`` once (:meth:`~IQLearnFixedExpert._fixed_plan`), and steps ``Q_r`` in place on numpy
views (:meth:`~IQLearnFixedExpert.step_`).
"""

from __future__ import annotations

from typing import Self

import numpy as np
from tensordict import TensorDict, TensorDictBase

from .iq_learn_weights import IQLearnWeights

__all__ = ["IQLearnFixedExpert"]


class IQLearnFixedExpert(IQLearnWeights):
    """Mixin of :class:`~cirl_rl.tabular.objectives.iq_learn.IQLearnLoss`: the fixed expert and the fused step.

    Uses the loss's weights (:class:`~cirl_rl.tabular.objectives.iq_learn_weights.IQLearnWeights`), its
    ``grad_`` (the general closed-form gradient, where the plan does not apply) and its numpy views.
    """

    def fix_expert(self, expert: TensorDictBase | None) -> Self:
        """Hold the expert expectations of ``expert`` ``[R, N, T]`` (e.g. all the demonstrations): later
        inputs without an ``"expert"`` entry use them. Identical transitions are merged, their weights
        summed (the loss is linear in the weights), so a large fixed set costs what its distinct
        ``(s, a, s')`` cost; ``None`` releases it."""
        self.__dict__.pop("_plan_cache", None)
        if expert is None:
            self.__dict__.pop("_fixed_expert", None)
            return self
        R, S, A = self.qvalue.Q.shape
        E = self._sample_weights(expert, R, S, A, expert=True)
        c = np.ones_like(E["w"]) if E["c"] is None else E["c"]
        key = (E["sa"].astype(np.int64) * (R * S) + E["s2"]) * 2 + (c > 0)
        rows = []
        for r in range(R):  # once per run, at set-up
            keep = E["w"][r] > 0
            u, inv = np.unique(key[r][keep], return_inverse=True)
            rows.append((u, np.bincount(inv, E["w"][r][keep], minlength=len(u))))
        n = max(max(len(u) for u, _ in rows), 1)
        sa, s2 = np.empty((R, n), dtype=np.int64), np.empty((R, n), dtype=np.int64)
        w, cc = np.zeros((R, n)), np.zeros((R, n))
        off_sa, off_s = self._offsets(R, S, A)
        for r, (u, ww) in enumerate(rows):
            m = len(u)
            sa[r, :m], s2[r, :m], cc[r, :m], w[r, :m] = (u // 2) // (R * S), (u // 2) % (R * S), u % 2, ww
            sa[r, m:], s2[r, m:] = off_sa[r, 0], off_s[r, 0]   # padding: weight 0
        out = dict(E, sa=sa, s2=s2, w=w, c=None if E["c"] is None else cc)
        self.__dict__["_fixed_expert"] = ((R, S, A), out)
        return self

    def step_(self, td: TensorDictBase | None, lr: float, pi: np.ndarray | None = None) -> None:
        """One SGD step ``Q_r <- Q_r - lr grad`` (eq. (2.33)) in place, with the gradient of :meth:`grad_`,
        without going through ``Q_r.grad`` (the training hot path).

        With the expert fixed (:meth:`fix_expert`) and no policy batch needed (``second_term`` is
        ``"value_expert"`` or ``"v0"``, no chi2 mixture), ``td`` may be ``None``: everything but ``Q_r``
        and ``pi`` is constant, precomputed once (see :meth:`_fixed_plan`). Otherwise this is
        :meth:`grad_` then the step. ``pi``: ``exp(log_policy())`` as a numpy ``[R, S, A]`` array, if the
        caller has it."""
        q = self._view("q", self.qvalue.Q)
        G = self._fixed_grad(td, pi)
        if G is None:
            if td is None:
                raise ValueError("IQLearnLoss.step_: no input batches and no fixed expert for this loss's options; "
                                 "call fix_expert(demos) or pass the 'expert' (and 'policy') batches")
            self.grad_(td)
            G = self.qvalue.Q.grad.numpy()
        q -= lr * G.reshape(q.shape)

    def _fixed_plan(self, R: int, S: int, A: int):
        """The constant part of the gradient for the fixed expert (``None`` where it does not apply).

        The exit self-transitions become items ``(exit, a, exit)`` like any other (weights ``D / A``,
        ``c = 1``), so that every term is a sum over items ``i`` with ``x_i = Q(sa_i) - gamma c_i V(s2_i)``,
        ``g_i = 2 w_p x_i - w_l``: ``GQ = bincount(sa, g)``, ``GV = bincount(s(sa), w_v) + D0`` and, without
        targets, ``GV -= gamma bincount(s2, c (g + w_v))``. With targets ``V(s')`` is constant and
        ``GQ = 2 W_p(s, a) Q(s, a) - bincount(sa, 2 gamma w_p c V(s2)) - W_l(s, a)``: one bincount over
        the items whose ``w_p c`` is not zero, the rest on the tables."""
        fixed = self.__dict__.get("_fixed_expert")
        if fixed is None or fixed[0] != (R, S, A) or self.needs_policy_batch:
            return None
        key = (id(fixed[1]), self.gamma, self.alpha, self.divergence, self.second_term, self.use_targets,
               self.absorbing, self.qvalue.Q.dtype)
        c = self.__dict__.get("_plan_cache")
        if c is not None and c[0] == key:
            return c[1]
        W = self.weights(TensorDict({}, batch_size=[R]))
        n = W["sa"].size
        sa, s2 = W["sa"].ravel(), W["s2"].ravel()
        cc = np.ones(n) if W["c"] is None else W["c"].ravel()
        zero = np.zeros(n)
        wl = W["wl"].ravel()
        wp = zero if W["wp"] is None else W["wp"].ravel()
        wv = zero if W["wv"] is None else W["wv"].ravel()
        if W["Dl"] is not None:                                                  # exits as self-transition items
            rs = np.flatnonzero(W["Dl"].ravel())                                 # run-stacked exit states r * S + s
            xs = (rs[:, None] * A + np.arange(A)).ravel()
            x2 = rs.repeat(A)
            per = lambda D: np.zeros(xs.size) if D is None else D.ravel()[rs].repeat(A) / A  # noqa: E731
            sa, s2 = np.concatenate([sa, xs]), np.concatenate([s2, x2])
            cc = np.concatenate([cc, np.ones(xs.size)])
            wl, wp, wv = (np.concatenate([u, per(D)]) for u, D in ((wl, W["Dl"]), (wp, W["Dp"]), (wv, W["Dv"])))
        keep = (wl != 0) | (wp != 0) | (wv != 0)                                 # drop the padding
        sa, s2, cc, wl, wp, wv = (u[keep] for u in (sa, s2, cc, wl, wp, wv))
        RS, RSA, g = R * S, R * S * A, self.gamma
        GV = np.bincount(sa // A, wv, minlength=RS)
        if W["D0"] is not None:
            GV = GV + W["D0"].ravel()
        plan = {"GV": GV.reshape(RS, 1), "targets": self.use_targets,
                "ones": np.ones(A, dtype=self.qvalue.Q.detach().numpy().dtype)}
        if self.use_targets:
            coef = 2 * g * wp * cc
            on = coef != 0
            plan.update(Wp2=np.bincount(sa, 2 * wp, minlength=RSA), Wl=np.bincount(sa, wl, minlength=RSA),
                        sa=sa[on], s2=s2[on], coef=coef[on], chi2=bool(on.any() or wp.any()))
        else:
            plan.update(sa=sa, s2=s2, gc=g * cc, wp2=2 * wp, wl=wl, wv=wv)
        self.__dict__["_plan_cache"] = (key, plan)
        return plan

    def _fixed_grad(self, td: TensorDictBase | None, pi: np.ndarray | None) -> np.ndarray | None:
        """``d loss_qvalue / d Q_r`` ``[R * S, A]`` (float64) on the fixed expert's plan; ``None`` where the
        plan does not apply (an ``"expert"`` entry in ``td``, a policy batch needed, no fixed expert)."""
        Qp = self.qvalue.Q
        R, S, A = Qp.shape
        if td is not None and self._keys()[6] in td.keys():
            return None
        plan = self._fixed_plan(R, S, A)
        if plan is None:
            return None
        q = self._view("q", Qp)
        log_pi = self._view("log_pi", self._log_policy())
        if pi is None:
            pi = np.exp(log_pi)
        RS, RSA = R * S, R * S * A
        # V = sum_a pi (Q - beta log pi), eq. (2.26): a product and a matrix-vector sum over the actions
        buf = log_pi * -self.beta
        buf += q
        buf *= pi
        V = buf.reshape(RS, A) @ plan["ones"]
        qf = q.reshape(-1)
        if plan["targets"]:
            if plan["chi2"]:
                G = plan["Wp2"] * qf
                G -= plan["Wl"]
                if plan["sa"].size:
                    G -= np.bincount(plan["sa"], plan["coef"] * V[plan["s2"]], minlength=RSA)
            else:
                G = -plan["Wl"]
            GV = plan["GV"]
        else:
            x = qf[plan["sa"]] - plan["gc"] * V[plan["s2"]]
            gi = plan["wp2"] * x
            gi -= plan["wl"]
            G = np.bincount(plan["sa"], gi, minlength=RSA)
            gi += plan["wv"]
            gi *= plan["gc"]
            GV = plan["GV"] - np.bincount(plan["s2"], gi, minlength=RS).reshape(-1, 1)
        G = G.reshape(RS, A)
        G += GV * pi.reshape(RS, A)
        return G
