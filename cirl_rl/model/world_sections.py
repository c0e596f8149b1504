"""The readers of a world file's sections, in the order :func:`~cirl_rl.model.world.world_from_dict` checks
them: the fields (known, required, a thesis settings file unwrapped), the scalars (gridsize, noise, gamma),
the actions, the segments, the geometry (the grid the segments rasterise onto), the exits and their rewards,
the thresholds ``b`` (eq. (2.1); ``b_units`` converts thesis occupancy units), the wind, the start cells and
the normalised spec that fingerprints the world. Each raises the :class:`~cirl_rl.model.world_fields.WorldError`
that names the file, the field and the fix.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.io import fmt_num, fmt_value
from .world_fields import _BIG, _GAMMA_MAX, _REWARD_MAX, WorldError, _err, _number, _point, _segments
from .world_grid import rasterise_segment
from .world_memory import _check_size

__all__: list[str] = []

_ALLOWED_FIELDS = {
    "gamma", "gridsize", "dimensions", "infer_dimensions", "offset", "noise", "actions",
    "reward_class", "b_values", "exits", "obstacles", "description", "action_names",
    "exit_reward", "nu0", "source", "name", "b_units", "drift", "allow_jumps",
}
_REQUIRED_FIELDS = ("gridsize", "noise", "actions", "exits", "obstacles")

Segments = list[tuple[np.ndarray, np.ndarray]]


def _read_fields(where: str, data: Any, overrides: dict[str, Any]) -> dict[str, Any]:
    """The world's fields as a fresh dict: a thesis settings file unwrapped, the overrides applied, every field
    known and the required ones present."""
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
    return data


def _read_scalars(where: str, data: dict[str, Any]) -> tuple[float, float, float, bool]:
    """``(gridsize, noise, gamma, infer_dimensions)``, with ``reward_class`` checked to be 0."""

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
    return gridsize, noise, gamma, infer


def _read_actions(where: str, data: dict[str, Any]) -> tuple[list[list[int]], list[str]]:
    """``(actions, action_names)``: distinct integer moves ``[dx, dy]`` and one name each."""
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
    return acts, names


def _read_segments(where: str, data: dict[str, Any]) -> tuple[dict[str, Segments], Segments]:
    """``(obstacles, exits)``: constraint id -> segments, and the exit segments (at least one)."""
    if not isinstance(data["obstacles"], dict):
        raise _err(where, "obstacles", "expected a dict from constraint id to a list of segments")
    obstacles = {str(k): _segments(where, f"obstacles[{k!r}]", v) for k, v in data["obstacles"].items()}
    exits = _segments(where, "exits", data["exits"])
    if not exits:
        raise _err(where, "exits", "must hold at least one exit segment (exits are absorbing goals)")
    return obstacles, exits


@dataclass(frozen=True)
class _Geometry:
    """The grid a world's segments rasterise onto: ``shape`` cells of side ``gridsize``, ``origin`` the centre of
    cell ``(0, 0)``, ``[lo_b, hi_b]`` the outer cell edges (metres); ``dims``, ``offset`` as the spec states them."""

    shape: tuple[int, int]
    gridsize: float
    dims: np.ndarray
    offset: np.ndarray
    origin: np.ndarray
    lo_b: np.ndarray
    hi_b: np.ndarray

    def raster(self, where: str, fld: str, segs: Segments) -> set[tuple[int, int]]:
        """The cells the segments cover; a point outside the world's bounds is refused."""
        lo_b, hi_b = self.lo_b, self.hi_b
        cells = set()
        for k, (p0, p1) in enumerate(segs):
            for p in (p0, p1):
                if np.any(p < lo_b - 1e-9) or np.any(p > hi_b + 1e-9):
                    raise _err(where, f"{fld}[{k}]", f"point {fmt_value(p.tolist())} lies outside the world bounds "
                               f"x in [{lo_b[0]:g}, {hi_b[0]:g}], y in [{lo_b[1]:g}, {hi_b[1]:g}]; "
                               f"move it inside or enlarge dimensions/offset")
            cells |= rasterise_segment(self.to_grid(p0), self.to_grid(p1), self.shape)
        return cells

    def to_grid(self, p: np.ndarray) -> np.ndarray:
        """Metres -> continuous grid units (cell ``(i, j)`` covers ``[i, i+1) x [j, j+1)``)."""
        return (p - self.lo_b) / self.gridsize


def _read_geometry(where: str, data: dict[str, Any], infer: bool, gridsize: float, n_actions: int,
                   obstacles: dict[str, Segments], exits: Segments) -> _Geometry:
    """The grid from ``dimensions`` and ``offset`` (whole gridsize steps), or from the segments' bounding box
    with ``infer_dimensions``; its size checked against the memory before anything is allocated."""
    pts = [p for segs in list(obstacles.values()) + [exits] for seg in segs for p in seg]
    if infer:
        lo = np.min(pts, axis=0)
        hi = np.max(pts, axis=0)
        ratio = (hi - lo) / gridsize
        _check_size(where, np.floor(ratio + 1e-9) + 1, n_actions, gridsize)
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
        _check_size(where, np.round(ratio) + 1, n_actions, gridsize)
        if np.any(np.abs(ratio - np.round(ratio)) > 1e-6):
            raise _err(where, "dimensions", f"must be a whole number of gridsize ({fmt_num(gridsize)}) steps, "
                       f"got {fmt_value(dims.tolist())}")
        n = np.round(ratio).astype(int) + 1
    origin = offset - dims / 2  # centre of cell (0, 0)
    return _Geometry(shape=(int(n[0]), int(n[1])), gridsize=gridsize, dims=dims, offset=offset, origin=origin,
                     lo_b=origin - gridsize / 2, hi_b=origin + (n - 1) * gridsize + gridsize / 2)


def _read_exit_rewards(where: str, data: dict[str, Any], n_exits: int) -> list[float]:
    """The reward of each exit segment: ``exit_reward`` is one number for all, or a list of one per segment."""
    er = data.get("exit_reward", 1.0)
    if isinstance(er, list):
        if len(er) != n_exits:
            raise _err(where, "exit_reward", f"expected a number or a list of {n_exits} numbers (one per exit "
                       f"segment), got a list of {len(er)}")
        return [_number(where, f"exit_reward[{k}]", x, lo=-_REWARD_MAX, hi=_REWARD_MAX) for k, x in enumerate(er)]
    return [_number(where, "exit_reward", er, lo=-_REWARD_MAX, hi=_REWARD_MAX,
                    what=f"a number or a list of {n_exits} numbers (one per exit)")] * n_exits


def _read_exit_cells(where: str, geo: _Geometry, exits: Segments, seg_rewards: list[float],
                     constraints: dict[str, tuple[tuple[int, int], ...]]
                     ) -> tuple[list[tuple[int, int]], tuple[float, ...], dict[tuple[int, int], int]]:
    """``(exit cells, their rewards, cell -> the exit segment that claimed it first)``: a cell claimed by two
    segments with different rewards, or inside an obstacle, is refused."""
    exit_cells: list[tuple[int, int]] = []
    exit_src: list[int] = []
    first: dict[tuple[int, int], int] = {}  # cell -> the exit segment that claimed it first
    for k, seg in enumerate(exits):
        for c in sorted(geo.raster(where, f"exits[{k}]", [seg])):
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
    return exit_cells, exit_rewards, first


def _read_thresholds(where: str, data: dict[str, Any], constraints: dict[str, Any],
                     gamma: float) -> tuple[dict[str, float], float]:
    """``(b, default b)`` in expected-cost units (eq. (2.1)); ``b_units: occupancy`` divides by ``1 - gamma``."""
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
    return b, checked.get("default", 5e-3) * scale


def _read_drift(where: str, data: dict[str, Any], shape: tuple[int, int]) -> tuple[tuple[int, int], float] | None:
    """The wind ``((dx, dy), p)`` of the ``drift`` field, or None."""
    if data.get("drift") is None:
        return None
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
    return ((int(mv[0]), int(mv[1])), float(pd))


def _read_nu0(where: str, data: dict[str, Any], shape: tuple[int, int],
              first_exit: dict[tuple[int, int], int]) -> tuple[tuple[int, int], ...] | None:
    """The start cells of the ``nu0`` field (inside the grid, none an exit, none twice), or None."""
    if data.get("nu0") is None:
        return None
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
        if tuple(c) in first_exit:
            raise _err(where, f"nu0[{k}]", f"cell {tuple(c)} is an exit (absorbing: an episode starting there "
                       f"ends at once); start from a cell that is not an exit")
        if tuple(c) in seen:
            raise _err(where, f"nu0[{k}]", f"cell {tuple(c)} is listed twice; list each start cell once")
        seen.add(tuple(c))
        nu0_cells.append(tuple(c))
    return tuple(nu0_cells)


def _read_allow_jumps(where: str, data: dict[str, Any]) -> bool:
    """The ``allow_jumps`` flag (moves of more than one cell may pass over a constrained cell)."""
    allow_jumps = data.get("allow_jumps", False)
    if not isinstance(allow_jumps, bool):
        raise _err(where, "allow_jumps", f"expected true or false, got {fmt_value(allow_jumps)}")
    return allow_jumps


def _world_spec(data: dict[str, Any], *, gamma: float, gridsize: float, noise: float, geo: _Geometry,
                acts: list[list[int]], names: list[str], exit_rewards: tuple[float, ...], seg_rewards: list[float],
                b: dict[str, float], b_default: float, exits: Segments, obstacles: dict[str, Segments],
                nu0_cells: tuple[tuple[int, int], ...] | None, drift: tuple[tuple[int, int], float] | None,
                allow_jumps: bool) -> dict[str, Any]:
    """The normalised world dict (what :meth:`World.fingerprint` hashes and :meth:`World.to_dict` returns)."""
    spec = {
        "gamma": gamma, "gridsize": gridsize, "dimensions": [float(x) for x in geo.dims],
        "offset": [float(x) for x in geo.offset], "noise": noise, "actions": acts,
        "action_names": list(names), "reward_class": 0,
        "exit_reward": list(exit_rewards) if len(set(exit_rewards)) > 1 else (exit_rewards[0] if exit_rewards else 1.0),
        "b_values": {"default": b_default, **{c: b[c] for c in b}},
        "exits": [[[float(x) for x in p0], [float(x) for x in p1]] for p0, p1 in exits],
        "obstacles": {cid: [[[float(x) for x in p0], [float(x) for x in p1]] for p0, p1 in segs]
                      for cid, segs in obstacles.items()},
    }
    if isinstance(data.get("exit_reward", 1.0), list):
        spec["exit_reward"] = [float(x) for x in seg_rewards]
    if nu0_cells is not None:
        spec["nu0"] = [list(c) for c in nu0_cells]
    if drift is not None:  # only when present, so worlds without wind keep their fingerprint
        spec["drift"] = {"move": list(drift[0]), "probability": drift[1]}
    if allow_jumps:
        spec["allow_jumps"] = True
    for f in ("description", "source", "name"):
        if f in data:
            spec[f] = data[f]
    return spec
