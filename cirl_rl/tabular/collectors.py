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

The collector's pieces live next to this module: :mod:`.collectors_tables` (the outcome tables of steps 1-3
and the draw), :mod:`.collectors_batch` (the bulk lookups and the TensorDict of step 4),
:mod:`.collectors_alias` (:func:`alias_table`) and :mod:`.collectors_simulation` (the episodes behind
:func:`simulated_occupancy`); every name is importable from here.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from ..model.cmdp import TabularCMDP
from .collectors_alias import _alias_rows, alias_table  # noqa: F401
from .collectors_batch import _BatchAssembly
from .collectors_simulation import _NO_TRUNCATION_TAIL, _simulated_occupancy  # noqa: F401
from .collectors_tables import _OutcomeTables
from .env import TransitionTables
from .policy import TabularPolicy

__all__ = ["TabularCollector", "alias_table", "collector_state", "load_collector_state", "make_torchrl_collector",
           "simulated_occupancy"]
# (the noqa: F401 imports keep every name this module held before the split importable from here)

_DT = torch.float64


class TabularCollector(_OutcomeTables, _BatchAssembly):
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
        self._explores = self._exploring_envs(policy, B)                              # sets self._explore
        self._nblocks = nb = 2 * nR if self._explore else nR
        tab = TransitionTables(cmdp)
        # how the outcome is drawn (see _joint_cdf and _split_tables): small tables lay the joint cdf out as one
        # column per (run, state) (a column gather over A * M rows costs few numpy ops per step); large ones draw
        # the action and then the successor in two smaller cumulative tables ("split"). The same comparisons of
        # the same float64 numbers, so the same draws either way (tested).
        self._split = nb * S * A * tab.M * 8 > _SPLIT_LAYOUT_BYTES
        self._build_tables(tab)                                                        # collectors_tables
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

    # ------------------------------------------------------------------ sampling (the tables and the draw:
    # collectors_tables; the TensorDict: collectors_batch)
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
