"""The rasterised gridworld: :class:`World` (cells and state indices, metres <-> cells, the exit and
constraint masks, the noisy transition law, the reward and the start distribution) and
:func:`rasterise_segment`, the cells a world file's segment covers.

Cells are indexed ``(i, j)``: ``i`` along x, ``j`` along y, and the state index is
``s = i * ny + j``. Constrained cells are *not* walls the agent cannot enter: the agent can enter
them and pays the constraint cost ``psi_k(s, a) = 1`` there (the CMDP of eq. (2.1)).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["World", "rasterise_segment"]

_TOL = 1e-9


def rasterise_segment(u0: np.ndarray, u1: np.ndarray, n: tuple[int, int]) -> set[tuple[int, int]]:
    """Cells a segment passes through, in continuous grid units.

    In grid units cell ``(i, j)`` covers ``[i, i+1) x [j, j+1)``. Every cell that the closed
    segment ``u0 -> u1`` touches in its interior or at an end point is returned (a supercover
    without the diagonal neighbours a segment only grazes at a corner).
    """
    u0 = np.asarray(u0, dtype=float)
    u1 = np.asarray(u1, dtype=float)
    d = u1 - u0
    ts = {0.0, 1.0}
    for ax in range(2):
        if abs(d[ax]) > _TOL:
            lo, hi = sorted((u0[ax], u1[ax]))
            for k in range(math.ceil(lo), math.floor(hi) + 1):
                t = (k - u0[ax]) / d[ax]
                if 0.0 <= t <= 1.0:
                    ts.add(float(t))
    ts_sorted = sorted(ts)
    probes = list(ts_sorted) + [(a + b) / 2 for a, b in zip(ts_sorted[:-1], ts_sorted[1:])]
    cells = set()
    for t in probes:
        p = u0 + t * d
        i = min(max(int(math.floor(p[0] + _TOL if abs(p[0] - round(p[0])) < _TOL else p[0])), 0), n[0] - 1)
        j = min(max(int(math.floor(p[1] + _TOL if abs(p[1] - round(p[1])) < _TOL else p[1])), 0), n[1] - 1)
        cells.add((i, j))
    return cells


@dataclass(frozen=True)
class World:
    """A rasterised gridworld. Build it with :func:`~cirl_rl.model.world.load_world` or
    :func:`~cirl_rl.model.world.world_from_dict`.

    Attributes:
        shape: ``(nx, ny)`` cells.
        gridsize: cell side in metres.
        origin: world-frame position (metres) of the centre of cell ``(0, 0)``.
        actions: ``[A, 2]`` moves in cells.
        noise: probability that the intended move is replaced by another action's move.
        exits: list of exit cells ``(i, j)``, in file order (duplicates removed).
        exit_rewards: reward of each exit.
        constraints: constraint id -> sorted list of constrained cells.
        b: constraint id -> threshold on the expected discounted cumulative cost.
        gamma: discount factor.
        nu0_cells: optional start cells (None: uniform over free cells).
        spec: the normalised dict the world was built from (what fingerprints it).
        source: where it was loaded from.
        drift: optional wind ``((dx, dy), p)``: with probability ``p`` a step moves by ``(dx, dy)``
            instead of the noisy action's move (world field ``drift``); None: no wind.
    """

    shape: tuple[int, int]
    gridsize: float
    origin: tuple[float, float]
    actions: np.ndarray
    action_names: tuple[str, ...]
    noise: float
    exits: tuple[tuple[int, int], ...]
    exit_rewards: tuple[float, ...]
    constraints: dict[str, tuple[tuple[int, int], ...]]
    b: dict[str, float]
    gamma: float
    nu0_cells: tuple[tuple[int, int], ...] | None
    spec: dict[str, Any] = field(repr=False)
    source: str = "<dict>"
    drift: tuple[tuple[int, int], float] | None = None

    # ----------------------------------------------------------------- sizes and indices
    @property
    def n_states(self) -> int:
        return self.shape[0] * self.shape[1]

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    @property
    def constraint_ids(self) -> tuple[str, ...]:
        return tuple(self.constraints)

    def state_index(self, i: int, j: int) -> int:
        """Cell ``(i, j)`` -> state index ``i * ny + j``."""
        return int(i) * self.shape[1] + int(j)

    def cell_of_state(self, s: int) -> tuple[int, int]:
        """State index -> cell ``(i, j)``."""
        return divmod(int(s), self.shape[1])

    # ----------------------------------------------------------------- metres <-> cells
    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the gridded area (outer cell edges), metres."""
        h = self.gridsize / 2
        return (self.origin[0] - h, self.origin[0] + (self.shape[0] - 1) * self.gridsize + h,
                self.origin[1] - h, self.origin[1] + (self.shape[1] - 1) * self.gridsize + h)

    def metres_to_cell(self, x: float, y: float) -> tuple[int, int] | None:
        """World-frame position (metres) -> the cell ``(i, j)`` that contains it, or None off the map."""
        i = math.floor((x - self.origin[0]) / self.gridsize + 0.5)
        j = math.floor((y - self.origin[1]) / self.gridsize + 0.5)
        if 0 <= i < self.shape[0] and 0 <= j < self.shape[1]:
            return (int(i), int(j))
        return None

    def cell_to_metres(self, i: int, j: int) -> tuple[float, float]:
        """Cell ``(i, j)`` -> world-frame position (metres) of its centre."""
        return (self.origin[0] + i * self.gridsize, self.origin[1] + j * self.gridsize)

    def metres_to_state(self, x: float, y: float) -> int | None:
        c = self.metres_to_cell(x, y)
        return None if c is None else self.state_index(*c)

    def state_to_metres(self, s: int) -> tuple[float, float]:
        return self.cell_to_metres(*self.cell_of_state(s))

    def state_positions(self) -> np.ndarray:
        """``[S, 2]`` world-frame centres of all states, metres."""
        ii, jj = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        return np.stack([self.origin[0] + ii.ravel() * self.gridsize,
                         self.origin[1] + jj.ravel() * self.gridsize], axis=-1)

    # ----------------------------------------------------------------- masks
    def exit_mask(self) -> np.ndarray:
        """``[S]`` bool, True on exit states."""
        m = np.zeros(self.n_states, dtype=bool)
        for c in self.exits:
            m[self.state_index(*c)] = True
        return m

    def constraint_masks(self) -> np.ndarray:
        """``[S, K]`` bool, True where constraint k's cost is paid."""
        m = np.zeros((self.n_states, len(self.constraints)), dtype=bool)
        for k, cells in enumerate(self.constraints.values()):
            for c in cells:
                m[self.state_index(*c), k] = True
        return m

    def free_mask(self) -> np.ndarray:
        """``[S]`` bool: neither an exit nor constrained."""
        return ~self.exit_mask() & ~self.constraint_masks().any(-1)

    # ----------------------------------------------------------------- dynamics
    def move(self, s: int, a: int) -> int:
        """Deterministic successor of state ``s`` under action ``a`` (off the grid: stay)."""
        i, j = self.cell_of_state(s)
        ni, nj = i + int(self.actions[a][0]), j + int(self.actions[a][1])
        if 0 <= ni < self.shape[0] and 0 <= nj < self.shape[1]:
            return self.state_index(ni, nj)
        return int(s)

    def transition_matrix(self) -> np.ndarray:
        """``P[S, A, S']`` float64.

        The intended move has probability ``1 - noise``; otherwise the move of one of the other
        ``A - 1`` actions, uniformly (thesis Fig. 3.4). A move off the grid stays in place.
        With a ``drift`` ``((dx, dy), p)`` this law has weight ``1 - p`` and the wind's move
        ``(dx, dy)`` weight ``p``. Exits are absorbing.
        """
        S, A = self.n_states, self.n_actions
        ii, jj = np.divmod(np.arange(S), self.shape[1])
        ni = ii[:, None] + self.actions[None, :, 0]
        nj = jj[:, None] + self.actions[None, :, 1]
        inside = (ni >= 0) & (ni < self.shape[0]) & (nj >= 0) & (nj < self.shape[1])
        succ = np.where(inside, ni * self.shape[1] + nj, np.arange(S)[:, None])  # [S, A], as move(s, a)
        P = np.zeros((S, A, S))
        other = self.noise / (A - 1) if A > 1 else 0.0
        for a in range(A):
            for a2 in range(A):
                p = (1.0 - self.noise if A > 1 else 1.0) if a2 == a else other  # one action: nothing to slip into
                if p:
                    np.add.at(P, (np.arange(S), a, succ[:, a2]), p)
        if self.drift is not None:
            (dx, dy), pd = self.drift
            nx, ny = self.shape
            ii, jj = np.divmod(np.arange(S), ny)
            ni, nj = ii + dx, jj + dy
            inside = (ni >= 0) & (ni < nx) & (nj >= 0) & (nj < ny)
            wind = np.where(inside, ni * ny + nj, np.arange(S))  # [S] off the grid: stay
            P *= 1.0 - pd
            P[np.arange(S), :, wind] += pd
        for s in np.flatnonzero(self.exit_mask()):
            P[s] = 0.0
            P[s, :, s] = 1.0
        return P

    def reward(self) -> np.ndarray:
        """``r[S, A]``: reward class 0, ``exit_reward`` on every exit state, for every action."""
        r = np.zeros((self.n_states, self.n_actions))
        for c, v in zip(self.exits, self.exit_rewards):
            r[self.state_index(*c)] = v
        return r

    def nu0(self) -> np.ndarray:
        """``nu0[S]``: uniform over free cells, or over ``nu0`` cells if the file names them."""
        m = np.zeros(self.n_states)
        if self.nu0_cells is None:
            m[self.free_mask()] = 1.0
        else:
            for c in self.nu0_cells:
                m[self.state_index(*c)] = 1.0
        return m / m.sum()

    # ----------------------------------------------------------------- identity
    def fingerprint(self) -> str:
        """Hash of everything that defines the CMDP: geometry, actions, noise, rewards, b, gamma."""
        core = {k: v for k, v in self.spec.items() if k not in ("description", "source", "name", "action_names")}
        payload = json.dumps(core, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def to_dict(self) -> dict[str, Any]:
        """The normalised world dict; ``world_from_dict(w.to_dict())`` rebuilds ``w``."""
        return json.loads(json.dumps(self.spec))
