"""Scores of a continuous learner: rollouts of its actor in a fresh env, and its reward at the cell centres.

Every ``hooks.eval_every`` iterations :class:`ContinuousEvaluationHook` rolls the actor's mode (deterministic
``(v, omega)``, as TorchRL's SAC evaluates) for ``env.eval_episodes`` episodes per run, from the same seed
each time (common random numbers: the curves show the learner, not the draw), and records per run ``[R]``:

* ``success_rate`` (episodes that entered an exit), ``off_map_rate`` (episodes the supervisor stopped before the
  room's wall, ``env.room_walls: stop``), ``discounted_return`` (the true reward, exit tail included), ``discounted_cost`` (the
  largest over constraints of ``E[sum_t gamma^t c_t]``, seconds) and ``constraint_violation``
  (``max_k (cost_k - b_k)_+``), ``cost_standard_error`` (the standard error of that constraint's cost over the
  episodes: with the cost's heavy tail, 32 episodes leave it near ``b`` itself), ``episode_length``;
* ``reward_distance``: the learned state reward at the cell centres against ``r_E``, the tabular definition
  (:func:`cirl_rl.model.metrics.reward_distance`, up to a constant); ``epic``: the shaping-invariant EPIC distance of
  that table (:func:`cirl_rl.model.metrics.epic_distance`, the world's tabular model); ``w_norm``, ``xi``.
"""

from __future__ import annotations

import torch

from ..core.hooks import EvaluationHook
from ..core.metric_names import CONTINUOUS_METRICS
from ..model import metrics
from .expert import evaluate_policy
from .selection import FeasibleSelection

__all__ = ["CONTINUOUS_METRICS", "ContinuousEvaluationHook", "evaluate_continuous"]


_EVAL_SEED = 987_654
#: the final evaluation's episodes are fresh: not the ones every periodic evaluation replays
FINAL_EVAL_SEED = 4_561_237


def evaluate_continuous(trainer, episodes: int | None = None, seed: int | None = None) -> dict[str, torch.Tensor]:
    """The metrics of the module docstring for the trainer's current actor and reward, each ``[R]`` float64.

    ``episodes`` (default ``env.eval_episodes``) per run, from the env seed ``seed`` (default the periodic
    evaluations' ``cfg.seed + 987654``)."""
    ex = trainer.parts.state
    cfg = trainer.cfg
    seed = int(cfg.seed) + _EVAL_SEED if seed is None else int(seed)
    m = evaluate_policy(trainer.cmdp.world, trainer.policy, ex.params,
                        int(episodes or cfg.env.eval_episodes), seed=seed, batch=(trainer.R,))
    budget = ex.budget_seconds.to(torch.float64)
    cost = m["discounted_cost"].to(torch.float64)                                        # [R, K]
    se = m["discounted_cost_se"].to(torch.float64)
    r = trainer.output_reward().to(torch.float64)
    dist = metrics.reward_distance(metrics.state_reward(r), metrics.state_reward(trainer.expert.r))
    K = cost.shape[-1]
    return {
        "success_rate": m["success_rate"],
        "off_map_rate": m["off_map_rate"],
        "cell_stop_rate": m["cell_stop_rate"],
        "discounted_return": m["discounted_return"],
        "discounted_cost": cost.max(-1).values if K else torch.zeros(trainer.R, dtype=torch.float64),
        "constraint_violation": (cost - budget).clamp_min(0).max(-1).values if K else
        torch.zeros(trainer.R, dtype=torch.float64),
        "cost_standard_error": se.gather(-1, cost.argmax(-1, keepdim=True)).squeeze(-1) if K else
        torch.zeros(trainer.R, dtype=torch.float64),
        "episode_length": m["episode_length"],
        "reward_distance": dist,
        "epic": metrics.epic_distance(r, trainer.expert.r, trainer.cmdp.P, trainer.cmdp.gamma, sas=False),
        "w_norm": trainer.output_w().to(torch.float64).norm(dim=-1),
        "xi": trainer.constraint.xi.detach().to(torch.float64).sum(-1),
    }


class ContinuousEvaluationHook(EvaluationHook):
    """:class:`~cirl_rl.core.hooks.EvaluationHook` with :func:`evaluate_continuous` (``trainer.history``, ``last_eval``),
    and the choice of the deployed iterate (``sac.select``, :class:`~cirl_rl.continuous.selection.FeasibleSelection`):
    every evaluation is offered to it, and at the end of training the chosen iterate of each run goes into the actor
    (``trainer.parts.state.selection`` then says which)."""

    metric_names = CONTINUOUS_METRICS
    metrics = staticmethod(evaluate_continuous)

    def __init__(self, every: int):
        super().__init__(every)
        self.selection: FeasibleSelection | None = None
        self._pending: dict | None = None

    def on_start(self, trainer):
        sac = trainer.cfg.sac
        self.selection = FeasibleSelection(str(sac.get("select", "last")), float(sac.get("select_z", 1.0)),
                                           trainer.parts.state.budget_seconds)
        if self._pending is not None:
            self.selection.load_state_dict(self._pending)
            self._pending = None
            self.selection.resume(trainer)
        super().on_start(trainer)

    def _record(self, trainer, it):
        n = len(trainer.history.get("iteration", []))
        super()._record(trainer, it)
        if self.selection is not None and len(trainer.history["iteration"]) > n:    # a new evaluation
            self.selection.consider(trainer)

    def on_end(self, trainer):
        super().on_end(trainer)
        trainer.parts.state.selection = self.selection.deploy(trainer)
        trainer.parts.state.last_iterate = self.selection.last       # None unless other iterates were deployed

    def state_dict(self):
        return {} if self.selection is None else {"selection": self.selection.state_dict()}

    def load_state_dict(self, state):
        st = (state or {}).get("selection")
        if st is not None:
            if self.selection is None:
                self._pending = st
            else:
                self.selection.load_state_dict(st)

