"""Loading a policy to roll out: from a training checkpoint or an expert/demonstrations file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from .io import torch_load
from .world import World, world_from_dict

__all__ = ["LoadedPolicy", "load_policy"]


@dataclass
class LoadedPolicy:
    """A policy and the world it acts in. ``probs`` is ``[S, A]``."""

    world: World
    probs: torch.Tensor
    source: str


def load_policy(path: str | Path, run: int = 0) -> LoadedPolicy:
    """Load the policy of run ``run`` from a training checkpoint, or the expert of a demonstrations file."""
    path = Path(path)
    data = torch_load(path, "policy checkpoint or demonstrations file")
    fmt = data.get("format", "") if isinstance(data, dict) else ""
    if fmt.startswith("cirl_rl.demonstrations"):
        if "pi" not in data.get("expert", {}):
            raise ValueError(f"{path}: demonstrations file holds no expert policy (field 'expert.pi'); "
                             f"regenerate it with recipes/make_expert.py")
        probs = data["expert"]["pi"]
    elif fmt.startswith("cirl_rl.checkpoint"):
        st = data["state"]
        # the reported result: the averaged policy when training averaged iterates, else the last one
        averaged = bool(data.get("config", {}).get("average", 0.0)) and "policy_avg_probs" in st
        probs = st["policy_avg_probs"] if averaged else st["policy_log_probs"].exp()
        if probs.ndim == 3:
            if not 0 <= run < probs.shape[0]:
                raise ValueError(f"{path}: run={run} out of range, the checkpoint holds {probs.shape[0]} runs")
            probs = probs[run]
    else:
        raise ValueError(f"{path}: neither a cirl-rl checkpoint nor a demonstrations file (field 'format' is {fmt!r})")
    world = world_from_dict(data["world"], source=f"{path}[world]")
    return LoadedPolicy(world=world, probs=probs.to(torch.float64), source=str(path))
