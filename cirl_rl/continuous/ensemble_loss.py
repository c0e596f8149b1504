"""SAC's losses on the run ensembles directly: the same objective as TorchRL's ``SACLoss``, without its per-call
machinery (``sac.loss: ensemble``, the default; ``sac.loss: torchrl`` is ``SACLoss`` itself).

TorchRL's ``SACLoss`` is written for any actor and any critic: it stacks the two Q networks' parameters and maps
over them with ``vmap``, swaps parameters into the modules (``to_module``) on every call, builds a ``TanhNormal``
and goes through ``TensorDictModule`` for every network call. On this project's small networks (two layers of 64,
five runs) that machinery is most of an update's time (``bench/bench_sac_loss.py``). :class:`EnsembleSACLoss`
computes the same two terms on :class:`~.networks.EnsembleMLP` tensors:

* the critic term of SAC v2 (Haarnoja et al., 2018, "Soft Actor-Critic Algorithms and Applications", eq. (5)-(6);
  the continuous soft TD of eq. (2.14)-(2.17)): ``sum_j mean_{R, B} (Q_j(s, a) - y)^2`` with the target
  ``y = r + gamma (1 - terminated) (min_j Qbar_j(s', a') - alpha log pi(a' | s'))``, ``a' ~ pi(. | s')``;
* the actor term (eq. (7); the soft policy improvement NPG approximates, eq. (2.10)):
  ``mean_{R, B} (alpha log pi(a | s) - min_j Q_j(s, a))``, ``a ~ pi(. | s)`` reparametrised, the critics' weights
  held fixed.

The two Q networks of every run are one ensemble of ``2 R`` networks (net ``j`` of run ``r`` is member
``j R + r``), so one batched product serves both; :meth:`EnsembleSACLoss.update_targets` is TorchRL's
``SoftUpdate`` rule, ``Qbar <- Qbar + tau (Q - Qbar)``. The actor's distribution is TorchRL's ``TanhNormal`` over
the action box (:func:`squashed_sample`), the one the collector and the evaluations draw from.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn
from torchrl.objectives import LossModule

from .networks import EnsembleMLP

__all__ = ["EnsembleSACLoss", "EnsembleSoftUpdate", "squashed_sample"]

_LOG_2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def squashed_sample(loc: torch.Tensor, scale: torch.Tensor, low: torch.Tensor, high: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """A reparametrised draw of TorchRL's ``TanhNormal(loc, scale, low, high)`` and its log-density, ``[*, A]``, ``[*]``.

    ``u = loc + scale e``, ``e ~ N(0, I)``; ``a = (high + low) / 2 + (high - low) / 2 tanh(u)``, with ``tanh``
    clamped to ``1 - resolution`` as TorchRL's safe tanh (its gradient passes as if unclamped). The density is
    the change of variables ``log N(u; loc, scale) - sum log|d a / d u|``, with ``log(1 - tanh(u)^2) =
    2 (log 2 - u - softplus(-2 u))`` for stability: ``TanhNormal.rsample_and_log_prob``'s value.
    """
    eps = torch.randn_like(loc)
    u = loc + scale * eps
    t = torch.tanh(u)
    lim = 1.0 - torch.finfo(t.dtype).resolution
    t = t + (t.clamp(-lim, lim) - t).detach()
    half = (high - low) / 2
    action = (high + low) / 2 + half * t
    log_det = 2.0 * (_LOG_2 - u - nn.functional.softplus(-2.0 * u)) + torch.log(half)
    log_prob = (-0.5 * eps.square() - torch.log(scale) - _HALF_LOG_2PI - log_det).sum(-1)
    return action, log_prob


class EnsembleSACLoss(LossModule):
    """SAC's critic and actor terms for ``R`` runs of :func:`~.networks.make_actor` actors and twin Q ensembles.

    Args:
        actor: the ``ProbabilisticActor`` of :func:`~.networks.make_actor` (its parameters are trained here; the
            collector acts with it). qvalue: an :class:`~.networks.EnsembleMLP` of ``2 R`` members over
            ``(observation, action)``. alpha: the fixed temperature. gamma: the discount per env step.

    :meth:`qvalue_v2_loss` and :meth:`actor_loss` read a minibatch ``[R, B]`` (``observation``, ``action``,
    ``("next", "observation")``, ``("next", "reward")``, ``("next", "terminated")``) and return ``(loss, info)`` as
    ``SACLoss``'s methods of those names do, so :class:`~.sac.SACCritic` takes either loss.
    """

    def __init__(self, actor, qvalue: EnsembleMLP, alpha: float, gamma: float):
        super().__init__()
        self.policy_net = actor.module[0].module                # EnsembleMLP -> NormalParamExtractor: (loc, scale)
        kw = actor.module[1].distribution_kwargs
        self.register_buffer("low", kw["low"].detach().clone())
        self.register_buffer("high", kw["high"].detach().clone())
        self.qvalue = qvalue
        self.target_qvalue = copy.deepcopy(qvalue).requires_grad_(False)
        self.runs = int(qvalue.layers[0].weight.shape[0]) // 2
        self.alpha, self.gamma = float(alpha), float(gamma)

    def _q(self, net: EnsembleMLP, obs: torch.Tensor, act: torch.Tensor, detach: bool = False) -> torch.Tensor:
        """``Q_j(s, a)`` of both nets, ``[2, R, B]``, inputs ``[R, B, *]``."""
        x = torch.cat([obs, act.to(obs.dtype)], -1).repeat(2, 1, 1)                      # [2R, B, in]
        q = net.forward_detached(x) if detach else net(x)
        return q.view(2, self.runs, *obs.shape[1:-1])

    def _policy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, scale = self.policy_net(obs)
        return squashed_sample(loc, scale, self.low, self.high)

    def qvalue_v2_loss(self, td) -> tuple[torch.Tensor, dict]:
        """``sum_j mean (Q_j(s, a) - y)^2`` with SAC v2's soft target ``y`` (module docstring), and the TD errors."""
        obs, nobs = td["observation"], td["next", "observation"]
        with torch.no_grad():
            a1, logp1 = self._policy(nobs)
            v1 = self._q(self.target_qvalue, nobs, a1).min(0).values - self.alpha * logp1                # [R, B]
            r = td["next", "reward"].squeeze(-1)
            live = (~td["next", "terminated"].squeeze(-1)).to(v1.dtype)
            y = r + self.gamma * live * v1
        q = self._q(self.qvalue, obs, td["action"])                                                         # [2, R, B]
        loss = (q - y).square().sum(0).mean()
        return loss, {"td_error": (q.detach() - y).abs().max(0).values}

    def actor_loss(self, td) -> tuple[torch.Tensor, dict]:
        """``mean (alpha log pi(a|s) - min_j Q_j(s, a))`` over reparametrised ``a``, the critics held fixed."""
        obs = td["observation"]
        a, logp = self._policy(obs)
        q = self._q(self.qvalue, obs, a, detach=True).min(0).values
        return (self.alpha * logp - q).mean(), {"log_prob": logp.detach()}

    def forward(self, td):
        """Both terms as a ``TensorDict`` (``loss_qvalue``, ``loss_actor``), as ``SACLoss.forward`` gives them."""
        from tensordict import TensorDict

        lq, _ = self.qvalue_v2_loss(td)
        la, meta = self.actor_loss(td)
        return TensorDict({"loss_qvalue": lq, "loss_actor": la, "entropy": -meta["log_prob"].mean()}, [])

    @torch.no_grad()
    def update_targets(self, tau: float) -> None:
        """``Qbar <- Qbar + tau (Q - Qbar)`` (TorchRL's ``SoftUpdate``)."""
        torch._foreach_lerp_(list(self.target_qvalue.parameters()), list(self.qvalue.parameters()), float(tau))


class EnsembleSoftUpdate:
    """The target critics' update of :class:`EnsembleSACLoss`, with ``SoftUpdate``'s ``step()``."""

    def __init__(self, loss: EnsembleSACLoss, tau: float):
        self.loss, self.tau = loss, float(tau)

    def step(self) -> None:
        self.loss.update_targets(self.tau)

