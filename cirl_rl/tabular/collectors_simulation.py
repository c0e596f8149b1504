"""The simulation behind :func:`~cirl_rl.tabular.collectors.simulated_occupancy`: whole episodes of every run
side by side, one alias table per (run, state) over the ``A * M`` outcomes ``(a_t, s_{t+1})``, and the renewal
estimate of the occupancy ``mu[*R, S, A]`` (eq. (2.9)) from their discounted visits and exit tails (the
estimator of :func:`~cirl_rl.model.estimation.empirical_occupancy`).

A step of all live episodes is ~10 numpy ops on flat arrays (:func:`_simulate`, the hot loop): one raw
64-bit draw per episode, two gathers (threshold, next row), a ``bincount`` of the drawn cells weighted by
``gamma^t`` and the dropping of the episodes that ended.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..model.cmdp import TabularCMDP
from .collectors_alias import _alias_rows, alias_table
from .env import TransitionTables

__all__: list[str] = []

#: the discounted mass below which an episode without truncation (max_steps=None) is stopped
_NO_TRUNCATION_TAIL = 1e-17


@dataclass(frozen=True)
class _OutcomeCells:
    """The drawable cells of every row ``r * S + s``: ``Kp`` cells (the ``K = A * M`` outcomes padded to a power
    of two, ``2^bits``), each drawn with its threshold ``thr`` (of ``2^32``) or else its alias; ``h = 2 * cell +
    take`` indexes the lookups ``nxt_of`` (the next row's first cell, -1: an exit), ``r_of``, ``s_of``, ``a_of``,
    ``succ``, ``term``; ``run_first`` is each run's first cell, ``H`` the number of ``h``."""

    nR: int
    S: int
    A: int
    Kp: int
    hi_shift: np.uint32
    thr: np.ndarray
    nxt_of: np.ndarray
    run_first: np.ndarray
    H: int
    r_of: np.ndarray
    s_of: np.ndarray
    a_of: np.ndarray
    succ: np.ndarray
    term: np.ndarray


def _outcome_cells(tab: TransitionTables, p: np.ndarray) -> _OutcomeCells:
    """The alias cells of the joint law ``pi_r(a|s) P(s'|s, a)`` of every row, for the policy ``p[nR, S, A]``."""
    nR, S, A = p.shape
    M = tab.M
    K = A * M                                               # outcomes (a, k) of a row (r, s)
    bits = max(1, (K - 1).bit_length())
    Kp = 1 << bits                                          # padded to a power of two: cell = top bits
    joint = np.zeros((nR * S, Kp))
    joint[:, :K] = (p[..., None] * tab.prob.numpy().reshape(1, S, A, M)).reshape(nR * S, K)
    prob, alias = _alias_rows(joint)
    # a draw: one raw 64-bit word, seen as two 32-bit halves; the high half's top bits pick the cell
    # c = row * Kp + i, the low half keeps it (take = 1: the cell's own outcome) if below the cell's threshold
    # prob * 2^32, else gives its alias (take = 0); h = 2 * c + take indexes everything after that. A full
    # cell is its own alias, so its threshold 2^32 - 1 changes nothing; others are exact to 2^-32.
    hi_shift = np.uint32(32 - bits)
    thr = np.minimum(np.rint(prob.reshape(-1) * 2.0 ** 32), 2.0 ** 32 - 1).astype(np.uint32)
    cell = np.arange(nR * S * Kp).reshape(nR * S, Kp)
    outcome = np.stack([alias + (cell - cell % Kp), cell], -1).reshape(-1)     # h -> global outcome cell
    a_of = (outcome % Kp) // M                                                  # padding cells: never drawn
    k_of = np.minimum(outcome % Kp, K - 1) % M
    row_of = outcome // Kp                                                      # r * S + s
    s_of, r_of = row_of % S, row_of // S
    sa = np.minimum(s_of * A + a_of, S * A - 1)
    jl = sa * M + k_of                                                          # TransitionTables outcome
    succ, term = tab.succ.numpy()[jl], tab.terminated.numpy()[jl]
    H = 2 * nR * S * Kp
    if H >= 2 ** 31:
        raise ValueError(f"simulated_occupancy: {nR} runs x {S} states x {Kp} outcomes is too large a table")
    nxt_of = np.where(term, -1, (r_of * S + succ) * Kp).astype(np.int32)       # next row's first cell, -1: exit
    run_first = np.arange(nR + 1) * (S * Kp)                                     # each run's first cell
    return _OutcomeCells(nR=nR, S=S, A=A, Kp=Kp, hi_shift=hi_shift, thr=thr, nxt_of=nxt_of, run_first=run_first,
                         H=H, r_of=r_of, s_of=s_of, a_of=a_of, succ=succ, term=term)


def _horizon(max_steps: int | None, gamma: float) -> int:
    """Steps an episode may take: ``max_steps``, or (``None``) until ``gamma^t < 1e-17``."""
    if max_steps is not None:
        return int(max_steps)
    return max(1, math.ceil(math.log(_NO_TRUNCATION_TAIL) / math.log(gamma))) if gamma > 0 else 1


def _simulate(cells: _OutcomeCells, nu0: np.ndarray, nu_states: np.ndarray, n_transitions: int, T: int,
              gamma: float, seed: int, n_envs: int) -> tuple[np.ndarray, np.ndarray]:
    """Rounds of ``n_envs`` whole episodes per run from ``s_0 ~ nu0`` until each run has used ``n_transitions``
    transitions: ``(acc[H], episodes[nR])``, the discounted draws ``sum_t gamma^t #(draws h at step t)`` and
    the episodes started per run. The hot loop: one step of all live episodes is ~10 numpy ops."""
    nR, S, Kp, H = cells.nR, cells.S, cells.Kp, cells.H
    hi_shift, thr, nxt_of, run_first = cells.hi_shift, cells.thr, cells.nxt_of, cells.run_first
    g_pow = gamma ** np.arange(T, dtype=np.float64)
    nu_prob, nu_alias = alias_table(nu0)
    nu_alias = nu_states[nu_alias]
    rng = np.random.Generator(np.random.PCG64(int(seed)))
    bitgen = rng.bit_generator
    width = max(1, int(n_envs))

    acc = np.zeros(H)                                       # sum_t gamma^t #(draws h at step t)
    used = np.zeros(nR, dtype=np.int64)                     # transitions per run
    episodes = np.zeros(nR, dtype=np.int64)
    mean_len = np.full(nR, float(T))                        # before any episode: the longest possible
    tmp = np.empty(H)
    first = True
    while True:
        E = np.clip(np.floor((n_transitions - used) / mean_len), 0, width).astype(np.int64)
        if first:
            E = np.maximum(E, 1)                            # at least one episode per run
            first = False
        if not E.any():
            break
        v = rng.random(int(E.sum())) * len(nu_prob)
        i = np.minimum(v.astype(np.int64), len(nu_prob) - 1)
        s0 = np.where(v - i < nu_prob[i], nu_states[i], nu_alias[i])
        # live episodes' first cell of their row, in run order (dropping the ended ones keeps the order)
        base = ((np.repeat(np.arange(nR) * S, E) + s0) * Kp).astype(np.int32)
        live = np.zeros(nR + 1, dtype=np.int64)
        for t in range(T):
            if base.size == 0:
                break
            live += np.searchsorted(base, run_first)        # the runs' boundaries (base is partitioned by run)
            raw = bitgen.random_raw(base.size).view(np.uint32)
            h = base + (raw[1::2] >> hi_shift)              # the cell (int64)
            take = raw[0::2] < np.take(thr, h)
            h += h
            h += take
            c = np.bincount(h, minlength=H)
            np.multiply(c, g_pow[t], out=tmp)
            acc += tmp
            nxt = np.take(nxt_of, h)
            base = np.compress(nxt >= 0, nxt)
        used += np.diff(live)                               # transitions of each run in this round
        episodes += E
        mean_len = used / np.maximum(episodes, 1)
    return acc, episodes


def _renewal_occupancy(cells: _OutcomeCells, acc: np.ndarray, episodes: np.ndarray, gamma: float) -> np.ndarray:
    """``mu[nR, S, A]``: the ``(1 - gamma)``-weighted visits of every ``(r, s, a)`` plus each exit's tail
    ``gamma^(t+1)`` spread over its actions, over the episodes started (eq. (2.9), the renewal ratio)."""
    nR, S, A = cells.nR, cells.S, cells.A
    r_of, s_of, a_of, succ, term = cells.r_of, cells.s_of, cells.a_of, cells.succ, cells.term
    # h -> (r, s, a) visits and exit tails (the estimator of estimation.empirical_occupancy)
    ok = acc > 0
    mu = np.bincount((r_of * S + s_of)[ok] * A + a_of[ok], (1 - gamma) * acc[ok], minlength=nR * S * A)
    ex = ok & term
    tail = np.bincount(r_of[ex] * S + succ[ex], gamma * acc[ex], minlength=nR * S)
    mu = mu.reshape(nR, S, A) + tail.reshape(nR, S, 1) / A
    mu /= episodes.reshape(nR, 1, 1)
    return mu


def _simulated_occupancy(cmdp: TabularCMDP, pi: torch.Tensor, n_transitions: int, max_steps: int | None,
                         seed: int, n_envs: int, frames: int) -> torch.Tensor:
    """Whole episodes of all runs side by side (see :func:`simulated_occupancy`); ``frames`` is unused."""
    lead = pi.shape[:-2]
    S, A, gamma = cmdp.n_states, cmdp.n_actions, float(cmdp.gamma)
    if tuple(pi.shape[-2:]) != (S, A):
        raise ValueError(f"simulated_occupancy: the policy table is {list(pi.shape)}, expected [*R, {S}, {A}]")
    nR = math.prod(lead)
    p = pi.detach().cpu().reshape(nR, S, A).numpy()
    if not (p >= 0).all() or not (p.sum(-1) > 0).all():
        raise ValueError("simulated_occupancy: the policy has a negative or NaN entry, or gives probability 0 "
                         "to every action of some state")
    tab = TransitionTables(cmdp)
    cells = _outcome_cells(tab, p)
    T = _horizon(max_steps, gamma)
    nu_states = tab.nu_states.numpy()
    acc, episodes = _simulate(cells, cmdp.nu0.numpy()[nu_states], nu_states, n_transitions, T, gamma, seed, n_envs)
    mu = _renewal_occupancy(cells, acc, episodes, gamma)
    return torch.from_numpy(mu).view(*lead, S, A)
