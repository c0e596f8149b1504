"""IQ-Learn on a tabular soft Q ``Q_r[R, S, A]`` (Q-CIRL's inverse step), as a TorchRL ``LossModule``.

Also :func:`recovered_reward`, the inverse soft Bellman map of eq. (2.23) that turns a learned
``Q_r`` back into a reward.

Modules (every name importable from here): the loss, its forward and closed-form gradient here; the weights of
its expectations in :mod:`~cirl_rl.tabular.objectives.iq_learn_weights`; the fixed expert and the fused step
in :mod:`~cirl_rl.tabular.objectives.iq_learn_fixed`; :func:`recovered_reward` in
:mod:`~cirl_rl.tabular.objectives.iq_learn_reward`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from ...model.modules import TabularSoftQ, soft_state_value
from ._discount import DiscountedLoss
from .iq_learn_fixed import IQLearnFixedExpert
from .iq_learn_reward import recovered_reward
from .iq_learn_weights import _POW, _flat, _gamma_pow  # noqa: F401  (importable from here as before)

__all__ = ["IQLearnLoss", "recovered_reward"]

_DIVERGENCES = ("chi2", "plain")
_SECOND_TERMS = ("value_expert", "value", "v0")
_ABSORBING = ("self_loop", "zero")


class IQLearnLoss(IQLearnFixedExpert, DiscountedLoss):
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
