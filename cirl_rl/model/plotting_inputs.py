"""The checks of what the plotting functions are given: a world (or a world file, or a ``TabularCMDP``), a
reward, a policy and a trajectory, each read from numpy, torch or lists; and :func:`reduce_reward`, the
``[S]`` values a ``[S]`` or ``[S, A]`` reward colours the cells by. A wrong shape is a ValueError naming the
argument and the shape expected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .world import World, load_world

__all__ = ["reduce_reward"]


def _as_world(world: Any) -> World:
    if isinstance(world, World):
        return world
    if isinstance(world, (str, Path)):
        return load_world(world)
    w = getattr(world, "world", None)  # a TabularCMDP built from a world
    if isinstance(w, World):
        return w
    raise ValueError(f"world: expected a cirl_rl.model.world.World (or a world file path, or a TabularCMDP built "
                     f"with from_world), got {type(world).__name__}")


def _to_numpy(x: Any, name: str) -> np.ndarray:
    """numpy / torch / nested lists -> a numpy array; a ValueError naming ``name`` otherwise."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # torch.Tensor, without importing torch
        x = x.detach().cpu().numpy()
    elif isinstance(x, (list, tuple)):
        x = [_to_numpy(v, name) if hasattr(v, "detach") else v for v in x]
    try:
        arr = np.asarray(x)
    except Exception as e:  # ragged lists and the like
        raise ValueError(f"{name}: cannot be read as an array ({e})") from None
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise ValueError(f"{name}: expected a numeric array (numpy or torch), got dtype {arr.dtype}")
    return arr


def _check_reward(world: World, reward: Any) -> np.ndarray:
    S, A = world.n_states, world.n_actions
    r = _to_numpy(reward, "reward").astype(np.float64)
    if r.shape not in ((S,), (S, A)):
        raise ValueError(f"reward: expected shape [{S}] (state reward) or [{S}, {A}] (state-action reward) "
                         f"for this {world.shape[0]}x{world.shape[1]} world, got {list(r.shape)}")
    if not np.all(np.isfinite(r)):
        raise ValueError("reward: contains NaN or inf; plot a finite reward")
    return r


def _check_policy(world: World, policy: Any) -> np.ndarray:
    S, A = world.n_states, world.n_actions
    p = _to_numpy(policy, "policy")
    if p.shape == (S,) and np.issubdtype(p.dtype, np.integer):  # deterministic: one action per state
        if p.min() < 0 or p.max() >= A:
            raise ValueError(f"policy: a deterministic policy [{S}] must hold action indices in [0, {A}), "
                             f"got values in [{p.min()}, {p.max()}]")
        out = np.zeros((S, A))
        out[np.arange(S), p] = 1.0
        return out
    p = p.astype(np.float64)
    if p.shape != (S, A):
        raise ValueError(f"policy: expected shape [{S}, {A}] (action probabilities per state) or [{S}] integer "
                         f"actions for this {world.shape[0]}x{world.shape[1]} world, got {list(p.shape)}")
    if not np.all(np.isfinite(p)) or (p < -1e-9).any():
        raise ValueError("policy: probabilities must be finite and >= 0")
    return p


def reduce_reward(world: World, reward: Any, reduce: str | int = "mean") -> tuple[np.ndarray, str]:
    """``[S]`` or ``[S, A]`` reward -> the ``[S]`` values the cells are coloured by, and a label.

    Args:
        world: the world (for ``S``, ``A`` and the action names).
        reward: ``[S]`` or ``[S, A]``, numpy or torch.
        reduce: for ``[S, A]``: ``"mean"``, ``"max"``, ``"min"`` over actions, or one action given
            by its index or its name (``world.action_names``).

    Returns:
        ``(values [S], colourbar label)``.
    """
    world = _as_world(world)
    r = _check_reward(world, reward)
    if r.ndim == 1:
        return r, "reward $r(s)$"
    if np.allclose(r, r[:, :1], rtol=0.0, atol=1e-12):  # state-only: every reduction is the same
        return r[:, 0].copy(), "reward $r(s)$"
    if isinstance(reduce, str) and reduce in ("mean", "max", "min"):
        fn = {"mean": np.mean, "max": np.max, "min": np.min}[reduce]
        return fn(r, axis=1), f"{reduce}$_a$ $r(s, a)$"
    a = reduce
    if isinstance(a, str):
        if a not in world.action_names:
            raise ValueError(f"reward_reduce: expected 'mean', 'max', 'min', an action index or one of the action "
                             f"names {list(world.action_names)}, got {a!r}")
        a = world.action_names.index(a)
    if isinstance(a, (bool, np.bool_)) or not isinstance(a, (int, np.integer)) or not 0 <= a < world.n_actions:
        raise ValueError(f"reward_reduce: expected 'mean', 'max', 'min', an action index in [0, {world.n_actions}) "
                         f"or an action name, got {reduce!r}")
    return r[:, int(a)], f"$r(s, \\mathrm{{{world.action_names[int(a)]}}})$"


def _trajectory_xy(world: World, trajectory: Any) -> np.ndarray:
    """A trajectory as ``[T, 2]`` metres: given as ``[T, 2]`` metres or ``[T]`` state indices."""
    t = _to_numpy(trajectory, "trajectory")
    if t.ndim == 1:
        if t.size and (not np.all(np.isfinite(t)) or np.any(t != np.round(t))):
            raise ValueError("trajectory: a 1-D trajectory is a sequence of state indices and must hold integers")
        s = t.astype(np.int64)
        if s.size and (s.min() < 0 or s.max() >= world.n_states):
            raise ValueError(f"trajectory: state indices must lie in [0, {world.n_states}), "
                             f"got values in [{s.min()}, {s.max()}]")
        return world.state_positions()[s] if s.size else np.zeros((0, 2))
    if t.ndim == 2 and t.shape[1] == 2:
        return t.astype(np.float64)
    raise ValueError(f"trajectory: expected [T, 2] positions (x, y) in metres or [T] state indices, "
                     f"got shape {list(t.shape)}")
