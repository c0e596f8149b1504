"""Critic updates: the Q step of every CIRL learner, each one object with its own numpy or torch path.

A critic owns its Q tables and losses and answers three things for the loop:

* :meth:`update` — the step(s) on its Q function(s) from the policy batch ``[R, N, T]`` and, for
  losses that read expert transitions, the expert batch;
* :meth:`policy_q` — the soft Q the policy step reads: ``Q`` of the Lagrangian reward
  ``r = Phi w - Psi xi`` for GDA/SGDA-CIRL (eq. (2.3)), ``Q_r - xi^T Q_Psi`` for Q-CIRL (eq. (2.24));
* :meth:`set_eta` — the step-size schedule's entry point (``etas`` lists the names it owns).

:class:`TDCritic` (``loss.q=soft_td`` or any registered TD loss; SGDA-CIRL, eq. (2.14)-(2.19)),
:class:`ExactCritic` (``loss.q=exact``; GDA-CIRL, Algorithm 1) and :class:`~cirl_rl.tabular.qcirl.QCIRLCritic`
(``loss.q=iq_learn``; Algorithm 3) implement it.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..core.config import Config
from ..core.contracts import Critic
from ..core.options import check_options, config_errors
from ..core.schema import per_run_values
from ..model.cmdp import TabularCMDP
from ..model.modules import ConstraintTerm, LinearReward, TabularSoftQ
from .estimators import PolicySystemCache
from .objectives import Q_STEPS
from .policy import TabularPolicy

__all__ = ["CRITICS", "BuildContext", "Critic", "CriticSpec", "ExactCritic", "TDCritic", "TableCritic", "check_options",
           "config_errors", "make_qvalue", "register_critic"]


class TableCritic(Critic):
    """A critic whose state is one table ``qvalue.Q`` (checkpointed as ``Q``)."""

    qvalue: TabularSoftQ

    def policy_q(self) -> torch.Tensor:
        return self.qvalue.Q.detach()

    def state_dict(self):
        return {"Q": self.qvalue.Q.detach().clone()}

    def load_state_dict(self, st):
        with torch.no_grad():
            self.qvalue.Q.copy_(st["Q"])


class TDCritic(TableCritic):
    """One SGD step of a TD loss on ``Q[R, S, A]`` per iteration, eq. (2.17)/(2.19): ``Q <- Q - eta_Q grad``.

    With a closed-form gradient (the loss's ``grad_``, e.g. :class:`~cirl_rl.tabular.objectives.SoftQLoss`) and
    ``autograd=False`` the step runs on numpy views in place (the SGDA-CIRL hot path); otherwise
    ``forward`` + ``backward`` + ``torch.optim.SGD``. ``eta_q`` is a float or one step per run ``[R]``
    (``Q[r] <- Q[r] - eta_q[r] grad[r]``, the same arithmetic per run). The loss reads the shaped reward and the policy
    through the callables it was built with.
    """

    etas = ("eta_q",)

    def __init__(self, qvalue: TabularSoftQ, loss, eta_q, autograd: bool = False):
        self.qvalue, self.loss = qvalue, loss
        self.optim = torch.optim.SGD(qvalue.parameters(), lr=float(eta_q) if np.ndim(eta_q) == 0 else 1.0)
        self.closed_form = hasattr(loss, "grad_") and not autograd
        self.needs_autograd = not self.closed_form
        self._numpy = qvalue.Q.device.type == "cpu"
        self.set_eta("eta_q", eta_q)

    def set_eta(self, name: str, value) -> None:
        """``eta_q``: a float, or one step per run ``[R]`` (held as ``[R, 1, 1]`` in the table's dtype)."""
        if name != "eta_q":
            raise KeyError(name)
        if np.ndim(value) == 0:
            self._lr = None
            self.optim.param_groups[0]["lr"] = float(value)
            return
        Q = self.qvalue.Q
        lr = np.asarray(value, dtype=np.float64).astype(Q.detach().numpy().dtype if self._numpy else np.float64)
        self._lr = lr.reshape(-1, 1, 1)
        self._lr_t = torch.from_numpy(self._lr).to(Q.dtype).to(Q.device)

    def update(self, batch, expert=None) -> dict[str, Any]:
        if not self.closed_form:
            with torch.enable_grad():
                self.optim.zero_grad(set_to_none=True)
                out = self.loss(batch)
                out["loss_qvalue"].backward()
                if self._lr is None:
                    self.optim.step()
                else:  # per-run steps: Q <- Q - eta_q[r] grad
                    with torch.no_grad():
                        self.qvalue.Q.addcmul_(self.qvalue.Q.grad, self._lr_t, value=-1.0)
            # every scalar the loss returns (loss_qvalue, td_error, ...) is logged
            return {k: v.detach() for k, v in out.items() if torch.is_tensor(v) and v.numel() == 1}
        self.loss.grad_(batch)  # closed-form gradient into Q.grad (eq. (2.17)), plain SGD step in place
        Q = self.qvalue.Q
        lr = self.optim.param_groups[0]["lr"] if self._lr is None else None
        if self._numpy:
            q = Q.detach().numpy()
            q -= (lr if lr is not None else self._lr) * Q.grad.numpy()
        elif lr is not None:
            Q.data.add_(Q.grad, alpha=-lr)
        else:
            Q.data.addcmul_(Q.grad, self._lr_t, value=-1.0)
        return {}

    def diagnostics(self, batch, expert=None) -> dict[str, torch.Tensor]:
        if batch is None:
            return {}
        with torch.no_grad():  # the TD loss of the latest batch (after its update), eq. (2.14)
            out = self.loss(batch)
        return {k: out.get(k) for k in out.keys() if out.get(k).numel() == 1}


class ExactCritic(TableCritic):
    """Soft-Q evaluation of Algorithm 1 through the model, ``Q <- Q^pi`` of the current reward
    (:class:`~cirl_rl.tabular.objectives.ExactSoftQEvaluation`, eq. (2.12)-(2.13)), sharing the factored
    policy system with the exact occupancy estimator."""

    needs_samples = False

    def __init__(self, qvalue: TabularSoftQ, evaluation, systems: PolicySystemCache,
                 log_probs: Callable[[], torch.Tensor]):
        self.qvalue, self.evaluation, self.systems, self._log_probs = qvalue, evaluation, systems, log_probs

    def update(self, batch=None, expert=None) -> dict[str, Any]:
        return self.evaluation.step(self.systems.get(self._log_probs()))


# ----------------------------------------------------------------------------- the registry
@dataclass
class BuildContext:
    """What a critic builder gets: the config, the CMDP, sizes, dtype and the pieces built before it."""

    cfg: Config
    cmdp: TabularCMDP
    R: int
    dtype: torch.dtype
    policy: TabularPolicy
    reward: LinearReward | None
    constraint: ConstraintTerm
    systems: PolicySystemCache
    shaped_reward: Callable[[], torch.Tensor]
    expert: Any = None  # the ExpertBuffer (demonstrations [R, N, T])


def _td_critic(ctx: BuildContext, loss_cls=None) -> Critic:
    cfg, cmdp = ctx.cfg, ctx.cmdp
    loss_cls = loss_cls or Q_STEPS[cfg.loss.q]
    qvalue = make_qvalue(ctx)
    options = {"normalise": cfg.loss.q_normalise, **cfg.loss.q_kwargs}
    params = inspect.signature(loss_cls).parameters
    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        options = {k: v for k, v in options.items() if k in params or k in cfg.loss.q_kwargs}
    with config_errors("loss.q_normalise" if not cfg.loss.q_kwargs else "loss.q_kwargs"):
        loss = loss_cls(qvalue, lambda: ctx.policy.log_probs, ctx.shaped_reward, per_run_values(cfg.beta, ctx.R),
                        **options)
    loss.make_value_estimator(gamma=cmdp.gamma)
    if hasattr(loss, "set_terminal"):
        loss.set_terminal(cmdp.terminal)
    return TDCritic(qvalue, loss, per_run_values(cfg.optim.eta_q, ctx.R), autograd=bool(cfg.loss.autograd))


def make_qvalue(ctx: BuildContext) -> TabularSoftQ:
    q = TabularSoftQ(ctx.R, ctx.cmdp.n_states, ctx.cmdp.n_actions, dtype=ctx.dtype)
    with torch.no_grad():  # an optimistic start makes every action worth trying once
        q.Q.fill_(float(ctx.cfg.loss.q_init))
    return q


def _exact_critic(ctx: BuildContext) -> Critic:
    from .objectives import ExactSoftQEvaluation

    qvalue = make_qvalue(ctx)
    ev = ExactSoftQEvaluation(qvalue, lambda: ctx.policy.log_probs, ctx.shaped_reward, float(ctx.cfg.beta), ctx.cmdp)
    return ExactCritic(qvalue, ev, ctx.systems, lambda: ctx.policy.log_probs)


class CriticSpec:
    """A critic registry entry: ``build(ctx) -> Critic``, ``check(cfg)`` for its config keys, and whether
    the learner has reward weights ``w`` (Q-CIRL's reward lives in its critic)."""

    def __init__(self, build: Callable[[BuildContext], Critic], check: Callable[[Config], None] | None = None,
                 learns_w: bool = True):
        self.build, self.learns_w = build, learns_w
        self.check = check or (lambda cfg: None)


#: critics by ``loss.q``; any other TD loss registered in ``objectives.Q_STEPS`` gets a :class:`TDCritic`
CRITICS: dict[str, CriticSpec] = {
    "soft_td": CriticSpec(_td_critic),
    "exact": CriticSpec(_exact_critic),
}



def register_critic(name: str, build: Callable[[BuildContext], Critic], check: Callable[[Config], None] | None = None,
                    learns_w: bool = True, replace: bool = False) -> CriticSpec:
    """Register a critic under ``loss.q=name`` (code outside the package: name its module in the config's
    ``plugins``). ``build(ctx)`` gets a :class:`BuildContext`; ``check(cfg)`` raises ``ConfigError`` for keys it cannot
    take; ``learns_w``: the learner has reward weights ``w``. A second registration raises unless ``replace=True``."""
    if (name in CRITICS or name in Q_STEPS) and not replace:
        raise ValueError(f"register_critic({name!r}): loss.q={name} is registered; pass replace=True")
    CRITICS[name] = spec = CriticSpec(build, check, learns_w)
    return spec
