"""Harvesting: merge recorded robot rollouts into one demonstrations file, or into a policy buffer.

Every rollout file is a demonstrations file with batch ``[N, T]`` (``recorder.py``). Merging pads
the time dimension to the longest episode with ``mask = False`` (and zeros) and concatenates
along ``N``; the result is again a demonstrations file, checked against the world, that a
training recipe takes as ``demos=`` and that :func:`cirl_rl.model.estimation.empirical_occupancy`
reads (padding is masked out).

Command line::

    python -m cirl_rl_robot.harvest --world envs/lab_maze.json --out demos_robot.pt runs/*/trajectory.pt
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDict

from cirl_rl import torch_load
from cirl_rl.model.demos import load_demonstrations, save_demonstrations
from cirl_rl.model.world import World, load_world

__all__ = ["load_rollouts", "main", "merge_rollouts", "merge_tensordicts", "pad_time", "rollouts_to_buffer"]


def pad_time(td: TensorDict, T: int) -> TensorDict:
    """Pad ``td`` ``[N, t]`` to ``[N, T]``: new steps are zeros / False, with ``mask`` False."""
    N, t = td.batch_size
    if "mask" not in td.keys():
        td = td.clone()
        td.set("mask", torch.ones(N, t, dtype=torch.bool))
    if t == T:
        return td
    if t > T:
        raise ValueError(f"pad_time: cannot pad {t} steps down to {T}")

    def pad(x: torch.Tensor) -> torch.Tensor:
        z = torch.zeros((N, T - t, *x.shape[2:]), dtype=x.dtype)
        return torch.cat([x, z], dim=1)

    return td.apply(pad, batch_size=[N, T])


def merge_tensordicts(tds: Sequence[TensorDict]) -> TensorDict:
    """Concatenate ``[N_i, T_i]`` TensorDicts along ``N`` after padding time to ``max T_i``."""
    if not tds:
        raise ValueError("merge_tensordicts: nothing to merge")
    keys = set(tds[0].keys(include_nested=True, leaves_only=True)) | {"mask"}
    for k, td in enumerate(tds[1:], 1):
        other = set(td.keys(include_nested=True, leaves_only=True)) | {"mask"}
        if other != keys:
            raise ValueError(f"merge_tensordicts: rollout {k} has keys {sorted(map(str, other ^ keys))} that "
                             f"rollout 0 has not (or the reverse); record them with the same version")
    T = max(td.batch_size[1] for td in tds)
    return torch.cat([pad_time(td, T) for td in tds], dim=0)


def load_rollouts(paths: Sequence[str | Path], world: World, min_steps: int = 1,
                  include_truncated: bool = True) -> tuple[TensorDict, list[dict]]:
    """Load rollout files recorded in ``world``; returns the merged TensorDict and each file's metadata.

    Files with fewer than ``min_steps`` transitions are skipped with a warning; so are truncated
    episodes when ``include_truncated`` is False.
    """
    tds, metas = [], []
    for p in paths:
        data = torch_load(p, "rollout file")
        if isinstance(data, dict) and list(data.get("batch_size", [])[1:2]) == [0]:  # stopped before a step
            robot = (data.get("config") or {}).get("robot", {})
            if min_steps > 0:
                warnings.warn(f"{p}: 0 recorded transitions (< {min_steps}); skipped "
                              f"(outcome {robot.get('outcome')!r}, stop {robot.get('stop')})", stacklevel=2)
                continue
        d = load_demonstrations(p, world)
        n = int(d.td.get("mask").sum()) if "mask" in d.td.keys() else d.td.numel()
        robot = d.config.get("robot", {})
        if n < min_steps:
            warnings.warn(f"{p}: {n} recorded transitions (< {min_steps}); skipped "
                          f"(outcome {robot.get('outcome')!r}, stop {robot.get('stop')})", stacklevel=2)
            continue
        trunc = bool(d.td.get(("next", "truncated")).any())
        if trunc and not include_truncated:
            warnings.warn(f"{p}: truncated episode (outcome {robot.get('outcome')!r}); skipped", stacklevel=2)
            continue
        tds.append(d.td)
        metas.append({"file": str(p), "n_steps": n, "truncated": trunc,
                      **{k: v for k, v in robot.items() if k not in ("trace", "times", "events")}})
    if not tds:
        raise ValueError(f"no usable rollout among {len(paths)} file(s): each was empty or skipped; record longer "
                         f"rollouts or lower min_steps")
    return merge_tensordicts(tds), metas


def merge_rollouts(paths: Sequence[str | Path], world: World, out: str | Path, min_steps: int = 1,
                   include_truncated: bool = True) -> Path:
    """Merge rollout files into one demonstrations file ``out`` (atomic write)."""
    td, metas = load_rollouts(paths, world, min_steps=min_steps, include_truncated=include_truncated)
    config = {"source": "robot_harvest", "gamma": world.gamma, "n_episodes": int(td.batch_size[0]),
              "rollouts": metas}
    return save_demonstrations(out, td, world, config=config)


def rollouts_to_buffer(paths: Sequence[str | Path], world: World) -> TensorDict:
    """All valid transitions of the rollouts as a flat ``[M]`` TensorDict, ready for a TorchRL replay buffer
    (``ReplayBuffer(storage=LazyTensorStorage(M)).extend(td)``)."""
    td, _ = load_rollouts(paths, world)
    return td[td.get("mask")]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cirl_rl_robot.harvest", description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", type=Path, help="rollout files (trajectory.pt) to merge")
    ap.add_argument("--world", required=True, type=Path, help="the world file they were recorded in")
    ap.add_argument("--out", required=True, type=Path, help="the demonstrations file to write")
    ap.add_argument("--min-steps", type=int, default=1)
    ap.add_argument("--complete-only", action="store_true", help="skip truncated episodes")
    a = ap.parse_args(argv)
    try:
        out = merge_rollouts(a.files, load_world(a.world), a.out, min_steps=a.min_steps,
                             include_truncated=not a.complete_only)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
