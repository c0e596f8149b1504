"""The record of a continuous rollout: :class:`ContinuousRecorder`, one transition per tick, a continuous
demonstrations file (``cirl_rl.continuous_demos/1``, batch ``[1, T]``, the ``UnicycleEnv`` keys plus ``"robot"``).

The layout is in ``continuous.py``'s docstring; :class:`~cirl_rl_robot.continuous.ContinuousAgent` fills it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from cirl_rl.model.world import World

from .recorder import QueuedSaves, SaveQueue, remove_leftovers

__all__ = ["ContinuousRecorder"]


@dataclass(frozen=True)
class _Step:
    pose: tuple[float, float, float]
    policy_pose: tuple[float, float, float]
    action: tuple[float, float]
    wheels: tuple[float, float]
    time: float
    pose_age: float
    next_pose: tuple[float, float, float] | None = None
    next_time: float | None = None


class ContinuousRecorder(QueuedSaves):
    """One continuous episode's transitions as a ``[1, T]`` TensorDict (module docstring), saved atomically.

    Args:
        world: the world (cells, exits, constraints).
        params: the env's :class:`~cirl_rl.continuous.unicycle.UnicycleParams` (``dt``, the discount); the file
            records them, so ``load_continuous_demonstrations(path, world, params)`` checks them.
        path: the file; None: memory only.
        meta: JSON-able metadata (``meta`` of the file).
    """

    def __init__(self, world: World, params: Any, path: str | Path | None = None, meta: dict | None = None):
        from cirl_rl.continuous.unicycle import resolved_gamma

        self.world, self.params = world, params
        self.path = None if path is None else Path(path)
        if self.path is not None:
            remove_leftovers(self.path)
        self.meta: dict[str, Any] = {"status": "in_progress", "outcome": None, "truncated": True, "stop": None,
                                     **(meta or {})}
        self.steps: list[_Step] = []
        self.trace: list[list[float]] = []
        self.writes = SaveQueue()
        g = resolved_gamma(world, params)
        self._tail = g / (1.0 - g)
        self._exit = world.exit_mask()
        self._exit_reward = np.zeros(world.n_states)
        for c, r in zip(world.exits, world.exit_rewards):
            self._exit_reward[world.state_index(*c)] = float(r)
        K = len(world.constraint_ids)
        self._region = (world.constraint_masks().astype(np.float64) if K else np.zeros((world.n_states, 0)))

    @property
    def finished(self) -> bool:
        return self.meta["status"] == "finished"

    @property
    def truncated(self) -> bool:
        return bool(self.meta["truncated"])

    def add_pose(self, t: float, x: float, y: float, yaw: float) -> None:
        self.trace.append([float(t), float(x), float(y), float(yaw)])

    def record(self, step: _Step, save: bool = True) -> None:
        self.steps.append(step)
        if save:
            self.save()

    def finish(self, outcome: str, stop: dict | None = None, **extra: Any) -> None:
        terminated = bool(self.steps) and self._is_exit(self.steps[-1].next_pose)
        self.meta.update(status="finished", outcome=outcome, stop=stop, truncated=not terminated, **extra)
        self.save()

    def _cell(self, pose) -> int:
        c = self.world.metres_to_cell(pose[0], pose[1])
        return -1 if c is None else self.world.state_index(*c)

    def _is_exit(self, pose) -> bool:
        s = -1 if pose is None else self._cell(pose)
        return s >= 0 and bool(self._exit[s])

    def to_tensordict(self) -> TensorDict:
        from cirl_rl.continuous.unicycle import observation_from_pose

        T, K, dt = len(self.steps), self._region.shape[1], float(self.params.dt)
        f32 = torch.float32

        def t(rows, dtype=f32, width=None):
            a = torch.tensor(rows, dtype=dtype)
            return a.reshape(1, T, *(() if width is None else (width,)))

        pose = t([s.pose for s in self.steps], width=3)
        pose1 = t([s.next_pose for s in self.steps], width=3)
        s0 = np.array([self._cell(s.pose) for s in self.steps], dtype=np.int64)
        s1 = np.array([self._cell(s.next_pose) for s in self.steps], dtype=np.int64)
        reg0 = self._region[np.clip(s0, 0, None)] * (s0 >= 0)[:, None] if T else np.zeros((0, K))
        reg1 = self._region[np.clip(s1, 0, None)] * (s1 >= 0)[:, None] if T else np.zeros((0, K))
        ex0 = np.array([s >= 0 and self._exit[s] for s in s0], dtype=bool)
        ex1 = np.array([s >= 0 and self._exit[s] for s in s1], dtype=bool)
        entered = ex1 & ~ex0
        cost = dt * reg0 + (entered * self._tail * dt)[:, None] * reg1
        reward = np.where(entered, self._tail * self._exit_reward[np.clip(s1, 0, None)], 0.0)
        prev_cost = np.concatenate([np.zeros((1, K)), cost[:-1]], 0) if T else np.zeros((0, K))
        # a stop before the map's edge ends the record as the env's absorbing off_map stop does (room_walls: stop),
        # and one before a constrained cell as its cell_stop does where the env stops there too
        # (env.stop_constraints; elsewhere the env drives on, so the record is truncated): terminated, with the stop
        # cell's cost tail
        off, cstop = np.zeros(T, dtype=bool), np.zeros(T, dtype=bool)
        reason = (self.meta.get("stop") or {}).get("reason")
        absorbing = ("off_map",) + (("constrained_cell",) if getattr(self.params, "stop_constraints", ()) else ())
        if T and reason in absorbing and not bool(ex1[-1]):
            (off if reason == "off_map" else cstop)[-1] = True
            cost[-1] = cost[-1] + self._tail * dt * reg1[-1]
        term = torch.tensor(ex1 | off | cstop, dtype=torch.bool).reshape(1, T, 1)
        trunc = torch.zeros(1, T, 1, dtype=torch.bool)
        if T and self.truncated and not bool(ex1[-1]) and not bool(off[-1] | cstop[-1]):
            trunc[0, -1, 0] = True
        steps = torch.arange(T, dtype=torch.int64).reshape(1, T, 1)
        false = torch.zeros(1, T, 1, dtype=torch.bool)
        td = TensorDict({
            "observation": observation_from_pose(pose), "pose": pose,
            "cell": torch.tensor(s0).reshape(1, T), "step_count": steps,
            "action": t([s.action for s in self.steps], width=2),
            "constraint_cost": torch.tensor(prev_cost, dtype=f32).reshape(1, T, K),
            "done": false, "terminated": false.clone(), "truncated": false.clone(), "off_map": false.clone(),
            "cell_stop": false.clone(),
            "mask": torch.ones(1, T, dtype=torch.bool),
            "next": {"observation": observation_from_pose(pose1), "pose": pose1,
                     "cell": torch.tensor(s1).reshape(1, T), "step_count": steps + 1,
                     "constraint_cost": torch.tensor(cost, dtype=f32).reshape(1, T, K),
                     "reward": torch.tensor(reward, dtype=f32).reshape(1, T, 1),
                     "off_map": torch.tensor(off, dtype=torch.bool).reshape(1, T, 1),
                     "cell_stop": torch.tensor(cstop, dtype=torch.bool).reshape(1, T, 1),
                     "terminated": term, "truncated": trunc, "done": term | trunc},
            "robot": {"time": t([s.time for s in self.steps], torch.float64, 1),
                      "next_time": t([s.next_time for s in self.steps], torch.float64, 1),
                      "wheels": t([s.wheels for s in self.steps], width=2),
                      "policy_pose": t([s.policy_pose for s in self.steps], width=3),
                      "pose_age": t([s.pose_age for s in self.steps], width=1)},
        }, batch_size=[1, T])
        return td

    def save(self) -> Path | None:
        if self.path is None or not self.steps:  # no step: no file (a [1, 0] file cannot be loaded)
            return None
        from cirl_rl.continuous.expert import save_continuous_demonstrations

        td = self.to_tensordict()  # the snapshot, now; the writing may run in the background (SaveQueue)
        meta = dict(self.meta, n_steps=len(self.steps), trace=list(self.trace), source="robot")
        return self.writes.submit(lambda: save_continuous_demonstrations(self.path, td, self.world, self.params,
                                                                         meta=meta))
