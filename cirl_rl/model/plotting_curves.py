"""Training curves: :func:`plot_curves`, one subplot per metric, the mean over runs with a ± one std band
(non-finite entries, metrics not evaluated at every iteration, left out), optionally on a log axis and with
a dashed reference line.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from .plotting_figure import _finish, _new_figure
from .plotting_inputs import _to_numpy

__all__ = ["plot_curves"]


def _log_keys(log, keys: Sequence[str]) -> set[str]:
    if log is None or log is False:
        return set()
    if log is True:
        return set(keys)
    if isinstance(log, str):
        log = [log]
    if isinstance(log, Mapping):
        chosen = {k for k, v in log.items() if v}
        named = set(log)
    else:
        chosen = set(log)
        named = chosen
    unknown = sorted(named - set(keys))
    if unknown:
        raise ValueError(f"log: names {unknown[0]!r}, which is not a key of history; keys are {list(keys)}")
    return chosen


def _short_number(x: float, _pos=None) -> str:
    """Tick label ``50k`` / ``1.5M`` for large counts, the plain number otherwise."""
    for div, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(x) >= div:
            return f"{x / div:g}{suffix}"
    return f"{x:g}"


def _curve_arrays(history: Mapping[str, Any], steps) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``(values, x)`` per metric: ``values [R, iters]`` float64 and ``x [iters]`` (default ``0 .. iters - 1``)."""
    data = {}
    for k, v in history.items():
        a = _to_numpy(v, f"history[{k!r}]").astype(np.float64)
        if a.ndim == 1:
            a = a[None, :]
        if a.ndim != 2 or a.shape[1] == 0:
            raise ValueError(f"history[{k!r}]: expected shape [iters] or [R, iters] with iters >= 1, "
                             f"got {list(a.shape)}")
        data[str(k)] = a
    xs = {}
    for k, a in data.items():
        st = steps.get(k) if isinstance(steps, Mapping) else steps
        if st is None:
            x = np.arange(a.shape[1], dtype=np.float64)
        else:
            x = _to_numpy(st, f"steps[{k!r}]" if isinstance(steps, Mapping) else "steps").astype(np.float64).reshape(-1)
            if x.shape[0] != a.shape[1]:
                raise ValueError(f"steps: expected [{a.shape[1]}] values to match history[{k!r}] "
                                 f"(shape {list(a.shape)}), got {x.shape[0]}")
        xs[k] = x
    return data, xs


def _draw_curve(ax: Axes, k: str, a: np.ndarray, x: np.ndarray, *, log: bool, reference: Mapping[str, float],
                xlabel: str, show_runs: bool, colour: str) -> None:
    """One metric's subplot: the mean over the ``R`` runs of ``a [R, iters]``, a ± one std band, the runs."""
    R = a.shape[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
        mean = np.nanmean(a, axis=0)
        std = np.nanstd(a, axis=0) if R > 1 else np.zeros_like(mean)
    ok = np.isfinite(mean)
    if show_runs and R > 1:
        for run in a:
            m = np.isfinite(run)
            ax.plot(x[m], run[m], color=colour, alpha=0.25, linewidth=0.7)
    label = f"mean ± std ({R} runs)" if R > 1 else None
    ax.plot(x[ok], mean[ok], color=colour, linewidth=1.6, label=label, gid="mean")
    if R > 1:
        lo, hi = mean - std, mean + std
        if log:  # keep the band on a log axis: clip its lower edge to a positive floor
            pos = a[np.isfinite(a) & (a > 0)]
            floor = pos.min() * 0.5 if pos.size else 1e-12
            lo = np.maximum(lo, floor)
        ax.fill_between(x[ok], lo[ok], hi[ok], color=colour, alpha=0.25, linewidth=0, gid="band")
    if k in reference:
        ax.axhline(reference[k], color="0.3", linestyle="--", linewidth=1.0, label="reference")
    if log:
        ax.set_yscale("log")
    ax.set_title(k, fontsize=10)
    ax.set_xlabel(xlabel, fontsize=9)
    ax.xaxis.set_major_formatter(FuncFormatter(_short_number))  # 200k, not 200000 (labels overlap)
    ax.tick_params(labelsize=8)
    ax.grid(True, alpha=0.3, linewidth=0.5)
    if label or k in reference:
        ax.legend(fontsize=7, frameon=False)


def plot_curves(history: Mapping[str, Any], steps=None, path: str | Path | None = None, *,
                log: bool | str | Iterable[str] | Mapping[str, bool] | None = None,
                reference: Mapping[str, float] | None = None, ncols: int | None = None,
                title: str | None = None, xlabel: str = "iteration", show_runs: bool = False,
                colour: str = "C0", dpi: int = 150, show: bool = False) -> Figure:
    """Training curves: one subplot per metric, the mean over runs with a ± one std band.

    Args:
        history: metric name -> values ``[iters]`` (one run) or ``[R, iters]`` (``R`` runs, e.g.
            seeds trained together); numpy, torch or lists (of numbers or 0-d tensors). Non-finite
            entries (metrics not evaluated at every iteration) are left out of the mean and std.
        steps: x values: ``[iters]`` shared by all metrics, or a dict name -> ``[iters]``; default
            ``0, 1, ..., iters - 1``.
        path: write the figure there, atomically.
        log: log-scale y axis: True (all), a name, a list of names, or a dict name -> bool.
        reference: name -> value drawn as a dashed horizontal line (e.g. the expert's value).
        ncols: subplots per row (default: up to 3).
        title: figure title.
        xlabel: x-axis label.
        show_runs: also draw each run thinly.
        colour: line colour.
        dpi, show: as in :func:`plot_world`.

    Returns:
        The :class:`~matplotlib.figure.Figure`.
    """
    if not isinstance(history, Mapping) or len(history) == 0:
        raise ValueError("history: expected a non-empty dict metric name -> values [iters] or [R, iters]")
    keys = [str(k) for k in history]
    logs = _log_keys(log, keys)
    reference = dict(reference or {})
    unknown = sorted(set(reference) - set(keys))
    if unknown:
        raise ValueError(f"reference: names {unknown[0]!r}, which is not a key of history; keys are {keys}")
    data, xs = _curve_arrays(history, steps)
    n = len(keys)
    ncols = min(3, n) if ncols is None else max(1, min(int(ncols), n))
    nrows = math.ceil(n / ncols)
    fig = _new_figure((4.2 * ncols, 3.0 * nrows + (0.4 if title else 0.0)), show)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[n:]:
        ax.remove()
    for ax, k in zip(axes, keys):
        _draw_curve(ax, k, data[k], xs[k], log=k in logs, reference=reference, xlabel=xlabel, show_runs=show_runs,
                    colour=colour)
    if title:
        fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    return _finish(fig, path, dpi, show)
