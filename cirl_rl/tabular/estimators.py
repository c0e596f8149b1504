"""Estimators of the policy's feature and cost expectations, the inputs of the dual steps.

Each returns :class:`Expectations`: ``phi[R, D]`` (``Phi^T mu_pi``; ``None`` when the learner has no
reward weights, as Q-CIRL) and ``c[R, K]`` (``Psi^T mu_pi``), normalised as eq. (2.2), with the
occupancy ``mu[R, S, A]`` it came from for the tabular ones (``occupancy`` in the config):

* :class:`SampledOccupancy` (``sampled``): eq. (2.18) on the policy's batch, a renewal ratio over a
  stream of episodes (SGDA-CIRL, Q-CIRL);
* :class:`ExactOccupancy` (``exact``): the linear solve of eq. (2.2) through the model (GDA-CIRL).

A continuous learner writes the same two vectors from discounted sample averages of its features
and costs (``docs/extending.md``); the dual steps do not change.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from ..core.contracts import Expectations
from ..model import exact
from ..model.estimation import empirical_occupancy

__all__ = ["ESTIMATORS", "ExactOccupancy", "Expectations", "PolicySystemCache", "SampledOccupancy"]


class _Projections:
    """``mu[R, S*A] -> (Phi^T mu, Psi^T mu)`` on numpy views (CPU) or in torch."""

    def __init__(self, feature_expectation: Callable | None, feature_expectation_np: Callable | None,
                 Psi: torch.Tensor):
        S, A, K = Psi.shape
        self._phi, self._phi_np = feature_expectation, feature_expectation_np
        self._Psi = Psi
        self._PsiT = Psi.reshape(S * A, K).T.contiguous().numpy() if Psi.device.type == "cpu" else None

    def __call__(self, mu: torch.Tensor) -> Expectations:
        R = mu.shape[0]
        if self._PsiT is not None and not torch.is_grad_enabled():
            m = mu.numpy().reshape(R, -1)
            phi = torch.from_numpy(self._phi_np(m)) if self._phi_np is not None else None
            return Expectations(phi, torch.from_numpy(m @ self._PsiT.T), mu)
        S, A, K = self._Psi.shape
        c = mu.reshape(R, S * A).to(self._Psi.dtype) @ self._Psi.reshape(S * A, K)
        return Expectations(self._phi(mu) if self._phi is not None else None, c, mu)


class SampledOccupancy:
    """eq. (2.18) on a stream: every step of the on-policy envs counts with its own ``step_count``
    (no mask), divided by the batch's episode starts (the renewal ratio). A batch of long episodes may
    hold no start for a run; that run divides by its running mean of starts per batch (EMA rate
    :attr:`STARTS_RATE`). Exploring envs (the last ``explore_batch`` of each run) are left out."""

    STARTS_RATE = 0.02  # a window of ~50 iterations

    def __init__(self, projections: _Projections, n_states: int, n_actions: int, gamma: float, max_steps: int,
                 explore_batch: int = 0, dtype: torch.dtype = torch.float32):
        self.proj, self.S, self.A, self.gamma = projections, n_states, n_actions, gamma
        self.step_bound, self.explore_batch, self.dtype = int(max_steps) + 1, int(explore_batch), dtype
        self.starts: np.ndarray | None = None  # [R] float64

    needs_samples = True

    def __call__(self, policy, batch) -> Expectations:
        on_policy = batch.batch_size[1] - self.explore_batch  # the exploring envs come last
        mu_sum, n0 = empirical_occupancy(batch, self.S, self.A, self.gamma, step_bound=self.step_bound,
                                         dtype=self.dtype, normalise=False, envs=on_policy)
        n0 = n0.numpy()
        if self.starts is None:
            self.starts = np.maximum(n0, 1).astype(np.float64)
        else:
            self.starts += self.STARTS_RATE * (n0 - self.starts)
        mu = mu_sum.numpy()  # a fresh array: divide in place
        mu /= (n0 if n0.all() else np.where(n0 > 0, n0, np.maximum(self.starts, 1e-3)))[:, None, None]
        return self.proj(mu_sum)

    def state_dict(self) -> dict:
        return {} if self.starts is None else {"starts": torch.from_numpy(self.starts.copy())}

    def load_state_dict(self, st: dict) -> None:
        self.starts = st["starts"].numpy().copy() if "starts" in st else None


class PolicySystemCache:
    """The :class:`~cirl_rl.model.exact.PolicySystem` of the current policy, factored once per policy version
    and shared by the pieces that need it (GDA-CIRL's exact critic and exact occupancy)."""

    def __init__(self, P: torch.Tensor, gamma: float):
        self.P, self.gamma = P, gamma
        self._key, self._system = None, None

    def get(self, log_probs: torch.Tensor) -> exact.PolicySystem:
        key = (log_probs.data_ptr(), log_probs._version)
        if key != self._key:
            self._system = exact.PolicySystem(self.P, log_probs.exp(), self.gamma)
            self._key = key
        return self._system

    def clear(self) -> None:
        self._key, self._system = None, None


class ExactOccupancy:
    """The occupancy of the current policy through the model, eq. (2.2) (GDA-CIRL, Algorithm 1)."""

    needs_samples = False

    def __init__(self, projections: _Projections, systems: PolicySystemCache, nu0: torch.Tensor):
        self.proj, self.systems, self.nu0 = projections, systems, nu0

    def __call__(self, policy, batch) -> Expectations:
        return self.proj(self.systems.get(policy.log_probs).occupancy(self.nu0))

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, st: dict) -> None:
        self.systems.clear()


ESTIMATORS = {"sampled": SampledOccupancy, "exact": ExactOccupancy}
