"""The SAC losses SAC-CIRL can train with, by name (``sac.loss``): a builder returns the loss, its target update
(``step()``) and the critic's and the actor's parameter lists, which :class:`~.sac.SACCritic` steps with Adam.

* ``ensemble`` (the default): :class:`~.ensemble_loss.EnsembleSACLoss`, SAC's two terms on the run ensembles;
* ``torchrl``: TorchRL's ``SACLoss`` (``vmap`` over two ``make_qvalue`` critics) with ``SoftUpdate``, the reference
  the first is tested against (``tests/test_sac_loss.py``).

A new loss is a function of this signature added to :data:`SAC_LOSSES` (or registered from a plugin module).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import torch

from .ensemble_loss import EnsembleSACLoss, EnsembleSoftUpdate
from .networks import EnsembleMLP, input_map, make_qvalue

__all__ = ["SAC_LOSSES", "SACLossParts", "build_sac_loss"]


@dataclass
class SACLossParts:
    """A SAC loss with ``qvalue_v2_loss(td)`` and ``actor_loss(td)``, its target update and its parameters."""

    loss: Any
    target: Any
    q_params: list[torch.Tensor]
    actor_params: list[torch.Tensor]


def _ensemble(actor, runs: int, obs_dim: int, act_dim: int, hidden: int, depth: int, alpha: float, gamma: float,
              tau: float, generator: torch.Generator, in_box: tuple | None = None) -> SACLossParts:
    q = EnsembleMLP(2 * runs, obs_dim + act_dim, 1, hidden, depth, generator, **input_map(in_box))
    loss = EnsembleSACLoss(actor, q, alpha, gamma)
    return SACLossParts(loss, EnsembleSoftUpdate(loss, tau), list(q.parameters()), list(loss.policy_net.parameters()))


def _torchrl(actor, runs: int, obs_dim: int, act_dim: int, hidden: int, depth: int, alpha: float, gamma: float,
             tau: float, generator: torch.Generator, in_box: tuple | None = None) -> SACLossParts:
    from torchrl.objectives import SACLoss, SoftUpdate

    qvalue = make_qvalue(runs, obs_dim, act_dim, hidden, depth, generator, in_box)
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, fixed_alpha=True, alpha_init=alpha, loss_function="l2",
                   target_entropy=-float(act_dim))  # unused: the temperature is fixed
    loss.make_value_estimator(gamma=gamma)
    def trained(params) -> list[torch.Tensor]:                      # the weights, not the input boxes' buffers
        return [p for p in params.values(True, True) if p.requires_grad]

    return SACLossParts(loss, SoftUpdate(loss, tau=tau), trained(loss.qvalue_network_params),
                        trained(loss.actor_network_params))


#: ``sac.loss`` name -> builder ``(actor, runs, obs_dim, act_dim, hidden, depth, alpha, gamma, tau, generator,
#: in_box=None)``; ``in_box``: the critics' input options (``networks.input_map``: ``sac.normalise``,
#: ``sac.fourier``, ``sac.cell_embedding``)
SAC_LOSSES: dict[str, Callable[..., SACLossParts]] = {"ensemble": _ensemble, "torchrl": _torchrl}


def build_sac_loss(name: str, *args, **kwargs) -> SACLossParts:
    """The ``sac.loss`` named ``name`` (:data:`SAC_LOSSES`)."""
    return SAC_LOSSES[name](*args, **kwargs)
