"""Step-size schedules ``f(t)`` for the steps named in ``optim.decay``."""

from __future__ import annotations

import numpy as np

__all__ = ["StepSchedule"]


class StepSchedule:
    """Step-size decay ``f(t)`` applied to the steps named in ``optim.decay``.

    * ``constant``: ``f = 1``;
    * ``inverse_sqrt``: ``f = 1 / sqrt(1 + t / t0)``;
    * ``inverse``: ``f = 1 / (1 + t / t0)`` (Robbins-Monro: the noise of the stochastic dual steps
      averages out while the steps still sum to infinity).

    ``t`` may be an int or a numpy array of iterations.
    """

    KINDS = ("constant", "inverse_sqrt", "inverse")

    def __init__(self, kind: str = "constant", t0: float = 10_000, keys=("eta_w", "eta_xi")):
        if kind not in self.KINDS:
            raise ValueError(f"optim.schedule: unknown {kind!r}; choose one of {list(self.KINDS)}")
        if t0 <= 0:
            raise ValueError(f"optim.schedule_t0 must be > 0, got {t0}")
        self.kind, self.t0, self.keys = kind, float(t0), tuple(keys)

    @classmethod
    def from_config(cls, optim) -> StepSchedule:
        return cls(optim.schedule, float(optim.schedule_t0), tuple(optim.decay))

    def __call__(self, t):
        if self.kind == "inverse_sqrt":
            return (1.0 + np.asarray(t) / self.t0) ** -0.5 if np.ndim(t) else (1.0 + t / self.t0) ** -0.5
        if self.kind == "inverse":
            return 1.0 / (1.0 + np.asarray(t) / self.t0) if np.ndim(t) else 1.0 / (1.0 + t / self.t0)
        return np.ones_like(np.asarray(t, dtype=np.float64)) if np.ndim(t) else 1.0
