"""The memory a world's transition law needs: :func:`memory_budget` (the bytes its tensors may take) and the
size check that refuses, before any allocation, a grid whose ``P[S, A, S]`` does not fit.
"""

from __future__ import annotations

import os

import numpy as np

from ..core.io import fmt_num
from .world_fields import WorldError, _err

__all__ = ["memory_budget"]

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
