"""The outcome tables of :class:`~cirl_rl.tabular.collectors.TabularCollector` and its draw of
``(a_t, s_{t+1})``: the static tables (successor cdfs, next rows, the start distribution's alias table, the
row blocks of the exploring envs), the per-batch cumulative tables of the live policy in the two layouts
(*columns*: the joint cdf ``before[g, a] + pi[g, a] * cdfP[s, a, k]``; *split*: the action, then the
successor; the same comparisons of the same float64 numbers, so the same draws) and the per-step draw.
Held as a mixin of the collector, so every table is an attribute of the collector as before.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .collectors_alias import alias_table
from .env import TransitionTables
from .policy import TabularPolicy

__all__: list[str] = []


class _OutcomeTables:
    """The tables and the draw of the fused sampler (see the module docstring); mixed into the collector,
    which sets ``cmdp``, ``policy``, ``batch_size``, ``B``, ``nR``, ``T``, ``_nblocks`` and ``_split``."""

    def _exploring_envs(self, policy, B: int) -> np.ndarray:
        """``[B]`` bool, the envs that explore, and ``self._explore`` (whether any does)."""
        # exploring envs (TabularPolicy.explore_eps > 0): the trailing explore_envs of the last batch
        # dim act with (1 - eps) pi + eps / A. They get their own block of rows in the tables
        # (block nR + r for run r), so the step loop is the same for every env.
        p = policy
        self._explore = isinstance(p, TabularPolicy) and bool(np.any(p.explore_eps > 0)) and p.explore_envs != 0
        n_last = self.batch_size[-1] if len(self.batch_size) else 1
        if self._explore:
            n_exp = n_last if p.explore_envs is None else min(int(p.explore_envs), n_last)
            explores = (np.arange(B) % n_last) >= n_last - n_exp
        else:
            explores = np.zeros(B, dtype=bool)
        return explores

    def _build_tables(self, tab: TransitionTables) -> None:
        """The static tables of the layout ``self._split`` chose, from the CMDP's transition tables."""
        S, A, nb, B, nR = self.cmdp.n_states, self.cmdp.n_actions, self._nblocks, self.B, self.nR
        self._tab = tab
        M, K = tab.M, tab.K
        self._S, self._A, self._M, self._K, self._AM = S, A, M, K, A * M
        # static tables, numpy (outcome index jl = s * A * M + a * M + k, the TransitionTables order)
        prob = tab.prob.numpy().reshape(S, A, M)
        self._last_k = (prob > 0).sum(-1) - 1                                       # [S, A]
        # within-(s, a) cdf of the successors, exactly 1 from the last successor on (padding included)
        cdfP = np.where(np.arange(M) >= self._last_k[..., None], 1.0, prob.cumsum(-1))
        if self._split:
            # successor thresholds cdfP[s, a, k] for k < M - 1, +inf from the last successor on (never counted);
            # one contiguous [S * A] vector per k (index s * A + a), gathered per env
            inf_tail = np.where(np.arange(M - 1) >= self._last_k[..., None], np.inf, cdfP[..., : M - 1])
            self._succ_thr = np.ascontiguousarray(inf_tail.reshape(S * A, M - 1).T)   # [M-1, S*A]
            self._act_thr = np.empty((A - 1, nb * S))                                # per batch: before[g, a + 1]
            self._before = np.empty((nb, S, A))
        else:
            last_full = np.tile((A - 1) * M + self._last_k[:, -1], nb)                # last outcome, pi > 0
            self._cdfP_T = np.ascontiguousarray(cdfP.transpose(1, 2, 0))            # [A, M, S]
            self._tail_full = np.arange(A * M)[:, None] >= last_full[None, :]        # [A*M, nb*S]
            self._cdf_buf = np.empty((A, M, nb, S))
        self._succ = tab.succ.numpy()
        self._term = tab.terminated.numpy()
        self._reward = tab.reward.numpy()
        self._cost = tab.cost.numpy()
        self._action_of = (np.arange(S * self._AM) // M) % A
        self._state_of = np.arange(S * self._AM) // self._AM
        self._run_of_env = np.arange(B) // (B // nR)
        self._block_of_env = self._run_of_env + nR * self._explores                  # row block of env b
        self._roff = self._block_of_env * S                                          # its rows' offset
        self._roff_am = self._roff * self._AM                                        # its outcomes' offset
        # next state s' per local outcome s * A * M + c, -1 on entering an exit; the column layout's global table
        # holds the next global row g' = block * S + s' per (global row, outcome) (small there: one lookup less)
        self._code_local = np.where(self._term, -1, self._succ)                      # [S * A * M]
        if not self._split:
            code, rows = self._code_local.reshape(1, S, self._AM), np.arange(nb).reshape(nb, 1, 1) * S
            self._code_flat = np.where(code < 0, -1, code + rows).reshape(-1)
        self._t1 = np.arange(1, self.T + 1).reshape(self.T, 1)
        self._build_start(tab)

    def _build_start(self, tab: TransitionTables) -> None:
        """The alias table of ``nu0`` over its support (:meth:`_sample_start`)."""
        nu_prob, nu_alias = alias_table(self.cmdp.nu0.numpy()[tab.nu_states.numpy()])
        self._nu_states, self._nu_prob = tab.nu_states.numpy(), nu_prob
        self._nu_alias_states = self._nu_states[nu_alias]
        self._nu_uniform = bool((nu_prob >= 1.0).all())

    # ------------------------------------------------------------------ policy and tables
    def _policy_table(self) -> torch.Tensor:
        p = self.policy
        return p.log_probs if isinstance(p, TabularPolicy) else torch.as_tensor(p)

    def _policy_probs(self) -> np.ndarray:
        """``pi[nR, S, A]`` float64 from the live policy (greedy rows one-hot)."""
        p, S, A = self.policy, self.cmdp.n_states, self.cmdp.n_actions
        if isinstance(p, TabularPolicy):
            lp = p.log_probs.detach().cpu().numpy()
            pi = np.eye(A)[lp.argmax(-1)] if p.is_greedy() else np.exp(lp.astype(np.float64))
        else:
            pi = torch.as_tensor(p).detach().cpu().numpy().astype(np.float64)
        if pi.shape[-2:] != (S, A):
            raise ValueError(f"TabularCollector: the policy table is {list(pi.shape)}, expected [*R, {S}, {A}] "
                             f"to match the CMDP")
        if math.prod(pi.shape[:-2]) != self.nR:
            raise ValueError(f"TabularCollector: the policy's run dims changed to {list(pi.shape[:-2])}; "
                             f"build a new collector for a new batch layout")
        return pi.reshape(self.nR, S, A)

    def _behaviour_probs(self) -> np.ndarray:
        """``[nb, S, A]``: the policy's rows, then (exploring envs) ``(1 - eps) pi + eps / A``."""
        pi = self._policy_probs()
        if not self._explore:
            return pi
        p = self.policy
        return np.concatenate([pi, pi if p.is_greedy() else p.behaviour_probs(pi)])  # greedy: no exploration

    def _cumulative(self, pi: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``out[..., a] = pi[..., 0] + ... + pi[..., a - 1]`` (``0`` for ``a = 0``), added left to right.

        The one place where the mass of the earlier actions is summed: both layouts read it, so their
        thresholds are the same float64 numbers (``np.cumsum`` is slower on these small trailing axes).
        """
        out[..., 0] = 0.0
        for a in range(1, self._A):
            np.add(out[..., a - 1], pi[..., a - 1], out=out[..., a])
        return out

    def _last_positive(self, pi: np.ndarray) -> np.ndarray | None:
        """``a_last[nb, S]``, the last action of positive probability of each row, or ``None`` if all are."""
        positive = pi > 0
        if positive.all():                                                           # softmax policies
            return None
        if not positive.any(-1).all():
            raise ValueError("TabularCollector: the policy gives probability 0 to every action of some state")
        return self._A - 1 - np.argmax(positive[..., ::-1], -1)

    def _joint_cdf(self) -> np.ndarray:
        """``cdf[A * M, nb * S]`` (column layout): per global row ``g``, the cdf of ``pi(a|s) P(s'|s,a)``
        over the outcomes ``(a, k)``, ``before[g, a] + pi[g, a] * cdfP[s, a, k]``.

        From the row's last positive outcome on the entries are 2, so ``#(cdf <= u)`` for ``u < 1``
        is always an outcome of positive probability (never padding, never a zero-probability action).
        """
        pi = self._behaviour_probs()                                                 # [nb, S, A]
        a_last = self._last_positive(pi)
        piT = np.ascontiguousarray(pi.transpose(2, 0, 1))                            # [A, nb, S]
        before = self._cumulative(pi, np.empty_like(pi)).transpose(2, 0, 1)          # [A, nb, S]
        buf = self._cdf_buf                                                          # [A, M, nb, S], reused
        np.multiply(piT[:, None], self._cdfP_T[:, :, None, :], out=buf)
        np.add(buf, before[:, None], out=buf)
        cdf = buf.reshape(self._AM, -1)
        if a_last is None:
            tail = self._tail_full
        else:
            last = (a_last * self._M + self._last_k[np.arange(self._S), a_last]).reshape(-1)
            tail = np.arange(self._AM)[:, None] >= last[None, :]
        np.copyto(cdf, 2.0, where=tail)
        return cdf

    def _split_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The split layout's per-batch tables: ``(act_thr[A - 1, nb * S], before[nb * S * A], pi[nb * S * A])``.

        The joint cdf of the column layout is ``before[g, a] + pi[g, a] * cdfP[s, a, k]``, nondecreasing along
        ``(a, k)``, and its entry at ``a``'s last successor is ``before[g, a + 1]`` (the same float sum). So its
        count ``c = #(cdf[g] <= u)`` factors exactly as ``c = a * M + k`` with

        - ``a = #(act_thr[:, g] <= u)``, ``act_thr[a', g] = before[g, a' + 1]`` for ``a' < a_last[g]`` and ``+inf``
          from the last positive action on (the joint table's tail of 2s): an action of positive probability;
        - ``k = #(before[g, a] + pi[g, a] * succ_thr[:, s * A + a] <= u)``, where the static ``succ_thr`` is
          ``cdfP`` with ``+inf`` from the last successor on (``pi[g, a] > 0``, so never a NaN).

        A step then gathers ``A - 1`` action thresholds per env from a table a quarter of the joint one, and
        ``M - 1`` successor thresholds from a table of ``S * A * (M - 1)`` shared by all runs (cache-resident),
        instead of the ``A * M`` entries of a ``nb * S * A * M`` table (9.2 MB of float64 at ``R = 1000`` on the
        6x6 world with its exploring envs, ``nb = 2000``, rebuilt every batch: out of cache).
        """
        pi = self._behaviour_probs()                                                 # [nb, S, A]
        a_last = self._last_positive(pi)
        before = self._cumulative(pi, self._before)
        A, thr = self._A, self._act_thr
        np.copyto(thr, before.reshape(-1, A)[:, 1:].T)
        if a_last is not None:
            np.copyto(thr, np.inf, where=np.arange(A - 1)[:, None] >= a_last.reshape(1, -1))
        return thr, before.reshape(-1), np.ascontiguousarray(pi).reshape(-1)

    def _sample_start(self, u: np.ndarray) -> np.ndarray:
        """``s_0 ~ nu0`` by the alias method, from uniforms ``u[...]`` in [0, 1)."""
        v = u * len(self._nu_prob)
        i = np.minimum(v.astype(np.int64), len(self._nu_prob) - 1)
        if self._nu_uniform:  # every alias cell is full: the draw is states[floor(u n)]
            return self._nu_states[i]
        return np.where(v - i < self._nu_prob[i], self._nu_states[i], self._nu_alias_states[i])

    def _outcome_fn(self):
        """``draw(g, u, out)``: env ``b``'s drawn outcome ``c[b] = a * M + k`` of its row ``g[b]``, for this batch's
        policy, as an index into the layout's next-row table: global ``out = g * A * M + c`` into ``_code_flat``
        (columns; small tables) or local ``out = s * A * M + c`` into ``_code_local`` (split: the global table is as
        large as the joint cdf, 9.2 MB of int64 at ``R = 1000``, one cache miss per env and step)."""
        B, AM = self.B, self._AM
        small = AM < 256
        if not self._split:
            cdf = self._joint_cdf()
            hit = np.empty((AM, B), dtype=bool)                                      # [A*M, B]
            hits = hit.view(np.uint8) if small else hit                             # count on uint8 when it fits
            cnt = np.empty(B, dtype=np.uint8 if small else np.int64)
            col = np.empty((AM, B))

            def draw(g, u, out):
                np.take(cdf, g, axis=1, out=col, mode="clip")
                np.less_equal(col, u, out=hit)
                np.add.reduce(hits, axis=0, dtype=cnt.dtype, out=cnt)
                np.multiply(g, AM, out=out)
                return np.add(out, cnt, out=out)
            return draw

        act_thr, before, pi = self._split_tables()
        succ_thr, A, M = self._succ_thr, self._A, self._M
        roff_a = self._roff * A
        f = np.empty(B)
        b, p = np.empty(B), np.empty(B)
        ha = np.empty((A - 1, B), dtype=bool)
        hk = np.empty((M - 1, B), dtype=bool)
        na = np.empty(B, dtype=np.uint8 if A < 256 else np.int64)
        nk = np.empty(B, dtype=np.uint8 if M < 256 else np.int64)
        sa = np.empty(B, dtype=np.int64)
        ua, uk = (ha.view(np.uint8), hk.view(np.uint8))

        def draw(g, u, out):
            for a in range(A - 1):                                                   # the action
                np.take(act_thr[a], g, out=f, mode="clip")
                np.less_equal(f, u, out=ha[a])
            np.add.reduce(ua, axis=0, dtype=na.dtype, out=na)
            np.multiply(g, A, out=out)
            np.add(out, na, out=out)                                                 # j = g * A + a
            np.take(before, out, out=b, mode="clip")
            np.take(pi, out, out=p, mode="clip")
            np.subtract(out, roff_a, out=sa)                                         # s * A + a
            for k in range(M - 1):                                                   # the successor
                np.take(succ_thr[k], sa, out=f, mode="clip")
                np.multiply(f, p, out=f)
                np.add(f, b, out=f)
                np.less_equal(f, u, out=hk[k])
            np.add.reduce(uk, axis=0, dtype=nk.dtype, out=nk)
            np.multiply(sa, M, out=out)
            return np.add(out, nk, out=out)                                          # (s * A + a) * M + k
        return draw
