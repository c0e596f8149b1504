"""The natural policy gradient step for softmax policies, in log space (eq. (2.10))."""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["POLICY_STEPS", "NPGStep", "make_policy_step"]


class NPGStep:
    """Entropy-regularised NPG (Cen et al., 2021), eq. (2.10), applied to log-probabilities:

    ``log pi'(a|s) = (1 - eta beta / (1 - gamma)) log pi(a|s) + eta Q(s, a) / (1 - gamma) - log Z_s``.

    With ``eta = (1 - gamma) / beta`` the first term vanishes and the step is soft policy
    iteration, ``pi' = softmax(Q / beta)`` (footnote 2 of §2.3).

    Args:
        eta: step size ``eta_pi`` (> 0, at most ``(1 - gamma) / beta`` for a convex combination): a float or
            one value per run ``[R]``.
        beta: temperature, a float or ``[R]``. gamma: discount.

    Examples:
        >>> import torch
        >>> step = NPGStep(eta=0.9, beta=0.1, gamma=0.9)   # eta = (1 - gamma) / beta
        >>> Q = torch.tensor([[[1.0, 0.0]]])
        >>> lp = step(torch.log(torch.full((1, 1, 2), 0.5)), Q)
        >>> torch.allclose(lp.exp(), torch.softmax(Q / 0.1, -1))
        True
    """

    def __init__(self, eta, beta, gamma: float):
        e, b = np.asarray(eta, dtype=np.float64), np.asarray(beta, dtype=np.float64)
        if (e <= 0).any():
            raise ValueError(f"optim.eta_pi: the NPG step must be > 0, got {eta}")
        ratio = e * b / (1 - gamma)
        if (b > 0).all() and (ratio > 1 + 1e-12).any():
            raise ValueError(f"optim.eta_pi: eta*beta/(1-gamma) = {float(ratio.max()):.3g} > 1 overshoots "
                             f"soft policy iteration; use eta_pi <= (1-gamma)/beta = "
                             f"{float((1 - gamma) / b.max()):.4g}")
        self.beta = float(beta) if np.ndim(beta) == 0 else b
        self.gamma = float(gamma)
        self.set_eta(eta)

    def set_eta(self, eta) -> None:
        """Change the step size (schedules call this): a float, or one value per run ``[R]``."""
        if np.ndim(eta) == 0 and np.ndim(self.beta) == 0:
            self.eta = float(eta)
            self.keep = 1.0 - self.eta * self.beta / (1.0 - self.gamma)
            self.scale = self.eta / (1.0 - self.gamma)
            self._per_run = None
            return
        # per-run steps or temperatures: [R] coefficients in float64 (the scalar path's arithmetic), cast to
        # the tables' dtype once, at the first call after each change
        self.eta = np.asarray(eta, dtype=np.float64)
        self.keep = 1.0 - self.eta * self.beta / (1.0 - self.gamma)
        self.scale = self.eta / (1.0 - self.gamma) * np.ones_like(self.keep)
        self._per_run = {}

    def _coefficients(self, like: torch.Tensor):
        key = (like.dtype, like.device)
        c = self._per_run.get(key)
        if c is None:
            shape = (-1,) + (1,) * (like.ndim - 1)
            c = self._per_run[key] = (torch.from_numpy(self.scale).to(like.dtype).to(like.device).reshape(shape),
                                      torch.from_numpy(self.keep).to(like.dtype).to(like.device).reshape(shape),
                                      bool((self.keep == 0).all()))
        return c

    def __call__(self, log_pi: torch.Tensor, Q: torch.Tensor) -> torch.Tensor:
        """New normalised log-probabilities ``[R, S, A]`` from ``log_pi[R, S, A]`` and ``Q[R, S, A]``."""
        if torch.is_grad_enabled():
            log_pi, Q = log_pi.detach(), Q.detach()
        if self._per_run is not None:
            scale, keep, spi = self._coefficients(Q)
            # addcmul rounds like add(alpha=) (one fused multiply-add), so equal values give the scalar's bits
            z = Q * scale if spi else torch.addcmul(Q * scale, log_pi, keep)
            return torch.log_softmax(z, -1)
        z = Q * self.scale if self.keep == 0.0 else torch.add(Q * self.scale, log_pi, alpha=self.keep)
        return torch.log_softmax(z, -1)  # z - log Z_s, one fused kernel


def soft_policy_iteration(eta: float | None, beta, gamma: float) -> NPGStep:
    """NPG with ``eta = (1 - gamma) / beta``: ``pi' = softmax(Q / beta)`` (``beta`` a float or ``[R]``)."""
    eta = (1 - gamma) / beta if np.ndim(beta) == 0 else (1 - gamma) / np.asarray(beta, dtype=np.float64)
    return NPGStep(eta=eta, beta=beta, gamma=gamma)


POLICY_STEPS = {"npg": NPGStep, "soft_policy_iteration": soft_policy_iteration}


def make_policy_step(name: str, eta, beta, gamma: float) -> NPGStep:
    if name not in POLICY_STEPS:
        raise ValueError(f"loss.policy: unknown policy step {name!r}; choose one of {sorted(POLICY_STEPS)}")
    return POLICY_STEPS[name](eta=eta, beta=beta, gamma=gamma)
