"""Iterate averaging (Polyak-Ruppert) of the reported result: the policy and the reward parameters.

With ``average > 0`` the reported iterate is ``x_avg <- x_avg + a_t (x_t - x_avg)`` with

``a_t = max(average * f(t), (k + 1) / (t + k + 1))``,

``f`` the step-size schedule when ``average_follows_schedule`` (else 1) and ``k = average_power``:
the running mean weighs iterate ``t`` by ``C(t + k, k) ~ t^k`` (``k = 0``: uniform) until the EMA rate
takes over (tail averaging). ``average = 0`` reports the last iterate.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

__all__ = ["IterateAverager"]


class IterateAverager:
    """Running averages of named tensors ``[R, ...]``.

    Args:
        sources: ``name -> (getter, exp)``: ``getter()`` returns the live tensor; ``exp=True`` averages
            ``exp(x)`` (the policy's probabilities from its log-probabilities).
        average, follows_schedule, power: the config's ``average``, ``average_follows_schedule``,
            ``average_power``. schedule: the step-size schedule ``f(t)``.
    """

    def __init__(self, sources: dict[str, tuple[Callable[[], torch.Tensor], bool]], average: float,
                 follows_schedule: bool, power: float, schedule):
        self.sources, self.average, self.follows, self.power = sources, float(average), bool(follows_schedule), \
            float(power)
        self.schedule = schedule
        self.avg = {k: (g().detach().exp() if e else g().detach()).clone() for k, (g, e) in sources.items()}

    @property
    def on(self) -> bool:
        return self.average > 0

    def get(self, name: str) -> torch.Tensor:
        """The reported value of ``name``: its average when averaging, else the live iterate."""
        if not self.on:
            g, e = self.sources[name]
            return g().detach().exp() if e else g().detach()
        return self.avg[name]

    def update(self, iteration: int) -> None:
        if not self.on:
            return
        rate = self.average * (self.schedule(iteration) if self.follows else 1.0)
        k = self.power
        a = max(rate, (k + 1.0) / (iteration + k + 1.0)) if np.ndim(rate) == 0 else \
            np.maximum(rate, (k + 1.0) / (iteration + k + 1.0))      # one schedule_t0 per run: rates [R]
        for name, (g, e) in self.sources.items():
            x, avg = g().detach(), self.avg[name]
            if np.ndim(a):
                a_r = a.astype(avg.numpy().dtype if avg.device.type == "cpu" else np.float64)
                a_r = a_r.reshape(-1, *([1] * (avg.ndim - 1)))
                if avg.device.type == "cpu":
                    p = avg.numpy()
                    p += a_r * ((np.exp(x.numpy()) if e else x.numpy()) - p)
                else:
                    avg.lerp_(x.exp() if e else x, torch.from_numpy(a_r).to(avg))
                continue
            if avg.device.type == "cpu":  # x_avg += a (x - x_avg) on numpy views
                p = avg.numpy()
                p += a * ((np.exp(x.numpy()) if e else x.numpy()) - p)
            else:
                avg.lerp_(x.exp() if e else x, a)

    def rule(self, max_iter: int) -> str:
        """What the reported iterate is, in words (``summary.json``'s ``reported_iterate``)."""
        if not self.on:
            return "last iterate"
        names = " and ".join(self.sources)
        k = self.power
        t = np.arange(max(max_iter, 1), dtype=np.float64)
        ema = self.average * (self.schedule(t) if self.follows else np.ones_like(t))
        poly = (k + 1.0) / (t + k + 1.0)
        if ema.ndim > 1:  # one schedule_t0 per run: the earliest switch over the runs
            poly = poly[:, None]
        weights = "uniform" if k == 0 else f"~ t^{k:g}"
        if (ema <= poly).all():
            return (f"averaged {names}: the running mean of all iterates, weights {weights} "
                    f"(average_power {k:g}; the EMA rate {self.average:g} x schedule stays below it)")
        above = ema > poly
        t_switch = int(t[np.argmax(above.any(-1) if above.ndim > 1 else above)])
        sched = " x the step schedule" if self.follows and self.schedule.kind != "constant" else ""
        return (f"averaged {names}: the running mean (weights {weights}) until iteration {t_switch}, then an EMA "
                f"of rate {self.average:g}{sched}")

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self.avg.items()}

    def load_state_dict(self, st: dict[str, torch.Tensor]) -> None:
        for k, v in st.items():
            if k in self.avg:
                self.avg[k].copy_(v)
