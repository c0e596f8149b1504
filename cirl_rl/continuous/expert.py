"""The continuous expert: the world's constrained tabular expert driven cell to cell by a tracker.

This is how the lab's robots produce demonstrations: a tabular policy ``pi_E[S, A]`` picks the next
cell, and a tracking controller drives the unicycle to that cell's centre
(:class:`TrackingExpert`). The tabular expert is followed step by step; the env's actuation noise
(:class:`~cirl_rl.continuous.unicycle.UnicycleEnv`) plays the part of the tabular noise.

The module also holds what scores a continuous policy, expert or learner alike:

* :func:`collect_demonstrations` rolls ``n`` expert episodes in parallel (batch ``[n]``);
* :func:`save_continuous_demonstrations` / :func:`load_continuous_demonstrations` write and read
  them with the world fingerprint check of :mod:`cirl_rl.model.demos` and a check of the env parameters;
* :func:`rollout_metrics` and :func:`evaluate_policy`: success rate, true discounted return and
  cost, episode length;
* :func:`discounted_feature_expectation` and :func:`discounted_cost_expectation`: the sampled
  ``phi_pi[..., D]`` and ``c_pi[..., K]`` that the dual steps (:mod:`cirl_rl.core.dual`)
  consume, the continuous analogue of eq. (2.2) / (2.9).

Where they live (every name is importable from here): the tracking law in :mod:`cirl_rl.continuous.tracking`,
the expert in :mod:`cirl_rl.continuous.tracking_expert`, the rollouts in :mod:`cirl_rl.continuous.rollouts`,
their scores and the dual steps' expectations in :mod:`cirl_rl.continuous.rollout_scores`, the files in
:mod:`cirl_rl.continuous.demo_files`.

Rollout layout. Every function here reads TensorDicts ``[*B, M, T]``: ``M`` episodes of at most
``T`` steps, time last, each row one episode from its reset at ``t = 0``, with a ``mask [*B, M, T]``
(bool) that is True on the valid steps of that episode (up to and including its terminal step) and
False on the padding after it. TorchRL keys (``shared/GUIDE.md``): ``observation``, ``pose``,
``cell``, ``step_count``, ``action`` at the root; ``observation``, ``pose``, ``cell``, ``reward``,
``constraint_cost``, ``terminated``, ``truncated``, ``done`` under ``"next"``.

Examples:
    >>> from cirl_rl.model.cmdp import TabularCMDP
    >>> from cirl_rl.app.experiment import make_expert
    >>> from cirl_rl.continuous.unicycle import UnicycleParams
    >>> from cirl_rl.model.world import load_world
    >>> world = load_world("envs/gridworld_6x6.json")
    >>> pi_E = make_expert(TabularCMDP.from_world(world), beta=0.1).pi
    >>> td = collect_demonstrations(world, pi_E, n_episodes=16, params=UnicycleParams(), seed=0)
    >>> m = rollout_metrics(td, gamma=0.99)
    >>> sorted(m)
    ['discounted_cost', 'discounted_return', 'episode_length', 'success_rate']
"""

from __future__ import annotations

from .demo_files import (  # noqa: F401  (the private names stay importable from here)
    _REQUIRED_KEYS,
    FORMAT,
    DemoParamsMismatchError,
    _params_dict,
    load_continuous_demonstrations,
    save_continuous_demonstrations,
)
from .rollout_scores import (  # noqa: F401
    _valid_mask,
    discounted_cost_expectation,
    discounted_feature_expectation,
    rollout_metrics,
)
from .rollouts import _make_env, collect_demonstrations, evaluate_policy, rollout  # noqa: F401
from .tracking import TrackingGains, _wrap, kanayama_control  # noqa: F401
from .tracking_expert import TrackingExpert, wall_blocked_moves

__all__ = [
    "FORMAT", "DemoParamsMismatchError", "TrackingExpert", "TrackingGains", "collect_demonstrations",
    "discounted_cost_expectation", "discounted_feature_expectation", "evaluate_policy", "kanayama_control",
    "load_continuous_demonstrations", "rollout", "rollout_metrics", "save_continuous_demonstrations",
    "wall_blocked_moves",
]
