"""Figures: gridworlds with reward, policy, constraints and exits; training curves; comparisons.

Every function draws into a :class:`matplotlib.figure.Figure` made without ``pyplot`` (so
nothing depends on the interactive backend, nothing leaks in pyplot's figure registry, and
headless runs need no ``MPLBACKEND=Agg``), returns that figure, and, given ``path=``, writes it
atomically (a temporary file beside ``path``, then ``os.replace``: a reader never sees a
half-written PNG). Nothing calls ``plt.show`` unless ``show=True`` is passed.

Gridworlds are drawn in the **world frame, in metres** (``World.cell_to_metres``; x to the
right, y up), so the robot layer can overlay measured paths on the same axes with
``ax.plot(x, y)`` or :func:`plot_trajectory`. Cell ``(i, j)`` is the square of side
``gridsize`` centred on ``cell_to_metres(i, j)``; state ``s = i * ny + j``.

What a gridworld figure shows (thesis Figs. 3.5, 4.1-4.6):

* cell colour: the reward. A state reward ``[S]`` is drawn as is. A state-action reward
  ``[S, A]`` is reduced per state by ``reward_reduce``: ``"mean"`` over actions (the default;
  equal to the state reward when the reward is state-only), ``"max"`` or ``"min"`` over
  actions, or one action (its index or name, e.g. ``"UP"``: "the reward value for the specified
  action" of Figs. 4.3-4.4). The colourbar label says which.
* arrows: a policy ``[S, A]``. One arrow per action, from the cell centre along the action's
  move, its length proportional to the action's probability (probability 1 reaches
  ``arrow_scale`` cell sides); actions with probability ``<= arrow_threshold`` and exit
  states (absorbing, their policy is meaningless) are skipped. A move ``(0, 0)`` (stay) is a
  ring whose size grows with its probability instead of an arrow. A deterministic policy may be
  given as ``[S]`` integer actions.
* constrained cells: hatched, red ``//`` for the first constraint; with several constraints
  each id gets its own colour and hatch and a legend names them. A cell in two constraints
  carries both hatches (one patch per (cell, constraint) pair).
* exits: a green border and a green ``E``.

Artists carry ``gid`` labels so that tests and callers can find them: ``"reward"`` (the
image), ``"policy"`` (the quiver), ``"policy-stay"``, ``"constraint:<id>"`` (one rectangle per
constrained cell), ``"exit"`` (one rectangle per exit), ``"exit-label"``, ``"trajectory"``,
``"trajectory-start"``, ``"trajectory-end"``, ``"grid"``.

Examples:
    >>> from cirl_rl.model.world import load_world
    >>> from cirl_rl.model.cmdp import TabularCMDP
    >>> import numpy as np
    >>> world = load_world("envs/gridworld_6x6.json")
    >>> cmdp = TabularCMDP.from_world(world)
    >>> pi = np.full((world.n_states, world.n_actions), 1 / world.n_actions)
    >>> fig = plot_world(world, reward=cmdp.r, policy=pi, title="6x6 gridworld")
    >>> fig = plot_curves({"loss": np.random.rand(3, 50)}, log=["loss"])
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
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
from matplotlib.ticker import FuncFormatter

from ..core.io import atomic_write
from .world import World, load_world

__all__ = [
    "plot_comparison",
    "plot_curves",
    "plot_trajectory",
    "plot_world",
    "reduce_reward",
    "save_figure",
]

# one (colour, hatch) per constraint id, in constraint order; the first is the thesis's red //
CONSTRAINT_STYLES: tuple[tuple[str, str], ...] = (
    ("#d62728", "//"), ("#9467bd", "\\\\"), ("#ff7f0e", "xx"), ("#8c564b", "--"),
    ("#e377c2", "||"), ("#17becf", ".."),
)
EXIT_COLOUR = "#1a9850"
_ARROW_GAP = 0.05  # cell sides between the cell centre and the tail of a policy arrow
_SAVE_FORMATS = {"png", "pdf", "svg"}
_PANEL_KEYS = {"reward", "policy", "title", "trajectory", "reward_reduce", "show_values"}


# ============================================================================ input checks
def _as_world(world: Any) -> World:
    if isinstance(world, World):
        return world
    if isinstance(world, (str, Path)):
        return load_world(world)
    w = getattr(world, "world", None)  # a TabularCMDP built from a world
    if isinstance(w, World):
        return w
    raise ValueError(f"world: expected a cirl_rl.model.world.World (or a world file path, or a TabularCMDP built "
                     f"with from_world), got {type(world).__name__}")


def _to_numpy(x: Any, name: str) -> np.ndarray:
    """numpy / torch / nested lists -> a numpy array; a ValueError naming ``name`` otherwise."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # torch.Tensor, without importing torch
        x = x.detach().cpu().numpy()
    elif isinstance(x, (list, tuple)):
        x = [_to_numpy(v, name) if hasattr(v, "detach") else v for v in x]
    try:
        arr = np.asarray(x)
    except Exception as e:  # ragged lists and the like
        raise ValueError(f"{name}: cannot be read as an array ({e})") from None
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise ValueError(f"{name}: expected a numeric array (numpy or torch), got dtype {arr.dtype}")
    return arr


def _check_reward(world: World, reward: Any) -> np.ndarray:
    S, A = world.n_states, world.n_actions
    r = _to_numpy(reward, "reward").astype(np.float64)
    if r.shape not in ((S,), (S, A)):
        raise ValueError(f"reward: expected shape [{S}] (state reward) or [{S}, {A}] (state-action reward) "
                         f"for this {world.shape[0]}x{world.shape[1]} world, got {list(r.shape)}")
    if not np.all(np.isfinite(r)):
        raise ValueError("reward: contains NaN or inf; plot a finite reward")
    return r


def _check_policy(world: World, policy: Any) -> np.ndarray:
    S, A = world.n_states, world.n_actions
    p = _to_numpy(policy, "policy")
    if p.shape == (S,) and np.issubdtype(p.dtype, np.integer):  # deterministic: one action per state
        if p.min() < 0 or p.max() >= A:
            raise ValueError(f"policy: a deterministic policy [{S}] must hold action indices in [0, {A}), "
                             f"got values in [{p.min()}, {p.max()}]")
        out = np.zeros((S, A))
        out[np.arange(S), p] = 1.0
        return out
    p = p.astype(np.float64)
    if p.shape != (S, A):
        raise ValueError(f"policy: expected shape [{S}, {A}] (action probabilities per state) or [{S}] integer "
                         f"actions for this {world.shape[0]}x{world.shape[1]} world, got {list(p.shape)}")
    if not np.all(np.isfinite(p)) or (p < -1e-9).any():
        raise ValueError("policy: probabilities must be finite and >= 0")
    return p


def reduce_reward(world: World, reward: Any, reduce: str | int = "mean") -> tuple[np.ndarray, str]:
    """``[S]`` or ``[S, A]`` reward -> the ``[S]`` values the cells are coloured by, and a label.

    Args:
        world: the world (for ``S``, ``A`` and the action names).
        reward: ``[S]`` or ``[S, A]``, numpy or torch.
        reduce: for ``[S, A]``: ``"mean"``, ``"max"``, ``"min"`` over actions, or one action given
            by its index or its name (``world.action_names``).

    Returns:
        ``(values [S], colourbar label)``.
    """
    world = _as_world(world)
    r = _check_reward(world, reward)
    if r.ndim == 1:
        return r, "reward $r(s)$"
    if np.allclose(r, r[:, :1], rtol=0.0, atol=1e-12):  # state-only: every reduction is the same
        return r[:, 0].copy(), "reward $r(s)$"
    if isinstance(reduce, str) and reduce in ("mean", "max", "min"):
        fn = {"mean": np.mean, "max": np.max, "min": np.min}[reduce]
        return fn(r, axis=1), f"{reduce}$_a$ $r(s, a)$"
    a = reduce
    if isinstance(a, str):
        if a not in world.action_names:
            raise ValueError(f"reward_reduce: expected 'mean', 'max', 'min', an action index or one of the action "
                             f"names {list(world.action_names)}, got {a!r}")
        a = world.action_names.index(a)
    if isinstance(a, (bool, np.bool_)) or not isinstance(a, (int, np.integer)) or not 0 <= a < world.n_actions:
        raise ValueError(f"reward_reduce: expected 'mean', 'max', 'min', an action index in [0, {world.n_actions}) "
                         f"or an action name, got {reduce!r}")
    return r[:, int(a)], f"$r(s, \\mathrm{{{world.action_names[int(a)]}}})$"


def _trajectory_xy(world: World, trajectory: Any) -> np.ndarray:
    """A trajectory as ``[T, 2]`` metres: given as ``[T, 2]`` metres or ``[T]`` state indices."""
    t = _to_numpy(trajectory, "trajectory")
    if t.ndim == 1:
        if t.size and (not np.all(np.isfinite(t)) or np.any(t != np.round(t))):
            raise ValueError("trajectory: a 1-D trajectory is a sequence of state indices and must hold integers")
        s = t.astype(np.int64)
        if s.size and (s.min() < 0 or s.max() >= world.n_states):
            raise ValueError(f"trajectory: state indices must lie in [0, {world.n_states}), "
                             f"got values in [{s.min()}, {s.max()}]")
        return world.state_positions()[s] if s.size else np.zeros((0, 2))
    if t.ndim == 2 and t.shape[1] == 2:
        return t.astype(np.float64)
    raise ValueError(f"trajectory: expected [T, 2] positions (x, y) in metres or [T] state indices, "
                     f"got shape {list(t.shape)}")


# ============================================================================ figures
def _new_figure(figsize: tuple[float, float], show: bool) -> Figure:
    if show:  # only then touch pyplot, so that plt.show() knows the figure
        import matplotlib.pyplot as plt
        return plt.figure(figsize=figsize)
    return Figure(figsize=figsize)


def _grid_inches(world: World) -> tuple[float, float]:
    """Size (inches) of the drawn grid: cells of 0.3-0.9 in, the long side near 7 in."""
    nx, ny = world.shape
    cell = min(0.9, max(0.3, 7.0 / max(nx, ny)))
    return nx * cell, ny * cell


def save_figure(fig: Figure, path: str | Path, dpi: int = 150) -> Path:
    """Write ``fig`` to ``path`` atomically: parent folders created, rendered into a temporary file
    beside ``path`` and moved over it with ``os.replace`` (readers see the old file or the complete
    new one; if rendering fails, ``path`` is untouched and the temporary file removed). The format
    comes from the suffix (``.png``, ``.pdf``, ``.svg``; none: PNG). The file gets the usual
    permissions (``0o666`` less the umask), not ``mkstemp``'s ``0o600``.
    """
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".") or "png"
    if fmt not in _SAVE_FORMATS:
        raise ValueError(f"path: cannot save a figure as '.{fmt}' ({path}); use one of "
                         f"{sorted('.' + f for f in _SAVE_FORMATS)}")
    return atomic_write(path, lambda f: fig.savefig(f, format=fmt, dpi=dpi, bbox_inches="tight"))


def _finish(fig: Figure, path, dpi: int, show: bool) -> Figure:
    if path is not None:
        save_figure(fig, path, dpi=dpi)
    if show:
        import matplotlib.pyplot as plt
        plt.show()
    return fig


def _cell_points(ax: Axes, world: World) -> float:
    """Approximate side of one cell on the page, in points (sizes fonts and line widths)."""
    fig = ax.figure
    pos = ax.get_position()
    w_in = pos.width * fig.get_figwidth()
    h_in = pos.height * fig.get_figheight()
    x0, x1, y0, y1 = world.bounds
    scale = min(w_in / (x1 - x0), h_in / (y1 - y0))  # inches per metre with an equal aspect
    return 72.0 * scale * world.gridsize


def _colorbar(fig: Figure, ax: Axes, image, label: str):
    """A colourbar exactly as tall as the (equal-aspect) grid, to its right."""
    from mpl_toolkits.axes_grid1 import make_axes_locatable

    cax = make_axes_locatable(ax).append_axes("right", size=0.18, pad=0.12)
    cb = fig.colorbar(image, cax=cax)
    cb.set_label(label, fontsize=9)
    cb.ax.tick_params(labelsize=8)
    return cb


def _text_colour(rgba) -> str:
    r, g, b = rgba[:3]
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def _draw_world(ax: Axes, world: World, *, reward=None, policy=None, title=None, cmap="YlGnBu",
                vmin=None, vmax=None, reward_reduce="mean", show_values=False, value_fmt="{:.2f}",
                trajectory=None, arrow_threshold=1e-2, arrow_scale=0.42, arrow_colour="black",
                show_constraints=True, show_exits=True, show_grid=True, ticks="metres",
                legend=None) -> dict[str, Any]:
    """Draw one gridworld panel into ``ax``; returns ``{"image": AxesImage | None, "label": str}``."""
    nx, ny = world.shape
    g = world.gridsize
    x0, x1, y0, y1 = world.bounds
    cell_pt = _cell_points(ax, world)
    out: dict[str, Any] = {"image": None, "label": ""}

    # ---- reward: one colour per cell, image rows along y (origin lower) so cells sit on their centres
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

    # ---- grid lines at the cell edges
    if show_grid:
        xs = x0 + g * np.arange(nx + 1)
        ys = y0 + g * np.arange(ny + 1)
        segs = [[(x, y0), (x, y1)] for x in xs] + [[(x0, y), (x1, y)] for y in ys]
        lc = LineCollection(segs, colors="0.55", linewidths=0.4, alpha=0.6, zorder=1)
        lc.set_gid("grid")
        ax.add_collection(lc)

    # ---- constrained cells: one hatched rectangle per (cell, constraint)
    handles = []
    if show_constraints:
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

    # ---- exits: green border + 'E'
    if show_exits:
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

    # ---- policy arrows: one per action with probability above the threshold, exits skipped
    if policy is not None:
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

    if trajectory is not None:
        plot_trajectory(ax, world, trajectory)

    # ---- axes: metres, equal aspect, ticks on cell centres when the grid is small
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


# ============================================================================ comparisons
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
    if isinstance(panels, Mapping) or not isinstance(panels, Sequence) or len(panels) == 0:
        raise ValueError("panels: expected a non-empty list of dicts like {'reward': ..., 'policy': ..., 'title': ...}")
    for k, p in enumerate(panels):
        if not isinstance(p, Mapping):
            raise ValueError(f"panels[{k}]: expected a dict with keys from {sorted(_PANEL_KEYS)}, "
                             f"got {type(p).__name__}")
        bad = sorted(set(p) - _PANEL_KEYS)
        if bad:
            raise ValueError(f"panels[{k}]: unknown key {bad[0]!r}; allowed keys are {sorted(_PANEL_KEYS)}")
    bad = sorted(set(kwargs) - {"arrow_threshold", "arrow_scale", "arrow_colour", "value_fmt", "ticks", "legend",
                                "show_constraints", "show_exits", "show_grid", "vmin", "vmax", "reward_reduce",
                                "show_values"})
    if bad:
        raise ValueError(f"plot_comparison: unknown option {bad[0]!r}")
    n = len(panels)
    ncols = min(n, 4) if ncols is None else max(1, min(int(ncols), n))
    nrows = math.ceil(n / ncols)

    vmin, vmax = kwargs.pop("vmin", None), kwargs.pop("vmax", None)
    default_reduce = kwargs.pop("reward_reduce", "mean")
    default_values = kwargs.pop("show_values", False)
    if share_scale:
        vals = [reduce_reward(world, p["reward"], p.get("reward_reduce", default_reduce))[0]
                for p in panels if p.get("reward") is not None]
        if vals:
            vmin = min(float(v.min()) for v in vals) if vmin is None else vmin
            vmax = max(float(v.max()) for v in vals) if vmax is None else vmax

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


# ============================================================================ training curves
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

    n = len(keys)
    ncols = min(3, n) if ncols is None else max(1, min(int(ncols), n))
    nrows = math.ceil(n / ncols)
    fig = _new_figure((4.2 * ncols, 3.0 * nrows + (0.4 if title else 0.0)), show)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[n:]:
        ax.remove()
    for ax, k in zip(axes, keys):
        a, x = data[k], xs[k]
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
            if k in logs:  # keep the band on a log axis: clip its lower edge to a positive floor
                pos = a[np.isfinite(a) & (a > 0)]
                floor = pos.min() * 0.5 if pos.size else 1e-12
                lo = np.maximum(lo, floor)
            ax.fill_between(x[ok], lo[ok], hi[ok], color=colour, alpha=0.25, linewidth=0, gid="band")
        if k in reference:
            ax.axhline(reference[k], color="0.3", linestyle="--", linewidth=1.0, label="reference")
        if k in logs:
            ax.set_yscale("log")
        ax.set_title(k, fontsize=10)
        ax.set_xlabel(xlabel, fontsize=9)
        ax.xaxis.set_major_formatter(FuncFormatter(_short_number))  # 200k, not 200000 (labels overlap)
        ax.tick_params(labelsize=8)
        ax.grid(True, alpha=0.3, linewidth=0.5)
        if label or k in reference:
            ax.legend(fontsize=7, frameon=False)
    if title:
        fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    return _finish(fig, path, dpi, show)
