"""The alias method (Walker, Vose) the tabular samplers draw from: :func:`alias_table` for one probability
vector (the start distribution ``nu0``) and ``_alias_rows``, every row of a table at once (the joint law of
``(a_t, s_{t+1})`` per (run, state) in :func:`~cirl_rl.tabular.collectors.simulated_occupancy`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["alias_table"]


def alias_table(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Walker/Vose alias table of a probability vector ``p[n]`` (all entries > 0).

    Sampling: ``v = u * n``, ``i = floor(v)``; return ``i`` if ``v - i < prob[i]`` else ``alias[i]``.
    Exact for a uniform ``u``; O(n) once, then O(1) per draw.
    """
    n = len(p)
    q = np.asarray(p, dtype=np.float64) * n / np.sum(p)
    prob, alias = np.ones(n), np.arange(n)
    small = [i for i in range(n) if q[i] < 1.0]
    large = [i for i in range(n) if q[i] >= 1.0]
    while small and large:
        s, l = small.pop(), large.pop()
        prob[s], alias[s] = q[s], l
        q[l] -= 1.0 - q[s]
        (small if q[l] < 1.0 else large).append(l)
    return prob, alias  # leftovers keep prob 1 (round-off)


def _alias_rows(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Alias tables of every row of ``p[n, K]`` (entries >= 0, each row's sum > 0), vectorised over rows.

    Returns ``(prob[n, K], alias[n, K])``: cell ``i`` of row ``r`` is drawn with probability ``1 / K``,
    then gives ``i`` with probability ``prob[r, i]`` and ``alias[r, i]`` otherwise. Each of the ``K - 1``
    rounds pairs, in every row, the smallest free cell with the largest (Vose's pairing); zero-probability
    cells get ``prob = 0``, so they are never drawn.
    """
    n, K = p.shape
    q = p * (K / p.sum(-1, keepdims=True))
    prob, alias = np.ones((n, K)), np.tile(np.arange(K), (n, 1))
    free = np.ones((n, K), dtype=bool)
    rows = np.arange(n)
    for _ in range(K - 1):
        s = np.argmin(np.where(free, q, np.inf), -1)
        qs = q[rows, s]
        free[rows, s] = False
        big = np.argmax(np.where(free, q, -np.inf), -1)        # the free cells' mean is 1: q[big] >= 1
        small = qs < 1.0
        prob[rows, s] = np.where(small, qs, 1.0)
        alias[rows, s] = np.where(small, big, s)
        q[rows, big] -= np.where(small, 1.0 - qs, 0.0)         # stays >= qs >= 0
    return prob, alias
