"""The tabular learners' evaluation: exact metrics of the reported iterate through the model (§4.1.4).

The only place a model-free learner uses ``P`` (footnote 2 of §4.1.4): every ``hooks.eval_every`` iterations
:class:`TabularEvaluationHook` records, per run ``[R]``, the names of
:data:`cirl_rl.core.metric_names.TABULAR_METRICS`.
"""

from __future__ import annotations

import torch

from ..core.contracts import TrainerView
from ..core.hooks import EvaluationHook
from ..core.metric_names import TABULAR_METRICS
from ..model import exact, metrics

__all__ = ["TabularEvaluationHook", "evaluate"]


def evaluate(trainer: TrainerView) -> dict[str, torch.Tensor]:
    """Exact metrics of the reported iterate (§4.1.4), each ``[R]``: the only place the model is used
    by a model-free algorithm (footnote 2 of §4.1.4). The reported iterate is the last one, or the
    averaged one when the config's ``average`` is > 0 (:meth:`CIRLTrainer.output_policy`)."""
    cmdp, ex = trainer.cmdp, trainer.expert
    pi = trainer.output_policy().to(torch.float64)
    mu = exact.occupancy(cmdp.P, cmdp.nu0, pi, cmdp.gamma)
    r = trainer.output_reward().to(torch.float64)  # the learned reward, [R, S, A]
    if trainer.reward_is_state_only:
        dist = metrics.reward_distance(metrics.state_reward(r), metrics.state_reward(ex.r))
    else:
        dist = metrics.reward_distance(r, ex.r)
    w = trainer.output_w()
    return {
        "reward_gap": metrics.reward_gap(mu, ex.mu, ex.r),
        "occupancy_l1": metrics.occupancy_l1(mu, ex.mu),
        "occupancy_l1_empirical": metrics.occupancy_l1(mu, trainer.expert_mu_hat),
        "reward_distance": dist,
        "epic": metrics.epic_distance(r, ex.r, cmdp.P, cmdp.gamma, sas=False),  # shaping-invariant (Gleave et al., 2021)
        "constraint_violation": metrics.constraint_violation(mu, cmdp.Psi, cmdp.b, cmdp.gamma),
        # ||w|| (||r|| over (s, a) for a learner without reward weights, Q-CIRL)
        "w_norm": (w if w is not None else r.flatten(1)).to(torch.float64).norm(dim=-1),
        "xi": trainer.constraint.xi.detach().to(torch.float64).sum(-1),
    }


class TabularEvaluationHook(EvaluationHook):
    """:class:`~cirl_rl.core.hooks.EvaluationHook` with :func:`evaluate` (``trainer.history``, ``last_eval``)."""

    metric_names = TABULAR_METRICS
    metrics = staticmethod(evaluate)
