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

    ``t`` may be an int or a numpy array of iterations; ``t0`` a float or one value per run ``[R]``.
    """

    KINDS = ("constant", "inverse_sqrt", "inverse")

    def __init__(self, kind: str = "constant", t0=10_000, keys=("eta_w", "eta_xi")):
        if kind not in self.KINDS:
            raise ValueError(f"optim.schedule: unknown {kind!r}; choose one of {list(self.KINDS)}")
        if np.any(np.asarray(t0) <= 0):
            raise ValueError(f"optim.schedule_t0 must be > 0, got {t0}")
        self.kind, self.keys = kind, tuple(keys)
        self.t0 = float(t0) if np.ndim(t0) == 0 else np.asarray(t0, dtype=np.float64)

    @property
    def per_run(self) -> bool:
        """True if ``t0`` holds one value per run (then ``f(t)`` is ``[R]``, or ``[len(t), R]`` for an array ``t``)."""
        return np.ndim(self.t0) > 0 and self.kind != "constant"

    @classmethod
    def from_config(cls, optim, runs: int | None = None) -> StepSchedule:
        from .schema import per_run_values

        t0 = optim.schedule_t0 if runs is None else per_run_values(optim.schedule_t0, runs)
        return cls(optim.schedule, t0, tuple(optim.decay))

    def __call__(self, t):
        if self.kind == "constant":
            return np.ones_like(np.asarray(t, dtype=np.float64)) if np.ndim(t) else 1.0
        if np.ndim(t) and np.ndim(self.t0):
            t = np.asarray(t, dtype=np.float64)[..., None]            # [len(t), R]
        elif np.ndim(t):
            t = np.asarray(t)
        x = 1.0 + t / self.t0                                          # float64 either way (the scalar's arithmetic)
        return x ** -0.5 if self.kind == "inverse_sqrt" else 1.0 / x
