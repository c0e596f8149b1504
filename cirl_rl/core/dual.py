"""The dual steps of every CIRL learner, on expectations (not on occupancy tables).

Both steps consume **normalised discounted expectations**, ``(1 - gamma) E[sum_t gamma^t f(s_t, a_t)]``
(the occupancy convention of eq. (2.2)):

* :class:`RewardDualStep` takes the policy's feature expectation ``phi_pi[R, D]`` and the expert's
  ``phi_E[R, D]``;
* :class:`ConstraintDualStep` takes the policy's cost expectation ``c_pi[R, K]`` and the budget in
  the same units, ``(1 - gamma) b[K]``.

A tabular learner computes them from occupancy tables (``Phi^T mu``, ``Psi^T mu``); a continuous one
from discounted sample averages of its features and costs. The steps do not know which: they update
``w[R, D]`` and ``xi[R, K]`` in place. Step sizes may be scalars or one value per run, ``[R]``.

Register a new step in :data:`DUAL_REWARD_STEPS` / :data:`DUAL_CONSTRAINT_STEPS` (``dual.reward``,
``dual.constraint`` in the config).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from .projections import project, project_numpy

__all__ = ["DUAL_CONSTRAINT_STEPS", "DUAL_REWARD_STEPS", "ConstraintDualStep", "IQRewardStep", "NoDualStep",
           "PIDConstraintStep", "PIDRewardStep", "RewardDualStep"]


def _eta(eta, like: np.ndarray):
    """A scalar step, or ``[R]`` steps broadcast over the trailing dim of ``like[R, D]``."""
    if np.ndim(eta) == 0:
        return float(eta)
    return np.asarray(eta, dtype=like.dtype).reshape(-1, *([1] * (like.ndim - 1)))


def _fast(*tensors: torch.Tensor) -> bool:
    """The numpy path: CPU tensors, no autograd recording."""
    return not torch.is_grad_enabled() and all(t.device.type == "cpu" for t in tensors)


class RewardDualStep:
    """Projected (sub)gradient descent on the reward weights, eq. (2.11) / (2.18) and (2.21):

    ``w <- P_{B_c}((1 - eta_w lambda) w - eta_w (phi_pi - phi_E))``

    with ``phi_pi = Phi^T mu_pi`` and ``phi_E = Phi^T mu_E`` in the tabular case, so ``w`` grows on the
    features the expert visits more often than the policy. The projection (``l1_ball``, ``l2_ball``,
    ``linf_ball``, ``nonneg``, ``l1_ball_nonneg`` or ``none``) and its radius ``c`` come from the config
    (``projection.kind``, ``projection.radius``); ``lambda`` is ``optim.weight_decay_w`` (ridge, 0: off).

    Args:
        eta: ``eta_w``, a float or ``[R]``.
        projection: the set ``B_c``. radius: its radius. weight_decay: ``lambda``.

    Examples:
        >>> import torch
        >>> w = torch.zeros(1, 2)
        >>> step = RewardDualStep(0.5, projection="none")
        >>> _ = step(w, phi_pi=torch.tensor([[0.2, 0.8]]), phi_E=torch.tensor([[0.6, 0.4]]))
        >>> w
        tensor([[ 0.2000, -0.2000]])
    """

    def __init__(self, eta, projection: str = "l2_ball", radius: float = math.sqrt(2), weight_decay: float = 0.0):
        self.eta, self.projection = eta, projection
        self.radius = float(radius) if np.ndim(radius) == 0 else np.asarray(radius, dtype=np.float64)  # or [R]
        self.weight_decay = float(weight_decay)
        project(torch.zeros(max(np.size(self.radius), 1), 1), projection, self.radius)  # validates the name early

    def set_eta(self, eta) -> None:
        self.eta = eta

    def __call__(self, w: torch.Tensor, phi_pi: torch.Tensor, phi_E: torch.Tensor) -> dict[str, Any]:
        """Update ``w[R, D]`` in place; returns ``{"grad_w": phi_pi - phi_E}``."""
        if _fast(w, phi_pi, phi_E):
            wn = w.detach().numpy()
            grad = phi_pi.numpy().astype(wn.dtype, copy=True)
            grad -= phi_E.numpy()
            eta = _eta(self.eta, wn)
            if self.weight_decay:
                wn *= 1.0 - self.weight_decay * eta
            wn -= eta * grad
            wn[...] = project_numpy(wn, self.projection, self.radius)
            return {"grad_w": torch.from_numpy(grad)}
        with torch.no_grad():
            grad = (phi_pi - phi_E).to(w.dtype)
            eta = torch.as_tensor(self.eta, dtype=w.dtype, device=w.device)
            eta = eta.reshape(-1, *([1] * (w.ndim - 1))) if eta.ndim else eta
            if self.weight_decay:
                w.mul_(1.0 - self.weight_decay * eta)
            w.sub_(eta * grad)
            w.copy_(project(w, self.projection, self.radius))
        return {"grad_w": grad}


class IQRewardStep(RewardDualStep):
    """The reward step of IQ-Learn's objective for a linear reward head ``r_w = Phi w`` (the state-only Q-CIRL).

    With ``Q_r`` the soft Q of ``r_w`` under ``pi`` (eq. (2.23)), the inverse objective of eq. (2.25) reads
    ``J(w) = E_{mu_E}[phi(r_w)] - (1 - gamma) E_{nu0}[V_{r_w}^pi]``, and for the chi2 divergence
    ``phi(x) = x - x^2 / (4 alpha)`` its gradient at fixed ``pi`` is
    ``phi_E - phi_pi - M w / (2 alpha)``, ``M = Phi^T diag(mu_E) Phi`` (the expert's second moment of the
    features). One step of gradient ascent on ``J``, then the projection:

    ``w <- P_{B_c}(w - eta_w (phi_pi - phi_E + M w / (2 alpha)))``.

    It is :class:`RewardDualStep` plus the chi2 term, an expert-weighted ridge that vanishes as
    ``alpha -> inf``; ``divergence="plain"`` (``phi(x) = x``) drops it, and the step is then the maximum-
    entropy IRL Lagrangian's, eq. (2.21) (``docs/results.md``: the ridge biases the recovered reward).

    Args:
        eta, projection, radius, weight_decay: as :class:`RewardDualStep`. alpha: the chi2 coefficient.
        divergence: ``"chi2"`` or ``"plain"``.
        second_moment: ``M`` as ``[R, D, D]``, or its diagonal ``[R, D]`` (one-hot features).
    """

    def __init__(self, eta, projection: str = "none", radius: float = math.sqrt(2), weight_decay: float = 0.0,
                 alpha: float = 0.5, divergence: str = "chi2", second_moment: torch.Tensor | None = None):
        super().__init__(eta, projection, radius, weight_decay)
        if divergence not in ("chi2", "plain"):
            raise ValueError(f"dual.reward_kwargs.divergence: {divergence!r}; choose 'chi2' or 'plain'")
        if not alpha > 0:
            raise ValueError(f"dual.reward_kwargs.alpha (the chi2 coefficient) must be > 0, got {alpha}")
        self.alpha, self.divergence = float(alpha), divergence
        self.M = second_moment

    def __call__(self, w: torch.Tensor, phi_pi: torch.Tensor, phi_E: torch.Tensor) -> dict[str, Any]:
        if self.divergence == "plain" or self.M is None:
            return super().__call__(w, phi_pi, phi_E)
        M = self.M.to(w.dtype)
        reg = M * w if M.ndim == w.ndim else (M @ w.unsqueeze(-1)).squeeze(-1)
        return super().__call__(w, phi_pi + reg.detach() / (2 * self.alpha), phi_E)


class ConstraintDualStep:
    """Projected gradient descent on the multipliers, eq. (2.11) / (2.18) / (2.32):

    ``xi <- max(0, xi - eta_xi (budget - c_pi))``, ``budget = (1 - gamma) b``,

    so ``xi`` grows while a constraint is violated (``c_pi > budget``), with ``c_pi = Psi^T mu_pi``
    in the tabular case (the guide's units: ``Psi^T mu <= (1 - gamma) b``).

    ``start`` (``dual.constraint_kwargs.start``, default 0) holds ``xi`` for the first ``start`` steps (one a
    training iteration): the multiplier starts once the policy has something to constrain, so it does not wind up
    on the cost of a policy that has not yet found the exits (issue #22). The count is part of the checkpoint.

    Examples:
        >>> import torch
        >>> xi = torch.zeros(1, 1)
        >>> _ = ConstraintDualStep(2.0)(xi, c_pi=torch.tensor([[0.3]]), budget=torch.tensor([0.1]))
        >>> xi
        tensor([[0.4000]])
    """

    def __init__(self, eta, start: int = 0):
        self.eta = eta
        if isinstance(start, bool) or not isinstance(start, int) or start < 0:
            raise ValueError(f"dual.constraint_kwargs.start must be a whole number of steps >= 0, got {start!r}")
        self.start, self.calls = int(start), 0

    def set_eta(self, eta) -> None:
        self.eta = eta

    def state_dict(self) -> dict[str, Any]:
        return {"calls": self.calls}

    def load_state_dict(self, st: dict[str, Any]) -> None:
        self.calls = int(st.get("calls", self.start))   # checkpoints before the count: past any hold

    def _held(self) -> bool:
        """Count this step; True while ``xi`` is held (the first ``start`` steps)."""
        self.calls += 1
        return self.calls <= self.start

    def __call__(self, xi: torch.Tensor, c_pi: torch.Tensor, budget: torch.Tensor) -> dict[str, Any]:
        """Update ``xi[R, K]`` in place; returns ``{"constraint_slack": budget - c_pi}``."""
        if self._held():
            return {"constraint_slack": budget - c_pi}
        return self._ascend(xi, c_pi, budget)

    def _ascend(self, xi: torch.Tensor, c_pi: torch.Tensor, budget: torch.Tensor) -> dict[str, Any]:
        if _fast(xi, c_pi, budget):
            x = xi.detach().numpy()
            slack = budget.numpy() - c_pi.numpy()
            x -= _eta(self.eta, x) * slack
            np.maximum(x, 0.0, out=x)
            return {"constraint_slack": torch.from_numpy(slack)}
        with torch.no_grad():
            slack = budget - c_pi
            eta = torch.as_tensor(self.eta, dtype=xi.dtype, device=xi.device)
            eta = eta.reshape(-1, *([1] * (xi.ndim - 1))) if eta.ndim else eta
            xi.sub_(eta * slack.to(xi.dtype)).clamp_(min=0.0)
        return {"constraint_slack": slack}


def _gain(k, name: str) -> float | np.ndarray:
    try:
        np.asarray(k, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number >= 0 (or one per run), got {k!r}") from None
    if np.ndim(k) == 0:
        if not float(k) >= 0:
            raise ValueError(f"{name} must be >= 0, got {k}")
        return float(k)
    k = np.asarray(k, dtype=np.float64)
    if not (k >= 0).all():
        raise ValueError(f"{name} must be >= 0, got {k.tolist()}")
    return k


class _PIDState:
    """A PID step's own state: its integral term and the last error (or cost), kept in the checkpoint."""

    integral: torch.Tensor | None = None
    prev: torch.Tensor | None = None

    def state_dict(self) -> dict[str, Any]:
        return {k: None if v is None else v.clone() for k, v in (("integral", self.integral), ("prev", self.prev))}

    def load_state_dict(self, st: dict[str, Any]) -> None:
        self.integral, self.prev = (None if st.get(k) is None else st[k].clone() for k in ("integral", "prev"))


class PIDRewardStep(_PIDState, RewardDualStep):
    """A PID controller on the feature-matching error (Stooke, Achiam and Abbeel, 2020, "Responsive Safety in
    Reinforcement Learning by PID Lagrangian Methods", Algorithm 2, here for the reward player too).

    With the error ``e_t = phi_pi - phi_E`` (the gradient of eq. (2.21)), the integral term is the plain
    projected step of :class:`RewardDualStep` on its own state ``I``, and the weights the learner sees add a
    proportional and a derivative term::

        I   <- P_{B_c}((1 - eta_w lambda) I - eta_w e_t)                      (eq. (2.21): k_I = eta_w)
        w_t  = P_{B_c}(I - k_p e_t - k_d (e_t - e_{t-1}))

    The plain step is the integral-only controller, and with a player that answers late (a neural policy takes
    hundreds of updates to follow ``w``) an integral controller overshoots and cycles: ``w`` keeps moving for as
    long as the lagged policy has not answered. The proportional term moves ``w`` back as soon as the error
    falls, so the iterate settles where the error is zero, the same fixed point (``e = 0``: ``w = I``).
    ``k_p = k_d = 0`` is :class:`RewardDualStep` exactly.

    Args:
        eta, projection, radius, weight_decay: as :class:`RewardDualStep` (``eta`` is ``k_I``).
        kp, kd: the proportional and derivative gains (``dual.reward_kwargs``), floats or ``[R]``.
    """

    def __init__(self, eta, projection: str = "l2_ball", radius: float = math.sqrt(2), weight_decay: float = 0.0,
                 kp: float = 0.0, kd: float = 0.0):
        super().__init__(eta, projection, radius, weight_decay)
        self.kp, self.kd = _gain(kp, "dual.reward_kwargs.kp"), _gain(kd, "dual.reward_kwargs.kd")
        self.integral: torch.Tensor | None = None
        self.prev: torch.Tensor | None = None

    def __call__(self, w: torch.Tensor, phi_pi: torch.Tensor, phi_E: torch.Tensor) -> dict[str, Any]:
        if self.integral is None:
            self.integral = w.detach().clone()
        e = (phi_pi - phi_E).to(w.dtype)
        de = e - self.prev if self.prev is not None else torch.zeros_like(e)
        out = super().__call__(self.integral, phi_pi, phi_E)              # I <- P(I - eta e)
        with torch.no_grad():
            kp = torch.as_tensor(self.kp, dtype=w.dtype).reshape(-1, *([1] * (w.ndim - 1)))
            kd = torch.as_tensor(self.kd, dtype=w.dtype).reshape(-1, *([1] * (w.ndim - 1)))
            w.copy_(project(self.integral - kp * e - kd * de, self.projection, self.radius))
        self.prev = e.detach().clone()
        return out


class PIDConstraintStep(_PIDState, ConstraintDualStep):
    """The PID Lagrangian multiplier of Stooke, Achiam and Abbeel (2020, Algorithm 2) on ``xi``.

    With the violation ``e_t = c_pi - budget`` (``budget = (1 - gamma) b``)::

        I    <- max(0, I + eta_xi e_t)                                  (eq. (2.32): k_I = eta_xi)
        xi_t  = max(0, I + k_p e_t + k_d max(0, c_t - c_{t-1}))

    The integral is :class:`ConstraintDualStep`'s step on its own state; the proportional term answers the
    violation at once and drops as soon as the cost falls, so ``xi`` does not wind up while the policy is still
    finding its way (the integral alone keeps growing for as long as the cost is over the budget). The
    derivative term reacts only to rising cost. ``k_p = k_d = 0`` is :class:`ConstraintDualStep` exactly.
    An upper bound ``xi_max`` (``dual.constraint_kwargs.xi_max``, default none) caps both ``I`` and ``xi``;
    ``start`` holds all three terms for the first steps, as :class:`ConstraintDualStep`'s.
    """

    def __init__(self, eta, kp: float = 0.0, kd: float = 0.0, xi_max: float | None = None, start: int = 0):
        super().__init__(eta, start)
        self.kp, self.kd = _gain(kp, "dual.constraint_kwargs.kp"), _gain(kd, "dual.constraint_kwargs.kd")
        if xi_max is not None and not (isinstance(xi_max, (int, float)) and float(xi_max) > 0):
            raise ValueError(f"dual.constraint_kwargs.xi_max must be > 0 (or null), got {xi_max}")
        self.xi_max = None if xi_max is None else float(xi_max)
        self.integral: torch.Tensor | None = None
        self.prev: torch.Tensor | None = None

    def state_dict(self) -> dict[str, Any]:
        """The PID terms' state and the held-step count."""
        return {**_PIDState.state_dict(self), **ConstraintDualStep.state_dict(self)}

    def load_state_dict(self, st: dict[str, Any]) -> None:
        _PIDState.load_state_dict(self, st)
        ConstraintDualStep.load_state_dict(self, st)

    def __call__(self, xi: torch.Tensor, c_pi: torch.Tensor, budget: torch.Tensor) -> dict[str, Any]:
        if self._held():
            return {"constraint_slack": budget - c_pi}
        if self.integral is None:
            self.integral = xi.detach().clone()
        c = c_pi.to(xi.dtype)
        rise = (c - self.prev).clamp_min(0) if self.prev is not None else torch.zeros_like(c)
        out = self._ascend(self.integral, c_pi, budget)                  # I <- max(0, I + eta (c - b))
        with torch.no_grad():
            if self.xi_max is not None:
                self.integral.clamp_(max=self.xi_max)
            kp = torch.as_tensor(self.kp, dtype=xi.dtype).reshape(-1, *([1] * (xi.ndim - 1)))
            kd = torch.as_tensor(self.kd, dtype=xi.dtype).reshape(-1, *([1] * (xi.ndim - 1)))
            new = (self.integral + kp * (c - budget.to(xi.dtype)) + kd * rise).clamp_(min=0.0)
            xi.copy_(new if self.xi_max is None else new.clamp_(max=self.xi_max))
        self.prev = c.detach().clone()
        return out


class NoDualStep:
    """Keeps the variable fixed (``dual.constraint: none`` for unconstrained IRL; Q-CIRL's reward)."""

    def __init__(self, eta=0.0, **_: Any):
        self.eta = eta

    def set_eta(self, eta) -> None:
        self.eta = eta

    def __call__(self, *args, **kwargs) -> dict[str, Any]:
        return {}


DUAL_REWARD_STEPS = {"projected_gradient": RewardDualStep, "pid": PIDRewardStep, "iq_chi2": IQRewardStep,
                     "none": NoDualStep}
DUAL_CONSTRAINT_STEPS = {"projected_gradient": ConstraintDualStep, "pid": PIDConstraintStep, "none": NoDualStep}
