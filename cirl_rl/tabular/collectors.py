"""``TabularCollector``: whole batches of tabular trajectories in a few fused tensor ops per step.

A drop-in for ``torchrl.collectors.Collector(TabularEnv(cmdp, batch_size=[R, N], max_steps=...),
policy, frames_per_batch=R * N * T)`` when the env is a :class:`~cirl_rl.model.cmdp.TabularCMDP`: it
yields TensorDicts with exactly the same keys, shapes, dtypes, batch dims ``[R, N, T]`` and dim
names (``[None, None, "time"]``), keeps the env state across batches the same way (auto-reset
after ``done``, ``step_count`` and ``("collector", "traj_ids")`` continue across batches), and
samples the same process -- but never calls ``EnvBase.step``, the policy module or ``step_mdp``.

How (per batch of ``T`` steps, ``B = R * N`` envs, ``S`` states, ``A`` actions, at most ``M``
successors per row of ``P``; ``g = r * S + s`` is env ``b``'s row in the run-stacked tables):

1. the joint law of ``(a_t, s_{t+1})`` given ``(r, s_t)``, ``pi_r(a | s) P(s'|s, a)``, is the cumulative
   ``before[g, a] + pi[g, a] * cdfP[s, a, k]`` over the outcomes ``c = a * M + k`` (``before[g, a]``: the mass of
   the actions before ``a``), float64, from the live policy, once per batch;
2. all ``2 * T * B`` uniforms of the batch come from one call to the collector's numpy
   generator (PCG64), and all candidate reset states ``s_0 ~ nu0`` from them by the alias method;
3. each step draws ``c = #(cdf[g] <= u)`` for every env in one of two layouts that make the same comparisons
   of the same numbers (so the same draws, tested):

   - *columns* (tables up to ``_SPLIT_LAYOUT_BYTES``, ``R`` up to ~30 on the 6x6 world): the whole table
     ``cdf[A * M, R * S]``, one column per row ``g``; gather each env's column, compare, count: few numpy ops;
   - *split* (larger tables): the action first, ``a = #(before[g, 1:] <= u)``, then the successor,
     ``k = #(before[g, a] + pi[g, a] * cdfP[s, a, :] <= u)``, where ``cdfP`` (``S * A * M``) is shared by all
     runs (see :meth:`TabularCollector._split_tables` for why this is the joint count exactly). The per-batch
     table is ``R * S * A`` instead of ``R * S * A * M`` and the per-step gathers stay in cache: at ``R = 1000``
     the joint table was 9.2 MB (and the global next-row table as much), rebuilt every batch and gathered at
     random, and the per-run time grew with ``R`` (``bench/bench_sweep.py --part scaling``);

   one lookup then gives the next row (-1 on entering an exit), ``done = next < 0 or step_count + 1 >=
   max_steps``, and done envs jump to their pre-drawn reset row;
4. everything else -- action, next observation, reward with the exit tail, constraint cost,
   ``terminated``/``truncated``/``done``, trajectory ids -- is looked up or scanned in bulk after
   the loop, and wrapped (zero-copy) into the TensorDict.

The inner loop works on numpy views of the torch buffers: for arrays of a few hundred
elements an op costs ~0.5-3 us in numpy against ~2-5 us in torch, and the per-step op count is
what bounds the time at small ``R`` (at large ``R`` it is the passes over memory: the gathers use ``np.take``
without bounds checks, ~2x faster than fancy indexing, and the split layout keeps them in cache). Measured in
``bench/bench_env.py``: a batch ``R=10, N=20, T=10`` on the 6x6 world takes ~0.38 ms with the full layout and
~0.28 ms with ``minimal=True`` on a busy 2-core CPU, against ~5.5 ms for ``Collector`` over ``TabularEnv``;
about 0.15 ms of the full layout is wrapping the 17 result arrays into nested TensorDicts and the trajectory-id
scan. The table build of step 1 is ``O(R * S * A * M)`` (columns; ~0.03 ms on the 6x6 world, ~0.15 ms on the
496-state lab maze) or ``O(R * S * A)`` (split).
Everything runs on the CPU and no op uses torch's intra-op threads.

The env semantics are those of :class:`~cirl_rl.tabular.env.TabularEnv` (termination on
entering an exit with the exit tail ``gamma / (1 - gamma) * mean_a r(exit, a)`` in the reward,
truncation when ``step_count`` reaches ``max_steps``). The randomness is not the same stream as
``Collector`` + ``TabularEnv`` (the draws are batched differently), so the two agree in
distribution, not sample by sample.

Yielded layout (``minimal=False``), ``[R, N, T]`` = ``(*batch_size, frames_per_batch)``::

    observation              int64   [R, N, T]      s_t
    action                   int64   [R, N, T]      a_t ~ pi(. | s_t)
    step_count               int64   [R, N, T, 1]   t within the episode (0 at its start)
    constraint_cost          float32 [R, N, T, K]   previous step's cost (0 at an episode start)
    done/terminated/truncated bool   [R, N, T, 1]   all False (the carrier after auto-reset)
    position                 float32 [R, N, T, 2]   only with positions=True
    <log_prob_key>           float   [R, N, T]      only if the TabularPolicy has return_log_prob
    ("collector", "traj_ids") int64  [R, N, T]      only with track_traj_ids=True
    ("next", "observation")  int64   [R, N, T]      s_{t+1} (the exit itself when terminated)
    ("next", "reward")       float32 [R, N, T, 1]   r(s_t, a_t) (+ exit tail)
    ("next", "constraint_cost") float32 [R, N, T, K]  Psi(s_t, a_t) (+ exit tail of Psi)
    ("next", "step_count")   int64   [R, N, T, 1]   step_count + 1
    ("next", "terminated"/"truncated"/"done") bool [R, N, T, 1]
    ("next", "position")     float32 [R, N, T, 2]   only with positions=True

``minimal=True`` returns only ``observation``, ``action``, ``step_count``, ``("next",
"observation")``, ``("next", "terminated")``, ``("next", "done")`` and ``("next",
"constraint_cost")`` (same shapes and dtypes, no dim names).

Examples:
    >>> from cirl_rl.model.cmdp import TabularCMDP
    >>> from cirl_rl.model.world import load_world
    >>> from cirl_rl.tabular.policy import TabularPolicy
    >>> cmdp = TabularCMDP.from_world(load_world("envs/gridworld_6x6.json"))
    >>> pi = TabularPolicy.uniform(R=10, S=cmdp.n_states, A=cmdp.n_actions)
    >>> collector = TabularCollector(cmdp, pi, batch_size=[10, 20], frames_per_batch=10,
    ...                              max_steps=100, seed=0, total_frames=10 * 20 * 10 * 3)
    >>> [td.batch_size for td in collector]
    [torch.Size([10, 20, 10]), torch.Size([10, 20, 10]), torch.Size([10, 20, 10])]
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from ..model.cmdp import TabularCMDP
from .env import TransitionTables
from .policy import TabularPolicy

__all__ = ["TabularCollector", "alias_table", "collector_state", "load_collector_state", "make_torchrl_collector",
           "simulated_occupancy"]

_DT = torch.float64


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


class TabularCollector:
    """Sample ``[R, N, T]`` batches of a tabular CMDP under a tabular policy, without ``EnvBase``:
    the batches of eq. (2.17) and (2.18), and the exploring envs' own row block when the policy explores.

    Args:
        cmdp: the CMDP to sample.
        policy: a :class:`~cirl_rl.tabular.policy.TabularPolicy` with ``log_probs[*R, S, A]`` (its
            ``deterministic`` flag, the torchrl exploration type and ``return_log_prob`` are
            honoured), or a probability tensor ``[*R, S, A]``. Either is re-read at every batch,
            so updating it (in place or with ``set_log_probs``) needs no
            :meth:`update_policy_weights_`.
        batch_size: env batch ``[*R, *N]``; its leading dims must equal the policy's run dims
            ``R`` (a ``[S, A]`` policy is shared by all envs).
        frames_per_batch: ``T``, steps (frames) *per env* in one batch. Note that TorchRL's
            ``Collector`` counts the frames of all envs: the matching ``Collector`` gets
            ``frames_per_batch=prod(batch_size) * T`` (see :func:`make_torchrl_collector`).
        total_frames: stop iterating after this many transitions (``-1``: endless), counted like
            ``Collector`` (``prod(batch_size) * T`` per batch).
        max_steps: truncate episodes when ``step_count`` reaches it (``None``: never).
        seed: seed of the collector's numpy generator (PCG64) (``None``: drawn from torch's global RNG).
        positions: also return ``"position"`` (metres; needs ``cmdp.world``).
        minimal: return only the minimal keys (see the module docstring).
        track_traj_ids: write ``("collector", "traj_ids")`` like ``Collector``.

    Raises:
        ValueError: if the policy's run dims do not match ``batch_size``, its ``S``/``A`` do not
            match the CMDP, or an argument is out of range.
    """

    def __init__(self, cmdp: TabularCMDP, policy: TabularPolicy | torch.Tensor, batch_size: Sequence[int], *,
                 frames_per_batch: int, total_frames: int = -1, max_steps: int | None = None,
                 seed: int | None = None, positions: bool = False, minimal: bool = False,
                 track_traj_ids: bool = True):
        self.cmdp = cmdp
        self.batch_size = torch.Size(batch_size)
        self.T = self.frames_per_batch = int(frames_per_batch)
        if self.T < 1:
            raise ValueError(f"TabularCollector: frames_per_batch (steps per env) must be >= 1, got {frames_per_batch}")
        if max_steps is not None and int(max_steps) < 1:
            raise ValueError(f"TabularCollector: max_steps must be a positive integer or None, got {max_steps!r}")
        if positions and cmdp.world is None:
            raise ValueError("TabularCollector: positions=True needs a CMDP built from a World "
                             "(TabularCMDP.from_world)")
        self.max_steps = None if max_steps is None else int(max_steps)
        self.total_frames = int(total_frames)
        self.positions, self.minimal, self.track_traj_ids = bool(positions), bool(minimal), bool(track_traj_ids)
        self.policy = policy
        S, A = cmdp.n_states, cmdp.n_actions
        R = self._policy_table().shape[:-2]
        if self.batch_size[: len(R)] != R:
            raise ValueError(
                f"TabularCollector: the policy has run dims R={list(R)} but batch_size is {list(self.batch_size)}; "
                f"batch_size must start with R (e.g. batch_size=[{', '.join(map(str, R))}, N]) or pass a [S, A] policy")
        self.B = B = self.batch_size.numel()
        if B == 0:
            raise ValueError("TabularCollector: batch_size has no envs")
        self.nR = nR = math.prod(R)
        self._policy_probs()  # validates S, A now rather than at the first batch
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
        self._explores = explores
        self._nblocks = nb = 2 * nR if self._explore else nR

        tab = TransitionTables(cmdp)
        self._tab = tab
        M, K = tab.M, tab.K
        self._S, self._A, self._M, self._K, self._AM = S, A, M, K, A * M
        # static tables, numpy (outcome index jl = s * A * M + a * M + k, the TransitionTables order)
        prob = tab.prob.numpy().reshape(S, A, M)
        self._last_k = (prob > 0).sum(-1) - 1                                       # [S, A]
        # within-(s, a) cdf of the successors, exactly 1 from the last successor on (padding included)
        cdfP = np.where(np.arange(M) >= self._last_k[..., None], 1.0, prob.cumsum(-1))
        # how the outcome is drawn (see _joint_cdf and _split_tables): small tables lay the joint cdf out as one
        # column per (run, state) (a column gather over A * M rows costs few numpy ops per step); large ones draw
        # the action and then the successor in two smaller cumulative tables ("split"). The same comparisons of
        # the same float64 numbers, so the same draws either way (tested).
        self._split = nb * S * A * M * 8 > _SPLIT_LAYOUT_BYTES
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
        self._block_of_env = self._run_of_env + nR * explores                         # row block of env b
        self._roff = self._block_of_env * S                                          # its rows' offset
        self._roff_am = self._roff * self._AM                                        # its outcomes' offset
        # next state s' per local outcome s * A * M + c, -1 on entering an exit; the column layout's global table
        # holds the next global row g' = block * S + s' per (global row, outcome) (small there: one lookup less)
        self._code_local = np.where(self._term, -1, self._succ)                      # [S * A * M]
        if not self._split:
            code, rows = self._code_local.reshape(1, S, self._AM), np.arange(nb).reshape(nb, 1, 1) * S
            self._code_flat = np.where(code < 0, -1, code + rows).reshape(-1)
        self._t1 = np.arange(1, self.T + 1).reshape(self.T, 1)
        nu_prob, nu_alias = alias_table(cmdp.nu0.numpy()[tab.nu_states.numpy()])
        self._nu_states, self._nu_prob = tab.nu_states.numpy(), nu_prob
        self._nu_alias_states = self._nu_states[nu_alias]
        self._nu_uniform = bool((nu_prob >= 1.0).all())
        self._pos = cmdp.world.state_positions().astype(np.float32) if positions else None
        self.batch_frames = B * self.T                                             # frames of all envs
        self._frames = 0
        self._next_traj = 0
        self.set_seed(seed if seed is not None else int(torch.empty((), dtype=torch.int64).random_().item()))
        self.reset()

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_env(cls, env, policy, *, frames_per_batch: int, **kwargs) -> TabularCollector:
        """The collector matching ``Collector(env, policy, frames_per_batch=env.batch_size.numel() * T)``
        for a :class:`~cirl_rl.tabular.env.TabularEnv` (same CMDP, batch, ``max_steps``, positions)."""
        kwargs.setdefault("max_steps", env.max_steps)
        kwargs.setdefault("positions", env.positions)
        return cls(env.cmdp, policy, env.batch_size, frames_per_batch=frames_per_batch, **kwargs)

    def set_seed(self, seed: int) -> int:
        """Reseed the collector's generator (the env state is kept; call :meth:`reset` too to restart)."""
        self.rng = np.random.Generator(np.random.PCG64(int(seed)))  # numpy: half the cost of torch.rand here
        return seed

    def reset(self) -> None:
        """Restart every env at ``s_0 ~ nu0`` with ``step_count = 0`` and fresh trajectory ids."""
        u = self.rng.random(self.B)
        self._g = self._sample_start(u) + self._roff                                 # global row r*S + s
        self._n = np.zeros(self.B, dtype=np.int64)                                    # step_count
        self._prev_cost = np.zeros((self.B, self._K), dtype=np.float32)
        self._traj = np.arange(self._next_traj, self._next_traj + self.B)
        self._next_traj += self.B

    def update_policy_weights_(self, *args, **kwargs) -> None:
        """No-op: the live policy table is read at every batch."""

    def shutdown(self) -> None:
        """No-op (nothing to release); for API parity with ``Collector``."""

    def state_dict(self) -> dict:
        """The generator and env state (rows, step counts, carried cost, trajectory ids, frames).

        With :meth:`load_state_dict` a resumed collector continues the exact same stream.
        """
        return {"rng_state": self.rng.bit_generator.state, "g": torch.from_numpy(self._g.copy()),
                "step_count": torch.from_numpy(self._n.copy()), "prev_cost": torch.from_numpy(self._prev_cost.copy()),
                "traj_ids": torch.from_numpy(self._traj.copy()), "next_traj": self._next_traj, "frames": self._frames}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved (same CMDP, batch and policy layout)."""
        if tuple(state["g"].shape) != (self.B,):
            raise ValueError(f"TabularCollector.load_state_dict: the state is for {state['g'].numel()} envs, "
                             f"this collector has {self.B}; build it with the same batch_size")
        self.rng.bit_generator.state = state["rng_state"]
        self._g = state["g"].numpy().copy()
        self._n = state["step_count"].numpy().copy()
        self._prev_cost = state["prev_cost"].numpy().copy()
        self._traj = state["traj_ids"].numpy().copy()
        self._next_traj, self._frames = int(state["next_traj"]), int(state["frames"])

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

    # ------------------------------------------------------------------ sampling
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

    def rollout(self) -> TensorDict:
        """Collect one batch ``[*batch_size, T]`` and advance the env state (see the module docstring)."""
        T, B = self.T, self.B
        split, roff = self._split, self._roff
        draw = self._outcome_fn()
        U = self.rng.random((2, T, B))
        g0 = self._sample_start(U[1]) + roff                                         # reset rows [T, B]
        X = np.empty((T + 1, B), dtype=np.int64)                                     # rows g_t
        X[0] = self._g
        N = np.empty((T + 1, B), dtype=np.int64)                                     # step_count
        N[0] = self._n
        G = np.empty((T, B), dtype=np.int64)                                         # outcome (see _outcome_fn)
        D = np.empty((T, B), dtype=bool)                                             # done
        code = self._code_local if split else self._code_flat
        last = None if self.max_steps is None else self.max_steps - 1               # truncate after it
        track = last is not None and int(self._n.max()) + T > last
        for t in range(T):
            g, d, x = X[t], D[t], X[t + 1]
            np.take(code, draw(g, U[0, t], G[t]), out=x, mode="clip")                # next row, -1: an exit
            np.less(x, 0, out=d)                                                     # entered an exit
            if split:
                x += roff                                                            # s' -> the env's row
            if track:
                # some episode can reach max_steps inside this batch: track step counts step by step
                n, nt = N[t + 1], N[t]
                d |= nt >= last                                                      # step_count + 1 >= max_steps
                np.add(nt, 1, out=n)
                n *= ~d
            np.copyto(x, g0[t], where=d)
        if not track:
            # no truncation possible in this batch: only exits end episodes, step counts follow in bulk
            t1 = self._t1                                                            # [T, 1]: t + 1
            latest = np.maximum.accumulate(np.where(D, t1, 0), axis=0)               # t + 1 of the latest reset
            np.copyto(N[1:], np.where(latest > 0, t1 - latest, N[0] + t1))
        out = self._assemble(X, N, G, D)
        self._g, self._n = X[T].copy(), N[T].copy()
        self._frames += self.batch_frames
        return out

    def _traj_ids(self, D: np.ndarray) -> np.ndarray:
        """``("collector", "traj_ids")[T, B]``: new ids in the order Collector assigns them (time, then env)."""
        new = np.where(D, self._next_traj + np.cumsum(D.reshape(-1)).reshape(D.shape) - 1, -1)
        cur = np.maximum(np.maximum.accumulate(new, axis=0), self._traj)              # id after step t
        ids = np.concatenate([self._traj[None], cur[:-1]])
        self._next_traj += int(D.sum())
        self._traj = cur[-1].copy()
        return ids

    def _assemble(self, X: np.ndarray, N: np.ndarray, G: np.ndarray, D: np.ndarray) -> TensorDict:
        T, K, B = self.T, self._K, self.B
        shp = (*self.batch_size, T)

        def tt(x: np.ndarray, *trail: int) -> torch.Tensor:
            return torch.from_numpy(x).view(*shp, *trail)

        jl = np.empty((B, T), dtype=np.int64)                                         # [B, T] local outcome
        np.subtract(G.T, 0 if self._split else self._roff_am[:, None], out=jl)
        # lookups in the small static tables: np.take without bounds checks (jl is in range) is ~2x fancy indexing
        obs = np.take(self._state_of, jl, mode="clip")
        act = np.take(self._action_of, jl, mode="clip")
        s2 = np.take(self._succ, jl, mode="clip")
        cost = np.take(self._cost, jl, axis=0, mode="clip")                           # [B, T, K]
        term = np.take(self._term, jl, mode="clip")
        done = np.ascontiguousarray(D.T)
        nb = np.ascontiguousarray(N[:-1].T)
        new = TensorDict._new_unsafe  # every entry is built here with the batch shape: skip the checks
        bs = torch.Size(shp)
        if self.minimal:
            nxt = new({"observation": tt(s2), "terminated": tt(term, 1), "done": tt(done, 1),
                       "constraint_cost": tt(cost, K)}, batch_size=bs)
            return new({"observation": tt(obs), "action": tt(act), "step_count": tt(nb, 1), "next": nxt},
                       batch_size=bs)
        names = [None] * (len(shp) - 1) + ["time"]
        n1 = nb + 1
        trunc = n1 >= ms if (ms := self.max_steps) is not None else np.zeros_like(term)
        prev = np.concatenate([self._prev_cost[:, None], cost[:, :-1]], 1)
        prev[nb == 0] = 0.0                                                          # cost after a reset
        self._prev_cost = np.where(D[-1][:, None], np.float32(0), cost[:, -1])
        nxt = {"observation": tt(s2), "reward": tt(self._reward[jl], 1), "constraint_cost": tt(cost, K),
               "step_count": tt(n1, 1), "terminated": tt(term, 1), "truncated": tt(trunc, 1), "done": tt(done, 1)}
        root = {"observation": tt(obs), "action": tt(act), "step_count": tt(nb, 1), "constraint_cost": tt(prev, K),
                # numpy zeros: calloc, no torch intra-op threads (which are slow on a busy 2-core CPU)
                **{k: tt(np.zeros((B, T), dtype=bool), 1) for k in ("done", "terminated", "truncated")}}
        if self._pos is not None:
            root["position"] = tt(self._pos[obs], 2)
            nxt["position"] = tt(self._pos[s2], 2)
        p = self.policy
        if isinstance(p, TabularPolicy) and p.return_log_prob:
            # the behaviour's log-probability, as TabularPolicy.forward writes it: the policy's own
            # table, and log((1 - eps) pi + eps / A) in the exploring envs unless the policy is greedy
            lp = p.log_probs.detach().reshape(self.nR, self._S * self._A).cpu().numpy()
            if self._explore:
                pi = np.exp(lp).reshape(self.nR, self._S, self._A)
                mixed = lp if p.is_greedy() else np.log(p.behaviour_probs(pi)).reshape(lp.shape).astype(lp.dtype)
                lp = np.concatenate([lp, mixed])
            root[p.log_prob_key] = tt(lp[self._block_of_env[:, None], obs * self._A + act])
        if self.track_traj_ids:
            ids = np.ascontiguousarray(self._traj_ids(D).T)
            root["collector"] = new({"traj_ids": tt(ids)}, batch_size=bs, names=names)
        root["next"] = new(nxt, batch_size=bs, names=names)
        return new(root, batch_size=bs, names=names)

    # ------------------------------------------------------------------ iteration
    def next(self) -> TensorDict:
        """Alias of :meth:`rollout` (``Collector.next`` parity)."""
        return self.rollout()

    def __iter__(self) -> Iterator[TensorDict]:
        while self.total_frames < 0 or self._frames < self.total_frames:
            yield self.rollout()

    def __len__(self) -> int:
        if self.total_frames < 0:
            raise TypeError("TabularCollector: len() of an endless collector (total_frames=-1)")
        return -(-self.total_frames // self.batch_frames)

    def __repr__(self) -> str:
        return (f"TabularCollector(S={self._S}, A={self._A}, batch_size={list(self.batch_size)}, T={self.T}, "
                f"max_steps={self.max_steps}, minimal={self.minimal})")


#: joint cdf tables above this size (``nb * S * A * M`` float64) take the split layout (TabularCollector._split_tables);
#: measured crossover on the 6x6 world between R = 30 (276 kB: equal) and R = 50 (461 kB: split 12 % faster);
#: at R = 100 split is 25 % faster, at R = 10 and 20 the columns 25 % and 15 %
_SPLIT_LAYOUT_BYTES = 1 << 18


def make_torchrl_collector(cmdp: TabularCMDP, policy: TabularPolicy, batch_size: Sequence[int], *,
                           frames_per_batch: int, total_frames: int = -1, max_steps: int | None = None,
                           seed: int | None = None, positions: bool = False, **collector_kwargs):
    """TorchRL's ``Collector`` over a :class:`~cirl_rl.tabular.env.TabularEnv`, with the arguments of
    :class:`TabularCollector` (``frames_per_batch`` is ``T``, steps per env).

    It yields the same layout as :class:`TabularCollector` (``[*batch_size, T]``); use it to cross-check
    the fused sampler or when TorchRL transforms are needed. ``auto_register_policy_transforms``
    defaults to False (TorchRL 0.14 otherwise warns about a missing ``InitTracker``).
    """
    from torchrl.collectors import Collector

    from .env import TabularEnv

    env = TabularEnv(cmdp, batch_size=batch_size, max_steps=max_steps, positions=positions, seed=seed)
    collector_kwargs.setdefault("auto_register_policy_transforms", False)
    return Collector(env, policy, frames_per_batch=env.batch_size.numel() * int(frames_per_batch),
                     total_frames=total_frames, **collector_kwargs)


def collector_state(collector) -> dict:
    """What resumes ``collector`` on the exact same stream: :meth:`TabularCollector.state_dict`, or for
    a :func:`make_torchrl_collector` collector TorchRL's own ``state_dict`` (frame and iteration
    counters), the env state it carries between batches (the current observations and step counts),
    the env's generator and the generator the :class:`~cirl_rl.tabular.policy.TabularPolicy` draws its
    actions from (torch's global one if it has none)."""
    if isinstance(collector, TabularCollector):
        return collector.state_dict()
    # plain dicts and tensors, so that checkpoints load with torch.load(weights_only=True)
    carrier = collector._carrier
    return {"torchrl": collector.state_dict(), "carrier": carrier.clone().to_dict(),
            "carrier_batch_size": list(carrier.batch_size),
            "env_rng": collector.env.rng.get_state(), "action_rng": _action_generator(collector).get_state()}


def load_collector_state(collector, state: dict) -> None:
    """Restore what :func:`collector_state` saved (same collector kind, CMDP and batch layout)."""
    if isinstance(collector, TabularCollector):
        collector.load_state_dict(state)
        return
    carrier = TensorDict(state["carrier"], batch_size=state["carrier_batch_size"])
    if carrier.batch_size != collector._carrier.batch_size:
        raise ValueError(f"load_collector_state: the state is for envs {list(carrier.batch_size)}, "
                         f"this collector has {list(collector._carrier.batch_size)}; build it with the same batch_size")
    collector.load_state_dict(state["torchrl"])
    collector._carrier.update_(carrier)
    collector.env.rng.set_state(state["env_rng"])
    _action_generator(collector).set_state(state["action_rng"])


def _action_generator(collector) -> torch.Generator:
    gen = getattr(collector.policy, "generator", None)
    return gen if gen is not None else torch.default_generator


def simulated_occupancy(cmdp: TabularCMDP, pi: torch.Tensor, n_transitions: int, max_steps: int | None, *,
                        seed: int = 0, n_envs: int = 10000, frames: int = 10, cache: bool = True) -> torch.Tensor:
    """Occupancy ``mu[*R, S, A]`` (float64) of the policy ``pi[*R, S, A]``, estimated from about
    ``n_transitions`` simulated transitions per run (eq. (2.9)); episodes start at ``s_0 ~ nu0`` and
    are truncated at ``max_steps``.

    The model-free way to score a policy known as a table: only the simulator touches ``P``. The
    estimator is the one the learner's own occupancy uses (:func:`~cirl_rl.model.estimation.empirical_occupancy`):
    the renewal ratio -- summed discounted visits ``(1 - gamma) gamma^t`` of the steps with
    ``step_count = t < max_steps``, plus the tail ``gamma^(t+1)`` of each exit entered (spread uniformly
    over its actions), over the number of episode starts. It is computed on whole episodes, so no
    episode is cut at either end of the sample and no warm-up is needed: ``n_envs`` episodes per run
    are simulated side by side from ``s_0 ~ nu0`` until each enters an exit or reaches ``max_steps``
    (``None``: until ``gamma^t < 1e-17``, below the resolution of the float64 sums), in rounds, until
    each run has used ``n_transitions`` transitions (give or take the last round's few episodes; each
    round launches as many episodes as the run's remaining budget over its mean episode length so far).
    Used for the ``cloned`` dual target of SGDA-CIRL, which must be estimated like the learner's
    occupancy: same ``nu0``, same truncation, same exit tails.

    How: the joint law of ``(a_t, s_{t+1})`` given ``(r, s_t)`` is one alias table per (run, state) over
    its ``A * M`` outcomes (padded to a power of two), so that a step of all live episodes is ~10 numpy
    ops on flat arrays: one raw 64-bit draw per episode from the function's own generator (PCG64 seeded
    with ``seed``; the top bits of one half pick the alias cell, the other half decides cell or alias),
    two gathers (threshold, next row), a ``bincount`` of the drawn cells weighted by ``gamma^t``, and the
    dropping of the episodes that ended. The runs share the generator's stream but not its draws, so they
    are independent. About 15-60 ns per transition on the 6x6 world (``bench/bench_start.py``: 10 runs x 2M
    transitions of the default job in ~0.3-1.2 s on a busy 2-core machine, against ~5-25 s for the former
    stream of ``TabularCollector`` batches after a warm-up, which simulated twice the transitions; the same
    L1 error to the exact truncated occupancy, ~0.0017 per run at 2M transitions).

    The result is a deterministic function of its arguments (the seed included), so it goes through the
    on-disk cache (:mod:`cirl_rl.core.cache`, keyed by the CMDP's fingerprint, ``gamma``, a digest of ``pi`` and
    the sampling settings): the second run of a world skips the simulation. ``cache=False`` always simulates.
    ``frames`` is no longer used by the simulation (it stays in the signature and the cache key).
    """
    pi = torch.as_tensor(pi, dtype=torch.float64)
    if n_transitions < 1:
        raise ValueError(f"simulated_occupancy: n_transitions must be >= 1, got {n_transitions}")
    args = (cmdp, pi, int(n_transitions), max_steps, int(seed), int(n_envs), int(frames))
    if not cache:
        return _simulated_occupancy(*args)
    from ..core.cache import cached, digest

    key = {"fingerprint": cmdp.fingerprint(), "gamma": float(cmdp.gamma), "pi": digest(pi),
           "n_transitions": int(n_transitions), "max_steps": None if max_steps is None else int(max_steps),
           "seed": int(seed), "n_envs": int(n_envs), "frames": int(frames)}
    return cached("simulated_occupancy", key, lambda: {"mu": _simulated_occupancy(*args)})["mu"]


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


#: the discounted mass below which an episode without truncation (max_steps=None) is stopped
_NO_TRUNCATION_TAIL = 1e-17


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
    if max_steps is not None:
        T = int(max_steps)
    else:
        T = max(1, math.ceil(math.log(_NO_TRUNCATION_TAIL) / math.log(gamma))) if gamma > 0 else 1
    g_pow = gamma ** np.arange(T, dtype=np.float64)

    nu_states = tab.nu_states.numpy()
    nu_prob, nu_alias = alias_table(cmdp.nu0.numpy()[nu_states])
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

    # h -> (r, s, a) visits and exit tails (the estimator of estimation.empirical_occupancy)
    ok = acc > 0
    mu = np.bincount((r_of * S + s_of)[ok] * A + a_of[ok], (1 - gamma) * acc[ok], minlength=nR * S * A)
    ex = ok & term
    tail = np.bincount(r_of[ex] * S + succ[ex], gamma * acc[ex], minlength=nR * S)
    mu = mu.reshape(nR, S, A) + tail.reshape(nR, S, 1) / A
    mu /= episodes.reshape(nR, 1, 1)
    return torch.from_numpy(mu).view(*lead, S, A)
