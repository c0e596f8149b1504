"""Rollouts of continuous policies in :class:`~cirl_rl.continuous.unicycle.UnicycleEnv`, batched, time last.

* :func:`rollout`: one episode per env of any batch ``[*B]``, padded with ``mask`` False after its end;
* :func:`collect_demonstrations` rolls ``n`` episodes of the tracking expert in parallel (batch ``[n]``);
* :func:`evaluate_policy` rolls any TensorDict policy and scores it
  (:func:`~cirl_rl.continuous.rollout_scores.rollout_metrics`).

TorchRL keys (``shared/GUIDE.md``): ``observation``, ``pose``, ``cell``, ``step_count``, ``action`` at the root;
``observation``, ``pose``, ``cell``, ``reward``, ``constraint_cost``, ``terminated``, ``truncated``, ``done``
under ``"next"``; and ``mask``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from ..model.world import World
from .rollout_scores import rollout_metrics
from .tracking_expert import TrackingExpert

__all__ = ["collect_demonstrations", "evaluate_policy", "rollout"]


def rollout(env: Any, policy: Callable[[TensorDictBase], TensorDictBase], max_steps: int) -> TensorDict:
    """One episode per env of ``env`` (any batch ``[*B]``), at most ``max_steps`` steps, time last.

    Steps every env until all have ended one episode (or ``max_steps``), so ``T <= max_steps``.
    Done envs are reset by ``env.step_and_maybe_reset`` and keep stepping, but their steps after
    the first episode's end are padding: ``mask [*B, T]`` is True up to and including each env's
    terminal (or truncated) step and False after it.

    Returns:
        TensorDict ``[*B, T]`` with the env's keys at the root and under ``"next"``, the policy's
        ``"action"`` and ``"mask"``.
    """
    td = env.reset()
    ended = torch.zeros(env.batch_size, dtype=torch.bool, device=td.device)
    steps, masks = [], []
    for _ in range(int(max_steps)):
        td = policy(td)
        td, td_next = env.step_and_maybe_reset(td)
        masks.append(~ended)
        ended = ended | td.get(("next", "done")).reshape(env.batch_size)
        steps.append(td)
        td = td_next
        if bool(ended.all()):
            break
    out = torch.stack(steps, dim=len(env.batch_size))
    out.set("mask", torch.stack(masks, dim=-1))
    return out


def _make_env(world: World, params: Any, batch: Sequence[int], device: str | torch.device, seed: int):
    from .unicycle import UnicycleEnv

    return UnicycleEnv(world, params, batch_size=tuple(batch), device=device, seed=seed)


def collect_demonstrations(world: World, pi_E: torch.Tensor, n_episodes: int, params: Any, seed: int,
                           max_steps: int | None = None, device: str | torch.device = "cpu",
                           **expert_kwargs: Any) -> TensorDict:
    """``n_episodes`` episodes of :class:`TrackingExpert` in :class:`UnicycleEnv`, rolled in parallel.

    One env of batch ``[n]`` is stepped until every episode has ended (exit or ``params.max_steps``)
    or ``max_steps`` steps (default ``params.max_steps``). Each row is one episode from its reset;
    after it ends its env keeps stepping but those steps are padding with ``mask`` False
    (:func:`rollout`). An episode still running at ``max_steps < params.max_steps`` is cut there
    without a ``truncated`` flag.

    Args:
        world: the world (its geometry in metres).
        pi_E: ``[S, A]`` the world's tabular expert (e.g. ``make_expert(cmdp, beta).pi``).
        n_episodes: ``n``.
        params: :class:`~cirl_rl.continuous.unicycle.UnicycleParams`.
        seed: seeds the env (starts, actuation noise) and the expert's action draws.
        max_steps: at most this many steps per row.
        device: where the env and the rollout live.
        **expert_kwargs: passed to :class:`TrackingExpert` (``reach_tol``, ``gains``, ``greedy``).

    Returns:
        TensorDict ``[n, T]``, ``T <= max_steps``: ``observation`` ``[n, T, 4]``, ``action``
        ``[n, T, 2]``, ``pose``, ``cell``, ``step_count``, ``("next", ...)`` ``observation``, ``pose``,
        ``cell``, ``reward``, ``constraint_cost``, ``terminated``, ``truncated``, ``done``, and
        ``mask`` ``[n, T]`` bool.
    """
    env = _make_env(world, params, (int(n_episodes),), device, seed)
    expert = TrackingExpert(world, pi_E, params, seed=seed, **expert_kwargs).to(device)
    T = int(params.max_steps if max_steps is None else max_steps)
    with torch.no_grad():
        td = rollout(env, expert, T)
    keep = ["observation", "action", "pose", "cell", "step_count", "mask"]
    nxt = ["observation", "pose", "cell", "reward", "constraint_cost", "off_map", "cell_stop", "terminated",
           "truncated", "done"]
    return td.select(*keep, *[("next", k) for k in nxt], strict=False)


def evaluate_policy(world: World, policy: Callable[[TensorDictBase], TensorDictBase], params: Any,
                    n_episodes: int, seed: int, batch: Sequence[int] = (), device: str | torch.device = "cpu",
                    max_steps: int | None = None, exploration_type: Any = "deterministic") -> dict[str, torch.Tensor]:
    """Roll ``policy`` for ``n_episodes`` episodes per leading index and score it (:func:`rollout_metrics`).

    The env has batch ``batch + (n_episodes,)`` (e.g. ``(R, M)`` for ``R`` runs of a learner), so a
    policy with per-run parameters sees its own ``[R, M]`` slice. Works for any TensorDict policy:
    :class:`TrackingExpert`, a TorchRL actor.

    Args:
        world, params: the env.
        policy: reads the env's keys, writes ``"action"``.
        n_episodes: ``M``.
        seed: the env's seed.
        batch: leading batch dims ``[*B]``.
        device: the env's device.
        max_steps: per episode (default ``params.max_steps``).
        exploration_type: TorchRL exploration type for the rollout (``"deterministic"``: the actor's
            mode, as TorchRL's SAC evaluates; ``"random"``: sample; None: the caller's context).

    Returns:
        :func:`rollout_metrics` of the ``[*B, M, T]`` rollout with the env's ``gamma``: tensors ``[*B]``.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env = _make_env(world, params, (*tuple(batch), int(n_episodes)), device, seed)
    if hasattr(policy, "reset_state"):
        policy.reset_state()
    T = int(params.max_steps if max_steps is None else max_steps)
    with torch.no_grad():
        if exploration_type is None:
            td = rollout(env, policy, T)
        else:
            with set_exploration_type(ExplorationType(str(exploration_type).lower())):
                td = rollout(env, policy, T)
    return rollout_metrics(td, env.gamma)
