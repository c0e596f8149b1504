"""``UnicycleGymEnv``: the Jetbot of :mod:`cirl_rl.continuous.unicycle` as a ``gymnasium.Env``, for Stable-Baselines3.

One env, numpy I/O, the same dynamics: it holds a :class:`~cirl_rl.continuous.unicycle.UnicycleEnv` with
``batch_size=()`` on the CPU and calls its ``_reset`` / ``_step`` directly (no physics of its own).

* observation: ``Box(4,)`` float32 ``(x, y, cos theta, sin theta)`` (metres; x, y bounded by the room);
* action: ``Box(2,)`` float32 ``(v, omega)`` in ``[-v_max, v_max] x [-omega_max, omega_max]``;
* reward and ``terminated``: 0, except on the step that ENTERS an exit, whose reward carries the
  exit tail ``gamma / (1 - gamma) * exit_reward`` (``env.unwrapped.gamma`` is the per-step
  discount); ``truncated`` when the episode reaches ``params.max_steps`` (the env truncates itself,
  no ``TimeLimit`` is needed);
* ``info``: ``"constraint_cost"`` ``np.ndarray[K]`` float64 (seconds in each region during the step,
  ``dt * region[s_t]``; zeros after reset), ``"cost"`` (their sum, a float, the safety-gym key),
  ``"cell"`` (int state index after the step), ``"pose"`` ``np.ndarray[3]`` float64
  ``(x, y, theta)``, ``"off_map"`` (the step was stopped before the room's wall, ``room_walls: stop``;
  ``terminated`` with no exit reward) and ``"cell_stop"`` (stopped before a cell of ``params.stop_constraints``,
  the same way).

Randomness (start and actuation noise) comes from the wrapped env's ``torch.Generator``:
``reset(seed=s)`` reseeds it, so the same seed gives the same episode.

Registered ids (importing :mod:`cirl_rl.envs` registers them): ``cirl_rl/Unicycle-v0``
(``envs/gridworld_6x6.json``, an open room) and ``cirl_rl/UnicycleLab-v0`` (``envs/lab_maze.json``
with its ``walls`` solid).

Examples:
    >>> import gymnasium as gym
    >>> import cirl_rl.envs  # registers the ids
    >>> env = gym.make("cirl_rl/UnicycleLab-v0")
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from ..model.world import World, load_world
from .unicycle import UnicycleEnv, UnicycleParams

__all__ = ["UnicycleGymEnv"]

_WORLDS_DIR = Path(__file__).resolve().parents[2] / "envs"


class UnicycleGymEnv(gym.Env):
    """A gymnasium env of one Jetbot in a world's room (see the module docstring).

    Args:
        world: a world JSON path or a :class:`~cirl_rl.model.world.World`.
        params: a :class:`~cirl_rl.continuous.unicycle.UnicycleParams`, a dict of its fields, or None
            (the defaults).
        seed: initial seed of the dynamics' generator (``reset(seed=...)`` reseeds it).
        **overrides: :class:`UnicycleParams` fields that replace those of ``params``, e.g.
            ``solid=("walls",)``.

    Attributes:
        unicycle: the wrapped :class:`UnicycleEnv` (``batch_size=()``).
        params, world, gamma: its settings, world and per-step discount.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, world: str | Path | World = _WORLDS_DIR / "gridworld_6x6.json",
                 params: UnicycleParams | dict | None = None, seed: int | None = None, **overrides: Any):
        if params is None:
            params = UnicycleParams()
        elif isinstance(params, dict):
            params = UnicycleParams.from_dict(params)
        if overrides:
            params = UnicycleParams.from_dict({**params.to_dict(), **overrides})
        self.unicycle = env = UnicycleEnv(world if isinstance(world, World) else load_world(world), params,
                                          batch_size=(), device="cpu", seed=seed)
        self.params, self.world, self.gamma = env.params, env.world, env.gamma
        g = env.geometry
        lo, hi = g.lo.numpy(), g.hi.numpy()
        self.observation_space = gym.spaces.Box(low=np.array([lo[0], lo[1], -1.0, -1.0], dtype=np.float32),
                                                high=np.array([hi[0], hi[1], 1.0, 1.0], dtype=np.float32),
                                                dtype=np.float32)
        vw = np.array([params.v_max, params.omega_max], dtype=np.float32)
        self.action_space = gym.spaces.Box(low=-vw, high=vw, dtype=np.float32)
        self._td: TensorDict | None = None

    def _obs_info(self, td) -> tuple[np.ndarray, dict[str, Any]]:
        cost = td.get("constraint_cost").numpy().astype(np.float64)
        info = {"constraint_cost": cost, "cost": float(cost.sum()), "cell": int(td.get("cell")),
                "off_map": bool(td.get("off_map", torch.zeros(1, dtype=torch.bool)).any()),
                "cell_stop": bool(td.get("cell_stop", torch.zeros(1, dtype=torch.bool)).any()),
                "pose": td.get("pose").numpy().astype(np.float64)}
        return td.get("observation").numpy().copy(), info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. Returns ``(obs, info)``."""
        super().reset(seed=seed)
        if seed is not None:
            self.unicycle.set_seed(int(seed))
        self._td = self.unicycle._reset(None).exclude("done", "terminated", "truncated")
        return self._obs_info(self._td)

    def step(self, action):
        """One step of ``params.dt`` seconds. Returns ``(obs, reward, terminated, truncated, info)``."""
        if self._td is None:
            raise RuntimeError("UnicycleGymEnv: call reset() before step()")
        a = np.asarray(action, dtype=np.float32)
        if a.shape != (2,):
            raise ValueError(f"UnicycleGymEnv: action must be (v, omega), shape (2,), got shape {a.shape}")
        self._td.set("action", torch.from_numpy(a.copy()))
        nxt = self.unicycle._step(self._td)
        self._td = nxt.select("pose", "cell", "step_count", "observation", "constraint_cost")
        obs, info = self._obs_info(nxt)
        return (obs, float(nxt.get("reward")), bool(nxt.get("terminated")), bool(nxt.get("truncated")), info)
