"""The policy's discounted feature and cost expectations from its own episodes: the continuous estimator.

The dual steps (:mod:`cirl_rl.core.dual`) read ``phi_pi[R, D]`` and ``c_pi[R, K]``. A tabular learner
projects an occupancy table (eq. (2.18)); here every on-policy env accumulates, along its episode,

``Phi_ep = (1 - gamma) sum_t gamma^t phi(s_t)``  and  ``C_ep = (1 - gamma) sum_t gamma^t psi_t``,
``psi_t = c_t / dt``

(the normalised feature and cost expectations of eq. (2.2)/(2.9): ``psi_t`` is the indicator of each region,
the env's ``constraint_cost`` being ``dt`` seconds per step inside it, so ``C_ep`` is the discounted fraction
of time in the region, ``Psi^T mu`` of the tabular learners, and the dual steps see the tabular units,
``budget = (1 - gamma) b / dt`` with ``b`` the env's bound in seconds), with the absorbing exit's tail ``gamma^(t+1) phi(s_exit)`` on the step that enters an exit
(``shared/GUIDE.md``: the remaining discounted mass belongs to the exit). A finished episode enters its
run's estimate, an exponential average over about ``window`` episodes (Monte Carlo, as the thesis's dual
steps; the dual steps are slower than the policy's, so a short lag is the two-timescale regime). Until a
run has finished an episode, its estimate is the target itself (``phi_E``, ``budget``): no dual step. The
episodes of the warm-up (``warmup`` steps per env of uniform random actions, before the first SAC update)
are not the policy's: an env's episodes count from its first reset after the warm-up. Nor are those of the envs
that start anywhere on the map (``env.explore_starts``, ``counted`` False): their start distribution is not
``nu0``, so their episodes train the critic but never enter the estimate.
"""

from __future__ import annotations

from typing import Any

import torch

from ..core.contracts import Expectations

__all__ = ["EpisodeExpectations", "NoExpectations"]


class EpisodeExpectations:
    """Streams the collector's batches ``[R, N, T]`` into per-run expectations (see the module docstring).

    Args:
        features: :class:`~cirl_rl.continuous.features.PositionFeatures`. gamma: the per-step discount.
        runs, envs: the batch ``[R, N]``. phi_E: ``[R, D]``. budget: ``[K]``, normalised as ``C_ep``.
        dt: the env's step (``c_t / dt = psi_t``). window: episodes averaged. warmup: steps per env before
        the policy acts (the collector's random frames). action_repeat: ``k`` physics steps per env step
        (``gamma`` is per physics step; an env step weighs ``phi(s_t)`` by ``G = sum_{j<k} gamma^j``, its
        state held, and its cost is already the discounted sum). counted: ``[R, N]`` bool, the envs whose
        episodes start from ``nu0`` (None: all; the env's ``~explore_envs``).
    """

    def __init__(self, features, gamma: float, runs: int, envs: int, phi_E: torch.Tensor, budget: torch.Tensor,
                 dt: float, window: int = 20, warmup: int = 0, action_repeat: int = 1,
                 counted: torch.Tensor | None = None):
        self.features, self.gamma, self.window, self.dt = features, float(gamma), int(window), float(dt)
        k = int(action_repeat)
        self.G, self.gamma_step = (1.0 - self.gamma ** k) / (1.0 - self.gamma), self.gamma ** k
        self.warmup, self.steps = int(warmup), 0
        self.counting = torch.full((runs, envs), self.warmup == 0)   # per env: its episode began after the warm-up
        self.counted = torch.ones(runs, envs, dtype=torch.bool) if counted is None else \
            counted.to(torch.bool).cpu().expand(runs, envs).clone()
        if not bool(self.counted.any(-1).all()):
            raise ValueError("EpisodeExpectations: every run needs an env that starts from nu0 (counted); lower "
                             "env.explore_starts below 1")
        D, K = phi_E.shape[-1], budget.shape[-1]
        dt = torch.float64
        self.acc_phi = torch.zeros(runs, envs, D, dtype=dt)
        self.acc_c = torch.zeros(runs, envs, K, dtype=dt)
        self.disc = torch.ones(runs, envs, dtype=dt)
        self.phi = phi_E.to(dt).expand(runs, D).clone()
        self.c = budget.to(dt).expand(runs, K).clone()
        self.episodes = torch.zeros(runs, dtype=torch.long)
        self.out_dtype = phi_E.dtype

    def _push(self, ended: torch.Tensor) -> None:
        """Fold the counted episodes that ended (``ended[R, N]``) into the per-run averages, then reset their sums."""
        done = ended & self.counting & self.counted
        if self.steps >= self.warmup:
            self.counting |= ended                                              # the next episode is the policy's
        n = done.sum(-1)                                                        # [R]
        if not bool(n.any()):
            self._reset(ended)
            return
        d = done.to(torch.float64)
        g = 1.0 - self.gamma
        mean_phi = g * (self.acc_phi * d.unsqueeze(-1)).sum(1) / n.clamp_min(1).unsqueeze(-1)
        mean_c = (g / self.dt) * (self.acc_c * d.unsqueeze(-1)).sum(1) / n.clamp_min(1).unsqueeze(-1)
        # an EMA of rate 1/window per episode: n episodes at once weigh 1 - (1 - 1/window)^n (all, at first)
        keep = (1.0 - 1.0 / self.window) ** n.to(torch.float64)
        keep = torch.where(self.episodes == 0, torch.zeros_like(keep), keep)
        keep = torch.where(n == 0, torch.ones_like(keep), keep).unsqueeze(-1)
        self.phi = keep * self.phi + (1 - keep) * mean_phi
        self.c = keep * self.c + (1 - keep) * mean_c
        self.episodes += n
        self._reset(ended)

    def _reset(self, ended: torch.Tensor) -> None:
        self.acc_phi[ended] = 0.0
        self.acc_c[ended] = 0.0
        self.disc[ended] = 1.0

    def __call__(self, policy, batch) -> Expectations:
        if batch is not None:
            nxt = batch["next"]
            pos, cell = batch["observation"][..., :2], batch.get("cell", None)
            cost, term, done = nxt["constraint_cost"], nxt["terminated"].squeeze(-1), nxt["done"].squeeze(-1)
            npos, ncell = nxt["observation"][..., :2], nxt.get("cell", None)
            for t in range(batch.shape[-1]):
                disc = self.disc.unsqueeze(-1)
                phi = self.features(pos[..., t, :], None if cell is None else cell[..., t]).to(torch.float64)
                self.acc_phi += (self.G * disc) * phi
                self.acc_c += disc * cost[..., t, :].to(torch.float64)
                tm = term[..., t]
                if bool(tm.any()):                                              # the exit's tail: gamma^(t+k) phi(exit)
                    phi_x = self.features(npos[..., t, :], None if ncell is None else ncell[..., t]).to(torch.float64)
                    self.acc_phi += (disc * self.gamma_step / (1 - self.gamma)) * phi_x * tm.unsqueeze(-1)
                self.disc *= self.gamma_step
                self.steps += 1
                self._push(done[..., t])
        return Expectations(self.phi.to(self.out_dtype), self.c.to(self.out_dtype))

    def state_dict(self) -> dict[str, Any]:
        st = {k: getattr(self, k).clone() for k in ("acc_phi", "acc_c", "disc", "phi", "c", "episodes", "counting")}
        return {**st, "steps": self.steps}

    def load_state_dict(self, st: dict[str, Any]) -> None:
        for k, v in st.items():
            setattr(self, k, v.clone() if torch.is_tensor(v) else v)


class NoExpectations:
    """The targets themselves (``phi_E``, ``budget``): no dual step moves (plain SAC, ``sac.reward: env``)."""

    def __init__(self, phi_E: torch.Tensor, budget: torch.Tensor):
        self.out = Expectations(phi_E, budget.expand(phi_E.shape[0], -1).clone())

    def __call__(self, policy, batch) -> Expectations:
        return self.out

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, st: dict[str, Any]) -> None: ...
