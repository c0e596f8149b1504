"""The pieces one CIRL learner is made of: what a learner's builder returns (registered by name in
:mod:`cirl_rl.app.registry`) and :class:`cirl_rl.core.trainer.CIRLTrainer` iterates over.

Each field is one object picked by name from the config, owning its own fast path; the loop only calls
them in the order of Algorithms 1-3. A learner differs in its pieces, never in the loop. The contracts of
the pieces are in :mod:`cirl_rl.core.contracts`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from .averaging import IterateAverager
from .contracts import (
    ConstraintStep,
    Critic,
    Estimator,
    ExpertSource,
    LearnerState,
    PolicyState,
    PolicyUpdate,
    RewardStep,
)
from .schedule import StepSchedule

__all__ = ["ModulePolicyState", "Parts"]


class ModulePolicyState:
    """A network policy in a checkpoint (``kind: "module"``): its ``state_dict`` under ``policy``."""

    kind = "module"

    def save(self, policy, critic, averager) -> dict[str, Any]:
        return {"policy": {k: v.detach().clone() for k, v in policy.state_dict().items()}}

    def load(self, policy, st: dict[str, Any]) -> None:
        policy.load_state_dict(st["policy"])


@dataclass
class Parts:
    """Everything the loop iterates over, and what a checkpoint holds of it.

    ``reward`` (``w[R, D]``; ``None`` when the reward lives in the critic, Q-CIRL) and ``constraint``
    (``xi[R, K]``) are the dual variables' modules; ``policy`` is what the collector acts with and
    ``policy_update`` improves; ``policy_state`` saves and loads it (and says what kind the checkpoint holds).
    ``evaluation``: the evaluation hook's class (``every`` is its one argument; ``metric_names`` what it records).
    ``state_only``: whether the learned reward ignores the action. ``save_collector`` / ``load_collector``: the
    collector's resumable state (``None``: not saved). ``state``: the learner's own typed state.
    ``name``: the learner's display name (``SGDA-CIRL``); ``learner``: its registry name (the config's
    ``algorithm``), both set by the registry.
    """

    reward: Any
    constraint: Any
    policy: Any
    critic: Critic
    policy_update: PolicyUpdate
    policy_state: PolicyState
    estimator: Estimator
    reward_step: RewardStep
    constraint_step: ConstraintStep
    averager: IterateAverager
    schedule: StepSchedule
    base_eta: dict[str, Any]
    eta_owners: dict[str, Callable[[Any], None]]
    collector: Any
    expert: ExpertSource
    expert_mu_hat: torch.Tensor | None
    expert_target_mu: torch.Tensor | None
    phi_E: torch.Tensor | None
    budget: torch.Tensor
    evaluation: type
    state_only: bool
    relabel: Callable[[Any], None] | None = None
    save_collector: Callable[[Any], dict] | None = None
    load_collector: Callable[[Any, dict], None] | None = None
    state: LearnerState | None = None
    name: str = ""
    learner: str = ""

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The pieces' state: critic, dual variables, averages, estimator, expert sampler, dual steps, policy
        (through ``policy_state``) and collector. The trainer adds the iteration, history and hooks."""
        R = self.constraint.xi.shape[0]
        st = {
            "critic": self.critic.state_dict(),
            "w": self.reward.w.detach().clone() if self.reward is not None else torch.zeros(R, 0),
            "xi": self.constraint.xi.detach().clone(),
            "averages": self.averager.state_dict(),
            "w_avg": self.averager.avg["w"].clone() if "w" in self.averager.avg else torch.zeros(R, 0),
            "estimator": self.estimator.state_dict(),
            "expert_buffer": self.expert.state_dict(),
            "dual_steps": {k: step.state_dict() for k, step in (("reward", self.reward_step),
                           ("constraint", self.constraint_step)) if hasattr(step, "state_dict")},  # a PID's integral
            "policy_kind": self.policy_state.kind,
        }
        st.update(self.policy_state.save(self.policy, self.critic, self.averager))
        if self.collector is not None and self.save_collector is not None:
            st["collector"] = self.save_collector(self.collector)
        return st

    def load_state_dict(self, st: dict[str, Any]) -> None:
        """The inverse of :meth:`state_dict`; reads checkpoints written before the pieces had their own state too."""
        with torch.no_grad():
            self.critic.load_state_dict(st["critic"] if "critic" in st else {"Q": st["Q"]})
            self.policy_state.load(self.policy, st)
            if self.reward is not None:
                self.reward.w.copy_(st["w"])
            self.constraint.xi.copy_(st["xi"])
        if "averages" in st:
            self.averager.load_state_dict(st["averages"])
        elif "policy_avg_probs" in st:
            self.averager.load_state_dict({"policy": st["policy_avg_probs"], "w": st["w_avg"]})
        if self.collector is not None and "collector" in st and self.load_collector is not None:
            self.load_collector(self.collector, st["collector"])
        est = st.get("estimator")
        if est is None and "occupancy_starts" in st:  # checkpoints before the estimator object
            est = {"starts": st["occupancy_starts"]}
        self.estimator.load_state_dict(est or {})
        self.expert.load_state_dict(st.get("expert_buffer", {}))
        for k, step in (("reward", self.reward_step), ("constraint", self.constraint_step)):
            if k in st.get("dual_steps", {}) and hasattr(step, "load_state_dict"):
                step.load_state_dict(st["dual_steps"][k])
