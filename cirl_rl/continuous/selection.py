"""Which iterate of each run is deployed: the last one, or the best evaluated one that meets the constraint.

A deterministic policy cannot mix "cross the constrained cells or go round" at a state, so its cost is a step
function of ``xi``: while the dual step keeps the learner's cost estimate near ``b``, the evaluated iterates of
one run land now under ``b``, now over it (``docs/equations.md``, "Which iterate is deployed"). A robot runs one
iterate, so ``sac.select: feasible`` (the default) deploys, per run, the evaluated iterate that

1. meets the budget with a margin of ``z`` standard errors of the evaluation's cost estimate::

       discounted_cost + sac.select_z * cost_standard_error <= b        (the constraint with the largest cost)

2. and among those, reaches an exit most often (``success_rate``: the env's termination, no reward read),
   the later iterate on a tie.

A run none of whose evaluations is feasible deploys its last iterate (``feasible: False`` in ``summary.json``).
``sac.select: last`` deploys the last iterate of every run. Only the constraint (known) and the env's
exits are read, never the true reward.

:class:`FeasibleSelection` keeps each run's chosen weights (the ensemble actor's ``[R, ...]`` tensors) as the
evaluations come (:class:`~cirl_rl.continuous.evaluation.ContinuousEvaluationHook` calls :meth:`consider`), puts
them into the actor at the end of training (:meth:`deploy`, so the checkpoint, the figures, the final evaluation
and the robot see the deployed policy), and keeps the last iterate, which a resume trains on from
(:meth:`resume`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["SELECT_RULES", "FeasibleSelection"]

SELECT_RULES = ("feasible", "last")


def _per_run_where(pick: torch.Tensor, new: dict[str, torch.Tensor], old: dict[str, torch.Tensor]) -> dict:
    """``new[k][r]`` where ``pick[r]``, else ``old[k][r]``, for ensemble tensors ``[R, ...]``."""
    out = {}
    for k, v in new.items():
        m = pick.to(v.device).reshape(-1, *([1] * (v.dim() - 1)))
        out[k] = torch.where(m, v, old[k]) if v.dim() and v.shape[0] == pick.numel() else v.clone()
    return out


class FeasibleSelection:
    """``sac.select`` (see the module docstring). ``rule``: ``feasible`` or ``last``; ``z``: the margin in
    standard errors; ``budget``: ``b[K]`` in seconds."""

    def __init__(self, rule: str, z: float, budget: torch.Tensor):
        if rule not in SELECT_RULES:
            raise ValueError(f"sac.select: {rule!r}; choose one of {list(SELECT_RULES)}")
        self.rule, self.z = rule, float(z)
        self.b = float(budget.max()) if budget.numel() else float("inf")
        self.best: dict[str, torch.Tensor] | None = None       # the chosen weights, [R, ...]
        self.score: np.ndarray | None = None                   # [R] success rate of the chosen iterate; -1: none
        self.iteration: np.ndarray | None = None               # [R] its iteration
        self.last: dict[str, torch.Tensor] | None = None       # the last iterate, once deploy() swapped it out

    @staticmethod
    def _weights(trainer) -> dict[str, torch.Tensor]:
        return {k: v.detach().clone() for k, v in trainer.policy.state_dict().items()}

    def feasible(self, h: dict[str, list]) -> np.ndarray:
        """``[R]`` bool: the newest evaluation of ``h`` (``trainer.history``) meets the budget with the margin."""
        cost = np.asarray(h["discounted_cost"][-1], dtype=np.float64)
        se = np.asarray(h["cost_standard_error"][-1], dtype=np.float64)
        return cost + self.z * se <= self.b

    def consider(self, trainer) -> None:
        """Called after each evaluation: keep, per run, this iterate's weights if it is feasible and at least as
        successful as the run's chosen one so far."""
        if self.rule != "feasible":
            return
        h = trainer.history
        succ = np.asarray(h["success_rate"][-1], dtype=np.float64)
        ok = self.feasible(h)
        R = succ.shape[0]
        if self.score is None:
            self.score, self.iteration = np.full(R, -1.0), np.full(R, -1, dtype=np.int64)
        pick = ok & (succ >= self.score)
        if not pick.any():
            return
        now = self._weights(trainer)
        self.best = now if self.best is None else _per_run_where(torch.as_tensor(pick), now, self.best)
        self.score = np.where(pick, succ, self.score)
        self.iteration = np.where(pick, int(h["iteration"][-1]), self.iteration)

    def deploy(self, trainer) -> dict[str, Any]:
        """At the end of training: the chosen iterate of each run goes into the actor (runs with none keep the last
        iterate); the last iterate is kept for a resume. Returns what ``summary.json`` reports as ``selection``."""
        last_it = int(trainer.iteration)
        R = int(trainer.R)
        feasible = np.zeros(R, dtype=bool) if self.iteration is None else self.iteration >= 0
        its = np.where(feasible, self.iteration if self.iteration is not None else last_it, last_it)
        if self.rule == "feasible" and self.best is not None and feasible.any():
            self.last = self._weights(trainer)
            trainer.policy.load_state_dict(_per_run_where(torch.as_tensor(feasible), self.best, self.last))
        return self.report(its, feasible)

    def report(self, its=None, feasible=None) -> dict[str, Any]:
        its = self.iteration if its is None else its
        return {"rule": self.rule, "z": self.z, "budget_seconds": self.b,
                "iteration": None if its is None else [int(i) for i in its],
                "feasible": None if feasible is None else [bool(f) for f in feasible]}

    def resume(self, trainer) -> None:
        """On a resumed run: train on from the last iterate, not the deployed one."""
        if self.last is not None:
            trainer.policy.load_state_dict(self.last)
            self.last = None

    def state_dict(self) -> dict[str, Any]:
        return {"best": self.best, "score": None if self.score is None else self.score.tolist(),
                "iteration": None if self.iteration is None else self.iteration.tolist(), "last": self.last}

    def load_state_dict(self, st: dict[str, Any]) -> None:
        self.best, self.last = st.get("best"), st.get("last")
        self.score = None if st.get("score") is None else np.asarray(st["score"], dtype=np.float64)
        self.iteration = None if st.get("iteration") is None else np.asarray(st["iteration"], dtype=np.int64)
