"""The expert side of the loop: the demonstrations in a replay buffer, sampled per run, and the
occupancy target the reward dual step matches."""

from __future__ import annotations

import logging

import torch
from tensordict import TensorDictBase

from ..model import exact
from ..model.calibration import Calibration, solve_tilt, trajectory_costs
from ..model.cmdp import TabularCMDP
from ..model.estimation import cloned_policy, empirical_occupancy

__all__ = ["ExpertBuffer", "expert_target"]


class ExpertBuffer:
    """Demonstrations ``[R, N, T]`` (one set per run) in a TorchRL ``TensorDictReplayBuffer`` of whole
    trajectories (``R * N`` items of ``[T]`` steps). :meth:`sample` draws ``batch`` trajectories per run,
    ``[R, batch, T]``, each run from its own demonstrations; ``batch = 0`` gives them all.

    Args:
        demos: ``[R, N, T]`` or ``[N, T]`` (shared by all runs). runs: ``R``. batch: trajectories per run
            and draw. seed: the draws' generator.
    """

    def __init__(self, demos: TensorDictBase, runs: int, batch: int = 0, seed: int = 0):
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

        if demos.batch_dims == 2:
            demos = demos.unsqueeze(0).expand(runs, *demos.batch_size)
        if demos.batch_size[0] != runs:
            raise ValueError(f"demonstrations have {demos.batch_size[0]} runs but config 'runs' is {runs}; "
                             f"pass one set per run or a single [N, T] set")
        self.R, self.N, self.T = runs, int(demos.batch_size[1]), int(demos.batch_size[2])
        logging.getLogger("torchrl").setLevel(logging.WARNING)  # no "Initialized LazyTensorStorage" line
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(self.R * self.N), batch_size=max(batch, 1))
        self.buffer.extend(demos.reshape(-1, self.T))
        self.demos = self.buffer[:].reshape(self.R, self.N, self.T)
        self.batch = int(batch)
        self._g = torch.Generator().manual_seed(int(seed) + 31337)
        self._offsets = (torch.arange(self.R) * self.N).unsqueeze(1)

    def sample(self) -> TensorDictBase:
        """``[R, batch, T]``: ``batch`` trajectories of each run's own demonstrations (all when ``batch = 0``)."""
        if self.batch == 0:
            return self.demos
        idx = torch.randint(self.N, (self.R, self.batch), generator=self._g) + self._offsets
        return self.buffer[idx.reshape(-1)].reshape(self.R, self.batch, self.T)

    def state_dict(self) -> dict:
        return {"generator": self._g.get_state()}

    def load_state_dict(self, st: dict) -> None:
        if "generator" in st:
            self._g.set_state(st["generator"])


def expert_target(kind: str, demos: TensorDictBase, cmdp: TabularCMDP, *, sampled: bool, max_steps: int,
                  cloned_transitions: int, seed: int, calibrate: str = "none", calibrate_z: float = 3.0,
                  calibrate_tol: float = 0.01) -> tuple[torch.Tensor, Calibration | None]:
    """The expert occupancy the reward dual step matches, ``[R, S, A]`` float64 (``expert.target``), and what its
    calibration to the budget did (``None`` when ``calibrate`` is ``none``).

    * ``empirical``: eq. (2.9) on the demonstrations (the thesis). For sampled occupancies the
      demonstrations are truncated at ``collector.max_steps``, like the policy's episodes.
    * ``cloned``: the occupancy of the cloned expert policy ``pi_hat(a|s) = n(s, a) / n(s)``
      (:func:`~cirl_rl.model.estimation.cloned_policy`), exact for GDA-CIRL, and from ``cloned_transitions``
      simulated transitions per run for SGDA-CIRL (estimated exactly like the policy's own occupancy,
      so only the simulator touches ``P``). The maximum-likelihood estimate of ``mu_E`` when the
      dynamics are known or simulated: it keeps what the demonstrations say about the expert's actions
      and drops their start-state and transition noise (``docs/results.md``).

    ``calibrate: budget`` (``expert.calibrate``) reweights the demonstrations by the exponential tilt of
    :mod:`~cirl_rl.model.calibration` until the target costs ``b`` in every run whose demonstrations are within
    ``calibrate_z`` standard errors of it: the expert's constraints bind, so its expected cost is ``b``. The
    simulated target is re-estimated from the same seed at each tilt.
    """
    S, A = cmdp.n_states, cmdp.n_actions
    if kind not in ("empirical", "cloned"):
        raise ValueError(f"expert.target: unknown {kind!r}; choose 'empirical' (eq. (2.9)) or 'cloned'")
    trunc = max_steps if sampled else None
    Psi = cmdp.Psi.reshape(S * A, -1).to(torch.float64)

    def target(weights: torch.Tensor | None) -> torch.Tensor:
        if kind == "empirical":
            return empirical_occupancy(demos, S, A, cmdp.gamma, max_steps=trunc, weights=weights)
        pi_hat = cloned_policy(demos, S, A, weights=weights)
        if not sampled:
            return exact.occupancy(cmdp.P, cmdp.nu0, pi_hat, cmdp.gamma)
        from .collectors import simulated_occupancy

        return simulated_occupancy(cmdp, pi_hat, int(cloned_transitions), max_steps, seed=seed)

    if calibrate == "none":
        return target(None), None
    if calibrate != "budget":
        raise ValueError(f"expert.calibrate: unknown {calibrate!r}; choose 'budget' or 'none'")
    C = trajectory_costs(demos, cmdp.Psi, cmdp.gamma, trunc)          # [R, N, K]
    if C.ndim == 2:
        C = C.unsqueeze(0)

    def built(weights: torch.Tensor):
        mu = target(weights if demos.batch_dims == 3 else weights[0])
        mu = mu if mu.ndim == 3 else mu.unsqueeze(0)
        return mu, mu.reshape(mu.shape[0], -1) @ Psi

    mu, cal = solve_tilt(built, C, cmdp.budget.to(torch.float64), z=calibrate_z, tol=calibrate_tol)
    return (mu if demos.batch_dims == 3 else mu[0]), cal
