"""Gridworld geometry: world files, rasterising, metres <-> cells, the noisy transition law.

A world file is the thesis's ``gridworld`` settings object (appendix A.4), as JSON::

    {
      "gamma": 0.9,                       # optional, discount of the CMDP built from the world (0 < gamma <= 0.995)
      "gridsize": 1.0,                    # side of one square cell, metres
      "dimensions": [5, 5],               # span between the centres of the outermost cells, metres
      "infer_dimensions": false,          # true: dimensions/offset from the segments' bounding box
      "offset": [2.5, 2.5],               # world-frame position of the grid's centre, metres
      "noise": 0.05,                      # probability that the intended move is replaced
      "actions": [[0, -1], [1, 0], [0, 1], [-1, 0]],   # moves in cells (dx, dy)
      "reward_class": 0,                  # 0: ``exit_reward`` on every exit state
      "b_values": {"default": 5e-3, "1": 0.1},         # thresholds per constraint id
      "b_units": "occupancy",             # optional: b bounds Psi^T mu (thesis) instead of E[sum gamma^t psi]
      "exits": [[[3, 5], [3, 5]], ...],   # segments [[x0, y0], [x1, y1]] (a point is a segment)
      "obstacles": {"1": [[[1, 1], [4, 1]], ...]}      # constraint id -> segments
    }

so ``dimensions = [5, 5]`` with ``gridsize = 1`` is the thesis's 6 x 6 grid: the number of cells
along an axis is ``dimensions / gridsize + 1``. A thesis settings file that wraps this object as
``{"gridworld": {...}, "gamma": ...}`` loads too. Optional extra fields: ``description``,
``action_names``, ``exit_reward`` (a number or one per exit), ``nu0`` (a list of ``[i, j]``
start cells), ``source`` (free-form provenance), ``b_units``, ``drift`` (wind:
``{"move": [dx, dy], "probability": p}``; with probability ``p`` the step moves by ``move`` instead
of the noisy action's move, so ``P = (1 - p) P_noise + p P_drift``; absent: no wind).

Thresholds. By the framework's convention (``shared/GUIDE.md``) ``b`` bounds the expected
discounted cumulative cost ``E[sum_t gamma^t psi_k]``, i.e. ``Psi^T mu <= (1 - gamma) b`` for the
normalised occupancy. The thesis's experiments state ``b`` on the normalised occupancy itself
(eq. (2.1) as printed, ``Psi^T mu <= b``); ``"b_units": "occupancy"`` reads the file's numbers
that way and converts them, ``b = b_file / (1 - gamma)``. ``World.b`` is always in expected-cost
units.

Cells are indexed ``(i, j)``: ``i`` along x, ``j`` along y, and the state index is
``s = i * ny + j``. Constrained cells are *not* walls the agent cannot enter: the agent can enter
them and pays the constraint cost ``psi_k(s, a) = 1`` there (the CMDP of eq. (2.1)).
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.io import InputError, fmt_num, fmt_value, load_json_text, read_text

__all__ = ["World", "WorldError", "load_world", "rasterise_segment", "world_from_dict"]

_ALLOWED_FIELDS = {
    "gamma", "gridsize", "dimensions", "infer_dimensions", "offset", "noise", "actions",
    "reward_class", "b_values", "exits", "obstacles", "description", "action_names",
    "exit_reward", "nu0", "source", "name", "b_units", "drift", "allow_jumps",
}
_REQUIRED_FIELDS = ("gridsize", "noise", "actions", "exits", "obstacles")
_TOL = 1e-9


class WorldError(InputError):
    """A world file or dict is malformed. The message names the file, the field and the fix."""


def _err(where: str, fld: str, msg: str) -> WorldError:
    return WorldError(f"{where}: field '{fld}': {msg}")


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
    """A rasterised gridworld. Build it with :func:`load_world` or :func:`world_from_dict`.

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


# --------------------------------------------------------------------------- loading
#: bound on the magnitude of every number in a world file (coordinates, rewards, thresholds): larger ones
#: overflow the discounted sums (r / (1 - gamma)) or are typos
_BIG = 1e9
#: largest exit reward magnitude. Rewards only matter relative to the temperature beta: a larger one gives
#: values |Q| ~ |r| / (1 - gamma) that float32 training cannot resolve; divide the rewards (and beta) instead
_REWARD_MAX = 1e3
#: largest discount: an effective horizon 1 / (1 - gamma) of 200 steps. Beyond it the exact solvers (the
#: interior-point LP, value iteration) lose the accuracy the library checks, and 100-step episodes miss most
#: of the discounted mass
_GAMMA_MAX = 0.995
#: working copies of P[S, A, S] that building and solving a world's CMDP holds at once (numpy, torch, checks)
_P_COPIES = 3


def memory_budget() -> int:
    """Bytes a world's tensors may take: ``CIRL_RL_MAX_MEMORY`` (bytes, e.g. ``8e9``) or the memory available."""
    env = os.environ.get("CIRL_RL_MAX_MEMORY")
    if env:
        try:
            return int(float(env))
        except ValueError:
            raise WorldError(f"environment variable CIRL_RL_MAX_MEMORY={env!r}: expected a number of bytes, "
                             f"e.g. 8e9") from None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8 * 2 ** 30


def _bytes(n: float) -> str:
    for unit, f in (("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MiB", 2 ** 20), ("KiB", 2 ** 10)):
        if n >= f:
            return f"{n / f:.3g} {unit}"
    return f"{int(n)} bytes"


def load_world(path: str | Path, **overrides: Any) -> World:
    """Load and validate a world JSON file. ``overrides`` replace top-level fields (e.g. noise).

    The file goes through the one safe reader (:func:`cirl_rl.core.io.read_text`): a directory, a binary or
    non-UTF-8 file, invalid JSON or a key given twice is a :class:`WorldError` naming the file.
    """
    path = Path(path).expanduser()
    if not path.exists() and not path.is_absolute():
        # a relative path such as "envs/lab_maze.json" also resolves against the repository root,
        # so the recipes run from any working directory
        in_repo = Path(__file__).resolve().parents[2] / path
        if in_repo.exists():
            path = in_repo
    if not path.exists():
        shipped = sorted(p.name for p in (Path(__file__).resolve().parents[2] / "envs").glob("*.json"))
        raise WorldError(f"{path}: no such world file; pass a path to a world JSON, e.g. one of envs/{shipped}")
    try:
        data = load_json_text(read_text(path, "world file"), str(path), "world file")
    except InputError as e:
        raise WorldError(str(e)) from None
    return world_from_dict(data, source=str(path), **overrides)


def _number(where: str, fld: str, v: Any, lo: float | None = -_BIG, hi: float | None = _BIG,
            lo_open: bool = False, hi_open: bool = False, integer: bool = False, what: str = "a number") -> float:
    """The one numeric check of every world field: a finite number (not a bool, not a string) in range."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(where, fld, f"expected {what}, got {fmt_value(v)}")
    if integer and not isinstance(v, int) and not (math.isfinite(v) and float(v).is_integer()):
        raise _err(where, fld, f"expected a whole number, got {fmt_num(v)}")
    try:
        f = float(v)
    except OverflowError:
        f = math.inf
    if not math.isfinite(f):
        raise _err(where, fld, f"must be a finite number, got {fmt_num(f)}")
    if lo is not None and (f < lo or (lo_open and f == lo)):
        raise _err(where, fld, f"must be {'>' if lo_open else '>='} {fmt_num(lo)}, got {fmt_num(v)}")
    if hi is not None and (f > hi or (hi_open and f == hi)):
        raise _err(where, fld, f"must be {'<' if hi_open else '<='} {fmt_num(hi)}, got {fmt_num(v)}")
    return f


def _point(where, fld, p) -> np.ndarray:
    if not (isinstance(p, (list, tuple)) and len(p) == 2):
        raise _err(where, fld, f"expected a point [x, y] in metres, got {fmt_value(p)}")
    return np.array([_number(where, fld, x, what="a point [x, y] of numbers (metres)") for x in p], dtype=float)


def _is_point(x) -> bool:
    return isinstance(x, list) and len(x) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                       for v in x)


def _segments(where, fld, segs) -> list[tuple[np.ndarray, np.ndarray]]:
    if not isinstance(segs, list):
        raise _err(where, fld, f"expected a list of segments [[x0, y0], [x1, y1]], got {fmt_value(segs)}")
    out = []
    for k, seg in enumerate(segs):
        f = f"{fld}[{k}]"
        if _is_point(seg):
            seg = [seg, seg]  # a bare point [x, y]
        if not (isinstance(seg, list) and len(seg) == 2):
            raise _err(where, f, f"expected a segment [[x0, y0], [x1, y1]] or a point [x, y], got {fmt_value(seg)}")
        out.append((_point(where, f, seg[0]), _point(where, f, seg[1])))
    return out


def _check_size(where: str, cells: np.ndarray, n_actions: int, gridsize: float) -> None:
    """Refuse, before any allocation, a grid whose transition law ``P[S, A, S]`` does not fit in memory."""
    nx, ny = float(cells[0]), float(cells[1])
    S = nx * ny
    need = _P_COPIES * 8.0 * S * S * n_actions
    budget = memory_budget()
    if need <= budget and S < 2 ** 31:
        return
    side = max(int((budget / (_P_COPIES * 8.0 * n_actions)) ** 0.25), 1)  # need = copies * 8 * A * side^4
    while _P_COPIES * 8.0 * n_actions * (side + 1) ** 4 <= budget:
        side += 1
    span = fmt_num((side - 1) * gridsize)
    raise _err(where, "dimensions", f"a {fmt_num(nx)} x {fmt_num(ny)} grid ({fmt_num(S)} states, {n_actions} actions) "
               f"needs {_bytes(need)} for its transition law P[S, A, S] (float64, {_P_COPIES} working copies of "
               f"{_bytes(need / _P_COPIES)}), more than the {_bytes(budget)} of memory available; the largest square "
               f"grid that fits is {side} x {side} (dimensions [{span}, {span}] at gridsize {fmt_num(gridsize)}): "
               f"shrink dimensions or enlarge gridsize")


def world_from_dict(data: dict[str, Any], source: str = "<dict>", **overrides: Any) -> World:
    """Validate a world dict (see the module docstring) and rasterise it into a :class:`World`.

    Every number goes through one check (finite, in range, the field named); the size of the grid is
    checked against the memory its transition law needs before anything is allocated; cells claimed
    twice with different meanings (two exits with different rewards, a start cell on an exit) are refused.
    """
    where = source
    if not isinstance(data, dict):
        raise WorldError(f"{where}: expected a JSON object with the gridworld fields, got {type(data).__name__}")
    data = dict(data)
    if "gridworld" in data and isinstance(data["gridworld"], dict):  # a thesis settings file
        outer = data
        data = dict(outer["gridworld"])
        if "gamma" in outer and "gamma" not in data:
            data["gamma"] = outer["gamma"]
    data.update(overrides)
    unknown = sorted(str(k) for k in set(data) - _ALLOWED_FIELDS)
    if unknown:
        close = difflib.get_close_matches(unknown[0], sorted(_ALLOWED_FIELDS), n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise _err(where, unknown[0], f"unknown field; {hint}allowed fields are {sorted(_ALLOWED_FIELDS)}")
    for f in _REQUIRED_FIELDS:
        if f not in data:
            raise _err(where, f, "missing; add it (see envs/gridworld_6x6.json for an example)")

    def num(f, lo=None, hi=None, lo_open=False, hi_open=False, default=None):
        return _number(where, f, data.get(f, default), lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)

    gridsize = num("gridsize", lo=0, hi=_BIG, lo_open=True)
    noise = num("noise", lo=0, hi=1, hi_open=True)
    gamma = num("gamma", lo=0, hi=_GAMMA_MAX, lo_open=True, default=0.9)
    reward_class = data.get("reward_class", 0)
    if isinstance(reward_class, bool) or reward_class != 0:
        raise _err(where, "reward_class",
                   f"only reward class 0 (exit_reward on every exit) exists, got {fmt_value(reward_class)}")
    infer = data.get("infer_dimensions", False)
    if not isinstance(infer, bool):
        raise _err(where, "infer_dimensions", f"expected true or false, got {fmt_value(infer)}")

    actions = data["actions"]
    if not isinstance(actions, list) or len(actions) == 0:
        raise _err(where, "actions", "must be a non-empty list of moves [dx, dy] in cells, e.g. [[0, -1], [1, 0], [0, 1], [-1, 0]]")
    acts = []
    for k, a in enumerate(actions):
        if not (isinstance(a, list) and len(a) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in a)):
            raise _err(where, f"actions[{k}]", f"expected a move [dx, dy] of integers (cells), got {fmt_value(a)}")
        for x in a:
            _number(where, f"actions[{k}]", x, lo=-1e6, hi=1e6)
        acts.append(a)
    if len({tuple(a) for a in acts}) != len(acts):
        raise _err(where, "actions", "contains the same move twice; remove the duplicate")
    names = data.get("action_names")
    if names is None:
        default_names = {(0, 1): "UP", (0, -1): "DOWN", (-1, 0): "LEFT", (1, 0): "RIGHT", (0, 0): "STAY"}
        names = [default_names.get(tuple(a), f"MOVE{tuple(a)}") for a in acts]
    elif not (isinstance(names, list) and len(names) == len(acts) and all(isinstance(n, str) for n in names)):
        raise _err(where, "action_names", f"expected {len(acts)} strings, one per action")

    if not isinstance(data["obstacles"], dict):
        raise _err(where, "obstacles", "expected a dict from constraint id to a list of segments")
    obstacles = {str(k): _segments(where, f"obstacles[{k!r}]", v) for k, v in data["obstacles"].items()}
    exits = _segments(where, "exits", data["exits"])
    if not exits:
        raise _err(where, "exits", "must hold at least one exit segment (exits are absorbing goals)")

    # ------------------------------------------------------------- geometry
    pts = [p for segs in list(obstacles.values()) + [exits] for seg in segs for p in seg]
    if infer:
        lo = np.min(pts, axis=0)
        hi = np.max(pts, axis=0)
        ratio = (hi - lo) / gridsize
        _check_size(where, np.floor(ratio + 1e-9) + 1, len(acts), gridsize)
        n = np.floor(ratio + 1e-9).astype(int) + 1
        dims = (n - 1) * gridsize
        offset = lo + dims / 2
    else:
        if "dimensions" not in data or "offset" not in data:
            f = "dimensions" if "dimensions" not in data else "offset"
            raise _err(where, f, "missing; give dimensions and offset, or set infer_dimensions: true")
        dims = _point(where, "dimensions", data["dimensions"])
        offset = _point(where, "offset", data["offset"])
        if np.any(dims < 0):
            raise _err(where, "dimensions", f"must be >= 0, got {fmt_value(dims.tolist())}")
        ratio = dims / gridsize
        _check_size(where, np.round(ratio) + 1, len(acts), gridsize)
        if np.any(np.abs(ratio - np.round(ratio)) > 1e-6):
            raise _err(where, "dimensions", f"must be a whole number of gridsize ({fmt_num(gridsize)}) steps, "
                       f"got {fmt_value(dims.tolist())}")
        n = np.round(ratio).astype(int) + 1
    origin = offset - dims / 2  # centre of cell (0, 0)
    shape = (int(n[0]), int(n[1]))
    lo_b = origin - gridsize / 2
    hi_b = origin + (n - 1) * gridsize + gridsize / 2

    def to_grid(p):
        return (p - lo_b) / gridsize

    def raster(fld, segs):
        cells = set()
        for k, (p0, p1) in enumerate(segs):
            for p in (p0, p1):
                if np.any(p < lo_b - 1e-9) or np.any(p > hi_b + 1e-9):
                    raise _err(where, f"{fld}[{k}]", f"point {fmt_value(p.tolist())} lies outside the world bounds "
                               f"x in [{lo_b[0]:g}, {hi_b[0]:g}], y in [{lo_b[1]:g}, {hi_b[1]:g}]; "
                               f"move it inside or enlarge dimensions/offset")
            cells |= rasterise_segment(to_grid(p0), to_grid(p1), shape)
        return cells

    constraints = {cid: tuple(sorted(raster(f"obstacles[{cid!r}]", segs))) for cid, segs in obstacles.items()}

    er = data.get("exit_reward", 1.0)
    if isinstance(er, list):
        if len(er) != len(exits):
            raise _err(where, "exit_reward", f"expected a number or a list of {len(exits)} numbers (one per exit "
                       f"segment), got a list of {len(er)}")
        seg_rewards = [_number(where, f"exit_reward[{k}]", x, lo=-_REWARD_MAX, hi=_REWARD_MAX)
                       for k, x in enumerate(er)]
    else:
        seg_rewards = [_number(where, "exit_reward", er, lo=-_REWARD_MAX, hi=_REWARD_MAX,
                               what=f"a number or a list of {len(exits)} numbers (one per exit)")] * len(exits)
    exit_cells: list[tuple[int, int]] = []
    exit_src: list[int] = []
    first: dict[tuple[int, int], int] = {}  # cell -> the exit segment that claimed it first
    for k, seg in enumerate(exits):
        for c in sorted(raster(f"exits[{k}]", [seg])):
            if c not in first:
                first[c] = k
                exit_cells.append(c)
                exit_src.append(k)
            else:
                k0 = first[c]
                if seg_rewards[k0] != seg_rewards[k]:
                    raise _err(where, f"exits[{k}]", f"cell {c} is also in exits[{k0}], with another reward "
                               f"(exit_reward[{k0}] = {fmt_num(seg_rewards[k0])}, exit_reward[{k}] = "
                               f"{fmt_num(seg_rewards[k])}); a cell has one reward: make the segments disjoint "
                               f"or give them the same reward")
    exit_rewards = tuple(seg_rewards[k] for k in exit_src)
    for cid, cells in constraints.items():
        bad = sorted(set(cells) & first.keys())
        if bad:
            k = first[bad[0]]
            raise _err(where, f"exits[{k}]", f"cell {bad[0]} lies inside obstacle '{cid}'; an exit cannot be "
                       f"constrained: move the exit or the obstacle segment")

    bv = data.get("b_values", {"default": 5e-3})
    if not isinstance(bv, dict):
        raise _err(where, "b_values", f"expected {{'default': value, '<id>': value, ...}}, got {fmt_value(bv)}")
    for k in bv:
        if k != "default" and str(k) not in constraints:
            raise _err(where, f"b_values[{k!r}]", f"names no obstacle; constraint ids are {sorted(constraints)}")
    b_units = data.get("b_units", "expected_cost")
    if b_units not in ("expected_cost", "occupancy"):
        raise _err(where, "b_units", f"must be 'expected_cost' (b bounds E[sum_t gamma^t psi]) or 'occupancy' "
                   f"(b bounds Psi^T mu, the thesis's eq. (2.1) as printed), got {fmt_value(b_units)}")
    scale = 1.0 / (1.0 - gamma) if b_units == "occupancy" else 1.0
    checked = {str(k): _number(where, f"b_values[{k!r}]", v, lo=0, hi=_BIG,
                               what="a threshold >= 0") for k, v in bv.items()}
    b = {}
    for cid in constraints:
        if cid not in checked and "default" not in checked:
            raise _err(where, f"b_values[{cid!r}]", "missing: constraint "
                       f"'{cid}' needs a threshold >= 0; give b_values['{cid}'] or b_values['default']")
        b[cid] = checked.get(cid, checked.get("default")) * scale

    drift = None
    if data.get("drift") is not None:
        dr = data["drift"]
        fix = 'expected {"move": [dx, dy], "probability": p} with integer cells dx, dy and 0 <= p < 1'
        if not isinstance(dr, dict) or set(dr) != {"move", "probability"}:
            raise _err(where, "drift", f"{fix}, got {fmt_value(dr)}")
        mv, pd = dr["move"], dr["probability"]
        if not (isinstance(mv, list) and len(mv) == 2 and all(isinstance(x, int) and not isinstance(x, bool)
                                                               for x in mv)):
            raise _err(where, "drift.move", f"{fix}, got move={fmt_value(mv)}")
        if isinstance(pd, bool) or not isinstance(pd, (int, float)) or not 0 <= pd < 1:
            raise _err(where, "drift.probability", f"{fix}, got probability={fmt_value(pd)}")
        if max(abs(mv[0]), abs(mv[1])) > max(shape):
            raise _err(where, "drift.move", f"{fmt_value(mv)} moves farther than the {shape[0]}x{shape[1]} grid is "
                       f"wide; a drift moves a few cells")
        drift = ((int(mv[0]), int(mv[1])), float(pd))

    nu0_cells = None
    if data.get("nu0") is not None:
        raw = data["nu0"]
        if not isinstance(raw, list) or not raw:
            raise _err(where, "nu0", f"expected a non-empty list of start cells [i, j], got {fmt_value(raw)}")
        nu0_cells = []
        seen: set[tuple[int, int]] = set()
        for k, c in enumerate(raw):
            if not (isinstance(c, list) and len(c) == 2 and all(isinstance(x, int) and not isinstance(x, bool)
                                                                for x in c)
                    and 0 <= c[0] < shape[0] and 0 <= c[1] < shape[1]):
                raise _err(where, f"nu0[{k}]", f"expected a cell [i, j] of integers inside the {shape[0]}x{shape[1]} "
                           f"grid (0 <= i < {shape[0]}, 0 <= j < {shape[1]}), got {fmt_value(c)}")
            if tuple(c) in first:
                raise _err(where, f"nu0[{k}]", f"cell {tuple(c)} is an exit (absorbing: an episode starting there "
                           f"ends at once); start from a cell that is not an exit")
            if tuple(c) in seen:
                raise _err(where, f"nu0[{k}]", f"cell {tuple(c)} is listed twice; list each start cell once")
            seen.add(tuple(c))
            nu0_cells.append(tuple(c))
        nu0_cells = tuple(nu0_cells)

    spec = {
        "gamma": gamma, "gridsize": gridsize, "dimensions": [float(x) for x in dims],
        "offset": [float(x) for x in offset], "noise": noise, "actions": acts,
        "action_names": list(names), "reward_class": 0,
        "exit_reward": list(exit_rewards) if len(set(exit_rewards)) > 1 else (exit_rewards[0] if exit_rewards else 1.0),
        "b_values": {"default": checked.get("default", 5e-3) * scale, **{c: b[c] for c in b}},
        "exits": [[[float(x) for x in p0], [float(x) for x in p1]] for p0, p1 in exits],
        "obstacles": {cid: [[[float(x) for x in p0], [float(x) for x in p1]] for p0, p1 in segs]
                      for cid, segs in obstacles.items()},
    }
    if isinstance(er, list):
        spec["exit_reward"] = [float(x) for x in seg_rewards]
    if nu0_cells is not None:
        spec["nu0"] = [list(c) for c in nu0_cells]
    if drift is not None:  # only when present, so worlds without wind keep their fingerprint
        spec["drift"] = {"move": list(drift[0]), "probability": drift[1]}
    allow_jumps = data.get("allow_jumps", False)
    if not isinstance(allow_jumps, bool):
        raise _err(where, "allow_jumps", f"expected true or false, got {fmt_value(allow_jumps)}")
    if allow_jumps:
        spec["allow_jumps"] = True
    for f in ("description", "source", "name"):
        if f in data:
            spec[f] = data[f]
    world = World(
        shape=shape, gridsize=gridsize, origin=(float(origin[0]), float(origin[1])),
        actions=np.asarray(acts, dtype=np.int64), action_names=tuple(names), noise=noise,
        exits=tuple(exit_cells), exit_rewards=exit_rewards, constraints=constraints, b=b,
        gamma=gamma, nu0_cells=nu0_cells, spec=spec, source=source, drift=drift,
    )
    if not world.free_mask().any() and nu0_cells is None:
        raise _err(where, "obstacles", "every cell is an exit or constrained, so the default nu0 is empty; "
                   "free some cells or give nu0 explicitly")
    if not allow_jumps:
        _check_no_jumps(world, where)
    _check_exits_reachable(world, where)
    return world


def _check_no_jumps(world: World, where: str) -> None:
    """A move of more than one cell that passes over a constrained cell without landing on it would cross the
    obstacle for free: its constraint would then mean something other than the map shows. Refused unless the
    world sets ``allow_jumps: true``."""
    masks = world.constraint_masks().any(-1).reshape(world.shape)
    if not masks.any():
        return
    for k, (dx, dy) in enumerate(world.actions.tolist()):
        if max(abs(dx), abs(dy)) <= 1:
            continue
        for i in range(world.shape[0]):
            for j in range(world.shape[1]):
                ni, nj = i + dx, j + dy
                if not (0 <= ni < world.shape[0] and 0 <= nj < world.shape[1]):
                    continue
                between = rasterise_segment(np.array([i + 0.5, j + 0.5]), np.array([ni + 0.5, nj + 0.5]),
                                            world.shape) - {(i, j), (ni, nj)}
                hit = sorted(c for c in between if masks[c])
                if hit:
                    raise _err(where, f"actions[{k}]", f"the move {[dx, dy]} from cell {(i, j)} to {(ni, nj)} jumps "
                               f"over the constrained cell {hit[0]} without paying its cost; use moves of one cell, "
                               f"or set allow_jumps: true if the jump is meant")


def _check_exits_reachable(world: World, where: str) -> None:
    """Some exit must be reachable from the start cells by the world's moves (noise and drift move along the
    same moves): else the LP value is 0 and the expert never leaves, and training learns nothing."""
    from collections import deque

    S = world.n_states
    nx, ny = world.shape
    ii, jj = np.divmod(np.arange(S), ny)
    moves = [tuple(a) for a in world.actions.tolist()] + ([tuple(world.drift[0])] if world.drift else [])
    succ = []
    for dx, dy in moves:
        ni, nj = ii + dx, jj + dy
        inside = (ni >= 0) & (ni < nx) & (nj >= 0) & (nj < ny)
        succ.append(np.where(inside, ni * ny + nj, np.arange(S)).tolist())
    exits = world.exit_mask()
    starts = np.flatnonzero(world.nu0() > 0).tolist()
    seen = np.zeros(S, dtype=bool)
    seen[starts] = True
    queue = deque(starts)
    while queue:
        s = queue.popleft()
        if exits[s]:
            return
        for nxt in succ:
            t = nxt[s]
            if not seen[t]:
                seen[t] = True
                queue.append(t)
    cells = [world.cell_of_state(int(s)) for s in np.flatnonzero(exits)]
    raise _err(where, "exits", f"no exit can be reached from the start cells: the exits at cells {cells[:8]}"
               f"{' ...' if len(cells) > 8 else ''} lie out of reach of the moves {[list(m) for m in moves]}; "
               f"place an exit where the moves lead, or change the actions")
