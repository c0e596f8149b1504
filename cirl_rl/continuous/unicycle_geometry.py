"""The precomputed tables of a world's room for :class:`~cirl_rl.continuous.unicycle.UnicycleEnv`: its bounds,
solid wall segments, constraint regions, exits, start distribution and cell centres, and the batched wall test
(:meth:`UnicycleGeometry.blocked`) of the no-tunnelling rule (see :mod:`cirl_rl.continuous.unicycle`).
"""

from __future__ import annotations

import math

import torch

from ..model.world import World
from .unicycle_params import UnicycleParams, _fail

__all__ = ["WALL_MARGIN", "UnicycleGeometry"]

#: conservative margin (metres) of the wall test: see the docstring of :mod:`cirl_rl.continuous.unicycle`
WALL_MARGIN: float = 1e-4


class UnicycleGeometry:
    """The precomputed tables of a world's room (all tensors on one device).

    Attributes:
        lo, hi: ``[2]`` float32 corners of the room (the grid's outer cell edges), metres.
        segments: ``[W, 2, 2]`` float32 solid wall segments (``W`` may be 0).
        region: ``[S, K]`` float32, 1 where cell ``s`` is in constraint ``k``.
        exit_mask: ``[S]`` bool; exit_reward: ``[S]`` float32 (0 off the exits).
        start_probs: ``[S]`` float64 ``world.nu0()``.
        centres: ``[S, 2]`` float32 cell centres, metres.
        shape: ``(nx, ny)``; gridsize: metres; origin: ``[2]`` float64 centre of cell ``(0, 0)``.
        constraint_ids: the world's constraint ids, in ``region``'s column order (:meth:`cells_of`); source: its file.
    """

    def __init__(self, *, lo, hi, segments, region, exit_mask, exit_reward, start_probs, centres,
                 shape, gridsize, origin, constraint_ids=(), source=""):
        self.lo, self.hi, self.segments, self.region = lo, hi, segments, region
        self.constraint_ids, self.source = tuple(constraint_ids), str(source)
        self.exit_mask, self.exit_reward, self.start_probs, self.centres = exit_mask, exit_reward, start_probs, centres
        self.shape, self.gridsize, self.origin = shape, gridsize, origin
        dev = lo.device
        # wall test table (see blocked): for the features X = [p0 + p1, p1 - p0, cross, 1] of a chord,
        # X @ wall_table = [a + b, b - a, c + d, c - d] for each wall, where a, b are the signed distances
        # of p0, p1 to the wall's line and c, d those of the wall's ends to the chord's line (times |p1 - p0|)
        seg = segments.to(torch.float64)
        W = seg.shape[0]
        d = seg[:, 1] - seg[:, 0]
        length = d.norm(dim=-1, keepdim=True)
        u = torch.where(length > 0, d / length.clamp_min(1e-300),
                        torch.tensor([1.0, 0.0], dtype=torch.float64, device=dev))  # a point wall: any direction
        n = torch.stack([-u[:, 1], u[:, 0]], dim=-1)  # [W, 2] unit normals
        off = (n * seg[:, 0]).sum(-1)                 # [W]: distance of p to wall line = n . p - off

        def rot(w):  # perp(m) . w = m . rot(w), perp(m) = (-m_y, m_x)
            return torch.stack([w[:, 1], -w[:, 0]], dim=-1)

        tab = torch.zeros(6, 4 * W, dtype=torch.float64, device=dev)
        tab[0:2, :W] = n.T                                   # a + b = n . (p0 + p1) - 2 off
        tab[5, :W] = -2.0 * off
        tab[2:4, W:2 * W] = n.T                              # b - a = n . (p1 - p0)
        tab[2:4, 2 * W:3 * W] = rot(seg[:, 0] + seg[:, 1]).T  # c + d = m . rot(w0 + w1) - 2 perp(m) . p0
        tab[4, 2 * W:3 * W] = -2.0
        tab[2:4, 3 * W:] = rot(seg[:, 0] - seg[:, 1]).T       # c - d = m . rot(w0 - w1)
        self._wall_table = tab.T.to(torch.float32).contiguous()  # [4W, 6]
        self._n_walls = W
        self._work: torch.Tensor | None = None  # [4W, N] scratch of blocked (no per-step allocation)

    @classmethod
    def from_world(cls, world: World, params: UnicycleParams, device: torch.device | str = "cpu") -> UnicycleGeometry:
        """Build the tables of ``world`` with the walls of ``params.solid``.

        Raises:
            ValueError: if a ``solid`` id names no constraint of the world.
        """
        ids = world.constraint_ids
        obstacles = world.spec.get("obstacles", {})
        segs = []
        for sid in params.solid:
            if sid not in obstacles:
                raise _fail("solid", f"{sid!r} is not a constraint id of world {world.source}; its ids are "
                            f"{list(ids)}")
            segs.extend(obstacles[sid])
        x0, x1, y0, y1 = world.bounds
        f32 = dict(dtype=torch.float32, device=device)
        masks = world.constraint_masks()
        exit_mask = world.exit_mask()
        exit_reward = torch.zeros(world.n_states, **f32)
        for c, r in zip(world.exits, world.exit_rewards):
            exit_reward[world.state_index(*c)] = float(r)
        return cls(
            lo=torch.tensor([x0, y0], **f32), hi=torch.tensor([x1, y1], **f32),
            segments=torch.tensor(segs, **f32).reshape(-1, 2, 2),
            region=torch.as_tensor(masks, **f32).reshape(world.n_states, len(ids)),
            exit_mask=torch.as_tensor(exit_mask, device=device),
            exit_reward=exit_reward,
            start_probs=torch.as_tensor(world.nu0(), dtype=torch.float64, device=device),
            centres=torch.as_tensor(world.state_positions(), **f32),
            shape=tuple(world.shape), gridsize=float(world.gridsize),
            origin=torch.tensor(world.origin, dtype=torch.float64, device=device),
            constraint_ids=ids, source=world.source,
        )

    def cells_of(self, ids, field: str) -> torch.Tensor:
        """``[S]`` bool: the cells of any of the constraints ``ids`` (none for ``()``).

        Raises:
            ValueError: naming ``UnicycleParams.<field>`` and its config key, if an id is not one of the world's.
        """
        for c in ids:
            if c not in self.constraint_ids:
                raise ValueError(f"UnicycleParams.{field} (config key 'env.{field}'): {c!r} is not a constraint id of "
                                 f"world {self.source}; its ids are {list(self.constraint_ids)}")
        cols = [self.constraint_ids.index(c) for c in ids]
        return self.region[:, cols].sum(-1) > 0 if cols else \
            torch.zeros(self.region.shape[0], dtype=torch.bool, device=self.region.device)

    @property
    def device(self) -> torch.device:
        return self.lo.device

    def cell_index(self, xy: torch.Tensor) -> torch.Tensor:
        """``[..., 2]`` metres -> ``[...]`` int64 state index of the cell holding each point.

        Computed in float64 as :meth:`World.metres_to_cell` does (``floor((x - origin) / gridsize
        + 0.5)``), then clamped into the grid.
        """
        ij = torch.floor((xy.to(torch.float64) - self.origin) / self.gridsize + 0.5).long()
        i = ij[..., 0].clamp(0, self.shape[0] - 1)
        j = ij[..., 1].clamp(0, self.shape[1] - 1)
        return i * self.shape[1] + j

    def off_map_ahead(self, pose: torch.Tensor, act: torch.Tensor, horizon: float, margin: float) -> torch.Tensor:
        """``[N]`` bool: the robot supervisor's look-ahead leaves the map (``SafetyMonitor.check_ahead`` of
        ``robot/cirl_rl_robot/continuous.py``): the exact arc of the twist ``act[N, 2] = (v, omega)`` from
        ``pose[N, 3]`` over ``horizon`` seconds, its end moved ``margin`` metres further along the final heading
        (backwards for ``v < 0``; not at all for ``v = 0``, so a turn on the spot is never stopped), ends
        outside the room ``[lo, hi]``."""
        x, y = self.ahead(pose, act, horizon, margin)
        lo, hi = self.lo.to(pose.device), self.hi.to(pose.device)
        return (x < lo[0]) | (x > hi[0]) | (y < lo[1]) | (y > hi[1])

    def stop_cell_ahead(self, pose: torch.Tensor, act: torch.Tensor, horizon: float, margin: float,
                        stop_cells: torch.Tensor, points: int = 8) -> torch.Tensor:
        """``[N]`` bool: the supervisor's ``stop_before_constrained`` rule (``SafetyMonitor.check_ahead`` on the points
        of ``arc_points`` in ``robot/cirl_rl_robot/continuous.py``): a point of the look-ahead inside the room lies in
        a cell flagged in ``stop_cells[S]``. The points are the arc's at ``horizon * k / points``, ``k = 1 ..
        points`` (8: at most 1.9 cm apart at the Jetbot's top speed over 0.2 s, as the robot's 2 cm), and the end
        moved ``margin`` along the final heading. For ``v = 0`` every point is the position itself, so a robot
        already in such a cell is stopped whatever it commands, as the supervisor's pose check stops it."""
        f = torch.arange(1, int(points) + 1, dtype=pose.dtype, device=pose.device) / int(points)
        v, w, th = act[:, :1], act[:, 1:2], pose[:, 2:3]
        dth = w * (float(horizon) * f)                                                   # [N, n]
        chord = v * (float(horizon) * f) * torch.sinc(dth * (0.5 / math.pi))
        mid = th + 0.5 * dth
        x = pose[:, :1] + chord * torch.cos(mid)
        y = pose[:, 1:2] + chord * torch.sin(mid)
        xe, ye = self.ahead(pose, act, horizon, margin)
        x, y = torch.cat([x, xe[:, None]], -1), torch.cat([y, ye[:, None]], -1)         # [N, n + 1]
        lo, hi = self.lo.to(pose.device), self.hi.to(pose.device)
        inside = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])
        return (inside & stop_cells[self.cell_index(torch.stack([x, y], dim=-1))]).any(-1)

    @staticmethod
    def ahead(pose: torch.Tensor, act: torch.Tensor, horizon: float, margin: float):
        """The supervisor's look-ahead point ``(x[N], y[N])``: the exact arc of ``act[N, 2] = (v, omega)`` from
        ``pose[N, 3]`` over ``horizon`` seconds, then ``margin`` metres along the final heading (backwards for
        ``v < 0``, none for ``v = 0``)."""
        v, w, th = act[:, 0], act[:, 1], pose[:, 2]
        dth = w * float(horizon)
        chord = v * float(horizon) * torch.sinc(dth * (0.5 / math.pi))
        mid, end = th + 0.5 * dth, th + dth
        m = float(margin) * torch.sign(v)
        return pose[:, 0] + chord * torch.cos(mid) + m * torch.cos(end), \
            pose[:, 1] + chord * torch.sin(mid) + m * torch.sin(end)

    def blocked(self, p0: torch.Tensor, p1: torch.Tensor) -> torch.Tensor:
        """``[N]`` bool: the chord ``p0 -> p1`` (``[N, 2]``) touches a wall or ends outside the room.

        Two segments touch iff each one's end points are not strictly on one side of the other's
        line; "strictly" means by more than ``WALL_MARGIN`` (``|a + b| <= |a - b| + 2 margin``
        for the two signed distances ``a, b``).
        """
        out = ((p1 < self.lo) | (p1 > self.hi)).any(-1)
        W = self._n_walls
        if W == 0:
            return out
        m = WALL_MARGIN
        p0, p1 = p0.to(self._wall_table.dtype), p1.to(self._wall_table.dtype)
        mv = p1 - p0
        cross = p1[:, 0:1] * p0[:, 1:2] - p0[:, 0:1] * p1[:, 1:2]  # perp(p1 - p0) . p0
        x = torch.cat([p0 + p1, mv, cross, torch.ones_like(cross)], dim=-1)  # [N, 6]
        # walls along dim 0, the batch contiguous along dim 1: the reduction over walls is then
        # elementwise, and the scratch buffer is reused (reductions over a short last dim and
        # fresh [N, 4W] temporaries cost more than the arithmetic)
        N = x.shape[0]
        y = self._work
        if y is None or y.shape[1] != N or y.dtype != x.dtype:
            y = self._work = torch.empty(4 * W, N, dtype=x.dtype, device=x.device)
        torch.matmul(self._wall_table, x.T, out=y)
        y.abs_()
        y4 = y.view(4, W, N)  # |a + b|, |a - b|, |c + d|, |c - d|
        tol = torch.linalg.vector_norm(mv, dim=-1).mul_(2 * m)
        e1 = y4[0].sub_(y4[1]).sub_(2 * m)  # <= 0: p0, p1 not strictly on one side of the wall's line
        e2 = y4[2].sub_(y4[3]).sub_(tol)    # <= 0: the wall's ends not strictly on one side of the chord's
        hit = torch.maximum(e1, e2, out=e1).amin(0) <= 0
        return out | hit
