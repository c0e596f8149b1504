"""Retraining on a learned reward with Stable-Baselines3: a reward-replacing wrapper and a Lagrange callback.

* :class:`LearnedRewardWrapper` -- a ``gymnasium.Wrapper`` around the gridworld env
  (``cirl_rl/Gridworld-v0``, ``cirl_rl/LabMaze-v0``, or :class:`~cirl_rl.tabular.gym_env.GridworldEnv`
  on any world file) that pays a learned reward ``r[S, A]`` (or ``r[S]``) instead of the true one,
  minus a Lagrange multiplier times the constraint costs: the Lagrangian reward
  ``r - xi^T psi`` of eq. (2.3). The exits are absorbing and keep paying (``docs/concepts.md``); the
  env ends the episode on entering one, so the step that enters exit ``e`` carries its tail
  ``gamma / (1 - gamma) * mean_a r(e, a)`` of the *learned* reward, as the env does for the true
  one. Then a discounted episode return equals the learned reward's CMDP return, and a constant
  shift of the learned table adds the same ``c / (1 - gamma)`` to every complete episode.
* :class:`LagrangeCallback` -- an SB3 callback that takes a projected dual step on ``xi`` between
  rollouts, from the discounted costs of the episodes that ended in the rollout (eq. (2.11) with
  the Monte Carlo estimate of eq. (2.18)): ``xi <- max(0, xi + eta_xi (c_hat - b))``, ``c_hat`` the
  mean of ``sum_t gamma^t psi_k(s_t, a_t)`` over those episodes (expected-cost units, as ``b``).

Examples:
    >>> import gymnasium as gym, numpy as np
    >>> import cirl_rl.envs
    >>> env = LearnedRewardWrapper(gym.make("cirl_rl/Gridworld-v0"), reward=np.zeros(36))
    >>> obs, info = env.reset(seed=0)
    >>> obs, r, terminated, truncated, info = env.step(1)
    >>> sorted(k for k in info if k in ("cost", "learned_reward", "true_reward"))
    ['cost', 'learned_reward', 'true_reward']
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from .gym_env import GridworldEnv

__all__ = ["LagrangeCallback", "LearnedRewardWrapper", "dual_step", "sb3_policy_table"]


def _gridworld(env: gym.Env) -> GridworldEnv:
    base = env.unwrapped
    if not isinstance(base, GridworldEnv):
        raise TypeError(f"LearnedRewardWrapper: expected a cirl_rl GridworldEnv inside the wrappers (e.g. "
                        f"gym.make('cirl_rl/Gridworld-v0')), got {type(base).__name__}")
    return base


class LearnedRewardWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Replace the gridworld's reward by a learned one, minus ``xi^T psi`` (eq. (2.3)).

    Args:
        env: a gridworld env (possibly wrapped, e.g. by ``gymnasium.make``'s ``TimeLimit``).
        reward: ``[S, A]`` state-action or ``[S]`` state reward (numpy or torch), on the env's states.
        xi: initial multipliers ``[K]`` (default 0: the learned reward alone).

    ``info`` gains ``"true_reward"`` (the env's reward for the step, exit tail included),
    ``"learned_reward"`` (the learned one, exit tail included) and ``"cost"`` ``[K]`` (the
    constraint costs, as ``info["constraint_cost"]``). :meth:`set_multiplier` changes ``xi`` (the
    callback calls it through ``VecEnv.env_method``).
    """

    def __init__(self, env: gym.Env, reward, xi=None):
        gym.utils.RecordConstructorArgs.__init__(self, reward=reward, xi=xi)  # gymnasium can re-create it
        gym.Wrapper.__init__(self, env)
        base = _gridworld(env)
        cm = base.cmdp
        S, A, K = cm.n_states, cm.n_actions, cm.n_constraints
        r = np.asarray(reward.detach().cpu().numpy() if hasattr(reward, "detach") else reward, dtype=np.float64)
        if r.shape == (S,):
            r = np.repeat(r[:, None], A, axis=1)
        if r.shape != (S, A) or not np.all(np.isfinite(r)):
            raise ValueError(f"LearnedRewardWrapper: argument 'reward': expected a finite [{S}, {A}] or [{S}] table "
                             f"for this world, got shape {r.shape}; pick one run of a checkpoint's reward [R, S, A]")
        term = cm.terminal.numpy()
        self.reward_table = r
        self.tail = np.where(term, cm.gamma / (1 - cm.gamma) * r.mean(-1), 0.0)  # [S], absorbing exits
        self.gamma = float(cm.gamma)
        self.b = cm.b.numpy().copy()
        self.xi = np.zeros(K) if xi is None else np.asarray(xi, dtype=np.float64).reshape(K).copy()
        self._s: int | None = None

    def set_multiplier(self, xi) -> None:
        """Set the Lagrange multipliers ``xi[K]`` (``>= 0``)."""
        self.xi = np.asarray(xi, dtype=np.float64).reshape(self.xi.shape).copy()

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._s = int(obs)
        info["cost"] = np.asarray(info.get("constraint_cost", np.zeros(len(self.xi))), dtype=np.float64)
        return obs, info

    def step(self, action):
        s, a = self._s, int(action)
        obs, r_true, terminated, truncated, info = self.env.step(action)
        s2 = int(obs)
        # the env terminates on the step that enters an exit (episodes never start in one): add its tail
        learned = float(self.reward_table[s, a] + (self.tail[s2] if terminated else 0.0))
        cost = np.asarray(info["constraint_cost"], dtype=np.float64)
        info["true_reward"], info["learned_reward"], info["cost"] = float(r_true), learned, cost
        self._s = s2
        return obs, learned - float(self.xi @ cost), terminated, truncated, info


def dual_step(xi, costs, b, eta: float) -> np.ndarray:
    """Projected dual step ``max(0, xi + eta (costs - b))`` (eq. (2.11)), all ``[K]`` in expected-cost units."""
    return np.maximum(0.0, np.asarray(xi, dtype=np.float64) + eta * (np.asarray(costs) - np.asarray(b)))


try:  # the callback needs SB3; the wrapper does not
    from stable_baselines3.common.callbacks import BaseCallback
except ImportError:  # pragma: no cover
    BaseCallback = object  # type: ignore[misc,assignment]


class LagrangeCallback(BaseCallback):
    """Update the multipliers ``xi`` between rollouts from the episodes' discounted costs.

    While collecting, it accumulates per env ``sum_t gamma^t psi(s_t, a_t)`` and the discounted true
    and learned returns from ``info``; at the end of each rollout (``_on_rollout_end``; for off-policy
    algorithms such as DQN, every ``train_freq`` steps) the episodes that ended give
    ``c_hat[K]``, and ``xi <- max(0, xi + eta_xi (c_hat - b))`` goes to every env through
    ``env_method("set_multiplier", xi)``. Until ``min_episodes`` episodes have ended the step waits
    (off-policy algorithms end a "rollout" every few env steps, so each step sees enough episodes).

    Args:
        b: ``[K]`` thresholds (expected discounted cost). gamma: the discount of the costs.
        eta_xi: dual step. xi0: initial multipliers (default 0). min_episodes: episodes per dual step.

    Attributes:
        xi: current multipliers. history: one dict per dual step (``xi``, ``cost``, ``true_return``,
        ``episodes``).
    """

    def __init__(self, b, gamma: float, eta_xi: float = 2.0, xi0=None, min_episodes: int = 1, verbose: int = 0):
        super().__init__(verbose)
        self.min_episodes = max(1, int(min_episodes))
        self.b = np.asarray(b, dtype=np.float64).reshape(-1)
        self.gamma, self.eta_xi = float(gamma), float(eta_xi)
        self.xi = np.zeros_like(self.b) if xi0 is None else np.asarray(xi0, dtype=np.float64).reshape(self.b.shape)
        self.history: list[dict[str, Any]] = []
        self._ended: list[tuple[np.ndarray, float, float]] = []

    def _on_training_start(self) -> None:
        n = self.training_env.num_envs
        self._cost = np.zeros((n, len(self.b)))
        self._ret = np.zeros((n, 2))
        self._disc = np.ones(n)
        self.training_env.env_method("set_multiplier", self.xi)

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        for i, (info, done) in enumerate(zip(infos, dones)):
            self._cost[i] += self._disc[i] * np.asarray(info["cost"])
            self._ret[i] += self._disc[i] * np.array([info["true_reward"], info["learned_reward"]])
            self._disc[i] *= self.gamma
            if done:
                self._ended.append((self._cost[i].copy(), float(self._ret[i, 0]), float(self._ret[i, 1])))
                self._cost[i], self._ret[i], self._disc[i] = 0.0, 0.0, 1.0
        return True

    def update(self) -> None:
        """One dual step from the episodes that ended since the last one (fewer than ``min_episodes``: none)."""
        if len(self._ended) < self.min_episodes:
            return
        c_hat = np.mean([c for c, _, _ in self._ended], axis=0)
        true_ret = float(np.mean([t for _, t, _ in self._ended]))
        self.xi = dual_step(self.xi, c_hat, self.b, self.eta_xi)
        self.history.append({"xi": self.xi.tolist(), "cost": c_hat.tolist(), "true_return": true_ret,
                             "episodes": len(self._ended)})
        if getattr(self, "model", None) is not None:  # inside model.learn: push xi to the envs, log
            self.training_env.env_method("set_multiplier", self.xi)
            for k in range(len(self.b)):
                self.logger.record(f"lagrange/xi_{k}", float(self.xi[k]))
                self.logger.record(f"charts/discounted_cost_{k}", float(c_hat[k]))
            self.logger.record("charts/true_return", true_ret)
        self._ended = []

    def _on_rollout_end(self) -> None:
        self.update()


def sb3_policy_table(model, n_states: int) -> np.ndarray:
    """The SB3 agent's action probabilities ``[S, A]`` on every state of a ``Discrete(S)`` env.

    PPO/A2C: the policy's distribution; DQN: greedy on its Q network (one-hot).
    """
    import torch

    obs = np.arange(n_states)
    with torch.no_grad():
        t, _ = model.policy.obs_to_tensor(obs)
        if hasattr(model, "q_net"):
            q = model.q_net(t).cpu().numpy()
            return np.eye(q.shape[1])[q.argmax(-1)]
        return model.policy.get_distribution(t).distribution.probs.cpu().numpy().astype(np.float64)
