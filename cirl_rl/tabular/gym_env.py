"""``GridworldEnv``: a ``gymnasium.Env`` over the gridworld CMDPs, for Stable-Baselines3 and friends.

Same semantics as :class:`~cirl_rl.tabular.env.TabularEnv`, one env at a time, numpy only:

* observation: ``Discrete(S)``, the cell index ``s = i * ny + j``; action: ``Discrete(A)``;
* ``s_0 ~ nu0``, ``s_{t+1} ~ P[s_t, a_t, :]``, drawn with ``self.np_random`` (seeded by
  ``reset(seed=...)``);
* ``terminated`` on the step that ENTERS an exit; that step's reward carries the exit tail
  ``gamma / (1 - gamma) * mean_a r(exit, a)`` so that the discounted episode return equals the
  CMDP return (see :mod:`cirl_rl.tabular.env`); ``truncated`` is left to the ``TimeLimit``
  wrapper that ``gymnasium.make`` adds (``max_episode_steps``, 100 for the registered ids);
* ``info``: ``"constraint_cost"`` ``np.ndarray[K]`` float64 (``Psi(s_t, a_t)`` plus the exit tail of
  ``Psi``; zeros after reset), ``"position"`` ``np.ndarray[2]`` float64 metres of the current cell
  (the cell after the step), and ``"state"`` (the index, as an int).

Registered ids (importing :mod:`cirl_rl.envs` registers them): ``cirl_rl/Gridworld-v0``
(``envs/gridworld_6x6.json``) and ``cirl_rl/LabMaze-v0`` (``envs/lab_maze.json``).

Examples:
    >>> import gymnasium as gym
    >>> import cirl_rl.envs  # registers the ids
    >>> env = gym.make("cirl_rl/Gridworld-v0")
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(1)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ..model.cmdp import TabularCMDP
from ..model.world import World, load_world

__all__ = ["WORLDS_DIR", "GridworldEnv", "register_envs"]

#: ``envs/`` at the repository root (the shipped world files).
WORLDS_DIR = Path(__file__).resolve().parents[2] / "envs"

_REGISTERED = {
    "cirl_rl/Gridworld-v0": "gridworld_6x6.json",
    "cirl_rl/LabMaze-v0": "lab_maze.json",
}


def _as_cmdp(world: str | Path | World | TabularCMDP) -> TabularCMDP:
    if isinstance(world, TabularCMDP):
        return world
    if isinstance(world, World):
        return TabularCMDP.from_world(world)
    if isinstance(world, (str, Path)):
        return TabularCMDP.from_world(load_world(world))
    raise TypeError(f"GridworldEnv: world must be a world-file path, a World or a TabularCMDP, "
                    f"got {type(world).__name__}")


class GridworldEnv(gym.Env):
    """A gymnasium env sampling a :class:`~cirl_rl.model.cmdp.TabularCMDP` (normally a gridworld).

    Args:
        world: a world JSON path (e.g. ``"envs/gridworld_6x6.json"``), a
            :class:`~cirl_rl.model.world.World`, or a :class:`~cirl_rl.model.cmdp.TabularCMDP`.
        render_mode: ``None`` or ``"rgb_array"`` (:meth:`render` returns a ``[ny * 16, nx * 16, 3]``
            uint8 image: free cells white, constrained cells red, exits green, the agent blue;
            gridworlds only).

    Attributes:
        cmdp: the CMDP being sampled.
        observation_space: ``Discrete(S)``.
        action_space: ``Discrete(A)``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, world: str | Path | World | TabularCMDP = WORLDS_DIR / "gridworld_6x6.json",
                 render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"GridworldEnv: render_mode {render_mode!r} is not supported; pass None or 'rgb_array'")
        self.render_mode = render_mode
        self.cmdp = cmdp = _as_cmdp(world)
        S, A = cmdp.n_states, cmdp.n_actions
        if (cmdp.nu0[cmdp.terminal] > 0).any():
            raise ValueError("GridworldEnv: nu0 puts mass on a terminal state; an episode cannot start inside "
                             "an exit, so remove exits from nu0 (world field 'nu0')")
        self.observation_space = gym.spaces.Discrete(S)
        self.action_space = gym.spaces.Discrete(A)

        P = cmdp.P.numpy()
        term = cmdp.terminal.numpy()
        c = cmdp.gamma / (1.0 - cmdp.gamma)
        r_tail = np.where(term, c * cmdp.r.numpy().mean(-1), 0.0)              # [S]
        psi_tail = np.where(term[:, None], c * cmdp.Psi.numpy().mean(1), 0.0)  # [S, K]
        self._r, self._psi, self._term = cmdp.r.numpy(), cmdp.Psi.numpy(), term
        self._r_tail, self._psi_tail = r_tail, psi_tail
        # each row's support and cdf: s' = succ[searchsorted(cdf, u, 'right')], clipped to the support
        self._succ = [[np.flatnonzero(P[s, a] > 0) for a in range(A)] for s in range(S)]
        self._cdf = [[np.cumsum(P[s, a, self._succ[s][a]]) for a in range(A)] for s in range(S)]
        nu0 = cmdp.nu0.numpy()
        self._nu_states = np.flatnonzero(nu0 > 0)
        self._nu_cdf = np.cumsum(nu0[self._nu_states])
        self._pos = (cmdp.world.state_positions() if cmdp.world is not None
                     else np.full((S, 2), np.nan))
        self._s: int | None = None

    @staticmethod
    def _draw(support: np.ndarray, cdf: np.ndarray, u: float) -> int:
        return int(support[min(int(np.searchsorted(cdf, u, side="right")), len(support) - 1)])

    def _info(self, cost: np.ndarray) -> dict[str, Any]:
        return {"constraint_cost": cost, "position": self._pos[self._s].copy(), "state": self._s}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode at ``s_0 ~ nu0``. Returns ``(obs, info)``."""
        super().reset(seed=seed)
        self._s = self._draw(self._nu_states, self._nu_cdf, self.np_random.random())
        return self._s, self._info(np.zeros(self.cmdp.n_constraints))

    def step(self, action):
        """One transition. Returns ``(obs, reward, terminated, truncated=False, info)``."""
        if self._s is None:
            raise RuntimeError("GridworldEnv: call reset() before step()")
        s, a = self._s, int(action)
        if not 0 <= a < self.action_space.n:
            raise ValueError(f"GridworldEnv: action {action!r} is outside Discrete({self.action_space.n})")
        s2 = self._draw(self._succ[s][a], self._cdf[s][a], self.np_random.random())
        entered = bool(self._term[s2]) and not bool(self._term[s])
        reward = float(self._r[s, a] + (self._r_tail[s2] if entered else 0.0))
        cost = self._psi[s, a] + (self._psi_tail[s2] if entered else 0.0)
        self._s = s2
        return s2, reward, bool(self._term[s2]), False, self._info(np.asarray(cost, dtype=np.float64))


    def render(self) -> np.ndarray | None:
        """The grid as an RGB image (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            return None
        w = self.cmdp.world
        if w is None:
            raise RuntimeError("GridworldEnv.render: needs a CMDP built from a World (TabularCMDP.from_world)")
        nx, ny = w.shape
        rgb = np.full((nx * ny, 3), 255, dtype=np.uint8)
        rgb[w.constraint_masks().any(-1)] = (220, 60, 60)
        rgb[w.exit_mask()] = (60, 180, 60)
        if self._s is not None:
            rgb[self._s] = (50, 90, 220)
        img = rgb.reshape(nx, ny, 3).transpose(1, 0, 2)[::-1]  # rows = y (up), columns = x
        return np.ascontiguousarray(img.repeat(16, 0).repeat(16, 1))


def register_envs() -> None:
    """Register ``cirl_rl/Gridworld-v0`` and ``cirl_rl/LabMaze-v0`` (idempotent)."""
    for env_id, fname in _REGISTERED.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="cirl_rl.tabular.gym_env:GridworldEnv",
                         max_episode_steps=100, kwargs={"world": str(WORLDS_DIR / fname)})
