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

This module loads a world (:func:`load_world`, :func:`world_from_dict`); the pieces live next to it:
:mod:`.world_grid` (:class:`World`, :func:`rasterise_segment`), :mod:`.world_fields` (:class:`WorldError`, the
numeric checks), :mod:`.world_memory` (:func:`memory_budget`, the size check), :mod:`.world_sections` (the
reader of each section of the file) and :mod:`.world_checks` (the checks of the built world).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..core.io import InputError, load_json_text, read_text
from .world_checks import _check_default_start, _check_exits_reachable, _check_no_jumps
from .world_fields import (  # noqa: F401
    _BIG,
    _GAMMA_MAX,
    _REWARD_MAX,
    WorldError,
    _err,
    _is_point,
    _number,
    _point,
    _segments,
)
from .world_grid import _TOL, World, rasterise_segment  # noqa: F401
from .world_memory import _P_COPIES, _bytes, _check_size, memory_budget  # noqa: F401
from .world_sections import (  # noqa: F401
    _ALLOWED_FIELDS,
    _REQUIRED_FIELDS,
    _read_actions,
    _read_allow_jumps,
    _read_drift,
    _read_exit_cells,
    _read_exit_rewards,
    _read_fields,
    _read_geometry,
    _read_nu0,
    _read_scalars,
    _read_segments,
    _read_thresholds,
    _world_spec,
)

__all__ = ["World", "WorldError", "load_world", "rasterise_segment", "world_from_dict"]
# (the noqa: F401 imports keep every name this module held before the split importable from here)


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


def world_from_dict(data: dict[str, Any], source: str = "<dict>", **overrides: Any) -> World:
    """Validate a world dict (see the module docstring) and rasterise it into a :class:`World`.

    Every number goes through one check (finite, in range, the field named); the size of the grid is
    checked against the memory its transition law needs before anything is allocated; cells claimed
    twice with different meanings (two exits with different rewards, a start cell on an exit) are refused.
    The sections are read in the file's order of dependence (:mod:`.world_sections`), so the first error
    a malformed file meets is always the same one.
    """
    where = source
    data = _read_fields(where, data, overrides)
    gridsize, noise, gamma, infer = _read_scalars(where, data)
    acts, names = _read_actions(where, data)
    obstacles, exits = _read_segments(where, data)
    geo = _read_geometry(where, data, infer, gridsize, len(acts), obstacles, exits)
    constraints = {cid: tuple(sorted(geo.raster(where, f"obstacles[{cid!r}]", segs))) for cid, segs in obstacles.items()}
    seg_rewards = _read_exit_rewards(where, data, len(exits))
    exit_cells, exit_rewards, first_exit = _read_exit_cells(where, geo, exits, seg_rewards, constraints)
    b, b_default = _read_thresholds(where, data, constraints, gamma)
    drift = _read_drift(where, data, geo.shape)
    nu0_cells = _read_nu0(where, data, geo.shape, first_exit)
    allow_jumps = _read_allow_jumps(where, data)
    spec = _world_spec(data, gamma=gamma, gridsize=gridsize, noise=noise, geo=geo, acts=acts, names=names,
                       exit_rewards=exit_rewards, seg_rewards=seg_rewards, b=b, b_default=b_default, exits=exits,
                       obstacles=obstacles, nu0_cells=nu0_cells, drift=drift, allow_jumps=allow_jumps)
    world = World(
        shape=geo.shape, gridsize=gridsize, origin=(float(geo.origin[0]), float(geo.origin[1])),
        actions=np.asarray(acts, dtype=np.int64), action_names=tuple(names), noise=noise,
        exits=tuple(exit_cells), exit_rewards=exit_rewards, constraints=constraints, b=b,
        gamma=gamma, nu0_cells=nu0_cells, spec=spec, source=source, drift=drift,
    )
    _check_default_start(world, where)
    if not allow_jumps:
        _check_no_jumps(world, where)
    _check_exits_reachable(world, where)
    return world
