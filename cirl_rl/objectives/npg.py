"""The natural policy gradient step for softmax policies, in log space (eq. (2.10))."""

from __future__ import annotations

import torch

__all__ = ["POLICY_STEPS", "NPGStep", "make_policy_step"]


class NPGStep:
    """Entropy-regularised NPG (Cen et al., 2021), eq. (2.10), applied to log-probabilities:

    ``log pi'(a|s) = (1 - eta beta / (1 - gamma)) log pi(a|s) + eta Q(s, a) / (1 - gamma) - log Z_s``.

    With ``eta = (1 - gamma) / beta`` the first term vanishes and the step is soft policy
    iteration, ``pi' = softmax(Q / beta)`` (footnote 2 of §2.3).

    Args:
        eta: step size ``eta_pi`` (> 0, at most ``(1 - gamma) / beta`` for a convex combination).
        beta: temperature. gamma: discount.

    Examples:
        >>> import torch
        >>> step = NPGStep(eta=0.9, beta=0.1, gamma=0.9)   # eta = (1 - gamma) / beta
        >>> Q = torch.tensor([[[1.0, 0.0]]])
        >>> lp = step(torch.log(torch.full((1, 1, 2), 0.5)), Q)
        >>> torch.allclose(lp.exp(), torch.softmax(Q / 0.1, -1))
        True
    """

    def __init__(self, eta: float, beta: float, gamma: float):
        if eta <= 0:
            raise ValueError(f"optim.eta_pi: the NPG step must be > 0, got {eta}")
        if beta > 0 and eta * beta / (1 - gamma) > 1 + 1e-12:
            raise ValueError(f"optim.eta_pi: eta*beta/(1-gamma) = {eta * beta / (1 - gamma):.3g} > 1 overshoots "
                             f"soft policy iteration; use eta_pi <= (1-gamma)/beta = {(1 - gamma) / beta:.4g}")
        self.beta, self.gamma = float(beta), float(gamma)
        self.set_eta(eta)

    def set_eta(self, eta: float) -> None:
        """Change the step size (schedules call this)."""
        self.eta = float(eta)
        self.keep = 1.0 - self.eta * self.beta / (1.0 - self.gamma)
        self.scale = self.eta / (1.0 - self.gamma)

    def __call__(self, log_pi: torch.Tensor, Q: torch.Tensor) -> torch.Tensor:
        """New normalised log-probabilities ``[R, S, A]`` from ``log_pi[R, S, A]`` and ``Q[R, S, A]``."""
        if torch.is_grad_enabled():
            log_pi, Q = log_pi.detach(), Q.detach()
        z = Q * self.scale if self.keep == 0.0 else torch.add(Q * self.scale, log_pi, alpha=self.keep)
        return torch.log_softmax(z, -1)  # z - log Z_s, one fused kernel


def soft_policy_iteration(eta: float | None, beta: float, gamma: float) -> NPGStep:
    """NPG with ``eta = (1 - gamma) / beta``: ``pi' = softmax(Q / beta)``."""
    return NPGStep(eta=(1 - gamma) / beta, beta=beta, gamma=gamma)


POLICY_STEPS = {"npg": NPGStep, "soft_policy_iteration": soft_policy_iteration}


def make_policy_step(name: str, eta: float | None, beta: float, gamma: float) -> NPGStep:
    if name not in POLICY_STEPS:
        raise ValueError(f"loss.policy: unknown policy step {name!r}; choose one of {sorted(POLICY_STEPS)}")
    return POLICY_STEPS[name](eta=eta, beta=beta, gamma=gamma)
