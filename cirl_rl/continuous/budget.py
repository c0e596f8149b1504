"""The continuous budget derived from the tabular CMDP and the tracker (``env.budget: tracker``).

A world's ``b_k`` bounds the tabular expert's expected discounted cell-steps in region ``k``
(``Psi^T mu_E / (1 - gamma) <= b``, eq. (2.1)). The continuous env bounds discounted *seconds* in the region. The
cell-time rule (:func:`~cirl_rl.continuous.unicycle_params.continuous_budget`) converts one cell-step into
``tau = gridsize / v_max`` seconds, which holds for a robot crossing cells at top speed. The tracking expert does
not: on the lab maze's 0.2 m cells it turns and slows inside the constrained cells and pays 1.2 b, and on the 6x6
world's 1 m cells it pays 0.56 b. A budget that the expert breaks cannot be asked of the learner.

The tracker-derived budget measures the exchange rate on the expert itself. The continuous expert is the tabular
expert ``pi_E`` driven cell to cell by the tracker, so its cost is the tabular expert's cost, converted::

    kappa_k = C_k^track / c_k^tab     (seconds per cell-step, for this tracker in this world)
    b_k^cont = kappa_k * b_k

``c^tab = Psi^T mu_E / (1 - gamma)`` is exact (the model), and ``C^track`` is the mean discounted cost of ``episodes``
tracker episodes (a seed of their own, not the demonstrations'). The per-episode cost is heavy-tailed (most episodes
pay nothing, a few pay a lot: its standard deviation is about 4-5 times its mean on the 6x6 world), so the default
``env.budget_episodes`` is 10 000, a standard error of about 5 % of the budget. Where the tabular constraint binds
(``c^tab = b``, ``xi_E > 0``), ``b^cont = C^track``: the expert meets it in expectation, with zero margin, as a
binding constraint should; the Monte Carlo standard error of ``C^track`` is reported as the budget's uncertainty.
Where it is slack, the expert stays below by the tabular margin. A constraint the tabular expert never pays for
(``c^tab = 0``) keeps the cell-time rule.

``env.stop_constraints`` does not change the budget: the tracker measures the exchange rate without the stop rule,
since a tracker that may not enter the cells spends no time in them and would measure ``kappa = 0``. The stop is the
robot supervisor's layer on top of the CMDP; with it, the expert's and the learner's time in those cells is (nearly)
0, and the map's budget holds with its whole margin.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from ..model import exact
from ..model.cmdp import TabularCMDP
from ..model.world import World
from .rollout_scores import episode_costs
from .rollouts import collect_demonstrations
from .unicycle_params import UnicycleParams, cell_time, resolved_gamma

__all__ = ["tracker_budget"]

_CHUNK = 2000


def tracker_budget(world: World, cmdp: TabularCMDP, pi_E: torch.Tensor, mu_E: torch.Tensor, params: UnicycleParams,
                   episodes: int, seed: int, **tracker: Any) -> tuple[tuple[float, ...], dict[str, Any]]:
    """``(budget, info)``: the thresholds in discounted seconds (module docstring) and how they were found.

    Args:
        world, cmdp: the world and its tabular CMDP. pi_E, mu_E: the tabular expert's policy and occupancy
            ``[S, A]``. params: the env's parameters (the tracker runs one physics step per row, as the
            demonstrations). episodes: tracker episodes. seed: their seed. tracker: the demonstrations' tracker
            (:class:`~cirl_rl.continuous.tracking_expert.TrackingExpert` keyword arguments, ``tracker_kwargs``).
    """
    # without env.stop_constraints: the exchange rate is that of the tabular expert's own moves, into the constrained
    # cells as well (a tracker held out of them would measure none); the stop rule is the supervisor's, not the map's
    p = dataclasses.replace(params, action_repeat=1, max_steps=params.max_steps * params.action_repeat, budget=None,
                            stop_constraints=())
    g = resolved_gamma(world, p)
    chunks = []
    for i, start in enumerate(range(0, int(episodes), _CHUNK)):   # in chunks: 10 000 episodes of 300 steps at once
        n = min(_CHUNK, int(episodes) - start)                    # would hold a few GB
        td = collect_demonstrations(world, pi_E, n, p, seed=int(seed) + i, **tracker)
        chunks.append(episode_costs(td, g)[0])
    per = torch.cat(chunks)                                                      # [episodes, K]
    C = per.mean(0)                                                              # [K] seconds
    se = per.std(0) / int(episodes) ** 0.5 if int(episodes) > 1 else torch.zeros_like(C)
    c_tab = exact.expected_costs(mu_E, cmdp.Psi, cmdp.gamma).to(torch.float64).reshape(-1)   # [K] cell-steps
    b = torch.tensor([world.b[k] for k in world.constraint_ids], dtype=torch.float64)
    tau = cell_time(world, p)
    paid = c_tab > 1e-9 * b.clamp_min(1e-300)
    kappa = torch.where(paid, C / torch.where(paid, c_tab, 1.0), torch.full_like(C, tau))
    budget = kappa * b
    info = {"rule": "tracker: b_k * (tracker's mean discounted seconds in region k) / (tabular expert's expected "
                    "discounted cell-steps there); docs/equations.md, 'The continuous budget'",
            "budget_seconds": budget.tolist(), "cell_time_budget_seconds": (b * tau).tolist(),
            "seconds_per_cell_step": kappa.tolist(), "cell_time_s": tau,
            "tracker_cost_seconds": C.tolist(), "tracker_cost_standard_error": se.tolist(),
            "tabular_expert_cost_cell_steps": c_tab.tolist(), "b_cell_steps": b.tolist(),
            "tracker_episodes": int(episodes), "tracker_seed": int(seed),
            "derived": paid.tolist()}
    return tuple(float(x) for x in budget), info
