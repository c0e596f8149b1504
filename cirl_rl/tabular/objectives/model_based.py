"""Model-based counterparts for GDA-CIRL (Algorithm 1): exact soft policy evaluation."""

from __future__ import annotations

from collections.abc import Callable

import torch

from ...model.cmdp import TabularCMDP
from ...model.exact import PolicySystem

__all__ = ["ExactSoftQEvaluation"]


class ExactSoftQEvaluation:
    """Soft-Q evaluation of Algorithm 1 by one linear solve (eq. (2.12)-(2.13) at their fixed point).

    Replaces the TD loss when the model is known: ``Q <- Q^pi`` exactly for the current reward
    ``r = Phi w - Psi xi``. Same constructor shape as :class:`~cirl_rl.tabular.objectives.SoftQLoss`
    (``qvalue, log_policy, reward, beta``) plus the CMDP, so the config swaps one for the other.
    """

    def __init__(self, qvalue, log_policy: Callable[[], torch.Tensor], reward: Callable[[], torch.Tensor],
                 beta: float, cmdp: TabularCMDP):
        self.qvalue, self._log_policy, self._reward = qvalue, log_policy, reward
        self.beta, self.cmdp, self.gamma = float(beta), cmdp, cmdp.gamma
        self._P = cmdp.P.to(qvalue.Q.dtype)

    def make_value_estimator(self, value_type=None, gamma: float | None = None, **kw):
        if gamma is not None:
            self.gamma = float(gamma)
        return self

    @torch.no_grad()
    def step(self, system: PolicySystem | None = None) -> dict[str, torch.Tensor]:
        """Set ``Q`` to the exact soft ``Q^pi`` of the current reward.

        Args:
            system: a :class:`~cirl_rl.model.exact.PolicySystem` already factored for the current
                policy (the trainer passes the one it built for the occupancy); built if None.
        """
        Qd = self.qvalue.Q
        if system is None:
            system = PolicySystem(self._P, self._log_policy().detach().exp().to(Qd.dtype), self.gamma)
        Q, _ = system.soft_q(self._reward().detach().to(Qd.dtype), self.beta)
        Qd.copy_(Q)
        return {}
