"""Reward features over positions in metres, ``phi(s) [D]``, and the linear reward ``r_w(s) = w^T phi(s)``.

The reward class R of eq. (2.8), lifted from cells to the continuous room:

* every state-only tabular class (``states``/``everywhere``, ``states_unconstrained``; :data:`cirl_rl.model.features.
  FEATURES`) becomes ``phi(x, y) = F[cell(x, y)]`` with ``F[S, D]`` the tabular feature matrix: the reward is
  constant on each cell, so ``states_unconstrained`` keeps ``r = 0`` on the constrained cells (§4.1.5);
* ``rbf``: Gaussian bumps at the cell centres ``c_j``, ``phi_j(x) = exp(-|x - c_j|^2 / (2 sigma^2))`` with
  ``sigma`` half a cell, a smooth reward (``D = S``).

:meth:`PositionFeatures.table` evaluates the reward at the cell centres, ``[R, S]``: what the reward distance
to ``r_E`` (the tabular definition, :func:`cirl_rl.model.metrics.reward_distance`) and the figures use.
"""

from __future__ import annotations

import torch

from ..core.config import ConfigError
from ..model.cmdp import TabularCMDP
from ..model.features import FEATURES, is_state_only

__all__ = ["CONTINUOUS_FEATURES", "ContinuousReward", "PositionFeatures"]

#: feature classes a continuous learner accepts (``reward.features``)
CONTINUOUS_FEATURES = tuple(sorted(n for n in FEATURES if is_state_only(n))) + ("rbf",)


class PositionFeatures:
    """``phi(x, y)`` of the class ``name`` for a world's cells.

    Args:
        name: a state-only tabular class or ``"rbf"``.
        cmdp: the world's tabular CMDP (its cells). geometry: the env's
            :class:`~cirl_rl.continuous.unicycle.UnicycleGeometry` (cell lookup, centres).
    """

    def __init__(self, name: str, cmdp: TabularCMDP, geometry, dtype: torch.dtype = torch.float32):
        if name not in CONTINUOUS_FEATURES:
            raise ConfigError(f"config key 'reward.features': {name!r} is not a state feature class a continuous "
                              f"learner can use; choose one of {list(CONTINUOUS_FEATURES)}")
        self.name, self.geometry = name, geometry
        centres = geometry.centres.to(torch.float64)                              # [S, 2]
        if name == "rbf":
            self.sigma = 0.5 * float(cmdp.world.gridsize) if cmdp.world is not None else 0.5
            self.centres = centres.to(dtype)
            self.F = self._rbf(centres).to(dtype)                                 # phi at the centres, [S, D]
        else:
            self.F = FEATURES[name](cmdp)[:, 0, :].to(dtype)                      # [S, D]: one row per cell
        self.dim = int(self.F.shape[1])

    def _rbf(self, xy: torch.Tensor) -> torch.Tensor:
        d2 = ((xy.unsqueeze(-2) - self.centres.to(xy.dtype)) ** 2).sum(-1)       # [..., S]
        return torch.exp(-d2 / (2 * self.sigma ** 2))

    def __call__(self, xy: torch.Tensor, cell: torch.Tensor | None = None) -> torch.Tensor:
        """``phi`` at positions ``xy[..., 2]`` (metres) -> ``[..., D]``; ``cell`` (the state index) saves the lookup."""
        if self.name == "rbf":
            return self._rbf(xy.to(self.F.dtype))
        if cell is None:
            cell = self.geometry.cell_index(xy)
        return self.F[cell]

    def table(self, w: torch.Tensor) -> torch.Tensor:
        """The reward ``w^T phi`` at every cell centre: ``w[R, D] -> [R, S]``."""
        return w.to(self.F.dtype) @ self.F.T

    def reward(self, w: torch.Tensor, xy: torch.Tensor, cell: torch.Tensor | None = None) -> torch.Tensor:
        """``r_w(s) = w^T phi(s)`` for ``w[R, D]`` at positions ``xy[R, *, 2]`` -> ``[R, *]``."""
        if self.name != "rbf":
            if cell is None:
                cell = self.geometry.cell_index(xy)
            R = w.shape[0]
            return self.table(w).gather(1, cell.reshape(R, -1)).reshape(cell.shape)
        phi = self(xy)                                                            # [R, *, D]
        return (phi.reshape(phi.shape[0], -1, self.dim) @ w.to(phi.dtype).unsqueeze(-1)).reshape(phi.shape[:-1])


class ContinuousReward(torch.nn.Module):
    """The learned reward ``r_w(s) = w^T phi(s)``, ``w[R, D]`` (the dual variable of eq. (2.21)).

    Called like :class:`cirl_rl.model.modules.LinearReward`, ``reward(w) -> [R, S, A]``, it gives the reward at the
    cell centres for every action (the tabular view the trainer reports and the metrics score).
    """

    def __init__(self, features: PositionFeatures, runs: int, n_actions: int, dtype: torch.dtype = torch.float32):
        super().__init__()
        self.features, self.n_actions = features, int(n_actions)
        self.register_buffer("w", torch.zeros(runs, features.dim, dtype=dtype))

    def forward(self, w: torch.Tensor | None = None) -> torch.Tensor:
        t = self.features.table(self.w if w is None else w)                      # [R, S]
        return t.unsqueeze(-1).expand(*t.shape, self.n_actions)
