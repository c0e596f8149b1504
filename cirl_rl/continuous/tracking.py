"""The tracking law of the continuous expert: Kanayama's controller, batched, and its gains.

:func:`kanayama_control` drives a unicycle to a static reference pose (Kanayama et al., ICRA 1990, eq. (3)-(4));
:class:`TrackingGains` holds its gains in cell units. :class:`~cirl_rl.continuous.tracking_expert.TrackingExpert`
uses it to follow a tabular expert cell to cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..core.io import InputError, fmt_num

__all__ = ["TrackingGains", "kanayama_control"]


def _wrap(a: torch.Tensor) -> torch.Tensor:
    """Angles to ``(-pi, pi]``."""
    return torch.atan2(torch.sin(a), torch.cos(a))


@dataclass(frozen=True)
class TrackingGains:
    """Gains of the tracking law of :class:`~cirl_rl.continuous.tracking_expert.TrackingExpert`
    (see :func:`kanayama_control`).

    Lengths are in cells, so one set of gains fits the 1 m cells of the 6x6 world and the 0.2 m
    cells of the lab maze: with the cell side ``g``, ``k_y = c_y / g**2`` (1/m^2) and
    ``k_th = c_th / g`` (1/m). ``c_y = c_th**2 / 4`` damps the lateral error critically along the
    path (its error dynamics in arc length are ``e'' + k_th e' + k_y e = 0``).

    Attributes:
        k_x: along-track gain (1/s), Kanayama's ``K_x``.
        c_y: lateral gain in cells (Kanayama's ``K_y = c_y / g**2``).
        c_th: heading gain in cells (Kanayama's ``K_theta = c_th / g``).
        k_turn: heading lock (1/s), on the spot and while driving.
        turn_threshold: heading error (rad) above which the robot turns on the spot (``v = 0``).
        slow_down: distance to the target, in cells, over which the reference speed tapers to 0.
    """

    k_x: float = 1.0
    c_y: float = 4.0
    c_th: float = 4.0
    k_turn: float = 5.0
    turn_threshold: float = 0.3
    slow_down: float = 0.3

    def validate(self) -> None:
        for name in ("k_x", "c_y", "c_th", "k_turn", "turn_threshold", "slow_down"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"TrackingGains: field '{name}': expected a positive number, got {fmt_num(v)}")


def kanayama_control(pose: torch.Tensor, ref: torch.Tensor, v_ref: torch.Tensor, gains: TrackingGains,
                     gridsize: float, v_max: float, omega_max: float) -> torch.Tensor:
    """Batched tracking law: the unicycle at ``pose`` tracks the static reference pose ``ref``.

    The errors are Kanayama's, in the robot frame (Kanayama et al., "A stable tracking control
    method for an autonomous mobile robot", ICRA 1990, eq. (3)); the robot layer's
    ``cirl_rl_robot.controller.TrackingController`` uses the same law for one robot::

        e_x  =  cos(th) (x_r - x) + sin(th) (y_r - y)
        e_y  = -sin(th) (x_r - x) + cos(th) (y_r - y)
        e_th = wrap(th_r - th)

    Turn on the spot while the heading error is large, else drive (Kanayama's law, eq. (4), with
    ``omega_r = 0`` and the heading lock ``k_turn e_th`` of the robot layer)::

        |e_th| >  turn_threshold:  v = 0,
                                   omega = k_turn e_th
        |e_th| <= turn_threshold:  v = clip(v_r cos(e_th) + k_x e_x, 0, v_max),
                                   omega = v_r (k_y e_y + k_th sin(e_th)) + k_turn e_th

    with ``omega`` clipped to ``[-omega_max, omega_max]``. The reference speed ``v_r`` is given
    (:class:`~cirl_rl.continuous.tracking_expert.TrackingExpert` tapers it near the target), and ``k_y = c_y / g**2``,
    ``k_th = c_th / g`` for the cell side ``g``.

    Args:
        pose: ``[..., 3]`` ``(x, y, theta)``, metres and radians.
        ref: ``[..., 3]`` reference ``(x_r, y_r, theta_r)``.
        v_ref: ``[...]`` reference speed ``v_r`` (m/s, >= 0).
        gains: the gains.
        gridsize: cell side ``g`` (metres).
        v_max, omega_max: the action bounds.

    Returns:
        ``[..., 2]`` action ``(v, omega)``, ``0 <= v <= v_max``, ``|omega| <= omega_max``.
    """
    x, y, th = pose.unbind(-1)
    dx, dy = ref[..., 0] - x, ref[..., 1] - y
    c, s = torch.cos(th), torch.sin(th)
    e_x = c * dx + s * dy
    e_y = -s * dx + c * dy
    e_th = _wrap(ref[..., 2] - th)
    k_y, k_th = gains.c_y / gridsize ** 2, gains.c_th / gridsize
    drive = e_th.abs() <= gains.turn_threshold
    v = torch.where(drive, (v_ref * torch.cos(e_th) + gains.k_x * e_x).clamp(0.0, v_max), torch.zeros_like(e_x))
    w = gains.k_turn * e_th + torch.where(drive, v_ref * (k_y * e_y + k_th * torch.sin(e_th)), torch.zeros_like(e_x))
    return torch.stack([v, w.clamp(-omega_max, omega_max)], dim=-1)
