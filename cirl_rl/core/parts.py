"""The pieces one CIRL learner is made of: what :mod:`cirl_rl.tabular.build` (tabular) and
:mod:`cirl_rl.continuous.build` (SAC-CIRL) return and :class:`cirl_rl.core.trainer.CIRLTrainer` iterates over.

Each field is one object picked by name from the config, owning its own fast path; the loop only calls
them in the order of Algorithms 1-3. A learner differs in its pieces, never in the loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

__all__ = ["Parts", "TablePolicyUpdate"]


class TablePolicyUpdate:
    """The tabular policy update: ``log pi <- step(log pi, critic.policy_q())``, NPG (eq. (2.10), (2.20)) or
    soft policy iteration (eq. (2.5), (2.24)) on the critic's soft Q, in place."""

    def __init__(self, step):
        self.step = step

    def __call__(self, policy, critic) -> dict[str, Any]:
        log_pi = policy.log_probs
        log_pi.copy_(self.step(log_pi, critic.policy_q()))
        return {}


@dataclass
class Parts:
    """Everything the loop iterates over.

    ``policy_update(policy, critic) -> dict``: the policy step (:class:`TablePolicyUpdate`, or SAC's actor
    term); ``policy_step``: the tabular step it wraps (``None`` for a continuous learner).
    ``evaluation``: the name of the evaluation hook in :data:`cirl_rl.core.hooks.HOOKS`.
    ``state_only``: whether the learned reward ignores the action (``None``: from the feature class).
    ``save_collector`` / ``load_collector``: the collector's resumable state (``None``: not saved).
    """

    reward: Any
    constraint: Any
    policy: Any
    critic: Any
    policy_step: Any
    estimator: Any
    reward_step: Any
    constraint_step: Any
    averager: Any
    schedule: Any
    base_eta: dict[str, Any]
    eta_owners: dict[str, Callable[[Any], None]]
    collector: Any
    expert: Any
    expert_mu_hat: torch.Tensor | None
    expert_target_mu: torch.Tensor | None
    phi_E: torch.Tensor | None
    budget: torch.Tensor
    relabel: Any = None
    policy_update: Callable[[Any, Any], dict[str, Any]] | None = None
    evaluation: str = "evaluation"
    state_only: bool | None = None
    save_collector: Callable[[Any], dict] | None = None
    load_collector: Callable[[Any, dict], None] | None = None
    extras: dict[str, Any] = field(default_factory=dict)
