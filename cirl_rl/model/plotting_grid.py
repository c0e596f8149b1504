"""Gridworld figures: :func:`plot_world` (reward-coloured cells, policy arrows, hatched constraints, exits,
in the world frame in metres) and :func:`plot_trajectory` (a path over them), and the layers one panel is
drawn from (thesis Figs. 3.5, 4.1-4.6; the module docstring of :mod:`cirl_rl.model.plotting` says what
each layer shows and the ``gid`` each artist carries).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colors as mcolors
from matplotlib import patheffects
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from .plotting_figure import _cell_points, _colorbar, _finish, _grid_inches, _new_figure, _text_colour
from .plotting_inputs import _as_world, _check_policy, _trajectory_xy, reduce_reward
from .world import World

__all__ = ["CONSTRAINT_STYLES", "EXIT_COLOUR", "plot_trajectory", "plot_world"]

# one (colour, hatch) per constraint id, in constraint order; the first is the thesis's red //
CONSTRAINT_STYLES: tuple[tuple[str, str], ...] = (
    ("#d62728", "//"), ("#9467bd", "\\\\"), ("#ff7f0e", "xx"), ("#8c564b", "--"),
    ("#e377c2", "||"), ("#17becf", ".."),
)
EXIT_COLOUR = "#1a9850"
_ARROW_GAP = 0.05  # cell sides between the cell centre and the tail of a policy arrow


def _draw_reward(ax: Axes, world: World, reward, *, cmap, vmin, vmax, reward_reduce, show_values, value_fmt,
                 cell_pt: float, out: dict[str, Any]) -> None:
    """The reward: one colour per cell, image rows along y (origin lower) so cells sit on their centres, the
    values written in the cells with ``show_values``; no reward: a white background. Fills ``out``."""
    nx, ny = world.shape
    g = world.gridsize
    x0, x1, y0, y1 = world.bounds
    if reward is not None:
        vals, label = reduce_reward(world, reward, reward_reduce)
        img = vals.reshape(nx, ny).T  # [ny, nx]
        im = ax.imshow(img, origin="lower", extent=(x0, x1, y0, y1), cmap=cmap, vmin=vmin, vmax=vmax,
                       interpolation="nearest", aspect="equal", zorder=0)
        im.set_gid("reward")
        out.update(image=im, label=label, values=vals)
        if show_values:
            fs = float(np.clip(0.18 * cell_pt, 3.0, 8.5))
            exit_m = world.exit_mask()
            for s, (x, y) in enumerate(world.state_positions()):
                c = _text_colour(im.cmap(im.norm(vals[s])))
                # below the centre so that arrows and the exit 'E' stay readable
                bg = im.cmap(im.norm(vals[s]))
                # in the top-left corner, which the arrows (along the moves through the centre) and the
                # exit 'E' leave free; a box in the cell's own colour keeps the number legible over hatching
                ax.text(x - 0.42 * g, y + 0.40 * g, value_fmt.format(vals[s]), ha="left", va="top", fontsize=fs,
                        color=c, zorder=6, gid="value",
                        bbox=None if exit_m[s] else dict(boxstyle="round,pad=0.12", facecolor=bg, edgecolor="none",
                                                         alpha=0.85))
    else:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="white", edgecolor="none", zorder=0))


def _draw_grid_lines(ax: Axes, world: World) -> None:
    """Grid lines at the cell edges."""
    nx, ny = world.shape
    g = world.gridsize
    x0, x1, y0, y1 = world.bounds
    xs = x0 + g * np.arange(nx + 1)
    ys = y0 + g * np.arange(ny + 1)
    segs = [[(x, y0), (x, y1)] for x in xs] + [[(x0, y), (x1, y)] for y in ys]
    lc = LineCollection(segs, colors="0.55", linewidths=0.4, alpha=0.6, zorder=1)
    lc.set_gid("grid")
    ax.add_collection(lc)


def _draw_constraints(ax: Axes, world: World, cell_pt: float) -> list[Patch]:
    """Constrained cells: one hatched rectangle per (cell, constraint); returns the legend handles."""
    g = world.gridsize
    handles = []
    for k, (cid, cells) in enumerate(world.constraints.items()):
        colour, hatch = CONSTRAINT_STYLES[k % len(CONSTRAINT_STYLES)]
        for (i, j) in cells:
            cx, cy = world.cell_to_metres(i, j)
            p = Rectangle((cx - g / 2, cy - g / 2), g, g, facecolor="none", edgecolor=colour, hatch=hatch,
                          linewidth=0.8, zorder=2)
            p.set_gid(f"constraint:{cid}")
            if hasattr(p, "set_hatch_linewidth"):
                p.set_hatch_linewidth(1.0 if cell_pt > 30 else 0.7)
            ax.add_patch(p)
        handles.append(Patch(facecolor="none", edgecolor=colour, hatch=hatch,
                             label=f"constraint '{cid}' (b = {world.b[cid]:g})"))
    return handles


def _draw_exits(ax: Axes, world: World, cell_pt: float, out: dict[str, Any], handles: list[Patch]) -> None:
    """Exits: a green border and an ``E``, white on dark cells; adds the exit to a non-empty legend."""
    g = world.gridsize
    lw = float(np.clip(0.07 * cell_pt, 1.6, 3.0))
    inset = 0.5 * lw / 72.0 / (cell_pt / 72.0) * g  # keep the border inside the cell (not clipped)
    for (i, j) in world.exits:
        cx, cy = world.cell_to_metres(i, j)
        p = Rectangle((cx - g / 2 + inset, cy - g / 2 + inset), g - 2 * inset, g - 2 * inset,
                      facecolor="none", edgecolor=EXIT_COLOUR, linewidth=lw, zorder=4)
        p.set_gid("exit")
        ax.add_patch(p)
        fs = float(np.clip(0.4 * cell_pt, 5.0, 18.0))
        on_dark = out["image"] is not None and _text_colour(
            out["image"].cmap(out["image"].norm(out["values"][world.state_index(i, j)]))) == "white"
        # white on dark cells; green with a white halo elsewhere (legible on any colour)
        halo = [] if on_dark else [patheffects.withStroke(linewidth=max(1.2, fs / 9), foreground="white")]
        ax.text(cx, cy, "E", ha="center", va="center", color="white" if on_dark else EXIT_COLOUR,
                fontweight="bold", fontsize=fs, zorder=5, gid="exit-label", path_effects=halo)
    if handles:
        handles.append(Patch(facecolor="none", edgecolor=EXIT_COLOUR, linewidth=1.5, label="exit"))


def _draw_policy(ax: Axes, world: World, policy, *, arrow_threshold, arrow_scale, arrow_colour,
                 cell_pt: float) -> None:
    """Policy arrows: one per action with probability above the threshold, exits skipped; a ring for a stay."""
    g = world.gridsize
    pi = _check_policy(world, policy)
    pos = world.state_positions()
    moves = world.actions.astype(np.float64)
    norms = np.linalg.norm(moves, axis=1)
    keep = ~world.exit_mask()[:, None] & (pi > arrow_threshold)  # [S, A]
    arrow = keep & (norms[None, :] > 0)
    s_idx, a_idx = np.nonzero(arrow)
    unit = moves[a_idx] / norms[a_idx, None]
    length = pi[s_idx, a_idx] * arrow_scale * g
    start = pos[s_idx] + unit * (_ARROW_GAP * g)  # a small gap keeps the arrows of one cell apart
    q = ax.quiver(start[:, 0], start[:, 1], unit[:, 0] * length, unit[:, 1] * length,
                  angles="xy", scale_units="xy", scale=1.0, units="xy",
                  width=g * max(0.032, 1.1 / cell_pt),  # at least ~1 pt wide on small cells
                  headwidth=3.2, headlength=2.8, headaxislength=2.5, minshaft=0.6, minlength=0.0,
                  color=arrow_colour, edgecolor="white", linewidth=0.3 if cell_pt > 40 else 0.0,
                  zorder=7, pivot="tail")
    q.set_gid("policy")
    q.n_arrows = len(s_idx)
    stay = keep & (norms[None, :] == 0)
    if stay.any():
        ss, aa = np.nonzero(stay)
        # a ring whose diameter grows with the probability of staying, so arrows stay visible
        ax.scatter(pos[ss, 0], pos[ss, 1], s=(pi[ss, aa] * arrow_scale * cell_pt) ** 2, facecolors="none",
                   edgecolors=arrow_colour, linewidths=1.0 if cell_pt > 30 else 0.6, zorder=7,
                   gid="policy-stay")


def _set_axes(ax: Axes, world: World, *, ticks, title, legend, handles: list[Patch]) -> None:
    """The axes: metres, equal aspect, ticks on cell centres when the grid is small; title and legend."""
    nx, ny = world.shape
    x0, x1, y0, y1 = world.bounds
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    if ticks == "cells":
        ax.set_xticks([world.cell_to_metres(i, 0)[0] for i in range(nx)], [str(i) for i in range(nx)])
        ax.set_yticks([world.cell_to_metres(0, j)[1] for j in range(ny)], [str(j) for j in range(ny)])
        ax.set_xlabel("cell $i$")
        ax.set_ylabel("cell $j$")
    elif ticks == "metres":
        if max(nx, ny) <= 12:
            ax.set_xticks([world.cell_to_metres(i, 0)[0] for i in range(nx)])
            ax.set_yticks([world.cell_to_metres(0, j)[1] for j in range(ny)])
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    elif ticks == "none":
        ax.set_xticks([])
        ax.set_yticks([])
    else:
        raise ValueError(f"ticks: expected 'metres', 'cells' or 'none', got {ticks!r}")
    ax.tick_params(labelsize=8, length=2)
    if title:
        ax.set_title(title, fontsize=11)
    if legend is None:
        legend = len(world.constraints) > 1
    if legend and handles:
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.08 if ticks == "none" else -0.1),
                  ncol=min(3, len(handles)), fontsize=8, frameon=False, handleheight=1.5)


def _draw_world(ax: Axes, world: World, *, reward=None, policy=None, title=None, cmap="YlGnBu",
                vmin=None, vmax=None, reward_reduce="mean", show_values=False, value_fmt="{:.2f}",
                trajectory=None, arrow_threshold=1e-2, arrow_scale=0.42, arrow_colour="black",
                show_constraints=True, show_exits=True, show_grid=True, ticks="metres",
                legend=None) -> dict[str, Any]:
    """Draw one gridworld panel into ``ax``; returns ``{"image": AxesImage | None, "label": str}``."""
    cell_pt = _cell_points(ax, world)
    out: dict[str, Any] = {"image": None, "label": ""}
    _draw_reward(ax, world, reward, cmap=cmap, vmin=vmin, vmax=vmax, reward_reduce=reward_reduce,
                 show_values=show_values, value_fmt=value_fmt, cell_pt=cell_pt, out=out)
    if show_grid:
        _draw_grid_lines(ax, world)
    handles = _draw_constraints(ax, world, cell_pt) if show_constraints else []
    if show_exits:
        _draw_exits(ax, world, cell_pt, out, handles)
    if policy is not None:
        _draw_policy(ax, world, policy, arrow_threshold=arrow_threshold, arrow_scale=arrow_scale,
                     arrow_colour=arrow_colour, cell_pt=cell_pt)
    if trajectory is not None:
        plot_trajectory(ax, world, trajectory)
    _set_axes(ax, world, ticks=ticks, title=title, legend=legend, handles=handles)
    return out


def plot_world(world: World, reward=None, policy=None, ax: Axes | None = None, title: str | None = None,
               path: str | Path | None = None, cmap: str | mcolors.Colormap = "YlGnBu",
               show_values: bool = False, trajectory=None, *, reward_reduce: str | int = "mean",
               vmin: float | None = None, vmax: float | None = None, colorbar: bool = True,
               arrow_threshold: float = 1e-2, arrow_scale: float = 0.42, arrow_colour: str = "black",
               value_fmt: str = "{:.2f}", ticks: str = "metres", legend: bool | None = None,
               show_constraints: bool = True, show_exits: bool = True, show_grid: bool = True,
               dpi: int = 150, show: bool = False) -> Figure:
    """Draw a gridworld: reward-coloured cells, policy arrows, hatched constraints, exits.

    The axes are the world frame in metres (``World.cell_to_metres``), so measured robot paths
    overlay directly (``trajectory=`` or :func:`plot_trajectory`).

    Args:
        world: the :class:`~cirl_rl.model.world.World` (or a world file path, or a ``TabularCMDP`` built
            with ``from_world``).
        reward: ``[S]`` state reward or ``[S, A]`` state-action reward (numpy or torch). ``[S, A]``
            is reduced per state by ``reward_reduce`` (default: mean over actions). None: white cells.
        policy: ``[S, A]`` action probabilities (or ``[S]`` integer actions). One arrow per action
            with probability ``> arrow_threshold``, length ``prob * arrow_scale`` cell sides, along
            the action's move; exits are skipped.
        ax: draw into these axes (the figure is ``ax.figure``); None: a new figure sized from the
            grid's aspect ratio.
        title: axes title.
        path: write the figure there (``.png``, ``.pdf`` or ``.svg``), atomically; parents created.
        cmap: colour map of the reward.
        show_values: write the reward value in every cell (``value_fmt``).
        trajectory: ``[T, 2]`` positions in metres or ``[T]`` state indices, drawn as a line from a
            round start marker to a square end marker.
        reward_reduce: ``"mean"`` | ``"max"`` | ``"min"`` over actions, or an action index or name.
        vmin, vmax: colour scale limits (default: the reward's range).
        colorbar: add a colourbar for the reward.
        arrow_threshold, arrow_scale, arrow_colour: policy arrows (see above).
        ticks: ``"metres"`` (default; ticks on cell centres when the grid has at most 12 cells a
            side), ``"cells"`` (cell indices i, j) or ``"none"``.
        legend: legend of the constraints and exits; None: only when there are several constraints.
        show_constraints, show_exits, show_grid: draw those layers.
        dpi: resolution of the saved file.
        show: call ``plt.show()`` at the end (the figure is then made with pyplot).

    Returns:
        The :class:`~matplotlib.figure.Figure`.

    Raises:
        ValueError: a reward, policy or trajectory of the wrong shape (the message names the
            argument and the expected shape).
    """
    world = _as_world(world)
    if ax is None:
        gw, gh = _grid_inches(world)
        extra_w = 1.3 if (reward is not None and colorbar) else 0.6
        with_legend = legend or (legend is None and len(world.constraints) > 1)
        extra_h = 0.9 + (0.4 if title else 0.0) + (0.5 if with_legend else 0.0)
        fig = _new_figure((gw + extra_w, gh + extra_h), show)
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    art = _draw_world(ax, world, reward=reward, policy=policy, title=title, cmap=cmap, vmin=vmin, vmax=vmax,
                      reward_reduce=reward_reduce, show_values=show_values, value_fmt=value_fmt,
                      trajectory=trajectory, arrow_threshold=arrow_threshold, arrow_scale=arrow_scale,
                      arrow_colour=arrow_colour, show_constraints=show_constraints, show_exits=show_exits,
                      show_grid=show_grid, ticks=ticks, legend=legend)
    if art["image"] is not None and colorbar:
        _colorbar(fig, ax, art["image"], art["label"])
    return _finish(fig, path, dpi, show)


def plot_trajectory(ax: Axes, world: World, trajectory, colour: str = "#e6550d", label: str | None = None,
                    linewidth: float = 2.0) -> Line2D:
    """Overlay a trajectory on gridworld axes drawn by :func:`plot_world`.

    Args:
        ax: axes in the world frame (metres).
        world: the world (to place state indices on cell centres).
        trajectory: ``[T, 2]`` positions (x, y) in metres, or ``[T]`` state indices.
        colour, label, linewidth: line style; the start is a round marker, the end a square one.

    Returns:
        The line.
    """
    world = _as_world(world)
    xy = _trajectory_xy(world, trajectory)
    (line,) = ax.plot(xy[:, 0], xy[:, 1], color=colour, linewidth=linewidth, alpha=0.9, zorder=8,
                      solid_capstyle="round", solid_joinstyle="round", label=label, gid="trajectory")
    if len(xy):
        ax.plot(xy[0, 0], xy[0, 1], marker="o", markersize=8, markerfacecolor="white", markeredgecolor=colour,
                markeredgewidth=2, linestyle="none", zorder=9, gid="trajectory-start")
        ax.plot(xy[-1, 0], xy[-1, 1], marker="s", markersize=7, markerfacecolor=colour, markeredgecolor="white",
                markeredgewidth=1, linestyle="none", zorder=9, gid="trajectory-end")
    return line
