"""Trainer hooks: evaluation, logging, checkpoints, convergence and progress (``hooks.*`` in the config).

A hook sees the trainer after every iteration, through its public interface only (the list is in
:mod:`cirl_rl.core.trainer`'s docstring and ``docs/extending.md``), and may ask it to stop. Write one by
subclassing :class:`Hook`; pass it to the trainer or add it to :data:`HOOKS`. The dual steps are
not hooks: they live in :mod:`cirl_rl.core.dual`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .config import ConfigError
from .contracts import TrainerView
from .io import atomic_torch_save
from .metric_names import METRICS
from .schema import default

__all__ = [
    "HOOKS",
    "METRICS",
    "CheckpointHook",
    "ConvergenceHook",
    "EarlyStopHook",
    "EvaluationHook",
    "Hook",
    "ProgressBarHook",
    "TensorBoardHook",
    "pm5_convergence",
    "time_to_accuracy",
]


# ----------------------------------------------------------------------------- hooks
class Hook:
    """Base hook. Override what you need; return True from :meth:`after_iteration` to stop training."""

    def on_start(self, trainer: TrainerView) -> None: ...

    def after_iteration(self, trainer: TrainerView, it: int, info: dict[str, Any]) -> bool | None: ...

    def on_end(self, trainer: TrainerView) -> None: ...

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class EvaluationHook(Hook):
    """A learner's metrics every ``every`` iterations (and at the start and end), kept in ``trainer.history``.

    A learner's evaluation subclasses it: ``metrics(trainer) -> {name: [R]}`` and ``metric_names``, the names it
    records (a subset of :data:`cirl_rl.core.metric_names.METRICS`). The tabular learners' is
    :class:`cirl_rl.tabular.evaluation.TabularEvaluationHook`, SAC-CIRL's
    :class:`cirl_rl.continuous.evaluation.ContinuousEvaluationHook`."""

    metric_names: tuple[str, ...] = ()

    def __init__(self, every: int):
        self.every = int(every)

    @staticmethod
    def metrics(trainer: TrainerView) -> dict[str, torch.Tensor]:  # pragma: no cover - interface
        raise NotImplementedError

    def on_start(self, trainer):
        if not trainer.history.get("iteration"):
            self._record(trainer, trainer.iteration)

    def _record(self, trainer, it):
        h = trainer.history
        if h.get("iteration") and h["iteration"][-1] == it:
            return
        vals = self.metrics(trainer)
        h.setdefault("iteration", []).append(int(it))
        for k, v in vals.items():
            h.setdefault(k, []).append(v.cpu().numpy().astype(np.float64))
        trainer.last_eval = vals

    def after_iteration(self, trainer, it, info):
        if (it + 1) % self.every == 0:
            self._record(trainer, it + 1)

    def on_end(self, trainer):
        self._record(trainer, trainer.iteration)


class TensorBoardHook(Hook):
    """Scalars for TensorBoard: ``losses/*``, ``metrics/*`` (mean over runs), ``charts/*``."""

    def __init__(self, every: int = default("hooks.log_every"), logdir: str | Path | None = None):
        self.every, self.logdir = int(every), logdir
        self.writer = None
        self._t = None
        self._it0 = 0

    def on_start(self, trainer):
        from torch.utils.tensorboard import SummaryWriter

        logdir = Path(self.logdir or trainer.output_dir / "tensorboard")
        self.writer = SummaryWriter(str(logdir), purge_step=trainer.iteration or None)
        self._t, self._it0 = time.perf_counter(), trainer.iteration

    def _scalar(self, trainer, k: str, v, step: int) -> None:
        """``losses/loss_*`` (``loss_qvalue`` per run: the Q loss sums the runs), ``losses/td_error``,
        ``train/*`` for the rest; the mean over runs of a per-run tensor."""
        v = torch.as_tensor(v, dtype=torch.float64)
        v = v / trainer.R if k == "loss_qvalue" else v
        tag = f"losses/{k}" if k.startswith("loss") or k == "td_error" else f"train/{k}"
        self.writer.add_scalar(tag, float(v.mean()), step)

    def after_iteration(self, trainer, it, info):
        if (it + 1) % self.every:
            return
        w, step = self.writer, it + 1
        for k, v in info.items():
            if k == "grad_w":  # [R, D]: log its norm
                w.add_scalar("train/grad_w_norm", float(v.norm(dim=-1).mean()), step)
            elif torch.is_tensor(v) or isinstance(v, (float, int)):
                self._scalar(trainer, k, v, step)
        if "loss_qvalue" not in info:  # the critic's losses on the latest batch (after its update)
            for k, v in trainer.critic.diagnostics(trainer.last_batch, trainer.last_expert_batch).items():
                self._scalar(trainer, k, v, step)
        if trainer.last_eval is not None and trainer.history["iteration"][-1] == step:
            for k, v in trainer.last_eval.items():
                w.add_scalar(f"metrics/{k}", float(v.mean()), step)
                w.add_scalar(f"metrics_max/{k}", float(v.max()), step)
        now = time.perf_counter()
        w.add_scalar("charts/iterations_per_second", (step - self._it0) / max(now - self._t, 1e-9), step)
        self._t, self._it0 = now, step

    def on_end(self, trainer):
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()


class CheckpointHook(Hook):
    """Atomic checkpoint every ``every`` iterations and at the end (``checkpoint.pt``)."""

    def __init__(self, every: int = default("hooks.checkpoint_every"), path: str | Path | None = None):
        self.every, self.path = int(every), path

    def _path(self, trainer) -> Path:
        return Path(self.path or trainer.output_dir / "checkpoint.pt")

    def after_iteration(self, trainer, it, info):
        if self.every and (it + 1) % self.every == 0:
            atomic_torch_save(trainer.checkpoint(), self._path(trainer))

    def on_end(self, trainer):
        atomic_torch_save(trainer.checkpoint(), self._path(trainer))


def pm5_convergence(values: np.ndarray, steps: np.ndarray, band: float = 0.05) -> np.ndarray:
    """The thesis's convergence time (§4.2.1): the first evaluated iteration from which the metric
    stays within ``±band`` of its final value, per run.

    Args:
        values: ``[E, R]`` metric at each evaluation. steps: ``[E]`` iteration of each evaluation.
    Returns:
        ``[R]`` iterations (int).
    """
    values = np.asarray(values, dtype=np.float64)
    final = values[-1]
    inside = np.abs(values - final) <= band * np.abs(final) + 1e-15  # [E, R]
    # last evaluation that is outside the band; convergence is the evaluation right after it
    outside_rev = ~inside[::-1]
    last_out = np.where(outside_rev.any(0), values.shape[0] - 1 - outside_rev.argmax(0), -1)
    idx = np.minimum(last_out + 1, values.shape[0] - 1)
    return np.asarray(steps)[idx]


class EarlyStopHook(Hook):
    """Stop when ``metric`` has stayed within ``±band`` (relative) for ``patience`` evaluations in every
    run, or has changed by less than ``tol`` (absolute) over that window. Needs the evaluation hook; the metric
    is any the learner's evaluation records (its evaluation hook's ``metric_names``, checked at the start)."""

    def __init__(self, metric: str = default("hooks.early_stop_metric"), band: float = 0.05,
                 patience: int = default("hooks.early_stop_patience"), tol: float = default("hooks.early_stop_tol")):
        self.metric, self.band, self.patience, self.tol = metric, float(band), int(patience), float(tol)

    def on_start(self, trainer):
        names = trainer.parts.evaluation.metric_names
        if self.metric not in names:
            raise ConfigError(f"config key 'hooks.early_stop_metric': {trainer.name} does not record {self.metric!r}; "
                              f"choose one of {sorted(names)}")

    def after_iteration(self, trainer, it, info):
        h = trainer.history
        if h.get("iteration", [None])[-1] != it + 1 or self.metric not in h:
            return None
        if len(h[self.metric]) < self.patience:
            return None
        win = np.stack(h[self.metric][-self.patience:])  # [W, R]
        ref = win[-1]
        within = (np.abs(win - ref) <= self.band * np.abs(ref)).all()
        flat = (win.max(0) - win.min(0) <= self.tol).all() if self.tol > 0 else False
        if within or flat:
            trainer.stop_reason = f"early stop: {self.metric} stable over {self.patience} evaluations"
            return True
        return None


class ConvergenceHook(Hook):
    """Stop when every run has converged by what a user can see: the reported iterates, never the exact expert.

    Every ``every`` iterations it reads, per run, the reported reward weights ``w`` (:meth:`TrainerView.output_w`;
    the reported policy table for a learner without reward weights, Q-CIRL) and the multipliers ``xi``. A run has
    converged at the first check where, over the last ``window`` checks, each moved by at most ``tol`` relative to
    its size, ``||x_k - x_(k-1)||_1 <= tol * max(||x_k||_1, floor)`` (``floor``: 1 for ``xi``, whose scale is the
    reward's; 1e-12 for ``w``), after at least ``min_iter`` iterations. Training stops when every run has
    (``trainer.stop_reason`` says so); :attr:`converged_at` holds each run's iteration (``summary.json``'s
    ``convergence``). The rule reads the iterates and consumes no random numbers: with it off
    (``hooks.converge: false``) a run is what it was before the rule existed, to the last digit.

    ``require`` (``hooks.converge_require``) adds a condition on what the learner's own evaluation estimates: a run
    converges only at a check where that metric of the latest evaluation is at most ``require_max`` too (SAC-CIRL:
    ``constraint_violation`` 0, the actor's rollout cost within the budget; its ``w`` and ``xi`` settle before
    the actor's cost does).
    """

    def __init__(self, every: int = default("hooks.converge_every"), window: int = default("hooks.converge_window"),
                 tol: float = default("hooks.converge_tol"), min_iter: int = default("hooks.converge_min_iter"),
                 require: str | None = default("hooks.converge_require"),
                 require_max: float = default("hooks.converge_require_max")):
        self.every, self.window, self.tol, self.min_iter = int(every), int(window), float(tol), int(min_iter)
        self.require, self.require_max = require, float(require_max)
        self.records: list[tuple[int, torch.Tensor, torch.Tensor]] = []
        self.converged_at: np.ndarray | None = None

    @staticmethod
    def _iterates(trainer) -> tuple[torch.Tensor, torch.Tensor]:
        w = trainer.output_w()
        if w is None:
            pol = trainer.output_policy()
            w = pol if torch.is_tensor(pol) else torch.zeros(trainer.R, 0)
        return (w.detach().to(torch.float64).reshape(trainer.R, -1).clone(),
                trainer.constraint.xi.detach().to(torch.float64).reshape(trainer.R, -1).clone())

    def _moved(self, a: torch.Tensor, b: torch.Tensor, floor: float) -> torch.Tensor:
        """``[R]``: whether ``b`` moved from ``a`` by more than ``tol`` relative to its size."""
        size = b.abs().sum(-1).clamp_min(floor)
        return (b - a).abs().sum(-1) > self.tol * size

    def after_iteration(self, trainer, it, info):
        if (it + 1) % self.every:
            return None
        if self.converged_at is None:
            self.converged_at = np.full(trainer.R, -1, dtype=np.int64)
        w, xi = self._iterates(trainer)
        self.records.append((it + 1, w, xi))
        self.records = self.records[-(self.window + 1):]
        if len(self.records) <= self.window or it + 1 < self.min_iter:
            return None
        moved = torch.zeros(trainer.R, dtype=torch.bool)
        for (_, w0, x0), (_, w1, x1) in zip(self.records[:-1], self.records[1:]):
            moved |= self._moved(w0, w1, 1e-12) | self._moved(x0, x1, 1.0)
        new = (~moved).numpy() & (self.converged_at < 0) & self._required(trainer)
        self.converged_at[new] = it + 1
        if (self.converged_at >= 0).all():
            also = f", with {self.require} <= {self.require_max:g}" if self.require else ""
            trainer.stop_reason = (f"converged: w and xi moved by <= {self.tol:g} (relative) over {self.window} checks "
                                   f"{self.every} iterations apart{also}, in every run")
            return True
        return None

    def on_start(self, trainer):
        if self.require is not None and self.require not in trainer.parts.evaluation.metric_names:
            raise ConfigError(f"config key 'hooks.converge_require': {trainer.name} does not record {self.require!r}; "
                              f"choose one of {sorted(trainer.parts.evaluation.metric_names)}")

    def _required(self, trainer) -> np.ndarray:
        """``[R]``: the runs whose latest evaluation meets ``require`` (all of them without one)."""
        if self.require is None:
            return np.ones(trainer.R, dtype=bool)
        last = trainer.last_eval
        if last is None or self.require not in last:
            return np.zeros(trainer.R, dtype=bool)
        return np.asarray(last[self.require].detach().cpu().numpy() <= self.require_max).reshape(trainer.R)

    def state_dict(self) -> dict[str, Any]:
        return {"records": [(i, w.clone(), x.clone()) for i, w, x in self.records],
                "converged_at": None if self.converged_at is None else torch.from_numpy(self.converged_at.copy())}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.records = [(int(i), w.clone(), x.clone()) for i, w, x in state.get("records", [])]
        c = state.get("converged_at")
        if isinstance(c, torch.Tensor):      # saved as a tensor: checkpoints load with weights_only=True
            c = c.numpy()
        self.converged_at = None if c is None else np.asarray(c, dtype=np.int64).copy()


class ProgressBarHook(Hook):
    """A tqdm progress bar with the latest mean metrics (those of :data:`SHOWN` the evaluation has)."""

    #: (metric, label, mean or max over runs, format)
    SHOWN = (("occupancy_l1", "occ_l1", "mean", "{:.4f}"), ("success_rate", "success", "mean", "{:.2f}"),
             ("discounted_return", "return", "mean", "{:.3g}"), ("reward_distance", "r_dist", "mean", "{:.3f}"),
             ("constraint_violation", "viol", "max", "{:.1e}"))

    def __init__(self, every: int = default("hooks.log_every"), disable: bool | None = None):
        self.every, self.disable = int(every), disable
        self.bar = None

    def on_start(self, trainer):
        from tqdm.auto import tqdm

        self.bar = tqdm(total=trainer.max_iter, initial=trainer.iteration, desc=trainer.name,
                        disable=self.disable, dynamic_ncols=True, mininterval=0.5)

    def after_iteration(self, trainer, it, info):
        if (it + 1) % self.every == 0:
            self.bar.update(it + 1 - self.bar.n)
            if trainer.last_eval is not None:
                ev = trainer.last_eval
                shown = {name: fmt.format(float(getattr(ev[key], how)())) for key, name, how, fmt in self.SHOWN
                         if key in ev}
                self.bar.set_postfix(shown, refresh=False)

    def on_end(self, trainer):
        if self.bar is not None:
            self.bar.update(trainer.iteration - self.bar.n)
            self.bar.close()


HOOKS = {
    "tensorboard": TensorBoardHook,
    "checkpoint": CheckpointHook,
    "early_stop": EarlyStopHook,
    "converge": ConvergenceHook,
    "progress": ProgressBarHook,
}


def time_to_accuracy(values: np.ndarray, steps: np.ndarray, target: float) -> np.ndarray:
    """Per run, the first evaluated iteration from which the metric stays at or below ``target``
    (``nan`` for a run whose last value is above it).

    Args:
        values: ``[E, R]`` metric at each evaluation. steps: ``[E]``. target: the accuracy.
    Returns:
        ``[R]`` float (iterations, or nan).
    """
    values = np.asarray(values, dtype=np.float64)
    above = ~(values <= target)                                         # [E, R]; NaN (undefined) is not reached
    E = values.shape[0]
    last_above = np.where(above.any(0), E - 1 - above[::-1].argmax(0), -1)
    out = np.asarray(steps, dtype=np.float64)[np.minimum(last_above + 1, E - 1)]
    return np.where(last_above == E - 1, np.nan, out)
