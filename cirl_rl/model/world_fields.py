"""The one check of every world-file field: :class:`WorldError` (the message names the file, the field and
the fix), the bounds on a world file's numbers, and the readers of a number, a point and a list of segments.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core.io import InputError, fmt_num, fmt_value

__all__ = ["WorldError"]


class WorldError(InputError):
    """A world file or dict is malformed. The message names the file, the field and the fix."""


def _err(where: str, fld: str, msg: str) -> WorldError:
    return WorldError(f"{where}: field '{fld}': {msg}")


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
