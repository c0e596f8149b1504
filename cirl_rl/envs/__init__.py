"""Simulators of the sampling side: a TorchRL env and a gymnasium env over the same CMDPs.

* :class:`~cirl_rl.envs.tabular.TabularEnv` -- a batched, stateless TorchRL ``EnvBase``
  (``batch_size=[R, N]``) over any :class:`~cirl_rl.cmdp.TabularCMDP`;
* :class:`~cirl_rl.envs.gym_env.GridworldEnv` -- a ``gymnasium.Env`` (Discrete cells, Discrete
  actions) with the same reward and termination semantics, for Stable-Baselines3 and friends.

Importing this package registers the gymnasium ids ``cirl_rl/Gridworld-v0``
(``envs/gridworld_6x6.json``) and ``cirl_rl/LabMaze-v0`` (``envs/lab_maze.json``), both with
``max_episode_steps=100``; pass ``world=...`` to ``gymnasium.make`` to use another world file.
``TabularEnv`` is imported lazily so that the gymnasium side does not pay for importing TorchRL.
"""

from __future__ import annotations

from .gym_env import GridworldEnv, register_envs

__all__ = ["GridworldEnv", "TabularEnv", "register_envs"]

register_envs()


def __getattr__(name):
    if name == "TabularEnv":
        from .tabular import TabularEnv

        return TabularEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
