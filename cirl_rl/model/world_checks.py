"""The checks of a built :class:`~cirl_rl.model.world_grid.World` that need its cells: the default start
distribution is not empty, no move jumps over a constrained cell for free, and some exit is reachable from the
start cells.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .world_fields import _err
from .world_grid import World, rasterise_segment

__all__: list[str] = []


def _check_default_start(world: World, where: str) -> None:
    """Without ``nu0`` the start is uniform over the free cells: some cell must be neither an exit nor
    constrained."""
    if not world.free_mask().any() and world.nu0_cells is None:
        raise _err(where, "obstacles", "every cell is an exit or constrained, so the default nu0 is empty; "
                   "free some cells or give nu0 explicitly")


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
