"""Trainer hooks: the dual steps, projections, evaluation, logging, checkpoints and convergence.

Two kinds, both chosen by name in the config:

* **dual steps** (``dual.reward``, ``dual.constraint``) are called every iteration with the
  policy's occupancy estimate ``mu_pi[R, S, A]`` (sampled for SGDA-CIRL, exact for GDA-CIRL);
* **hooks** (``hooks.*``) see the trainer after every iteration and may ask it to stop.

Write a new one by subclassing :class:`Hook` (or giving a callable with the dual-step signature)
and adding it to :data:`DUAL_REWARD_STEPS`, :data:`DUAL_CONSTRAINT_STEPS` or :data:`HOOKS`.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from . import exact, metrics
from .config import ConfigError
from .features import is_state_only
from .io import atomic_torch_save
from .projections import project, project_numpy

if TYPE_CHECKING:  # pragma: no cover
    from .trainer import CIRLTrainer

__all__ = [
    "DUAL_CONSTRAINT_STEPS",
    "DUAL_REWARD_STEPS",
    "HOOKS",
    "METRICS",
    "CheckpointHook",
    "ConstraintDualStep",
    "EarlyStopHook",
    "EvaluationHook",
    "Hook",
    "ProgressBarHook",
    "RewardDualStep",
    "TensorBoardHook",
    "pm5_convergence",
]


# ----------------------------------------------------------------------------- dual steps
class RewardDualStep:
    """Projected (sub)gradient descent on the reward weights, eq. (2.11) / (2.18) and (2.21):

    ``w <- P_{B_c}(w - eta_w Phi^T (mu_pi - mu_E_hat))``

    so ``w`` grows on the features the expert visits more often than the policy. The projection
    (``l1_ball``, ``l2_ball``, ``linf_ball``, ``nonneg`` or ``none``) and radius ``c`` come from
    the config (``projection.kind``, ``projection.radius``).
    """

    def __init__(self, eta: float, projection: str = "l2_ball", radius: float = math.sqrt(2)):
        self.eta, self.projection, self.radius = float(eta), projection, float(radius)
        project(torch.zeros(1, 1), projection, radius)  # validates the name early

    def __call__(self, trainer: CIRLTrainer, mu_pi: torch.Tensor) -> dict[str, torch.Tensor]:
        rw = trainer.reward
        expectation = getattr(trainer, "_feature_expectation_np", None)  # Phi^T mu in numpy (trainer, CPU)
        if expectation is not None and not torch.is_grad_enabled() and mu_pi.device.type == "cpu":
            # hot path: the same step on numpy views (w is updated in place)
            w = rw.w.detach().numpy()
            grad = expectation(mu_pi.numpy().reshape(w.shape[0], -1))
            grad -= trainer.expert_features.numpy()
            w -= self.eta * grad
            w[...] = project_numpy(w, self.projection, self.radius)
            return {"grad_w": torch.from_numpy(grad)}
        with torch.no_grad():
            grad = rw.feature_expectation(mu_pi) - trainer.expert_features  # [R, D]
            w = rw.w.sub_(self.eta * grad.to(rw.w.dtype))
            rw.w.copy_(project(w, self.projection, self.radius))
        return {"grad_w": grad}


class ConstraintDualStep:
    """Projected gradient descent on the multipliers, eq. (2.11) / (2.18), in the guide's units:

    ``xi <- max(0, xi - eta_xi ((1 - gamma) b - Psi^T mu_pi))``

    so ``xi`` grows while a constraint is violated (``Psi^T mu_pi > (1 - gamma) b``).
    """

    def __init__(self, eta: float):
        self.eta = float(eta)

    def __call__(self, trainer: CIRLTrainer, mu_pi: torch.Tensor) -> dict[str, torch.Tensor]:
        ct = trainer.constraint
        PsiT = getattr(trainer, "_PsiT", None)
        if PsiT is not None and not torch.is_grad_enabled() and mu_pi.device.type == "cpu":
            xi = ct.xi.detach().numpy()  # hot path: numpy views, xi updated in place
            slack = trainer.budget.numpy() - mu_pi.numpy().reshape(xi.shape[0], -1) @ PsiT.T
            xi -= self.eta * slack
            np.maximum(xi, 0.0, out=xi)
            return {"constraint_slack": torch.from_numpy(slack)}
        with torch.no_grad():
            slack = trainer.budget - ct.constraint_values(mu_pi)  # [R, K]
            ct.xi.sub_(self.eta * slack.to(ct.xi.dtype)).clamp_(min=0.0)
        return {"constraint_slack": slack}


class NoDualStep:
    """Keeps the variable fixed (e.g. ``dual.constraint: none`` for unconstrained IRL)."""

    def __init__(self, eta: float = 0.0, **_: Any):
        pass

    def __call__(self, trainer, mu_pi):
        return {}


DUAL_REWARD_STEPS = {"projected_gradient": RewardDualStep, "none": NoDualStep}
DUAL_CONSTRAINT_STEPS = {"projected_gradient": ConstraintDualStep, "none": NoDualStep}


# ----------------------------------------------------------------------------- hooks
class Hook:
    """Base hook. Override what you need; return True from :meth:`after_iteration` to stop training."""

    def on_start(self, trainer: CIRLTrainer) -> None: ...

    def after_iteration(self, trainer: CIRLTrainer, it: int, info: dict[str, Any]) -> bool | None: ...

    def on_end(self, trainer: CIRLTrainer) -> None: ...

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


#: the keys :func:`evaluate` returns: what ``trainer.history`` holds and ``hooks.early_stop_metric`` may name
METRICS = ("reward_gap", "occupancy_l1", "occupancy_l1_empirical", "reward_distance", "constraint_violation",
           "w_norm", "xi")


def evaluate(trainer: CIRLTrainer) -> dict[str, torch.Tensor]:
    """Exact metrics of the reported iterate (§4.1.4), each ``[R]``: the only place the model is used
    by a model-free algorithm (footnote 2 of §4.1.4). The reported iterate is the last one, or the
    averaged one when the config's ``average`` is > 0 (:meth:`CIRLTrainer.output_policy`)."""
    cmdp, ex = trainer.cmdp, trainer.expert
    pi = trainer.output_policy().to(torch.float64)
    mu = exact.occupancy(cmdp.P, cmdp.nu0, pi, cmdp.gamma)
    r = trainer.output_reward().to(torch.float64)  # learned reward r_w = Phi w, [R, S, A]
    if is_state_only(trainer.feature_class):
        dist = metrics.reward_distance(metrics.state_reward(r), metrics.state_reward(ex.r))
    else:
        dist = metrics.reward_distance(r, ex.r)
    return {
        "reward_gap": metrics.reward_gap(mu, ex.mu, ex.r),
        "occupancy_l1": metrics.occupancy_l1(mu, ex.mu),
        "occupancy_l1_empirical": metrics.occupancy_l1(mu, trainer.expert_mu_full),
        "reward_distance": dist,
        "constraint_violation": metrics.constraint_violation(mu, cmdp.Psi, cmdp.b, cmdp.gamma),
        "w_norm": (trainer.w_avg if trainer.average else trainer.reward.w.detach()).to(torch.float64).norm(dim=-1),
        "xi": trainer.constraint.xi.detach().to(torch.float64).sum(-1),
    }


class EvaluationHook(Hook):
    """Exact metrics every ``every`` iterations (and at the end), kept in ``trainer.history``."""

    def __init__(self, every: int = 500):
        self.every = int(every)

    def on_start(self, trainer):
        if not trainer.history.get("iteration"):
            self._record(trainer, trainer.iteration)

    def _record(self, trainer, it):
        h = trainer.history
        if h.get("iteration") and h["iteration"][-1] == it:
            return
        vals = evaluate(trainer)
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

    def __init__(self, every: int = 500, logdir: str | Path | None = None):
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
        loss = getattr(trainer, "q_step", None)
        if trainer.last_batch is not None and hasattr(loss, "tensor_keys") and "loss_qvalue" not in info:
            with torch.no_grad():  # the TD loss of the latest batch (after its update), eq. (2.14)
                out = loss(trainer.last_batch)
            for k in out.keys():  # loss_* and diagnostics such as td_error (scalars)
                if out.get(k).numel() == 1:
                    self._scalar(trainer, k, out.get(k), step)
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

    def __init__(self, every: int = 10_000, path: str | Path | None = None):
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
    run, or has changed by less than ``tol`` (absolute) over that window. Needs the evaluation hook."""

    def __init__(self, metric: str = "occupancy_l1", band: float = 0.05, patience: int = 20, tol: float = 0.0):
        if metric not in METRICS:
            raise ConfigError(f"config key 'hooks.early_stop_metric': unknown metric {metric!r}; choose one of {list(METRICS)}")
        self.metric, self.band, self.patience, self.tol = metric, float(band), int(patience), float(tol)

    def after_iteration(self, trainer, it, info):
        h = trainer.history
        if h.get("iteration", [None])[-1] != it + 1 or len(h[self.metric]) < self.patience:
            return None
        win = np.stack(h[self.metric][-self.patience:])  # [W, R]
        ref = win[-1]
        within = (np.abs(win - ref) <= self.band * np.abs(ref)).all()
        flat = (win.max(0) - win.min(0) <= self.tol).all() if self.tol > 0 else False
        if within or flat:
            trainer.stop_reason = f"early stop: {self.metric} stable over {self.patience} evaluations"
            return True
        return None


class ProgressBarHook(Hook):
    """A tqdm progress bar with the latest mean metrics."""

    def __init__(self, every: int = 500, disable: bool | None = None):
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
                self.bar.set_postfix(occ_l1=f"{float(ev['occupancy_l1'].mean()):.4f}",
                                     r_dist=f"{float(ev['reward_distance'].mean()):.3f}",
                                     viol=f"{float(ev['constraint_violation'].max()):.1e}", refresh=False)

    def on_end(self, trainer):
        if self.bar is not None:
            self.bar.update(trainer.iteration - self.bar.n)
            self.bar.close()


HOOKS = {
    "evaluation": EvaluationHook,
    "tensorboard": TensorBoardHook,
    "checkpoint": CheckpointHook,
    "early_stop": EarlyStopHook,
    "progress": ProgressBarHook,
}
