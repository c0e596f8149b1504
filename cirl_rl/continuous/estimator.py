"""The policy's discounted feature and cost expectations from its own episodes: the continuous estimator.

The dual steps (:mod:`cirl_rl.objectives.dual`) read ``phi_pi[R, D]`` and ``c_pi[R, K]``. A tabular learner
projects an occupancy table (eq. (2.18)); here every on-policy env accumulates, along its episode,

``Phi_ep = (1 - gamma) sum_t gamma^t phi(s_t)``  and  ``C_ep = sum_t gamma^t c_t``

(the normalised feature expectation of eq. (2.2)/(2.9), and the expected discounted cost that the budget
``b`` bounds), with the absorbing exit's tail ``gamma^(t+1) phi(s_exit)`` on the step that enters an exit
(``shared/GUIDE.md``: the remaining discounted mass belongs to the exit). A finished episode enters its
run's estimate, an exponential average over about ``window`` episodes (Monte Carlo, as the thesis's dual
steps; the dual steps are slower than the policy's, so a short lag is the two-timescale regime). Until a
run has finished an episode, its estimate is the target itself (``phi_E``, ``budget``): no dual step.
"""

from __future__ import annotations

from typing import Any

import torch

from ..estimators import Expectations

__all__ = ["EpisodeExpectations"]


class EpisodeExpectations:
    """Streams the collector's batches ``[R, N, T]`` into per-run expectations (see the module docstring).

    Args:
        features: :class:`~cirl_rl.continuous.features.PositionFeatures`. gamma: the per-step discount.
        runs, envs: the batch ``[R, N]``. phi_E: ``[R, D]``. budget: ``[K]``. window: episodes averaged.
    """

    def __init__(self, features, gamma: float, runs: int, envs: int, phi_E: torch.Tensor, budget: torch.Tensor,
                 window: int = 20):
        self.features, self.gamma, self.window = features, float(gamma), int(window)
        D, K = phi_E.shape[-1], budget.shape[-1]
        dt = torch.float64
        self.acc_phi = torch.zeros(runs, envs, D, dtype=dt)
        self.acc_c = torch.zeros(runs, envs, K, dtype=dt)
        self.disc = torch.ones(runs, envs, dtype=dt)
        self.phi = phi_E.to(dt).expand(runs, D).clone()
        self.c = budget.to(dt).expand(runs, K).clone()
        self.episodes = torch.zeros(runs, dtype=torch.long)
        self.out_dtype = phi_E.dtype

    def _push(self, done: torch.Tensor) -> None:
        """Fold the episodes that ended (``done[R, N]``) into the per-run averages, then reset their sums."""
        n = done.sum(-1)                                                        # [R]
        if not bool(n.any()):
            return
        d = done.to(torch.float64)
        g = 1.0 - self.gamma
        mean_phi = g * (self.acc_phi * d.unsqueeze(-1)).sum(1) / n.clamp_min(1).unsqueeze(-1)
        mean_c = (self.acc_c * d.unsqueeze(-1)).sum(1) / n.clamp_min(1).unsqueeze(-1)
        # an EMA of rate 1/window per episode: n episodes at once weigh 1 - (1 - 1/window)^n (all, at first)
        keep = (1.0 - 1.0 / self.window) ** n.to(torch.float64)
        keep = torch.where(self.episodes == 0, torch.zeros_like(keep), keep)
        keep = torch.where(n == 0, torch.ones_like(keep), keep).unsqueeze(-1)
        self.phi = keep * self.phi + (1 - keep) * mean_phi
        self.c = keep * self.c + (1 - keep) * mean_c
        self.episodes += n
        self.acc_phi[done] = 0.0
        self.acc_c[done] = 0.0
        self.disc[done] = 1.0

    def __call__(self, policy, batch) -> Expectations:
        if batch is not None:
            nxt = batch["next"]
            pos, cell = batch["observation"][..., :2], batch.get("cell", None)
            cost, term, done = nxt["constraint_cost"], nxt["terminated"].squeeze(-1), nxt["done"].squeeze(-1)
            npos, ncell = nxt["observation"][..., :2], nxt.get("cell", None)
            for t in range(batch.shape[-1]):
                disc = self.disc.unsqueeze(-1)
                phi = self.features(pos[..., t, :], None if cell is None else cell[..., t]).to(torch.float64)
                self.acc_phi += disc * phi
                self.acc_c += disc * cost[..., t, :].to(torch.float64)
                tm = term[..., t]
                if bool(tm.any()):                                              # the exit's tail: gamma^(t+1) phi(exit)
                    phi_x = self.features(npos[..., t, :], None if ncell is None else ncell[..., t]).to(torch.float64)
                    self.acc_phi += (disc * self.gamma / (1 - self.gamma)) * phi_x * tm.unsqueeze(-1)
                self.disc *= self.gamma
                self._push(done[..., t])
        return Expectations(self.phi.to(self.out_dtype), self.c.to(self.out_dtype))

    def state_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k).clone() for k in ("acc_phi", "acc_c", "disc", "phi", "c", "episodes")}

    def load_state_dict(self, st: dict[str, Any]) -> None:
        for k, v in st.items():
            setattr(self, k, v.clone())
