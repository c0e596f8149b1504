"""Loaded demonstrations, whatever file they came from: the container and the error of a world mismatch.

:mod:`cirl_rl.model.demos` reads and writes the ``.pt`` format, :mod:`cirl_rl.model.bag_demos` reads ROS 2 bags; both
return :class:`Demonstrations`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDict

from ..core.io import InputError
from .world import World

__all__ = ["DemoWorldMismatchError", "Demonstrations"]


class DemoWorldMismatchError(InputError):
    """Demonstrations recorded in one world were loaded against another."""


@dataclass
class Demonstrations:
    """Loaded demonstrations. ``td`` is ``[N, T]`` in the TorchRL layout (``shared/GUIDE.md`` keys)."""

    td: TensorDict
    world: World
    fingerprint: str
    config: dict[str, Any] = field(default_factory=dict)
    expert: dict[str, torch.Tensor] = field(default_factory=dict)

    @property
    def n_trajectories(self) -> int:
        return int(self.td.batch_size[0])
