"""IQ-Learn on a tabular soft Q ``Q_r[R, S, A]`` (Q-CIRL's inverse step), as a TorchRL ``LossModule``.

Also :func:`recovered_reward`, the inverse soft Bellman map of eq. (2.23) that turns a learned
``Q_r`` back into a reward.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from ...model.modules import TabularSoftQ, soft_state_value
from ._discount import DiscountedLoss

__all__ = ["IQLearnLoss", "recovered_reward"]

_DIVERGENCES = ("chi2", "plain")
_SECOND_TERMS = ("value_expert", "value", "v0")
_ABSORBING = ("self_loop", "zero")
_POW: dict = {}


def _gamma_pow(gamma: float, n: int) -> np.ndarray:
    """``gamma^k`` for ``k = 0 .. n - 1`` at least (float64, cached)."""
    tab = _POW.get(gamma)
    if tab is None or tab.shape[0] < n:
        tab = _POW[gamma] = gamma ** np.arange(max(n, 256), dtype=np.float64)
    return tab


def _flat(x: torch.Tensor, R: int) -> np.ndarray:
    return x.detach().numpy().reshape(R, -1)


class IQLearnLoss(DiscountedLoss):
    """Inverse soft-Q learning (IQ-Learn, Garg et al. 2021) on a tabular ``Q_r``, eq. (2.25)-(2.28).

    The objective to maximise (eq. (2.25)) is

    ``J(Q_r) = E_{mu_E}[phi(Q_r(s, a) - gamma V_r^pi(s'))] - (second term)``,
    ``V_r^pi(s) = sum_a pi(a|s) (Q_r(s, a) - beta log pi(a|s))`` (eq. (2.26)),

    and ``loss_qvalue = -J`` is the loss to minimise, summed over the runs ``R`` so that each run's
    gradient is its own. ``x = Q_r(s, a) - gamma V_r^pi(s')`` is the implicit reward of the transition.

    ``pi`` is whatever ``log_policy()`` returns, held constant (detached): in Q-CIRL it is
    ``softmax((Q_r - xi^T Q_Psi) / beta)`` (eq. (2.5), (2.24)). For ``pi = softmax(Q_r / beta)`` the
    gradient ``d V / d Q_r(s, a) = pi(a|s)`` is that of ``beta logsumexp(Q_r / beta)`` (the maximum over
    ``pi`` of ``V_r^pi``), so nothing is lost by holding it.

    ``divergence``:
        * ``"chi2"``: ``phi(x) = x - x^2 / (4 alpha)``, IQ-Learn's concave chi-squared form. The thesis
          writes ``phi(x) = x + x^2 / (4 alpha)`` in the text of §2.5.1 and in eq. (2.27), inside a max:
          that objective is unbounded above; the sign is a slip (the reference code subtracts the
          square), and the ``1 - V`` of eq. (2.28) should read ``1 - x / (2 alpha)`` in ``d phi``.
        * ``"plain"``: ``phi(x) = x`` (the total-variation / unregularised IQ objective).

    ``second_term`` (the ``(1 - gamma) E_{nu0}[V(s_0)]`` of eq. (2.25) and its estimates):
        * ``"v0"``: ``(1 - gamma) E_{nu0}[V_r^pi(s_0)]``, with ``nu0`` exactly if given, else over the
          expert episodes' start states (``step_count == 0``). With ``use_targets=True`` only ``V(s_0)``
          carries gradient, so the step is not the gradient of any objective and its fixed point is
          biased (measured: the imitation error is 4x that of ``"value_expert"``); use it with
          ``use_targets=False``;
        * ``"value_expert"`` (default): ``E_{mu_E}[V_r^pi(s) - gamma V_r^pi(s')]`` on the expert
          transitions (eq. (2.27)); on whole trajectories that end in an exit its value telescopes to
          the ``"v0"`` estimate on the expert's start states (either absorbing convention), and with
          ``use_targets=False`` so does its gradient;
        * ``"value"``: the same expectation over the mixture ``rho = (mu_E + mu_pi) / 2`` of the expert
          and the policy transitions (any occupancy from ``nu0`` gives ``(1 - gamma) E_{nu0}[V]``).

    ``mixture=True`` takes the chi2 penalty ``E[x^2] / (4 alpha)`` over ``rho = (mu_E + mu_pi) / 2``
    (LS-IQ, Al-Hafez et al. 2023) instead of the expert transitions alone; the linear term
    ``E_{mu_E}[x]`` stays on the expert.

    Weights (the expectations). An expert step at time ``t = step_count`` weighs
    ``(1 - gamma) gamma^t / E`` (eq. (2.28)), ``E`` being the number of expert episodes that start
    (``step_count == 0``) in the run's batch; padded steps (``mask`` False) weigh 0. The policy batch is
    a stream whose episodes continue across batches, so it may hold no start: its steps weigh
    ``(1 - gamma) gamma^t`` divided by the run's total weight (self-normalised, sums to 1), the
    renewal-ratio estimate of ``mu_pi``. In the mixtures each half gets weight 1/2.

    ``absorbing`` (exits, ``terminal[S]`` or ``("next", "terminated")``):
        * ``"self_loop"`` (default): an exit is an absorbing state. A transition into it bootstraps
          from the learned ``V_r^pi(exit)``, and the continuation mass (``gamma^(t+1) / (1 - gamma)``
          discounted steps after entering at step ``t``, ``gamma^(t+1)`` in occupancy units, the Gamma
          vector of eq. (3.1)) enters every expectation through self-transitions
          ``(exit, a, exit)``, spread uniformly over the actions ``a`` (the expert's actions at an exit
          are not observed; uniform is the soft-optimal choice at an absorbing state whose reward does
          not depend on the action, and what :func:`~cirl_rl.model.estimation.empirical_occupancy` gives the
          tail). ``Q_r`` at the exits is learned, and :func:`recovered_reward` at an exit is
          ``Q_r(exit, a) - gamma V_r^pi(exit)``, consistent with the transitions into it.
        * ``"zero"``: ``V_r^pi(s') = 0`` after a terminated transition and no exit mass: IQ-Learn's
          default, known to bias the recovered reward (IQ-Learn issue #15, LS-IQ).

    ``use_targets=True`` holds ``V_r^pi(s')`` constant (no gradient), as eq. (2.28) does, in every term;
    ``False`` lets the gradient flow through ``V_r^pi(s')`` too (the full gradient of ``-J``).

    The input is a TensorDict with ``batch_size [R]`` holding ``"expert"`` ``[R, B, T]`` (whole
    trajectories, with ``mask``) and, for ``second_term="value"`` or ``mixture=True``, ``"policy"``
    ``[R, N, T]``, both in the :class:`~cirl_rl.tabular.collectors.TabularCollector` layout
    (``observation``, ``action``, ``("next", "observation")``, ``("next", "terminated")``,
    ``step_count``, optional ``mask``). :meth:`grad_` writes ``d loss_qvalue / d Q_r`` into
    ``Q_r.grad`` in closed form on numpy views (the training hot path); it equals autograd through
    :meth:`forward` (tested). Gamma is set by :meth:`make_value_estimator` (default 0.9).

    Args:
        qvalue: the :class:`~cirl_rl.model.modules.TabularSoftQ` ``Q_r[R, S, A]``.
        log_policy: callable returning ``log pi[R, S, A]``.
        beta: temperature of the entropy regulariser.
        divergence: ``"chi2"`` or ``"plain"``.
        alpha: the chi2 coefficient (the thesis's 0.5); larger is a weaker penalty.
        second_term: ``"value_expert"``, ``"value"`` or ``"v0"``.
        use_targets: hold ``V_r^pi(s')`` constant.
        mixture: chi2 penalty over the expert + policy mixture.
        absorbing: ``"self_loop"`` or ``"zero"``.
        nu0: ``[S]`` initial distribution for ``second_term="v0"`` (default: the expert's start states).
        terminal: ``[S]`` bool exits; default: read ``("next", "terminated")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from cirl_rl.model.modules import TabularSoftQ
        >>> q = TabularSoftQ(1, 2, 1)
        >>> q.Q.data[:] = torch.tensor([[[1.0], [0.0]]])
        >>> loss = IQLearnLoss(q, lambda: torch.zeros(1, 2, 1), beta=0.1, divergence="plain",
        ...                    second_term="v0", absorbing="zero").make_value_estimator(gamma=0.5)
        >>> expert = TensorDict({"observation": torch.tensor([[[0]]]), "action": torch.tensor([[[0]]]),
        ...                      ("next", "observation"): torch.tensor([[[1]]]),
        ...                      ("next", "terminated"): torch.tensor([[[[True]]]]),
        ...                      "step_count": torch.tensor([[[[0]]]])}, batch_size=[1, 1, 1])
        >>> out = loss(TensorDict({"expert": expert}, batch_size=[1]))
        >>> out["loss_qvalue"].item()  # -(1 - gamma) x + (1 - gamma) V(s_0), x = 1, V(s_0) = 1
        0.0
    """

    @dataclass
    class _AcceptedKeys:
        expert: str = "expert"
        policy: str = "policy"
        observation: str = "observation"
        action: str = "action"
        next_observation: tuple = ("next", "observation")
        terminated: tuple = ("next", "terminated")
        step_count: str = "step_count"
        mask: str = "mask"

    default_keys = _AcceptedKeys
    default_value_estimator = None

    def __init__(self, qvalue: TabularSoftQ, log_policy: Callable[[], torch.Tensor], beta: float, *,
                 divergence: str = "chi2", alpha: float = 0.5, second_term: str = "value_expert",
                 use_targets: bool = True, mixture: bool = False, absorbing: str = "self_loop",
                 nu0: torch.Tensor | None = None, terminal: torch.Tensor | None = None):
        super().__init__()
        for name, val, ok in (("divergence", divergence, _DIVERGENCES), ("second_term", second_term, _SECOND_TERMS),
                              ("absorbing", absorbing, _ABSORBING)):
            if val not in ok:
                raise ValueError(f"IQLearnLoss: {name}={val!r}; choose one of {', '.join(map(repr, ok))}")
        if divergence == "chi2" and not alpha > 0:
            raise ValueError(f"IQLearnLoss: alpha (the chi2 coefficient) must be > 0, got {alpha}")
        S = qvalue.Q.shape[1]
        for name, x in (("nu0", nu0), ("terminal", terminal)):
            if x is not None and tuple(x.shape) != (S,):
                raise ValueError(f"IQLearnLoss: {name} must have shape [{S}] (one entry per state), "
                                 f"got {tuple(x.shape)}")
        self._tensor_keys = self._AcceptedKeys()
        self.qvalue = qvalue
        self._log_policy = log_policy
        self.beta = float(beta)
        self.divergence, self.alpha, self.second_term = divergence, float(alpha), second_term
        self.use_targets, self.mixture, self.absorbing = bool(use_targets), bool(mixture), absorbing
        self._nu0 = None if nu0 is None else nu0.detach().to(torch.float64).numpy()
        self._terminal = None if terminal is None else terminal.detach().bool().numpy()
        self.gamma = 0.9

    @property
    def needs_policy_batch(self) -> bool:
        """True when the input must hold a ``"policy"`` batch (``second_term="value"`` or the chi2 mixture)."""
        return self.second_term == "value" or (self.mixture and self.divergence == "chi2")

    # ------------------------------------------------------------------ weights (no gradient)
    def _sample_weights(self, td: TensorDictBase, R: int, S: int, A: int, expert: bool) -> dict:
        """Per-transition occupancy weights of one batch, flattened per run (see the class docstring)."""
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

    def set_keys(self, **kwargs) -> IQLearnLoss:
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

    def fix_expert(self, expert: TensorDictBase | None) -> IQLearnLoss:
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

    # ------------------------------------------------------------------ fixed expert: the fused step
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

    # ------------------------------------------------------------------ loss
    def forward(self, td: TensorDictBase) -> TensorDict:
        Q = self.qvalue.Q
        R, S, A = Q.shape
        g = self.gamma
        W = {k: (None if v is None else torch.from_numpy(np.ascontiguousarray(v))) for k, v in self.weights(td).items()}
        dt = Q.dtype
        cast = {k: (v.to(dt) if v is not None and v.is_floating_point() else v) for k, v in W.items()}
        log_pi = self._log_policy().detach().to(dt)
        V = soft_state_value(Q, log_pi, self.beta)                             # eq. (2.26), [R, S]
        Vn = V.detach() if self.use_targets else V
        Qf, Vf, Vnf = Q.reshape(-1), V.reshape(-1), Vn.reshape(-1)
        Vnext = Vnf[cast["s2"]]
        if cast["c"] is not None:
            Vnext = Vnext * cast["c"]
        x = Qf[cast["sa"]] - g * Vnext                                          # implicit reward
        lin = (cast["wl"] * x).sum(1)
        pen = torch.zeros_like(lin) if cast["wp"] is None else (cast["wp"] * x * x).sum(1)
        val = torch.zeros_like(lin)
        if cast["wv"] is not None:
            val = val + (cast["wv"] * (Vf[cast["sa"] // A] - g * Vnext)).sum(1)
        x_mass = cast["wl"].sum(1)
        if cast["Dl"] is not None:                                              # exit self-transitions
            xd = Q - g * Vn.unsqueeze(-1)
            lin = lin + (cast["Dl"].unsqueeze(-1) / A * xd).sum((1, 2))
            x_mass = x_mass + cast["Dl"].sum(1)
            if cast["Dp"] is not None:
                pen = pen + (cast["Dp"].unsqueeze(-1) / A * xd * xd).sum((1, 2))
            if cast["Dv"] is not None:
                val = val + (cast["Dv"] * (V - g * Vn)).sum(1)
        if cast["D0"] is not None:
            val = val + (cast["D0"] * V).sum(1)
        per_run = pen - lin + val
        return TensorDict({
            "loss_qvalue": per_run.sum(),
            "loss_expert": (pen - lin).mean().detach(),     # -E_{mu_E}[phi(x)] (penalty over the mixture if set)
            "loss_value": val.mean().detach(),              # the second term
            "chi2": pen.mean().detach(),                    # E[x^2] / (4 alpha)
            "reward_expert": (lin / x_mass.clamp_min(1e-12)).mean().detach(),  # mean implicit reward on mu_E
        }, batch_size=[])

    # ------------------------------------------------------------------ closed-form gradient
    def grad_(self, td: TensorDictBase) -> torch.Tensor:
        """Write ``d loss_qvalue / d Q_r`` into ``Q_r.grad`` in closed form (eq. (2.28) and its variants).

        With ``x = Q(s, a) - gamma c V(s')`` and ``dV(s) / dQ(s, a) = pi(a|s)``, each item adds
        ``g = -w_l + 2 w_p x`` to ``Q(s, a)``, ``w_v`` to ``V(s)`` and, without targets,
        ``-gamma c (g + w_v)`` to ``V(s')``; the state gradients reach ``Q`` through ``pi``. Runs on
        numpy views; returns the implicit rewards ``x[R, n]`` of the items.
        """
        Qp = self.qvalue.Q
        R, S, A = Qp.shape
        g = self.gamma
        W = self.weights(td)
        q = Qp.detach().numpy()
        log_pi = self._log_policy().detach().numpy()
        pi = np.exp(log_pi)
        V = np.einsum("rsa,rsa->rs", pi, q - self.beta * log_pi)               # eq. (2.26)
        qf, Vf = q.reshape(-1), V.reshape(-1)
        Vnext = np.take(Vf, W["s2"])
        c = W["c"]
        if c is not None:
            Vnext *= c
        x = np.take(qf, W["sa"])
        x -= g * Vnext
        gi = -W["wl"] if W["wp"] is None else 2 * W["wp"] * x - W["wl"]
        GQ = np.bincount(W["sa"].ravel(), gi.ravel(), minlength=R * S * A)
        if W["wv"] is None:
            GV = np.zeros(R * S)
        else:   # the V(s) of the value term: its weights summed over the actions of s
            GV = np.bincount(W["sa"].ravel(), W["wv"].ravel(), minlength=R * S * A).reshape(R, S, A).sum(-1).ravel()
        if not self.use_targets:
            gn = gi if W["wv"] is None else gi + W["wv"]
            if c is not None:
                gn = gn * c
            GV -= g * np.bincount(W["s2"].ravel(), gn.ravel(), minlength=R * S)
        GQ = GQ.reshape(R, S, A)
        GV = GV.reshape(R, S)
        if W["Dl"] is not None:                                                 # exit self-transitions
            gd = np.broadcast_to(-W["Dl"][..., None] / A, (R, S, A))
            if W["Dp"] is not None:
                gd = gd + 2 * (W["Dp"][..., None] / A) * (q - g * V[..., None])
            GQ += gd
            dv = 0.0 if W["Dv"] is None else W["Dv"]
            GV += dv
            if not self.use_targets:
                GV -= g * (gd.sum(-1) + dv)
        if W["D0"] is not None:
            GV += W["D0"]
        grad = GQ + GV[..., None] * pi
        Qp.grad = torch.from_numpy(grad.astype(q.dtype, copy=False))
        return torch.from_numpy(x)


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
