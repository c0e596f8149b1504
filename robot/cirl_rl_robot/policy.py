"""Policies for the robot: load one from a checkpoint (or a demonstrations file) and watch it change."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from cirl_rl.model.checkpoint import LoadedPolicy, load_policy
from cirl_rl.model.world import World

__all__ = ["PolicyWatcher", "load_robot_policy"]


def load_robot_policy(path: str | Path, world: World | None = None, run: int = 0) -> LoadedPolicy:
    """``load_policy(path, run)`` plus a check that the policy was learned in ``world``.

    Raises:
        ValueError: the checkpoint's world differs from ``world`` (the message names both files,
            both fingerprints and the fix).
    """
    lp = load_policy(path, run=run)
    if world is not None and lp.world.fingerprint() != world.fingerprint():
        raise ValueError(f"{path}: the policy was trained in world {lp.world.fingerprint()} but the robot runs in "
                         f"world {world.fingerprint()} ({world.source}); pass the world file the checkpoint was "
                         f"trained on, or leave --world out to use the checkpoint's own world")
    probs = lp.probs
    if probs.ndim != 2:
        raise ValueError(f"{path}: expected a [S, A] policy for run {run}, got shape {list(probs.shape)}")
    return lp


class PolicyWatcher:
    """Reloads a checkpoint when its file changes (training writes new ones as it goes).

    ``poll()`` returns the new :class:`~cirl_rl.model.checkpoint.LoadedPolicy` when the file's
    modification time or size changed since the last load and it loads cleanly (a file caught
    half-way through a non-atomic write is retried at the next poll), else None.
    """

    def __init__(self, path: str | Path, world: World | None = None, run: int = 0):
        self.path, self.world, self.run = Path(path), world, run
        self._sig: tuple[int, int] | None = None
        self.current: LoadedPolicy | None = None
        self.errors: list[str] = []

    def _signature(self) -> tuple[int, int] | None:
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return None
        return (st.st_mtime_ns, st.st_size)

    def poll(self) -> LoadedPolicy | None:
        sig = self._signature()
        if sig is None or sig == self._sig:
            return None
        try:
            lp = load_robot_policy(self.path, self.world, self.run)
        except (ValueError, FileNotFoundError) as e:
            self.errors.append(str(e))
            return None
        self._sig = sig
        changed = self.current is None or not torch.equal(self.current.probs, lp.probs)
        self.current = lp
        return lp if changed else None
