"""The figure plumbing of the plotting functions: a figure made without ``pyplot`` (unless ``show=True``),
its size from the grid, :func:`save_figure` (atomic: a temporary file beside ``path``, then ``os.replace``),
the colourbar beside a grid and the cell size and text colour the drawings scale by.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ..core.io import atomic_write
from .world import World

__all__ = ["save_figure"]

_SAVE_FORMATS = {"png", "pdf", "svg"}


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
