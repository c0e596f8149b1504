"""Simulators of the sampling side: a TorchRL env and a gymnasium env over the same CMDPs.

* :class:`~cirl_rl.tabular.env.TabularEnv` -- a batched, stateless TorchRL ``EnvBase``
  (``batch_size=[R, N]``) over any :class:`~cirl_rl.model.cmdp.TabularCMDP`;
* :class:`~cirl_rl.tabular.gym_env.GridworldEnv` -- a ``gymnasium.Env`` (Discrete cells, Discrete
  actions) with the same reward and termination semantics, for Stable-Baselines3 and friends.

Importing this package registers the gymnasium ids ``cirl_rl/Gridworld-v0``
(``envs/gridworld_6x6.json``) and ``cirl_rl/LabMaze-v0`` (``envs/lab_maze.json``), both with
``max_episode_steps=100``; pass ``world=...`` to ``gymnasium.make`` to use another world file.
It also registers the continuous Jetbot ids ``cirl_rl/Unicycle-v0`` (6x6 room) and ``cirl_rl/UnicycleLab-v0``
(lab maze, its walls solid) of :class:`~cirl_rl.continuous.gym_unicycle.UnicycleGymEnv` (imported by gymnasium on make).
``TabularEnv`` is imported lazily so that the gymnasium side does not pay for importing TorchRL.
"""

from __future__ import annotations

import gymnasium as _gym

from ..tabular.gym_env import WORLDS_DIR as _WORLDS_DIR
from ..tabular.gym_env import GridworldEnv, register_envs

__all__ = ["GridworldEnv", "TabularEnv", "register_envs"]

register_envs()
for _id, _fname, _kw in (("cirl_rl/Unicycle-v0", "gridworld_6x6.json", {}),
                         ("cirl_rl/UnicycleLab-v0", "lab_maze.json", {"solid": ["walls"]})):
    if _id not in _gym.registry:
        _gym.register(id=_id, entry_point="cirl_rl.continuous.gym_unicycle:UnicycleGymEnv",
                      kwargs={"world": str(_WORLDS_DIR / _fname), **_kw})


def __getattr__(name):
    if name == "TabularEnv":
        from ..tabular.env import TabularEnv

        return TabularEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
