"""Scores of continuous rollouts, expert or learner alike, and the expectations the dual steps consume.

* :func:`rollout_metrics`: success rate, true discounted return and cost, episode length;
* :func:`discounted_feature_expectation` and :func:`discounted_cost_expectation`: the sampled
  ``phi_pi[..., D]`` and ``c_pi[..., K]`` that the dual steps (:mod:`cirl_rl.core.dual`)
  consume, the continuous analogue of eq. (2.2) / (2.9).

Rollout layout. Every function here reads TensorDicts ``[*B, M, T]``: ``M`` episodes of at most
``T`` steps, time last, each row one episode from its reset at ``t = 0``, with a ``mask [*B, M, T]``
(bool) that is True on the valid steps of that episode (up to and including its terminal step) and
False on the padding after it (without ``mask``: every step up to the first ``done``), as
:func:`~cirl_rl.continuous.rollouts.rollout` writes them.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase

__all__ = ["discounted_cost_expectation", "discounted_feature_expectation", "episode_costs", "rollout_metrics"]


def _valid_mask(td: TensorDictBase) -> torch.Tensor:
    """``[*B, M, T]`` bool: the ``mask`` key, or every step up to and including the first ``done``."""
    if "mask" in td.keys():
        return td.get("mask").bool()
    done = td.get(("next", "done")).squeeze(-1).bool()
    before = done.long().cumsum(-1) - done.long()  # dones strictly before t
    return before == 0


def rollout_metrics(td: TensorDictBase, gamma: float) -> dict[str, torch.Tensor]:
    """Scores of episodes ``[*B, M, T]``: means over the ``M`` episodes, per leading index ``[*B]``.

    With ``mask`` (else: every step up to the first ``done``) and ``t`` the index along time::

        success_rate       = mean_m 1[some valid step of m has terminated, not off_map nor cell_stop]  (an exit)
        off_map_rate       = mean_m 1[some valid step of m is off_map]   (stopped before the room's wall)
        cell_stop_rate     = mean_m 1[some valid step of m is cell_stop] (stopped before an env.stop_constraints cell)
        discounted_return  = mean_m sum_t mask gamma^t r_t
        discounted_cost    = mean_m sum_t mask gamma^t c_t                    [*B, K]
        discounted_cost_se = std_m (sum_t mask gamma^t c_t) / sqrt(M)         [*B, K]  (its standard error)
        episode_length     = mean_m sum_t mask

    ``r_t`` and ``c_t`` are ``("next", "reward")`` and ``("next", "constraint_cost")``; the env puts
    the exit's absorbing tail on the terminal step, so these are the CMDP's discounted return and
    cost of eq. (2.1) (the cost is what ``env.budget`` bounds). ``gamma`` is the env's per-step
    discount (``env.gamma``).

    Returns:
        dict of float tensors ``[*B]`` (``discounted_cost``: ``[*B, K]``); scalars for ``[M, T]``.
    """
    mask = _valid_mask(td)
    T = mask.shape[-1]
    disc = float(gamma) ** torch.arange(T, dtype=torch.float64, device=mask.device)
    w = mask.to(torch.float64) * disc
    r = td.get(("next", "reward")).to(torch.float64).squeeze(-1)
    c = td.get(("next", "constraint_cost")).to(torch.float64)
    term = td.get(("next", "terminated")).squeeze(-1).bool() & mask
    off = td.get(("next", "off_map"), None)
    off = torch.zeros_like(term) if off is None else off.squeeze(-1).bool() & mask
    cstop = td.get(("next", "cell_stop"), None)
    cstop = torch.zeros_like(term) if cstop is None else cstop.squeeze(-1).bool() & mask
    per = (w[..., None] * c).sum(-2)                                        # [*B, M, K]: each episode's cost
    M = per.shape[-2]
    se = per.std(-2) / M ** 0.5 if M > 1 else torch.zeros_like(per.sum(-2))
    return {
        "success_rate": (term & ~off & ~cstop).any(-1).to(torch.float64).mean(-1),
        "off_map_rate": off.any(-1).to(torch.float64).mean(-1),
        "cell_stop_rate": cstop.any(-1).to(torch.float64).mean(-1),
        "discounted_return": (w * r).sum(-1).mean(-1),
        "discounted_cost": per.mean(-2),
        "discounted_cost_se": se,
        "episode_length": mask.to(torch.float64).sum(-1).mean(-1),
    }


# --------------------------------------------------------------------------- expectations for the dual steps
def episode_costs(td: TensorDictBase, gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(per[M, K], se[K])``: each episode's discounted cost (``rollout_metrics``' ``discounted_cost`` of that episode
    alone) of ``td[M, T]`` and the standard error of their mean (0 for fewer than two episodes), float64."""
    n = int(td.shape[0])
    per = rollout_metrics(td.unsqueeze(1), gamma)["discounted_cost"].to(torch.float64).reshape(n, -1)
    return per, rollout_metrics(td, gamma)["discounted_cost_se"].to(torch.float64).reshape(-1)


def discounted_feature_expectation(td: TensorDictBase, features: Callable[[torch.Tensor], torch.Tensor],
                                   gamma: float) -> torch.Tensor:
    """Normalised discounted feature expectation of episodes ``[*B, M, T]``, with absorbing exits.

    The continuous analogue of ``phi = Phi^T mu`` with the normalised occupancy of eq. (2.2)
    (the expert's ``phi_E`` of eq. (2.9)), estimated from the ``M`` episodes::

        phi[*B] = (1 - gamma) / M sum_m [ sum_{t < T_m} gamma^t phi(x_t)
                                          + 1[m terminated at T_m - 1] gamma^{T_m} / (1 - gamma) phi(x_exit) ]

    where ``x_t`` is the position ``pose[..., :2]`` (metres) at the start of step ``t``, ``T_m`` the
    number of valid steps (``mask``), and ``x_exit = ("next", "pose")[..., :2]`` of the terminal step.
    An exit is absorbing (``shared/GUIDE.md``; the thesis's Gamma vector, §3.4.3): the trajectory
    would stay there forever, so the discounted mass ``sum_{t >= T_m} gamma^t = gamma^{T_m} / (1 - gamma)``
    left after entering it goes to ``phi(x_exit)``; the weights of a terminated episode sum to 1.
    An episode cut by truncation drops its remaining mass ``gamma^{T_m}``.

    Args:
        td: episodes with ``pose``, ``("next", "pose")``, ``("next", "terminated")`` and ``mask``
            (or ``("next", "done")``).
        features: ``phi(pos [..., 2]) -> [..., D]`` (RBF over position, lifted cell indicators, ...).
        gamma: the env's per-step discount.

    Returns:
        ``[*B, D]`` in the dtype of ``features``' output (float64 sums).
    """
    mask = _valid_mask(td)
    T = mask.shape[-1]
    g = float(gamma)
    disc = g ** torch.arange(T, dtype=torch.float64, device=mask.device)
    pose = td.get("pose") if "pose" in td.keys() else td.get("observation")
    next_pose = td.get(("next", "pose")) if ("next", "pose") in td.keys(True) else td.get(("next", "observation"))
    phi = features(pose[..., :2])
    phi_exit = features(next_pose[..., :2])
    term = td.get(("next", "terminated")).squeeze(-1).bool() & mask
    w = torch.where(mask, disc, 0.0)                                        # gamma^t on valid steps
    w_exit = torch.where(term, disc * g / (1.0 - g), 0.0)                  # gamma^(t+1) / (1 - gamma) at exits
    total = (w[..., None] * phi.to(torch.float64)).sum(-2) + (w_exit[..., None] * phi_exit.to(torch.float64)).sum(-2)
    return ((1.0 - g) * total.mean(-2)).to(phi.dtype)


def discounted_cost_expectation(td: TensorDictBase, gamma: float) -> torch.Tensor:
    """Expected discounted cumulative cost of episodes ``[*B, M, T]``, un-normalised::

        c[*B, K] = 1 / M sum_m sum_{t < T_m} gamma^t c_t,     c_t = ("next", "constraint_cost")_t

    in the env's units (seconds in the region, ``dt`` per step) and compared with ``env.budget``
    (the constraint of eq. (2.1), ``E[sum_t gamma^t psi] <= b``; in occupancy form
    ``Psi^T mu <= (1 - gamma) b``). The absorbing exit's cost tail is already in the terminal
    step's ``constraint_cost`` (the env adds it), so no tail is added here.

    Returns:
        ``[*B, K]`` float64.
    """
    return rollout_metrics(td, gamma)["discounted_cost"]
