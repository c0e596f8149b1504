"""The dual steps, step schedule and step-size owners from the config: one function every learner's builder calls.

The reward step (``dual.reward``, eq. (2.21)) updates ``w`` from ``phi_E - phi_pi``; the constraint step
(``dual.constraint``, eq. (2.21)/(2.32)) updates ``xi`` from ``c_pi - b``. Both are picked by name from
:data:`cirl_rl.core.dual.DUAL_REWARD_STEPS` / :data:`~cirl_rl.core.dual.DUAL_CONSTRAINT_STEPS`; the schedule
(``optim.schedule``, ``optim.decay``) scales the step sizes through their owners' ``set_eta``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .config import Config
from .dual import DUAL_CONSTRAINT_STEPS, DUAL_REWARD_STEPS, NoDualStep
from .options import config_errors
from .schedule import StepSchedule
from .schema import per_run_values

__all__ = ["ETA_KEYS", "DualWiring", "wire_duals"]

#: the step sizes a schedule may scale (``optim.decay``); each learner owns the ones it has
ETA_KEYS = ("eta_w", "eta_xi", "eta_pi", "eta_q", "eta_qc")


@dataclass
class DualWiring:
    """What :func:`wire_duals` returns: the two steps, the schedule, the base step sizes and their owners."""

    reward_step: Any
    constraint_step: Any
    schedule: StepSchedule
    base_eta: dict[str, Any]
    owners: dict[str, Callable[[Any], None]]


def wire_duals(cfg: Config, R: int, *, learns_w: bool = True, plain: bool = False,
               reward_options: Callable[[], dict[str, Any]] | None = None) -> DualWiring:
    """The dual steps of the config for ``R`` runs.

    Args:
        learns_w: the learner has reward weights ``w`` (Q-CIRL's reward lives in its critic: no reward step).
        plain: no dual at all (SAC on the env's reward, the overhead baseline): both steps are no-ops.
        reward_options: the reward step's keyword options (default: ``dual.reward_kwargs``), called only when the
            step is built (the chi2 step's ``second_moment`` costs a pass over the features).
    """
    if plain or not learns_w or cfg.dual.reward == "none":
        reward_step = NoDualStep()
    else:
        reward_step = DUAL_REWARD_STEPS[cfg.dual.reward](
            per_run_values(cfg.optim.eta_w, R), projection=cfg.projection.kind,
            radius=per_run_values(cfg.projection.radius, R), weight_decay=float(cfg.optim.weight_decay_w),
            **(reward_options() if reward_options is not None else dict(cfg.dual.reward_kwargs)))
    if plain:
        constraint_step = NoDualStep()
    else:
        with config_errors("dual.constraint"):
            constraint_step = DUAL_CONSTRAINT_STEPS[cfg.dual.constraint](per_run_values(cfg.optim.eta_xi, R),
                                                                         **dict(cfg.dual.constraint_kwargs))
    schedule = StepSchedule.from_config(cfg.optim, R)
    # floats, or [R] float64 arrays for the keys given one value per run (the schedule scales either)
    base_eta = {k: per_run_values(cfg.optim[k], R) for k in ETA_KEYS}
    owners: dict[str, Callable[[Any], None]] = {"eta_w": reward_step.set_eta, "eta_xi": constraint_step.set_eta}
    return DualWiring(reward_step, constraint_step, schedule, base_eta, owners)
