"""The TensorDict of one :class:`~cirl_rl.tabular.collectors.TabularCollector` batch: after the step loop,
everything but the drawn rows -- action, next observation, reward with the exit tail, constraint cost,
``terminated`` / ``truncated`` / ``done``, log-probabilities, positions, trajectory ids -- is looked up or
scanned in bulk and wrapped (zero-copy) into the nested TensorDict of the layout the collector's module
docstring lists. Held as a mixin of the collector, as the tables are (:mod:`.collectors_tables`).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from .policy import TabularPolicy

__all__: list[str] = []


class _BatchAssembly:
    """The bulk lookups and the TensorDict of a batch; mixed into the collector (its tables and env state)."""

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
