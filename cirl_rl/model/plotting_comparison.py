"""Side-by-side gridworld panels: :func:`plot_comparison` (e.g. expert vs learned, thesis Fig. 4.5), every
panel drawn as :func:`~cirl_rl.model.plotting_grid.plot_world` draws one, on one colour scale by default.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from matplotlib import colors as mcolors
from matplotlib.figure import Figure

from .plotting_figure import _colorbar, _finish, _grid_inches, _new_figure
from .plotting_grid import _draw_world
from .plotting_inputs import _as_world, reduce_reward
from .world import World

__all__ = ["plot_comparison"]

_PANEL_KEYS = {"reward", "policy", "title", "trajectory", "reward_reduce", "show_values"}
#: the plot_world options plot_comparison passes on to every panel
_PANEL_OPTIONS = {"arrow_threshold", "arrow_scale", "arrow_colour", "value_fmt", "ticks", "legend",
                  "show_constraints", "show_exits", "show_grid", "vmin", "vmax", "reward_reduce", "show_values"}


def _check_panels(panels: Any, kwargs: Mapping[str, Any]) -> None:
    """The panels are a non-empty list of dicts with known keys, the options known ones."""
    if isinstance(panels, Mapping) or not isinstance(panels, Sequence) or len(panels) == 0:
        raise ValueError("panels: expected a non-empty list of dicts like {'reward': ..., 'policy': ..., 'title': ...}")
    for k, p in enumerate(panels):
        if not isinstance(p, Mapping):
            raise ValueError(f"panels[{k}]: expected a dict with keys from {sorted(_PANEL_KEYS)}, "
                             f"got {type(p).__name__}")
        bad = sorted(set(p) - _PANEL_KEYS)
        if bad:
            raise ValueError(f"panels[{k}]: unknown key {bad[0]!r}; allowed keys are {sorted(_PANEL_KEYS)}")
    bad = sorted(set(kwargs) - _PANEL_OPTIONS)
    if bad:
        raise ValueError(f"plot_comparison: unknown option {bad[0]!r}")


def _shared_scale(world: World, panels: Sequence[Mapping[str, Any]], vmin, vmax,
                  default_reduce) -> tuple[float | None, float | None]:
    """The colour scale of all panels: the range of their (reduced) rewards, unless ``vmin`` / ``vmax`` are given."""
    vals = [reduce_reward(world, p["reward"], p.get("reward_reduce", default_reduce))[0]
            for p in panels if p.get("reward") is not None]
    if vals:
        vmin = min(float(v.min()) for v in vals) if vmin is None else vmin
        vmax = max(float(v.max()) for v in vals) if vmax is None else vmax
    return vmin, vmax


def plot_comparison(world: World, panels: Sequence[Mapping[str, Any]], path: str | Path | None = None, *,
                    ncols: int | None = None, share_scale: bool = True, suptitle: str | None = None,
                    cmap: str | mcolors.Colormap = "YlGnBu", dpi: int = 150, show: bool = False,
                    **kwargs: Any) -> Figure:
    """Side-by-side gridworld panels on one colour scale (e.g. expert vs learned, Fig. 4.5).

    Args:
        world: the world all panels share.
        panels: one dict per panel with any of ``reward``, ``policy``, ``title``, ``trajectory``,
            ``reward_reduce``, ``show_values`` (see :func:`plot_world`).
        path: write the figure there, atomically.
        ncols: panels per row (default: all in one row, at most 4).
        share_scale: one colour scale and one colourbar for all panels (else one per panel).
        suptitle: figure title.
        cmap: colour map of the reward.
        dpi, show: as in :func:`plot_world`.
        **kwargs: further :func:`plot_world` options for every panel (``arrow_threshold``,
            ``ticks``, ``vmin``, ``vmax``, ...).

    Returns:
        The :class:`~matplotlib.figure.Figure`.
    """
    world = _as_world(world)
    _check_panels(panels, kwargs)
    n = len(panels)
    ncols = min(n, 4) if ncols is None else max(1, min(int(ncols), n))
    nrows = math.ceil(n / ncols)

    vmin, vmax = kwargs.pop("vmin", None), kwargs.pop("vmax", None)
    default_reduce = kwargs.pop("reward_reduce", "mean")
    default_values = kwargs.pop("show_values", False)
    if share_scale:
        vmin, vmax = _shared_scale(world, panels, vmin, vmax, default_reduce)

    gw, gh = _grid_inches(world)
    gw, gh = gw * 0.85, gh * 0.85
    has_reward = any(p.get("reward") is not None for p in panels)
    legend = kwargs.get("legend")
    legend_h = 0.5 if (legend or (legend is None and len(world.constraints) > 1)) else 0.0
    pw = gw + 0.7 + (1.1 if (has_reward and not share_scale) else 0.0)
    ph = gh + 1.0 + legend_h
    fig = _new_figure((pw * ncols + (1.2 if (has_reward and share_scale) else 0.0),
                       ph * nrows + (0.5 if suptitle else 0.0)), show)
    fig.set_layout_engine("constrained")
    axes = [fig.add_subplot(nrows, ncols, k + 1) for k in range(n)]
    image, label = None, ""
    for ax, p in zip(axes, panels):
        art = _draw_world(ax, world, reward=p.get("reward"), policy=p.get("policy"), title=p.get("title"),
                          cmap=cmap, vmin=vmin, vmax=vmax, reward_reduce=p.get("reward_reduce", default_reduce),
                          show_values=p.get("show_values", default_values), trajectory=p.get("trajectory"),
                          **kwargs)
        if art["image"] is not None:
            if share_scale:
                image = art["image"]
                label = art["label"] if label in ("", art["label"]) else "reward"
            else:
                _colorbar(fig, ax, art["image"], art["label"])
    if share_scale and image is not None:
        cb = fig.colorbar(image, ax=axes, fraction=0.03 if ncols > 1 else 0.046, pad=0.02,
                          shrink=min(1.0, 0.9 / nrows + 0.1) * (0.85 if gh >= gw else 1.0), aspect=25)
        cb.set_label(label, fontsize=9)
        cb.ax.tick_params(labelsize=8)
    if suptitle:
        fig.suptitle(suptitle, fontsize=12)
    return _finish(fig, path, dpi, show)
