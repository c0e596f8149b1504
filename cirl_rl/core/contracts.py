"""The contracts of the pieces the loop calls, and of the trainer view that hooks see.

:class:`~cirl_rl.core.trainer.CIRLTrainer` calls, per iteration (Algorithms 1-3):

=====================  ========================================================  ==================================
piece                  call                                                      implemented by (examples)
=====================  ========================================================  ==================================
collector              ``next() -> batch``                                       ``TabularCollector``, TorchRL's
expert source          ``sample() -> batch``; ``state_dict``                     ``ExpertBuffer``, ``ContinuousDemos``
critic                 ``update(batch, expert) -> info``; ``policy_q()``         :class:`Critic` subclasses
policy update          ``(policy, critic) -> info``                              ``TablePolicyUpdate``, ``SACActorStep``
estimator              ``(policy, batch) -> Expectations``                       ``SampledOccupancy``, ``EpisodeExpectations``
dual steps             ``(w, phi_pi, phi_E)``, ``(xi, c_pi, b)`` ``-> info``     :mod:`cirl_rl.core.dual`
evaluation             a :class:`~cirl_rl.core.hooks.Hook` class with ``metric_names``  tabular, continuous evaluation
policy state           ``save(policy, critic, averager)``, ``load(policy, st)``  ``TablePolicyState``, ``ModulePolicyState``
=====================  ========================================================  ==================================

Each protocol lists only what the loop and the shared hooks use; a learner may add more. A learner's own state
(the objects its evaluation or experiment code reads back, e.g. SAC-CIRL's env parameters) is a typed dataclass
deriving from :class:`LearnerState`, never an untyped dict.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import torch

__all__ = ["CHECKPOINT_FORMAT", "ConstraintStep", "Critic", "Estimator", "Expectations", "ExpertSource",
           "LearnerState", "PolicyState", "PolicyUpdate", "RewardStep", "TrainerView"]

#: the ``format`` field of every training checkpoint (the version of the file, not of a module path)
CHECKPOINT_FORMAT = "cirl_rl.checkpoint/1"


@dataclass
class Expectations:
    """Normalised discounted expectations of the current policy: ``phi[R, D]``, ``c[R, K]``, ``mu[R, S, A]``
    (eq. (2.11) exact, eq. (2.18) sampled): what the dual steps consume, for tabular and continuous learners alike."""

    phi: torch.Tensor | None
    c: torch.Tensor
    mu: torch.Tensor | None = None


class Critic:
    """The critic: the Q step(s) of an iteration and the soft Q the policy step reads.

    ``update(batch, expert) -> info``: the step(s) on its Q function(s) from the policy batch and, for losses that
    read expert transitions, the expert batch; ``policy_q()``: the soft Q the policy step reads (``Q`` of the
    Lagrangian reward ``r = Phi w - Psi xi`` for GDA/SGDA-CIRL, eq. (2.3); ``Q_r - xi^T Q_Psi`` for Q-CIRL,
    eq. (2.24)); ``set_eta(name, value)``: the step-size schedule's entry point (``etas`` lists the names it owns).
    ``needs_samples``: reads the policy batch; ``needs_expert_batch``: reads expert transitions;
    ``needs_autograd``: its update backpropagates.
    """

    needs_samples = True
    needs_expert_batch = False
    needs_autograd = False
    etas: tuple[str, ...] = ()

    def update(self, batch, expert) -> dict[str, Any]:  # pragma: no cover - interface
        raise NotImplementedError

    def policy_q(self) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def set_eta(self, name: str, value: float) -> None:
        raise KeyError(name)

    def diagnostics(self, batch, expert) -> dict[str, torch.Tensor]:
        """Scalars of the losses on the latest batch, for TensorBoard (after the update)."""
        return {}

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {}

    def load_state_dict(self, st: dict[str, torch.Tensor]) -> None: ...


@runtime_checkable
class PolicyUpdate(Protocol):
    """``(policy, critic) -> info``: the policy step (NPG eq. (2.10), soft policy iteration eq. (2.5), SAC's actor)."""

    def __call__(self, policy: Any, critic: Critic) -> dict[str, Any]: ...


@runtime_checkable
class Estimator(Protocol):
    """``(policy, batch) -> Expectations``: the policy's feature and cost expectations; resumable."""

    def __call__(self, policy: Any, batch: Any) -> Expectations: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, st: dict[str, Any]) -> None: ...


@runtime_checkable
class ExpertSource(Protocol):
    """The demonstrations a learner reads: ``sample()`` an expert batch (for losses that read expert transitions);
    resumable."""

    def sample(self) -> Any: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, st: dict[str, Any]) -> None: ...


@runtime_checkable
class RewardStep(Protocol):
    """The dual step on the reward weights, eq. (2.21): ``(w[R, D], phi_pi[R, D], phi_E[R, D]) -> info``, in place."""

    def __call__(self, w: torch.Tensor | None, phi_pi: torch.Tensor | None, phi_E: torch.Tensor | None
                 ) -> dict[str, Any]: ...

    def set_eta(self, eta) -> None: ...


@runtime_checkable
class ConstraintStep(Protocol):
    """The dual step on the multipliers, eq. (2.21)/(2.32): ``(xi[R, K], c_pi[R, K], b[K]) -> info``, in place."""

    def __call__(self, xi: torch.Tensor, c_pi: torch.Tensor, b: torch.Tensor) -> dict[str, Any]: ...

    def set_eta(self, eta) -> None: ...


@runtime_checkable
class PolicyState(Protocol):
    """How a learner's policy goes into a checkpoint and back. ``kind`` is what the checkpoint says it holds
    (``"table"``: ``policy_log_probs[R, S, A]``, ``Q`` and ``policy_avg_probs``; ``"module"``: a network's
    ``state_dict`` under ``policy``), so that a reader never guesses the learner from its name."""

    kind: str

    def save(self, policy: Any, critic: Critic, averager: Any) -> dict[str, Any]: ...

    def load(self, policy: Any, st: dict[str, Any]) -> None: ...


@dataclass
class LearnerState:
    """Base of a learner's own typed state (``Parts.state``): what its evaluation and experiment code read back."""


class TrainerView(Protocol):
    """What hooks see of the trainer (``docs/extending.md``, "Hooks"): read these, call these, nothing else.

    Set ``stop_reason`` (and return True from ``after_iteration``) to stop; append to ``history`` through the
    evaluation hook only.
    """

    cfg: Any
    cmdp: Any
    expert: Any
    R: int
    name: str
    iteration: int
    max_iter: int
    history: dict[str, list]
    last_eval: dict[str, torch.Tensor] | None
    last_batch: Any
    last_expert_batch: Any
    output_dir: Path
    stop_reason: str
    critic: Critic
    constraint: Any
    reward: Any
    policy: Any
    parts: Any
    expert_mu_hat: torch.Tensor | None
    reward_is_state_only: bool

    def output_policy(self) -> Any: ...

    def output_reward(self) -> torch.Tensor: ...

    def output_w(self) -> torch.Tensor | None: ...

    def lagrangian_reward(self) -> torch.Tensor: ...

    def checkpoint(self) -> dict[str, Any]: ...

    def averaging_rule(self) -> str: ...
