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

**The deployed policy's cost** (``sac.mode_envs``, ``cost_counted``): the robot runs the actor's mode, not its
samples, and a deterministic policy cannot mix between crossing a constrained region and going round it at one
state the way the soft-optimal one does: its cost per run is what the constraint is about. The last
``sac.mode_envs`` of each run's envs act with the mode (:class:`~cirl_rl.continuous.networks.ModeEnvsActor`); the cost
estimate ``c_pi`` that the dual step on ``xi`` reads is then theirs alone, and the feature estimate ``phi_pi`` that
the step on ``w`` reads stays the sampling envs' (the maximum-entropy game of eq. (2.21) is about the soft policy).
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
        episodes enter the feature estimate (None: all; the env's ``~explore_envs``, less the mode envs).
        cost_counted: ``[R, N]`` bool, the envs whose episodes enter the cost estimate (None: ``counted``).
    """

    def __init__(self, features, gamma: float, runs: int, envs: int, phi_E: torch.Tensor, budget: torch.Tensor,
                 dt: float, window: int = 20, warmup: int = 0, action_repeat: int = 1,
                 counted: torch.Tensor | None = None, cost_counted: torch.Tensor | None = None):
        self.features, self.gamma, self.window, self.dt = features, float(gamma), int(window), float(dt)
        k = int(action_repeat)
        self.G, self.gamma_step = (1.0 - self.gamma ** k) / (1.0 - self.gamma), self.gamma ** k
        self.warmup, self.steps = int(warmup), 0
        self.counting = torch.full((runs, envs), self.warmup == 0)   # per env: its episode began after the warm-up
        self.counted = torch.ones(runs, envs, dtype=torch.bool) if counted is None else \
            counted.to(torch.bool).cpu().expand(runs, envs).clone()
        self.cost_counted = self.counted.clone() if cost_counted is None else \
            cost_counted.to(torch.bool).cpu().expand(runs, envs).clone()
        if not bool(self.counted.any(-1).all()) or not bool(self.cost_counted.any(-1).all()):
            raise ValueError("EpisodeExpectations: every run needs an env that starts from nu0 for each estimate "
                             "(counted, cost_counted); lower env.explore_starts or sac.mode_envs, or raise "
                             "env.num_envs")
        D, K = phi_E.shape[-1], budget.shape[-1]
        dt = torch.float64
        self.acc_phi = torch.zeros(runs, envs, D, dtype=dt)
        self.acc_c = torch.zeros(runs, envs, K, dtype=dt)
        self.disc = torch.ones(runs, envs, dtype=dt)
        self.phi = phi_E.to(dt).expand(runs, D).clone()
        self.c = budget.to(dt).expand(runs, K).clone()
        self.episodes = torch.zeros(runs, dtype=torch.long)          # folded into phi, per run
        self.cost_episodes = torch.zeros(runs, dtype=torch.long)     # folded into c, per run
        self.out_dtype = phi_E.dtype

    def _push(self, ended: torch.Tensor) -> None:
        """Fold the counted episodes that ended (``ended[R, N]``) into the per-run averages, then reset their sums."""
        live = ended & self.counting
        if self.steps >= self.warmup:
            self.counting |= ended                                              # the next episode is the policy's
        g = 1.0 - self.gamma
        self.phi, n_phi = self._ema(self.phi, self.episodes, live & self.counted, self.acc_phi, g)
        self.c, n_c = self._ema(self.c, self.cost_episodes, live & self.cost_counted, self.acc_c, g / self.dt)
        self.episodes += n_phi
        self.cost_episodes += n_c
        self._reset(ended)

    def _ema(self, est: torch.Tensor, seen: torch.Tensor, done: torch.Tensor, acc: torch.Tensor, scale: float):
        """``est[R, X]`` moved towards the mean of ``scale * acc`` over the envs ``done[R, N]``: an EMA of rate
        ``1 / window`` per episode (``n`` episodes at once weigh ``1 - (1 - 1/window)^n``; all of it at a run's
        first). Returns the new estimate and the episodes folded per run."""
        n = done.sum(-1)                                                        # [R]
        if not bool(n.any()):
            return est, n
        d = done.to(torch.float64).unsqueeze(-1)
        mean = scale * (acc * d).sum(1) / n.clamp_min(1).unsqueeze(-1)
        keep = (1.0 - 1.0 / self.window) ** n.to(torch.float64)
        keep = torch.where(seen == 0, torch.zeros_like(keep), keep)
        keep = torch.where(n == 0, torch.ones_like(keep), keep).unsqueeze(-1)
        return keep * est + (1 - keep) * mean, n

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
        st = {k: getattr(self, k).clone() for k in ("acc_phi", "acc_c", "disc", "phi", "c", "episodes",
                                                      "cost_episodes", "counting")}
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
