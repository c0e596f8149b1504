"""Calibrating the expert's dual target to the known budget (``expert.calibrate: budget``).

CIRL's premise is that the expert is optimal for the CMDP with the *known* constraints ``Psi^T mu <= b``
(eq. (2.4)); where a constraint binds (its multiplier ``xi_E > 0``), complementary slackness says the expert's
expected cost is exactly ``b``. A finite set of demonstrations does not cost ``b``: on the 6x6 world, 1 000
demonstrations per run cost 0.70-1.14 b (one standard error is about 0.13 b, because few trajectories touch a
constrained cell). The reward step matches the demonstrations' features (eq. (2.21)) while the constraint step holds
the policy at ``b`` (eq. (2.22)), so the gap between the two is explained by the reward: a run whose demonstrations
avoid the constrained cells more than ``b`` asks learns a reward that is lower beside them, and a ``xi`` that is
too small (Q-CIRL: 0.55 of the expert's in such a run; ``docs/results.md``, "Q-CIRL's constraint as a constraint").

The calibration uses the budget the learner is given. Each demonstration ``i`` gets the weight of an exponential
tilt (the I-projection of the empirical distribution onto ``{E[C] = b}``, the maximum-entropy reweighting)::

    q_i(lambda) = exp(lambda^T C_i) / mean_j exp(lambda^T C_j),   C_i = sum_t (1 - gamma) gamma^t psi(s_t, a_t)

and ``lambda`` is solved per run so that the *dual target built from the weighted demonstrations* costs ``b``
(for the ``cloned`` target: the occupancy of the policy cloned from the weighted counts, simulated or exact). A
constraint is calibrated only where the demonstrations are consistent with a binding one: their mean cost within
``z`` standard errors of ``b``. A demonstration set far below ``b`` says the constraint is slack (``xi_E = 0``)
and is left as it is; one far above says the expert breaks its budget, and is left as well (both are reported).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from .estimation import discount_weights

__all__ = ["Calibration", "binding_constraints", "solve_tilt", "tilt_weights", "trajectory_costs"]


def trajectory_costs(td: TensorDictBase, Psi: torch.Tensor, gamma: float, max_steps: int | None = None
                     ) -> torch.Tensor:
    """Each trajectory's discounted cost ``C[*R, N, K] = sum_t (1 - gamma) gamma^t psi(s_t, a_t)`` plus the exit
    tail ``gamma^(t+1)`` times the exit's mean cost over its actions: the per-trajectory terms whose mean over
    ``N`` is ``Psi^T mu_hat`` of eq. (2.9) (:func:`~cirl_rl.model.estimation.empirical_occupancy`)."""
    w_step, w_exit, _, _ = discount_weights(td, gamma, max_steps, torch.float64, check=False)
    s = td.get("observation").reshape(w_step.shape).long()
    a = td.get("action").reshape(w_step.shape).long()
    s2 = td.get(("next", "observation")).reshape(w_step.shape).long()
    Psi = Psi.to(torch.float64)
    c = w_step.unsqueeze(-1) * Psi[s, a] + w_exit.unsqueeze(-1) * Psi[s2].mean(-2)
    return c.sum(-2)


def tilt_weights(C: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """``q[*R, N]``, the tilt weights of the docstring, with mean 1 over each run's ``N`` trajectories
    (``C[*R, N, K]``, ``lam[*R, K]``; ``lam = 0`` gives ones)."""
    x = (C * lam.unsqueeze(-2)).sum(-1)
    return torch.softmax(x, dim=-1) * C.shape[-2]


def binding_constraints(C: torch.Tensor, b: torch.Tensor, z: float) -> tuple[torch.Tensor, torch.Tensor,
                                                                                torch.Tensor]:
    """``(active[*R, K], mean[*R, K], se[*R, K])``: the constraints whose demonstrations' mean cost is within ``z``
    standard errors of ``b`` (and that some demonstration pays for: a cost the data never show cannot be tilted).

    The test is a score test: its standard error is the one the mean would have if the expert's cost were ``b``.
    A cost paid by a few of the trajectories (a rare visit to a constrained cell) has a variance about proportional
    to its mean, so the sample's standard error is scaled by ``sqrt(b / mean)``; the sample's own would call a set
    that is short of costly trajectories by chance too certain (it has fewer of them to vary). ``se`` is reported
    as that null standard error."""
    n = C.shape[-2]
    mean = C.mean(-2)
    se = C.std(-2) / n ** 0.5 if n > 1 else torch.zeros_like(mean)
    se = torch.where(mean > 0, se * (b / mean.clamp_min(1e-300)).sqrt(), se)
    active = (se > 0) & ((mean - b).abs() <= z * se)
    return active, mean, se


@dataclass
class Calibration:
    """What :func:`solve_tilt` did, per run and constraint (``[R, K]``), in the units of ``b``."""

    active: torch.Tensor        # calibrated (within z standard errors of b)
    lam: torch.Tensor           # the tilt
    demo_cost: torch.Tensor     # the demonstrations' mean cost
    demo_se: torch.Tensor       # its standard error
    target_cost_before: torch.Tensor
    target_cost: torch.Tensor   # the dual target's cost after the tilt
    evaluations: int
    z: float
    tol: float

    def summary(self, b: torch.Tensor) -> dict:
        """``summary.json``'s ``expert_calibration``: per-run lists in multiples of ``b``."""
        def rel(x):
            return (x / b).tolist()

        return {"rule": f"exponential tilt of the demonstrations so that the dual target costs b, for constraints "
                        f"whose demonstrations cost within {self.z:g} standard errors of b (tolerance "
                        f"{self.tol:g} b); docs/equations.md, 'Calibrating the target to the budget'",
                "calibrated": self.active.tolist(), "tilt": self.lam.tolist(),
                "demonstrations_cost_over_b": rel(self.demo_cost), "standard_error_over_b": rel(self.demo_se),
                "target_cost_over_b_before": rel(self.target_cost_before),
                "target_cost_over_b": rel(self.target_cost), "target_evaluations": self.evaluations}


def solve_tilt(target_of: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]], C: torch.Tensor,
               b: torch.Tensor, *, z: float = 3.0, tol: float = 0.01, max_evaluations: int = 10
               ) -> tuple[torch.Tensor, Calibration]:
    """Solve ``cost(target(q(lambda))) = b`` for each run's active constraints by safeguarded secant steps.

    Args:
        target_of: ``weights[R, N] -> (target, cost[R, K])``: the dual target built from the weighted
            demonstrations and its cost (``Psi^T mu``, the units of ``b``). Its cost must rise with ``lambda``
            (it does in expectation: tilting up the costly trajectories).
        C: ``[R, N, K]`` the demonstrations' costs (:func:`trajectory_costs`). b: ``[K]``.
        z: the binding test (:func:`binding_constraints`). tol: stop when every active cost is within
            ``tol * b`` (a simulated target is noisy at about 0.005 b at 2M transitions).
        max_evaluations: at most this many targets built (the first is the untilted one).

    The first step is Newton's on the demonstrations' own weighted mean (its slope is their variance), then secant
    steps, bisecting once the root is bracketed. Each ``lambda_k`` is solved on its own constraint's cost (several
    constraints are coupled only through the shared weights). Returns the last target and its :class:`Calibration`.
    """
    R, _, K = C.shape
    active, mean, se = binding_constraints(C, b, z)
    lam = torch.zeros(R, K, dtype=torch.float64)
    target, cost = target_of(tilt_weights(C, lam))
    before, n_eval = cost.clone(), 1
    g = cost - b
    lo = torch.full_like(lam, -torch.inf)
    hi = torch.full_like(lam, torch.inf)
    prev_lam, prev_g = None, None
    var = C.var(-2).clamp_min(1e-30)                 # d(mean cost)/d(lambda) of the demonstrations: Newton's slope
    while n_eval < max_evaluations:
        todo = active & (g.abs() > tol * b)
        if not todo.any():
            break
        lo = torch.where(todo & (g < 0), torch.maximum(lo, lam), lo)
        hi = torch.where(todo & (g > 0), torch.minimum(hi, lam), hi)
        if prev_lam is None:
            step = -g / var
        else:
            dl, dg = lam - prev_lam, g - prev_g
            ok = (dl.abs() > 0) & (dg * dl > 0)
            step = torch.where(ok, -g * dl / torch.where(ok, dg, 1.0), -g / var)
        new = lam + step
        bracketed = torch.isfinite(lo) & torch.isfinite(hi)
        outside = (new <= lo) | (new >= hi)
        new = torch.where(bracketed & outside, (lo + hi) / 2, new)
        new = torch.where(todo, new, lam)
        prev_lam, prev_g = lam, g
        lam = new
        target, cost = target_of(tilt_weights(C, lam))
        n_eval += 1
        g = cost - b
    return target, Calibration(active=active, lam=lam, demo_cost=mean, demo_se=se, target_cost_before=before,
                               target_cost=cost, evaluations=n_eval, z=float(z), tol=float(tol))
