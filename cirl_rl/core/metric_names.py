"""The metric names, in one place: what each learner's evaluation records in ``trainer.history`` and
``summary.json``, and what ``hooks.early_stop_metric`` may name.

A learner's evaluation hook declares the names it records (``EvaluationHook.metric_names``); early stopping checks
the configured metric against that list when training starts, so it works on every learner's metrics.
"""

from __future__ import annotations

__all__ = ["CONTINUOUS_METRICS", "METRICS", "TABULAR_METRICS"]

#: the exact metrics of the tabular learners (:func:`cirl_rl.tabular.evaluation.evaluate`), each ``[R]``
TABULAR_METRICS = ("reward_gap", "occupancy_l1", "occupancy_l1_empirical", "reward_distance", "epic",
                   "constraint_violation", "w_norm", "xi")

#: a continuous learner's rollout metrics (:func:`cirl_rl.continuous.evaluation.evaluate_continuous`)
CONTINUOUS_METRICS = ("success_rate", "off_map_rate", "cell_stop_rate", "discounted_return", "discounted_cost",
                      "constraint_violation", "cost_standard_error", "episode_length", "reward_distance", "epic", "w_norm", "xi")

#: every name a built-in evaluation records (``hooks.early_stop_metric``'s choices)
METRICS = tuple(dict.fromkeys(TABULAR_METRICS + CONTINUOUS_METRICS))
