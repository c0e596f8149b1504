"""Projector display: the world with the policy (or reward) overlay, as an RGB image.

The image is drawn with the library's :func:`cirl_rl.model.plotting.plot_world` (world frame, metres)
into an off-screen Agg canvas and returned as a ``[H, W, 3]`` uint8 array. The rclpy node
publishes it as ``sensor_msgs/Image`` (``rgb8``) with :func:`image_message_fields`, or shows it
full-screen on the projector with :func:`show_fullscreen`; :class:`ProjectorDisplay` redraws
only when the policy or the reward changed.

If ``cirl_rl.model.plotting`` is not importable (an older cirl-rl), a minimal drawing with the same
signature is used so that the robot still shows something.
"""

from __future__ import annotations

import hashlib
import inspect
from typing import Any

import numpy as np

from cirl_rl.model.world import World

__all__ = [
    "ProjectorDisplay",
    "image_message_fields",
    "plot_rollout",
    "plot_world",
    "policy_digest",
    "render_world_image",
    "show_fullscreen",
]


def _fallback_plot_world(world: World, reward=None, policy=None, ax=None, title=None, path=None,
                         trajectory=None, **_: Any):
    """Minimal stand-in for ``cirl_rl.model.plotting.plot_world`` (cells, walls, exits, arrows, path)."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    if ax is None:
        fig = Figure(figsize=(4, 7))
        ax = fig.add_subplot(111)
    fig = ax.figure
    g = world.gridsize
    x0, x1, y0, y1 = world.bounds
    if reward is not None:
        r = np.asarray(reward.detach().cpu() if hasattr(reward, "detach") else reward, dtype=float)
        r = r.mean(-1) if r.ndim == 2 else r
        ax.imshow(r.reshape(world.shape).T, origin="lower", extent=(x0, x1, y0, y1), cmap="YlGnBu")
    cm = world.constraint_masks().any(-1)
    for s in np.flatnonzero(cm):
        cx, cy = world.state_to_metres(int(s))
        ax.add_patch(Rectangle((cx - g / 2, cy - g / 2), g, g, fill=False, hatch="//", edgecolor="#d62728"))
    for c in world.exits:
        cx, cy = world.cell_to_metres(*c)
        ax.add_patch(Rectangle((cx - g / 2, cy - g / 2), g, g, fill=False, edgecolor="#1a9850", lw=2))
    if policy is not None:
        p = np.asarray(policy.detach().cpu() if hasattr(policy, "detach") else policy, dtype=float)
        pos = world.state_positions()
        keep = ~world.exit_mask()
        for a, (dx, dy) in enumerate(world.actions):
            u = p[:, a] * dx * g * 0.42
            v = p[:, a] * dy * g * 0.42
            m = keep & (p[:, a] > 1e-2)
            ax.quiver(pos[m, 0], pos[m, 1], u[m], v[m], angles="xy", scale_units="xy", scale=1, width=0.004)
    if trajectory is not None:
        t = np.asarray(trajectory, dtype=float)
        if t.ndim == 1:
            t = world.state_positions()[t.astype(int)]
        ax.plot(t[:, 0], t[:, 1], color="#e6550d", lw=2)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    if title:
        ax.set_title(title)
    if path is not None:
        fig.savefig(path)
    return fig


try:  # the library's plot function (cirl_rl/plotting.py)
    from cirl_rl.model.plotting import plot_world  # type: ignore
except ImportError:  # pragma: no cover - depends on the cirl-rl version installed
    plot_world = _fallback_plot_world


def _supported_kwargs(fn, kwargs: dict) -> dict:
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return {}
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return kwargs
    return {k: v for k, v in kwargs.items() if k in params}


def policy_digest(x) -> str | None:
    """A short hash of an array (numpy / torch), None for None: what "the policy changed" means."""
    if x is None:
        return None
    a = np.ascontiguousarray(np.asarray(x.detach().cpu() if hasattr(x, "detach") else x, dtype=np.float64))
    return hashlib.sha1(a.tobytes() + str(a.shape).encode()).hexdigest()[:16]


def render_world_image(world: World, policy=None, reward=None, trajectory=None, title: str | None = None,
                       height_px: int = 720, projector: bool = True) -> np.ndarray:
    """Draw the world with the overlays and return the picture as ``[H, W, 3]`` uint8 (RGB).

    Args:
        world: the world.
        policy: ``[S, A]`` (arrows). reward: ``[S]`` or ``[S, A]`` (cell colours).
        trajectory: ``[T, 2]`` metres or ``[T]`` states.
        title: axes title.
        height_px: image height; the width follows the world's aspect ratio.
        projector: no ticks and no colourbar (a clean image for the floor), when the plot function
            supports those options.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    x0, x1, y0, y1 = world.bounds
    aspect = (x1 - x0) / (y1 - y0)
    dpi = 100
    h_in = height_px / dpi
    fig = Figure(figsize=(max(1.0, h_in * aspect * (1.0 if projector else 1.35)), h_in), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    extra = {"colorbar": False, "ticks": "none"} if projector else {}
    plot_world(world, reward=reward, policy=policy, ax=ax, title=title, trajectory=trajectory,
               **_supported_kwargs(plot_world, extra))
    if projector:
        fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.95 if title else 0.99)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3]).copy()


class ProjectorDisplay:
    """Keeps the projector image up to date: :meth:`update` redraws only when an overlay changed.

    Args:
        world: the world.
        reward: a fixed reward overlay (cell colours), or None.
        title: image title.
        height_px: image height.
    """

    def __init__(self, world: World, reward=None, title: str | None = None, height_px: int = 720):
        self.world, self.title, self.height_px = world, title, height_px
        self.reward = reward
        self.image: np.ndarray | None = None
        self._key: tuple | None = None
        self.redraws = 0

    def update(self, policy=None, reward: Any = "keep", trajectory=None, force: bool = False) -> np.ndarray | None:
        """Redraw if ``policy`` (or ``reward``, or ``trajectory``) differs from the last drawing.

        Returns the new image, or None when nothing changed.
        """
        if not (isinstance(reward, str) and reward == "keep"):
            self.reward = reward
        key = (policy_digest(policy), policy_digest(self.reward), policy_digest(trajectory))
        if not force and key == self._key and self.image is not None:
            return None
        self.image = render_world_image(self.world, policy=policy, reward=self.reward, trajectory=trajectory,
                                        title=self.title, height_px=self.height_px)
        self._key = key
        self.redraws += 1
        return self.image


def image_message_fields(rgb: np.ndarray) -> dict[str, Any]:
    """The fields of a ``sensor_msgs/Image`` holding ``rgb`` (``[H, W, 3]`` uint8): ``rgb8``, row-major."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"image_message_fields: expected [H, W, 3] uint8, got shape {list(rgb.shape)}")
    h, w, _ = rgb.shape
    return {"height": int(h), "width": int(w), "encoding": "rgb8", "is_bigendian": 0, "step": int(3 * w),
            "data": rgb.tobytes()}


def show_fullscreen(rgb: np.ndarray, fig=None):
    """Show ``rgb`` full-screen with pyplot (the projector); call again with the returned figure to refresh."""
    import matplotlib.pyplot as plt

    if fig is None:
        fig = plt.figure("cirl-rl projector")
        fig.subplots_adjust(0, 0, 1, 1)
        ax = fig.add_subplot(111)
        ax.set_axis_off()
        ax.imshow(rgb)
        try:
            fig.canvas.manager.full_screen_toggle()
        except Exception:  # a backend without a window manager (Agg): nothing to toggle
            pass
        plt.show(block=False)
    else:
        fig.axes[0].images[0].set_data(rgb)
        fig.canvas.draw_idle()
    plt.pause(0.001)
    return fig


def plot_rollout(world: World, path, policy=None, trace=None, true_trace=None, cells=None, title: str | None = None,
                 dpi: int = 150):
    """Figure of a rollout: the maze with the policy arrows, the measured path (``trace`` ``[T, 2]``
    metres, drawn by ``plot_world``), the simulated robot's true path (thin line) and the visited
    cell centres (dots). Written atomically to ``path`` (PNG). Returns the figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from cirl_rl import atomic_write

    x0, x1, y0, y1 = world.bounds
    fig = Figure(figsize=(7.0 * (x1 - x0) / (y1 - y0) + 1.6, 7.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    traj = None if trace is None or len(trace) < 2 else np.asarray(trace, dtype=float)
    plot_world(world, policy=policy, ax=ax, title=title, trajectory=traj,
               **_supported_kwargs(plot_world, {"colorbar": False}))
    if true_trace is not None and len(true_trace) > 1:
        t = np.asarray(true_trace, dtype=float)
        ax.plot(t[:, 0], t[:, 1], color="#3182bd", lw=0.8, alpha=0.8, label="true path (sim)")
    if cells is not None and len(cells):
        c = np.array([world.cell_to_metres(*cl) for cl in cells])
        ax.plot(c[:, 0], c[:, 1], "o", color="#e6550d", ms=3, label="recorded cells")
    if (true_trace is not None and len(true_trace) > 1) or (cells is not None and len(cells)):
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7, borderaxespad=0.0)
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=dpi, bbox_inches="tight"))
    return fig
