"""The base of the tabular loss modules: TorchRL's ``LossModule`` whose value estimator is its own
one-step target, so ``make_value_estimator`` only sets the discount (TorchRL convention)."""

from __future__ import annotations

import torch
from torchrl.objectives import LossModule

__all__ = ["DiscountedLoss", "numpy_view"]


def numpy_view(owner, name: str, t: torch.Tensor):
    """A numpy view of ``t``, cached on ``owner`` under ``name`` while ``t`` is the same tensor on the same
    storage (the CPU hot paths update tables in place through these views)."""
    c = owner.__dict__.setdefault("_views", {})
    v = c.get(name)
    if v is None or v[0] is not t or v[1] != t.data_ptr():
        v = c[name] = (t, t.data_ptr(), t.detach().numpy())
    return v[2]


class DiscountedLoss(LossModule):
    """A ``LossModule`` with a one-step target of its own: :meth:`make_value_estimator` sets ``gamma``."""

    default_value_estimator = None
    gamma = 0.9

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def make_value_estimator(self, value_type=None, gamma: float = 0.9, **hyperparams):
        """Set the discount ``0 < gamma < 1`` of the loss's one-step target; returns the loss."""
        if not 0 < gamma < 1:
            raise ValueError(f"gamma must satisfy 0 < gamma < 1, got {gamma}")
        self.gamma = float(gamma)
        return self

    def _view(self, name: str, t: torch.Tensor):
        return numpy_view(self, name, t)
