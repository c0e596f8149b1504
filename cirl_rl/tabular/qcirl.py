"""Q-CIRL (Algorithm 3, §2.5): IQ-Learn on ``Q_r`` plus a constraint critic ``Q_Psi``, as a critic of the
one loop (``loss.q=iq_learn``). The reward is implicit in ``Q_r``; the loop's dual step on ``xi`` is the
same object as SGDA-CIRL's (eq. (2.32)), fed the policy's sampled cost expectation.

One :meth:`QCIRLCritic.update`:

1. ``Q_Psi <- Q_Psi - eta_qc grad`` of the TD loss on the constraint cost under ``pi`` (eq. (2.29)-(2.31)),
   on the policy batch with its exploring trajectories (a critic that sees only on-policy actions goes
   stale, ``docs/results.md``);
2. ``Q_r <- Q_r - eta_q grad`` of the IQ-Learn loss (eq. (2.28), (2.33)) on the expert transitions (all of
   them, merged and weighted, or ``expert.batch`` trajectories per run) and, for the estimates that read
   it, the on-policy batch.

The policy step reads :meth:`policy_q` ``= Q_r - xi^T Q_Psi`` (eq. (2.24)); soft policy iteration makes
``pi = softmax(Q / beta)`` (eq. (2.5)). The reward is recovered as ``r = Q_r - gamma E_{s'} V_r^pi(s')``
(eq. (2.23)) through the model, for evaluation only.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from ..core.config import Config, ConfigError
from ..model.modules import ConstraintTerm, TabularCostQ
from .critics import CRITICS, BuildContext, Critic, CriticSpec, check_options, config_errors, make_qvalue
from .objectives._discount import numpy_view
from .objectives.constraint_q import ConstraintQLoss
from .objectives.iq_learn import IQLearnLoss, recovered_reward

__all__ = ["QCIRLCritic", "RewardHeadCritic"]


def _sgd_(param: torch.nn.Parameter, lr: float) -> None:
    """``p <- p - lr grad`` in place (numpy view on CPU)."""
    if param.device.type == "cpu":
        p = param.detach().numpy()
        p -= lr * param.grad.numpy()
    else:
        param.data.add_(param.grad, alpha=-lr)


class QCIRLCritic(Critic):
    """The critic of Algorithm 3: ``Q_r`` by IQ-Learn, ``Q_Psi`` by TD (see the module docstring).

    Args:
        qvalue: ``Q_r`` (:class:`~cirl_rl.model.modules.TabularSoftQ`). cost_q: ``Q_Psi`` (``None`` without constraints
            or with ``loss.constraint_q=none``, then ``Q_Psi = 0``). iq: the :class:`IQLearnLoss`.
        constraint_q: the :class:`ConstraintQLoss`. constraint: the multipliers ``xi``.
        eta_q, eta_qc: the steps of ``Q_r`` and ``Q_Psi``. explore_batch: the exploring envs at the end of
            each run's batch (``Q_Psi`` reads them, IQ-Learn's policy terms do not).
        full_expert: the expert expectations come from all demonstrations (fixed in the loss).
    """

    needs_expert_batch = True
    etas = ("eta_q", "eta_qc")

    def __init__(self, qvalue, cost_q: TabularCostQ | None, iq: IQLearnLoss, constraint_q: ConstraintQLoss | None,
                 constraint: ConstraintTerm, eta_q: float, eta_qc: float, explore_batch: int = 0,
                 full_expert: bool = True, beta: float = 0.1, gamma: float = 0.9, log_probs=None):
        self.qvalue, self.cost_q, self.iq, self.constraint_q, self.constraint = qvalue, cost_q, iq, constraint_q, \
            constraint
        self.eta = {"eta_q": float(eta_q), "eta_qc": float(eta_qc)}
        self.explore_batch, self.full_expert = int(explore_batch), bool(full_expert)
        self.beta, self.gamma, self._log_probs = float(beta), float(gamma), log_probs
        self.needs_samples = constraint_q is not None or iq.needs_policy_batch
        self.needs_expert_batch = not full_expert
        self.averaged = {"Q_r": (lambda: self.qvalue.Q, False)}

    def set_eta(self, name: str, value: float) -> None:
        if name not in self.eta:
            raise KeyError(name)
        self.eta[name] = float(value)

    def _iq_input(self, batch, expert) -> TensorDict:
        R = self.qvalue.Q.shape[0]
        td = TensorDict({}, batch_size=[R])
        if expert is not None:
            td.set("expert", expert)
        if self.iq.needs_policy_batch:
            td.set("policy", batch[:, : batch.batch_size[1] - self.explore_batch] if self.explore_batch else batch)
        return td

    def update(self, batch, expert=None) -> dict[str, Any]:
        if self.qvalue.Q.device.type != "cpu":
            return self._update_torch(batch, expert)
        # both losses read the same pi (the policy step comes after): exp(log pi) once, on a numpy view
        pi = None
        if self._log_probs is not None and self.iq._log_policy is self._log_probs and (
                self.constraint_q is None or self.constraint_q._log_policy is self._log_probs):
            pi = np.exp(self._view("log_pi", self._log_probs()))
        if self.constraint_q is not None:           # eq. (2.31): TD on the constraint cost, all envs
            self.constraint_q.step_(batch, self.eta["eta_qc"], pi)
        # eq. (2.33): one IQ-Learn step on Q_r; all demonstrations fixed in the loss: nothing to assemble
        td = None if self.full_expert and not self.iq.needs_policy_batch else self._iq_input(batch, expert)
        self.iq.step_(td, self.eta["eta_q"], pi)
        return {}

    def _update_torch(self, batch, expert=None) -> dict[str, Any]:
        if self.constraint_q is not None:
            self.constraint_q.grad_(batch)
            _sgd_(self.cost_q.Q, self.eta["eta_qc"])
        self.iq.grad_(self._iq_input(batch, expert))
        _sgd_(self.qvalue.Q, self.eta["eta_q"])
        return {}

    def _view(self, name: str, t: torch.Tensor):
        return numpy_view(self, name, t)

    def policy_q(self) -> torch.Tensor:
        """``Q = Q_r - xi^T Q_Psi`` ``[R, S, A]`` (eq. (2.24)), a new tensor."""
        Q = self.qvalue.Q.detach()
        if self.cost_q is None:
            return Q
        Qp, xi = self.cost_q.Q, self.constraint.xi
        if Qp.shape[-1] != 1 or Q.device.type != "cpu" or xi.dtype != Q.dtype:
            return self.cost_q.combined(Q, xi.detach())
        # K = 1 on CPU: Q_r - xi Q_Psi on numpy views (the einsum's one product, the same values)
        out = self._view("q_psi", Qp)[..., 0] * self._view("xi", xi)[:, :, None]
        np.subtract(self._view("q_r", self.qvalue.Q), out, out=out)
        return torch.from_numpy(out)

    def recovered_reward(self, cmdp, averager) -> torch.Tensor:
        """``r = Q_r - gamma P V_r^pi`` ``[R, S, A]`` (eq. (2.23)) of the reported ``Q_r`` and policy, through
        the model (evaluation only)."""
        Q = averager.get("Q_r").to(torch.float64)
        log_pi = averager.get("policy").to(torch.float64).clamp_min(1e-300).log()
        return recovered_reward(Q, log_pi, self.beta, self.gamma, P=cmdp.P.to(torch.float64), terminal=cmdp.terminal)

    def diagnostics(self, batch, expert=None) -> dict[str, torch.Tensor]:
        out = {}
        with torch.no_grad():
            if batch is not None or not self.iq.needs_policy_batch:
                iq = self.iq(self._iq_input(batch, expert))
                out.update({k: iq.get(k) for k in iq.keys() if k != "loss_qvalue"})
                out["loss_qvalue"] = iq.get("loss_qvalue")
            if self.constraint_q is not None and batch is not None:
                out["loss_constraint_q"] = self.constraint_q(batch).get("loss_qvalue")
        return out

    def state_dict(self):
        st = {"Q": self.qvalue.Q.detach().clone()}
        if self.cost_q is not None:
            st["Q_psi"] = self.cost_q.Q.detach().clone()
        return st

    def load_state_dict(self, st):
        with torch.no_grad():
            self.qvalue.Q.copy_(st["Q"])
            if self.cost_q is not None and "Q_psi" in st:
                self.cost_q.Q.copy_(st["Q_psi"])


def _check(cfg: Config) -> None:
    check_options("loss.q_kwargs", IQLearnLoss, cfg.loss.q_kwargs, skip=3)
    for k in ("nu0", "terminal"):
        if k in cfg.loss.q_kwargs:
            raise ConfigError(f"config key 'loss.q_kwargs.{k}' comes from the world; drop it")
    check_options("loss.constraint_q_kwargs", ConstraintQLoss, cfg.loss.constraint_q_kwargs, skip=3)
    if cfg.dual.reward != "none":
        raise ConfigError(f"config key 'dual.reward' is {cfg.dual.reward!r}, but loss.q=iq_learn has no reward weights "
                          f"(its reward is implicit in Q_r, eq. (2.23)); set dual.reward=none")
    try:
        IQLearnLoss(_Probe(), lambda: None, float(cfg.beta), **cfg.loss.q_kwargs)
    except ValueError as e:
        raise ConfigError(f"config key 'loss.q_kwargs': {e}") from None


class _Probe:
    """A stand-in ``Q`` module so that the loss's option checks run before the world is loaded."""

    class _Q:
        shape = (1, 1, 1)

    Q = _Q()

    def parameters(self):
        return iter(())

    def named_parameters(self, *a, **k):
        return iter(())


def _build(ctx: BuildContext) -> QCIRLCritic:
    cfg, cmdp = ctx.cfg, ctx.cmdp
    log_pi = lambda: ctx.policy.log_probs  # noqa: E731
    qvalue = make_qvalue(ctx)
    iq = IQLearnLoss(qvalue, log_pi, float(cfg.beta), **cfg.loss.q_kwargs, nu0=cmdp.nu0.to(ctx.dtype),
                     terminal=cmdp.terminal).make_value_estimator(gamma=cmdp.gamma)
    cost_q, constraint_q = _cost_critic(ctx, log_pi)
    full = int(cfg.expert.batch) == 0
    if full:  # all demonstrations every iteration: their expectations are fixed, merged once
        iq.fix_expert(ctx.expert.demos)
    return QCIRLCritic(qvalue, cost_q, iq, constraint_q, ctx.constraint, cfg.optim.eta_q, cfg.optim.eta_qc,
                       explore_batch=int(cfg.collector.explore_batch), full_expert=full, beta=float(cfg.beta),
                       gamma=cmdp.gamma, log_probs=log_pi)


CRITICS["iq_learn"] = CriticSpec(_build, check=_check, learns_w=False)


class RewardHeadCritic(Critic):
    """Q-CIRL's critics for a learned reward head ``r_w = Phi w`` (``loss.q=iq_reward_head``, the state-only
    Q-CIRL): ``Q_r`` by soft TD on ``r_w`` alone (eq. (2.14)-(2.17) with ``r = r_w``, so ``Q_r`` is the soft Q
    of eq. (2.23)), ``Q_Psi`` by TD on the cost (eq. (2.29)-(2.31)), and the policy step reads
    ``Q_r - xi^T Q_Psi`` (eq. (2.24)). ``w`` itself moves by the IQ-Learn objective's gradient
    (``dual.reward=iq_chi2``, :class:`~cirl_rl.core.dual.IQRewardStep`), so the recovered reward is
    ``r_w``: a function of the state alone for state features.
    """

    etas = ("eta_q", "eta_qc")

    def __init__(self, qvalue, q_loss, cost_q: TabularCostQ | None, constraint_q: ConstraintQLoss | None,
                 constraint: ConstraintTerm, eta_q: float, eta_qc: float, state_only: bool):
        self.qvalue, self.q_loss, self.cost_q, self.constraint_q, self.constraint = qvalue, q_loss, cost_q, \
            constraint_q, constraint
        self.eta = {"eta_q": float(eta_q), "eta_qc": float(eta_qc)}
        self.state_only = bool(state_only)

    def set_eta(self, name: str, value: float) -> None:
        if name not in self.eta:
            raise KeyError(name)
        self.eta[name] = float(value)

    def update(self, batch, expert=None) -> dict[str, Any]:
        if self.constraint_q is not None:
            self.constraint_q.grad_(batch)
            _sgd_(self.cost_q.Q, self.eta["eta_qc"])
        self.q_loss.grad_(batch)
        _sgd_(self.qvalue.Q, self.eta["eta_q"])
        return {}

    def policy_q(self) -> torch.Tensor:
        """``Q = Q_r - xi^T Q_Psi`` ``[R, S, A]`` (eq. (2.24))."""
        Q = self.qvalue.Q.detach()
        return Q if self.cost_q is None else self.cost_q.combined(Q, self.constraint.xi.detach())

    def diagnostics(self, batch, expert=None) -> dict[str, torch.Tensor]:
        if batch is None:
            return {}
        with torch.no_grad():
            out = {"loss_qvalue": self.q_loss(batch).get("loss_qvalue")}
            if self.constraint_q is not None:
                out["loss_constraint_q"] = self.constraint_q(batch).get("loss_qvalue")
        return out

    state_dict = QCIRLCritic.state_dict
    load_state_dict = QCIRLCritic.load_state_dict


def _build_head(ctx: BuildContext) -> RewardHeadCritic:
    from ..model.features import is_state_only
    from .objectives import SoftQLoss

    cfg, cmdp = ctx.cfg, ctx.cmdp
    log_pi = lambda: ctx.policy.log_probs  # noqa: E731
    qvalue = make_qvalue(ctx)
    reward = ctx.reward
    q_loss = SoftQLoss(qvalue, log_pi, lambda: reward(), float(cfg.beta), normalise=cfg.loss.q_normalise,
                       **cfg.loss.q_kwargs)
    q_loss.make_value_estimator(gamma=cmdp.gamma)
    q_loss.set_terminal(cmdp.terminal)
    cost_q, constraint_q = _cost_critic(ctx, log_pi)
    return RewardHeadCritic(qvalue, q_loss, cost_q, constraint_q, ctx.constraint, cfg.optim.eta_q, cfg.optim.eta_qc,
                            state_only=is_state_only(cfg.reward.features))


def _cost_critic(ctx: BuildContext, log_pi):
    cfg, cmdp = ctx.cfg, ctx.cmdp
    K = cmdp.Psi.shape[-1]
    if not K or cfg.loss.constraint_q != "td":
        return None, None
    cost_q = TabularCostQ(ctx.R, cmdp.n_states, cmdp.n_actions, K, dtype=ctx.dtype)
    opts = {"normalise": cfg.loss.q_normalise, **cfg.loss.constraint_q_kwargs}
    with config_errors("loss.constraint_q_kwargs"):
        constraint_q = ConstraintQLoss(cost_q, log_pi, cmdp.Psi.to(ctx.dtype), terminal=cmdp.terminal, **opts)
    constraint_q.make_value_estimator(gamma=cmdp.gamma)
    return cost_q, constraint_q


def _check_head(cfg: Config) -> None:
    check_options("loss.q_kwargs", __import__("cirl_rl.tabular.objectives", fromlist=["SoftQLoss"]).SoftQLoss,
                  cfg.loss.q_kwargs, skip=4)
    check_options("loss.constraint_q_kwargs", ConstraintQLoss, cfg.loss.constraint_q_kwargs, skip=3)
    if cfg.loss.constraint_q != "td":
        raise ConfigError("config key 'loss.constraint_q' must be td for loss.q=iq_reward_head (Q_Psi makes the "
                          "policy's constraint term, eq. (2.24))")


CRITICS["iq_reward_head"] = CriticSpec(_build_head, check=_check_head, learns_w=True)
