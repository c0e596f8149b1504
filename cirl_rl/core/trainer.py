"""The CIRL training loop: one loop for GDA-CIRL (Algorithm 1), SGDA-CIRL (Algorithm 2), Q-CIRL
(Algorithm 3) and SAC-CIRL (continuous control, :mod:`cirl_rl.continuous`). The pieces are built by the
learner's builder, named by the config's ``algorithm`` in :mod:`cirl_rl.app.registry`; this module only iterates.

One iteration (:meth:`CIRLTrainer.step`):

1. the current policy samples ``[R, N, T]`` (skipped when nothing reads samples), plus the expert
   batch for losses that read expert transitions;
2. the critic update(s): soft-Q TD (eq. (2.17), (2.19)), exact evaluation (Algorithm 1), or IQ-Learn
   on ``Q_r`` with TD on ``Q_Psi`` (eq. (2.28), (2.31));
3. the policy update: NPG (eq. (2.10), (2.20)) on the critic's ``policy_q`` (soft policy iteration is
   Q-CIRL's ``softmax((Q_r - xi^T Q_Psi) / beta)``, eq. (2.5), (2.24));
4. the estimator: the policy's feature and cost expectations ``phi_pi[R, D]``, ``c_pi[R, K]``
   (sampled, eq. (2.18), or exact, eq. (2.11));
5. the dual steps on ``w`` and ``xi`` (eq. (2.21), (2.32)), then the iterate averager;
6. hooks: evaluation, TensorBoard, checkpoint, early stop, progress.

Every tensor carries the run dimension ``R`` in front.

**The trainer interface for hooks** (documented in ``docs/extending.md``): ``cfg``, ``cmdp``,
``expert``, ``R``, ``name``, ``iteration``, ``max_iter``, ``history``, ``last_eval``, ``last_batch``,
``last_expert_batch``, ``output_dir``, ``stop_reason``, ``critic``, ``constraint``, ``reward`` (``None``
for Q-CIRL), ``policy``, ``expert_mu_hat``, ``reward_is_state_only``; and the methods
:meth:`output_policy`, :meth:`output_reward`, :meth:`output_w`, :meth:`lagrangian_reward`,
:meth:`checkpoint`, :meth:`averaging_rule`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .config import Config
from .contracts import CHECKPOINT_FORMAT
from .hooks import HOOKS, Hook
from .parts import Parts
from .schema import per_run_values

__all__ = ["CHECKPOINT_FORMAT", "CIRLTrainer", "ExpertInfo"]


@dataclass
class ExpertInfo:
    """The exact expert used for scoring: reward ``r[S, A]``, policy ``pi[S, A]``, occupancy ``mu[S, A]``."""

    r: torch.Tensor
    pi: torch.Tensor
    mu: torch.Tensor
    xi: torch.Tensor | None = None


class CIRLTrainer:
    """Trains ``R`` independent runs of one CIRL learner as one set of tensors.

    The trainer never builds anything: it receives the learner's :class:`~cirl_rl.core.parts.Parts`
    (:func:`cirl_rl.app.registry.make_trainer` builds them from the config's ``algorithm`` and calls this).

    Args:
        cfg: the resolved config (``cirl_rl.core.schema``; ``recipes/configs/sgda_cirl.yaml``).
        parts: the learner's pieces.
        cmdp: the CMDP (its ``P`` is used only by exact pieces and by evaluation).
        expert: the exact expert (for metrics).
        output_dir: where hooks write.
        hooks: extra :class:`~cirl_rl.core.hooks.Hook` objects, after those the config names.
    """

    def __init__(self, cfg: Config, parts: Parts, cmdp, expert: ExpertInfo, output_dir: str | Path,
                 hooks: list[Hook] | None = None):
        self.cfg, self.cmdp, self.expert = cfg, cmdp, expert
        self.output_dir = Path(output_dir)
        self.parts = p = parts
        self.name = p.name
        self.R, self.max_iter = int(cfg.runs), int(cfg.max_iter)
        self.beta = per_run_values(cfg.beta, self.R)  # a float, or [R] when the config gives one beta per run
        self.reward, self.constraint, self.policy, self.critic = p.reward, p.constraint, p.policy, p.critic
        self.collector, self.expert_data = p.collector, p.expert
        self.expert_mu_hat = p.expert_mu_hat            # [R, S, A], eq. (2.9) on all demonstrations
        self.reward_is_state_only = bool(p.state_only)
        self.iteration = 0
        self.history: dict[str, list] = {}
        self.last_eval = None
        self.last_batch = self.last_expert_batch = None
        self.stop_reason = "max_iter reached"
        self.hooks: list[Hook] = self._make_hooks() + list(hooks or [])

    def _make_hooks(self) -> list[Hook]:
        h = self.cfg.hooks
        hooks: list[Hook] = [self.parts.evaluation(every=h.eval_every)]
        if h.early_stop:
            hooks.append(HOOKS["early_stop"](metric=h.early_stop_metric, patience=h.early_stop_patience,
                                             tol=h.early_stop_tol))
        if h.converge:
            hooks.append(HOOKS["converge"](every=h.converge_every, window=h.converge_window, tol=h.converge_tol,
                                           min_iter=h.converge_min_iter, require=h.converge_require,
                                           require_max=h.converge_require_max))
        if h.tensorboard:
            hooks.append(HOOKS["tensorboard"](every=h.log_every))
        hooks.append(HOOKS["checkpoint"](every=h.checkpoint_every))
        if h.progress:
            hooks.append(HOOKS["progress"](every=h.log_every))
        return hooks

    # ------------------------------------------------------------------ one iteration
    def _apply_schedule(self) -> None:
        """Scale the step sizes named in ``optim.decay`` by the schedule at this iteration."""
        p = self.parts
        if p.schedule.kind == "constant":
            return
        f = p.schedule(self.iteration)
        for key in p.schedule.keys:
            if key in p.eta_owners:
                p.eta_owners[key](p.base_eta[key] * f)

    @torch.no_grad()
    def step(self) -> dict[str, Any]:
        """One iteration of Algorithm 1, 2 or 3; returns scalars for logging."""
        p = self.parts
        self._apply_schedule()
        batch = self.collector.next() if self.collector is not None else None
        expert = self.expert_data.sample() if self.critic.needs_expert_batch else None
        if p.relabel is not None and batch is not None:
            p.relabel(batch)                                            # ("next", "reward") = r_w - xi^T psi
        self.last_batch, self.last_expert_batch = batch, expert
        info = self.critic.update(batch, expert)                        # Q step(s)
        info.update(p.policy_update(self.policy, self.critic))          # policy step, eq. (2.10) / (2.5) / SAC actor
        est = p.estimator(self.policy, batch)                           # phi_pi[R, D], c_pi[R, K]
        info.update(p.reward_step(self.reward.w if self.reward is not None else None, est.phi, p.phi_E))
        info.update(p.constraint_step(self.constraint.xi, est.c, p.budget))
        p.averager.update(self.iteration)
        return info

    def run(self) -> CIRLTrainer:
        """Iterate until ``max_iter`` or a hook stops; hooks see every iteration."""
        torch.set_num_threads(int(self.cfg.threads))
        for h in self.hooks:
            h.on_start(self)
        t0, it0 = time.perf_counter(), self.iteration
        try:
            while self.iteration < self.max_iter:
                it = self.iteration
                info = self.step()
                self.iteration = it + 1
                stop = False
                for h in self.hooks:
                    stop = bool(h.after_iteration(self, it, info)) or stop
                if stop:
                    break
        finally:
            self.elapsed = time.perf_counter() - t0
            self.iterations_run = self.iteration - it0
            for h in self.hooks:
                h.on_end(self)
        return self

    @property
    def time_per_iteration(self) -> float:
        """Wall seconds per iteration of all runs together, over the last :meth:`run`."""
        return self.elapsed / max(self.iterations_run, 1)

    # ------------------------------------------------------------------ results
    def averaging_rule(self) -> str:
        """What the reported iterate is, in words (``summary.json``'s ``reported_iterate``)."""
        return self.parts.averager.rule(self.max_iter)

    def output_policy(self):
        """The policy reported and saved as the result, ``[R, S, A]`` (averaged when ``average > 0``); a
        continuous learner's actor module itself."""
        if "policy" not in self.parts.averager.sources:
            return self.policy
        return self.parts.averager.get("policy")

    def output_w(self) -> torch.Tensor | None:
        """The reported reward weights ``w[R, D]`` (averaged when ``average > 0``); ``None`` for Q-CIRL."""
        return self.parts.averager.get("w") if self.reward is not None else None

    def output_reward(self) -> torch.Tensor:
        """The learned reward reported as the result, ``[R, S, A]``: ``r_w = Phi w`` (GDA/SGDA-CIRL), or
        the critic's recovered reward (Q-CIRL, eq. (2.23), through the model: evaluation only)."""
        if self.reward is None:
            return self.critic.recovered_reward(self.cmdp, self.parts.averager).detach()
        with torch.no_grad():
            return self.reward(self.output_w()).detach()

    def lagrangian_reward(self) -> torch.Tensor:
        """``r - Psi xi`` ``[R, S, A]`` of the reported reward and the last ``xi`` (eq. (2.3))."""
        with torch.no_grad():
            return self.output_reward().double() - self.constraint().detach().double()

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The loop's own state (iteration, history, hooks, the reported reward) and the parts' (:meth:`Parts.state_dict`)."""
        st = {
            "iteration": self.iteration,
            "reward": self.output_reward().clone(),
            "history": {k: (torch.as_tensor(np.stack(v)) if k != "iteration" else torch.as_tensor(v))
                        for k, v in self.history.items()},
            "hooks": {type(h).__name__: h.state_dict() for h in self.hooks},  # by class: hooks may differ on resume
        }
        st.update(self.parts.state_dict())
        return st

    def load_state_dict(self, st: dict[str, Any]) -> None:
        self.parts.load_state_dict(st)
        self.iteration = int(st["iteration"])
        self.history = {k: (v.tolist() if k == "iteration" else [x.numpy() for x in v]) for k, v in st["history"].items()}
        hooks = st.get("hooks", {})
        for i, h in enumerate(self.hooks):
            hs = hooks.get(type(h).__name__) if isinstance(hooks, dict) else (hooks[i] if i < len(hooks) else None)
            if hs is not None:
                h.load_state_dict(hs)

    def checkpoint(self) -> dict[str, Any]:
        """Everything to resume bit-identically and to use the result: state, config, world, expert."""
        world = self.cmdp.world
        return {
            "format": CHECKPOINT_FORMAT,
            "learner": {"algorithm": self.parts.learner, "name": self.name, "policy": self.parts.policy_state.kind},
            "config": self.cfg.to_dict(),
            "world": world.to_dict() if world is not None else None,
            "fingerprint": self.cmdp.fingerprint(),
            "state": self.state_dict(),
            "expert": {"r": self.expert.r, "pi": self.expert.pi, "mu": self.expert.mu},
            "expert_mu_hat": self.expert_mu_hat,
            "torch_rng": torch.get_rng_state(),
        }
