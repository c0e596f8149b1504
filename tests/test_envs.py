"""TabularEnv (TorchRL), TabularPolicy, Collector over TabularEnv, and the gymnasium GridworldEnv."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy import stats
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from cirl_rl.envs import GridworldEnv, TabularEnv
from cirl_rl.model.exact import occupancy
from cirl_rl.tabular.gym_env import WORLDS_DIR
from cirl_rl.tabular.policy import TabularPolicy

# the TensorDict keys of shared/GUIDE.md, with per-env trailing shapes and dtypes
GUIDE_KEYS = {
    "observation": ((), torch.int64),
    "action": ((), torch.int64),
    "step_count": ((1,), torch.int64),
    "constraint_cost": (("K",), torch.float32),
    ("next", "observation"): ((), torch.int64),
    ("next", "reward"): ((1,), torch.float32),
    ("next", "constraint_cost"): (("K",), torch.float32),
    ("next", "step_count"): ((1,), torch.int64),
    ("next", "terminated"): ((1,), torch.bool),
    ("next", "truncated"): ((1,), torch.bool),
    ("next", "done"): ((1,), torch.bool),
}


def check_guide_layout(td, batch, K):
    for key, (trail, dtype) in GUIDE_KEYS.items():
        shape = (*batch, *(K if d == "K" else d for d in trail))
        assert key in td.keys(True, True), key
        assert td.get(key).shape == shape, (key, td.get(key).shape, shape)
        assert td.get(key).dtype == dtype, (key, td.get(key).dtype)


def exit_tail(cmdp):
    return cmdp.gamma / (1 - cmdp.gamma) * cmdp.r.mean(-1) * cmdp.terminal


# ----------------------------------------------------------------------------- TabularEnv
@pytest.mark.parametrize("batch", [[], [5], [3, 4]])
@pytest.mark.parametrize("positions", [False, True])
def test_check_env_specs(cmdp6, batch, positions):
    env = TabularEnv(cmdp6, batch_size=batch, max_steps=2, positions=positions, seed=0)
    check_env_specs(env, break_when_any_done="both")
    td = env.reset()
    assert td["observation"].shape == tuple(batch) and td["observation"].dtype == torch.int64
    assert set(env.full_done_spec.keys()) == {"done", "terminated", "truncated"}


def test_bad_arguments(cmdp6, tiny_cmdp):
    from cirl_rl.model.cmdp import TabularCMDP

    with pytest.raises(ValueError, match="max_steps"):
        TabularEnv(cmdp6, max_steps=0)
    bare = TabularCMDP.from_arrays(P=cmdp6.P, nu0=cmdp6.nu0, r=cmdp6.r, gamma=0.9)
    with pytest.raises(ValueError, match="positions=True needs"):
        TabularEnv(bare, positions=True)
    nu0 = torch.zeros(tiny_cmdp.n_states, dtype=torch.float64)
    nu0[tiny_cmdp.terminal.nonzero()[0]] = 1.0
    with pytest.raises(ValueError, match="nu0 puts mass on terminal"):
        TabularEnv(TabularCMDP.from_arrays(P=tiny_cmdp.P, nu0=nu0, r=tiny_cmdp.r, gamma=0.8))


def _rollout(cmdp, seed, steps=40):
    env = TabularEnv(cmdp, batch_size=[3, 8], max_steps=15, seed=123)
    env.set_seed(seed)
    pol = TabularPolicy.uniform(3, cmdp.n_states, cmdp.n_actions, generator=torch.Generator().manual_seed(seed))
    return env.rollout(steps, pol, break_when_any_done=False)


def test_seeding_reproducible(cmdp6):
    a, b, c = _rollout(cmdp6, 7), _rollout(cmdp6, 7), _rollout(cmdp6, 8)
    assert (a == b).all()
    assert not torch.equal(a["next", "observation"], c["next", "observation"])


def test_termination_truncation_reward_cost(cmdp6):
    m, T, ms = cmdp6, 120, 20
    env = TabularEnv(m, batch_size=[64], max_steps=ms, positions=True, seed=0)
    td = env.rollout(T, TabularPolicy.uniform(None, m.n_states, m.n_actions), break_when_any_done=False)
    s, a, s2 = td["observation"], td["action"], td["next", "observation"]
    term, trunc, done = (td["next", k].squeeze(-1) for k in ("terminated", "truncated", "done"))
    n, n2 = td["step_count"].squeeze(-1), td["next", "step_count"].squeeze(-1)
    assert not m.terminal[s].any(), "an episode never sits in an exit"
    assert torch.equal(term, m.terminal[s2]), "terminated exactly on entering an exit"
    assert term.any() and trunc.any()
    assert torch.equal(trunc, n2 >= ms) and torch.equal(done, term | trunc)
    assert torch.equal(n2, n + 1)
    assert (n[:, 1:][done[:, :-1]] == 0).all(), "auto-reset after done starts at step 0"
    assert torch.equal(s[:, 1:][~done[:, :-1]], s2[:, :-1][~done[:, :-1]])
    # the reward carries the exit tail; the cost equals Psi (exits carry no cost in this world)
    r_exp = m.r[s, a] + torch.where(term, exit_tail(m)[s2], 0.0)
    torch.testing.assert_close(td["next", "reward"].squeeze(-1), r_exp.float())
    torch.testing.assert_close(td["next", "constraint_cost"], m.Psi[s, a].float())
    pos = torch.as_tensor(m.world.state_positions(), dtype=torch.float32)
    torch.testing.assert_close(td["position"], pos[s])
    torch.testing.assert_close(td["next", "position"], pos[s2])


def test_transition_frequencies_match_P(cmdp6):
    """Step every (s, a) pair 400 times at once (the env is stateless) and chi-square against P."""
    m, n = cmdp6, 400
    S, A = m.n_states, m.n_actions
    env = TabularEnv(m, batch_size=[S * A * n], seed=1)
    td = env.reset()
    sa = torch.arange(S * A).repeat_interleave(n)
    td["observation"], td["action"] = sa // A, sa % A
    s2 = env.step(td)["next", "observation"]
    counts = torch.zeros(S * A, S, dtype=torch.float64).index_put_((sa, s2), torch.ones(len(sa), dtype=torch.float64),
                                                                    accumulate=True)
    expected = m.P.reshape(S * A, S) * n
    assert (counts[expected == 0] == 0).all(), "a successor outside the support of P"
    pos = expected > 0
    chi2 = ((counts - expected)[pos] ** 2 / expected[pos]).sum().item()
    dof = int(pos.sum() - (pos.sum(-1) > 0).sum())
    assert stats.chi2.sf(chi2, dof) > 1e-4, (chi2, dof)


def test_discounted_return_equals_cmdp_return(cmdp6):
    """sum_t gamma^t reward_t of the first episode (exit tail included) averages to the exact return."""
    m = cmdp6
    rng = torch.Generator().manual_seed(0)
    pi = torch.softmax(torch.randn(m.n_states, m.n_actions, generator=rng, dtype=torch.float64), -1)
    env = TabularEnv(m, batch_size=[2000], seed=3)
    td = env.rollout(150, TabularPolicy.from_probs(pi, generator=rng), break_when_any_done=False)
    first = td["next", "done"].squeeze(-1).long().cumsum(-1) - td["next", "done"].squeeze(-1).long() == 0
    disc = m.gamma ** td["step_count"].squeeze(-1).double()
    G = (disc * td["next", "reward"].squeeze(-1).double() * first).sum(-1)
    exact = (occupancy(m.P, m.nu0, pi, m.gamma) * m.r).sum() / (1 - m.gamma)
    se = G.std() / len(G) ** 0.5
    assert abs(G.mean() - exact) < 5 * se + 1e-3, (G.mean().item(), exact.item(), se.item())


# ----------------------------------------------------------------------------- TabularPolicy
def test_policy_tables():
    lp = torch.randn(2, 5, 3)
    pi = TabularPolicy(lp)
    torch.testing.assert_close(pi.probs().sum(-1), torch.ones(2, 5))
    torch.testing.assert_close(pi.probs(), torch.softmax(lp, -1))
    u = TabularPolicy.uniform(4, 5, 3)
    assert u.log_probs.shape == (4, 5, 3) and torch.allclose(u.probs(), torch.full((4, 5, 3), 1 / 3))
    p = torch.tensor([[2.0, 0.0, 2.0]])
    torch.testing.assert_close(TabularPolicy.from_probs(p).probs(), torch.tensor([[0.5, 0.0, 0.5]]))
    pi.set_log_probs(torch.zeros(7, 5, 3))
    assert pi.run_shape == (7,)
    with pytest.raises(ValueError, match="NaN"):
        TabularPolicy(torch.tensor([[float("nan"), 0.0]]))
    with pytest.raises(ValueError, match="no finite entry"):
        TabularPolicy(torch.full((2, 2), -float("inf")))


def test_policy_sampling_greedy_and_log_prob():
    from tensordict import TensorDict

    S, A, n = 3, 4, 20000
    probs = torch.tensor([[0.1, 0.2, 0.7, 0.0], [0.25, 0.25, 0.25, 0.25], [0.0, 0.0, 0.0, 1.0]])
    pol = TabularPolicy.from_probs(probs.expand(2, S, A), return_log_prob=True,
                                   generator=torch.Generator().manual_seed(0))
    obs = torch.arange(S).repeat(n // S + 1)[:n].expand(2, n)
    td = pol(TensorDict({"observation": obs}, batch_size=[2, n]))
    a = td["action"]
    assert a.shape == (2, n) and a.dtype == torch.int64
    torch.testing.assert_close(td["action_log_prob"], pol.log_probs[torch.arange(2)[:, None], obs, a])
    counts = torch.zeros(S, A).index_put_((obs[0], a[0]), torch.ones(n), accumulate=True)
    expected = probs * counts.sum(-1, keepdim=True)
    assert (counts[expected == 0] == 0).all(), "sampled a zero-probability action"
    chi2 = ((counts - expected)[expected > 0] ** 2 / expected[expected > 0]).sum().item()
    assert stats.chi2.sf(chi2, 4) > 1e-4
    pol.deterministic = True
    assert torch.equal(pol(td)["action"], probs.argmax(-1)[obs])
    pol.deterministic = False
    with set_interaction_type(InteractionType.DETERMINISTIC):
        assert torch.equal(pol(td)["action"], probs.argmax(-1)[obs])


def test_policy_run_dims_must_match_env_batch(cmdp6):
    from tensordict import TensorDict

    pol = TabularPolicy.uniform(3, cmdp6.n_states, cmdp6.n_actions)
    with pytest.raises(ValueError, match=r"run dims R=\[3\].*batch_size=\[3, N\]"):
        pol(TensorDict({"observation": torch.zeros(4, 5, dtype=torch.int64)}, batch_size=[4, 5]))
    shared = TabularPolicy.uniform(None, cmdp6.n_states, cmdp6.n_actions)
    assert shared(TensorDict({"observation": torch.zeros(4, 5, dtype=torch.int64)}, [4, 5]))["action"].shape == (4, 5)


# ----------------------------------------------------------------------------- Collector over TabularEnv
def test_torchrl_collector_layout(cmdp6):
    """Collector yields [R, N, T] (time last, named "time"), state and step_count carried across batches."""
    m, (R, N, T) = cmdp6, (2, 3, 5)
    env = TabularEnv(m, batch_size=[R, N], max_steps=4, seed=0)
    pol = TabularPolicy.uniform(R, m.n_states, m.n_actions)
    col = Collector(env, pol, frames_per_batch=R * N * T, total_frames=3 * R * N * T,
                    auto_register_policy_transforms=False)
    batches = list(col)
    assert len(batches) == 3
    for td in batches:
        assert td.batch_size == (R, N, T) and td.names == [None, None, "time"]
        check_guide_layout(td, (R, N, T), m.n_constraints)
        assert td["collector", "traj_ids"].shape == (R, N, T)
    full = torch.cat(batches, -1)
    done = full["next", "done"].squeeze(-1)
    n = full["step_count"].squeeze(-1)
    keep = ~done[..., :-1]
    assert torch.equal(full["observation"][..., 1:][keep], full["next", "observation"][..., :-1][keep])
    assert torch.equal(n[..., 1:], torch.where(done[..., :-1], 0, n[..., :-1] + 1))
    assert (n.amax() == 3) and not (full["step_count"] >= 4).any()


# ----------------------------------------------------------------------------- gymnasium
def test_gym_checkers():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        check_env(GridworldEnv())
        check_env(GridworldEnv(WORLDS_DIR / "lab_maze.json", render_mode="rgb_array"))
        sb3_check_env(GridworldEnv(), warn=True)


def test_gym_registration_and_semantics(cmdp6):
    env = gym.make("cirl_rl/Gridworld-v0")
    assert env.spec.max_episode_steps == 100
    assert gym.make("cirl_rl/LabMaze-v0").unwrapped.observation_space.n == 496
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and info["constraint_cost"].shape == (1,)
    raw = env.unwrapped
    tail = exit_tail(cmdp6)
    terminated_seen = 0
    for ep in range(30):
        obs, _ = env.reset(seed=ep)
        for _ in range(100):
            a = int(env.action_space.sample())
            s = raw._s
            obs, r, terminated, truncated, info = env.step(a)
            assert terminated == bool(cmdp6.terminal[obs])
            assert r == pytest.approx(float(cmdp6.r[s, a] + (tail[obs] if terminated else 0.0)))
            np.testing.assert_allclose(info["constraint_cost"], cmdp6.Psi[s, a].numpy())
            np.testing.assert_allclose(info["position"], cmdp6.world.state_positions()[obs])
            if terminated or truncated:
                terminated_seen += terminated
                break
    assert terminated_seen > 0
    assert raw.render() is None and GridworldEnv(render_mode="rgb_array").render().dtype == np.uint8


def test_sb3_ppo_learns_to_reach_an_exit(cmdp6):
    """PPO (8k steps, ~2 s) on the noisy 6x6 world: the greedy policy reaches an exit from most starts."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env("cirl_rl/Gridworld-v0", n_envs=4, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=128, n_epochs=4, gamma=cmdp6.gamma, learning_rate=3e-3,
                seed=0, device="cpu", policy_kwargs=dict(net_arch=[32]))
    model.learn(8000)

    def greedy_return(act, env, s0, horizon=50):
        env.reset(seed=s0)
        env._s, s, G = s0, s0, 0.0
        for t in range(horizon):
            s, r, terminated, _, _ = env.step(act(s))
            G += cmdp6.gamma ** t * r
            if terminated:
                return True, G
        return False, G

    env = GridworldEnv()
    starts = np.flatnonzero(cmdp6.nu0.numpy() > 0).tolist()
    learned = [greedy_return(lambda s: int(model.predict(s, deterministic=True)[0]), env, s0) for s0 in starts]
    rng = np.random.default_rng(0)
    random = [greedy_return(lambda s: int(rng.integers(4)), env, s0) for s0 in starts]
    assert sum(ok for ok, _ in learned) >= 0.9 * len(starts)
    assert np.mean([G for _, G in learned]) > np.mean([G for _, G in random]) + 1.0
