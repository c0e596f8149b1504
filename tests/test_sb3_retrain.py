"""Stable-Baselines3 retraining on a learned reward (issue #12): wrapper, Lagrange callback, export, recipe."""

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import cirl_rl.envs  # noqa: F401  (registers the ids)
from cirl_rl.model.cmdp import TabularCMDP
from cirl_rl.model.export import export_reward, load_reward_table
from cirl_rl.model.world import load_world
from cirl_rl.tabular.reward_wrapper import LagrangeCallback, LearnedRewardWrapper, dual_step, sb3_policy_table

ROOT = Path(__file__).resolve().parent.parent
MOVED = str(ROOT / "envs" / "transfer" / "gridworld_6x6_moved.json")


def _reward(world, seed=0, state_only=True):
    r = TabularCMDP.from_world(world).r.numpy()
    g = np.random.default_rng(seed)
    return r[:, 0] + 0.05 * g.standard_normal(r.shape[0]) if state_only else r + 0.05 * g.standard_normal(r.shape)


def _fake_checkpoint(path: Path, world, reward: torch.Tensor, config_name: str = "sgda_cirl_l1_nonneg") -> Path:
    R, S, A = reward.shape
    state = {"iteration": 10, "Q": torch.zeros(R, S, A), "policy_log_probs": torch.full((R, S, A), -np.log(A)),
             "w": torch.zeros(R, S), "xi": torch.ones(R, 1), "reward": reward.float(), "history": {}}
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": "cirl_rl.checkpoint/1", "world": world.to_dict(), "state": state, "expert": {},
                "config": {"config_name": config_name, "expert": {"beta": 0.1}, "average": 0.0}}, path)
    return path


@pytest.mark.parametrize("make", [lambda: gym.make("cirl_rl/Gridworld-v0"), lambda: gym.make("cirl_rl/LabMaze-v0"),
                                  lambda: gym.make("cirl_rl/Gridworld-v0", world=MOVED)],
                         ids=["Gridworld-v0", "LabMaze-v0", "world-file"])
@pytest.mark.parametrize("state_only", [True, False], ids=["state", "state-action"])
def test_wrapper_passes_the_env_checkers(make, state_only):
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = make()
    w = env.unwrapped.cmdp.world
    wrapped = LearnedRewardWrapper(env, _reward(w, state_only=state_only), xi=np.ones(len(w.constraints)))
    sb3_check(wrapped, warn=True)
    gym_check(wrapped, skip_render_check=True)


def _episode(env, seed, actions_seed=7, max_steps=200):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(actions_seed)
    ret, disc, t, terminated = 0.0, 1.0, 0, False
    while not terminated and t < max_steps:
        obs, r, terminated, truncated, info = env.step(int(rng.integers(4)))
        ret += disc * r
        disc *= env.unwrapped.cmdp.gamma
        t += 1
    return ret, terminated


def test_wrapper_pays_the_exit_tail_so_a_constant_shift_is_a_constant():
    """A complete episode under r + c returns exactly c / (1 - gamma) more than under r: the step that
    enters the (absorbing) exit carries gamma / (1 - gamma) * r(exit), as the env does for the true reward."""
    world = load_world(MOVED)
    r, c, g = _reward(world, state_only=False), 2.5, world.gamma
    ends = 0
    for seed in range(5):
        a = LearnedRewardWrapper(gym.make("cirl_rl/Gridworld-v0", world=MOVED, max_episode_steps=500), r)
        b = LearnedRewardWrapper(gym.make("cirl_rl/Gridworld-v0", world=MOVED, max_episode_steps=500), r + c)
        (ra, ta), (rb, tb) = _episode(a, seed, max_steps=500), _episode(b, seed, max_steps=500)
        assert ta == tb                                                       # same seed, same cells
        if ta:
            ends += 1
            assert rb - ra == pytest.approx(c / (1 - g), abs=1e-9)
    assert ends >= 3
    # the true reward through the wrapper gives back the env's own reward, step by step
    env = LearnedRewardWrapper(gym.make("cirl_rl/Gridworld-v0", world=MOVED), world.reward())
    env.reset(seed=0)
    for k in range(30):
        _, rew, term, trunc, info = env.step(k % 4)
        assert rew == pytest.approx(info["true_reward"]) and rew == pytest.approx(info["learned_reward"])
        if term or trunc:
            env.reset()


def test_wrapper_subtracts_the_multiplier_times_the_cost():
    world = load_world(MOVED)
    env = LearnedRewardWrapper(gym.make("cirl_rl/Gridworld-v0", world=MOVED), np.zeros(world.n_states))
    env.set_multiplier([3.0])
    env.reset(seed=0)
    env.unwrapped._s = env._s = world.state_index(2, 4)                     # a constrained cell of this world
    _, rew, _, _, info = env.step(0)
    assert info["cost"].tolist() == [1.0] and rew == pytest.approx(-3.0)
    with pytest.raises(ValueError, match=r"argument 'reward': expected a finite \[36, 4\]"):
        LearnedRewardWrapper(gym.make("cirl_rl/Gridworld-v0"), np.zeros(35))


def test_dual_step_and_callback_move_xi_with_the_cost():
    assert dual_step([1.0], [0.2], [0.05], 2.0) == pytest.approx([1.3])      # cost above b: up
    assert dual_step([1.0], [0.0], [0.05], 2.0) == pytest.approx([0.9])      # below b: down
    assert dual_step([0.01], [0.0], [0.05], 2.0) == pytest.approx([0.0])     # projected onto xi >= 0
    cb = LagrangeCallback([0.05], 0.9, eta_xi=2.0, xi0=[1.0], min_episodes=2)
    cb._ended = [(np.array([0.3]), 1.0, 1.0)]
    cb.update()
    assert cb.xi.tolist() == [1.0]                                           # too few episodes: no step
    cb._ended.append((np.array([0.1]), 1.0, 1.0))
    cb.update()
    assert cb.xi == pytest.approx([1.0 + 2.0 * (0.2 - 0.05)]) and cb.history[-1]["episodes"] == 2


@pytest.mark.parametrize("b, direction", [(0.0, "up"), (1e3, "down")])
def test_lagrange_callback_inside_ppo(b, direction):
    """In a real PPO run: with b = 0 the (positive) discounted cost exceeds b and xi rises; with b far above
    any cost, xi falls (to 0). The envs receive every new xi."""
    from stable_baselines3 import PPO

    torch.manual_seed(0)
    world = load_world(MOVED)
    env = LearnedRewardWrapper(gym.make("cirl_rl/Gridworld-v0", world=MOVED), _reward(world))
    cb = LagrangeCallback([b], world.gamma, eta_xi=1.0, xi0=[2.0])
    model = PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(512, callback=cb)
    assert len(cb.history) == 2
    xs = [2.0] + [h["xi"][0] for h in cb.history]
    assert all((x1 > x0) if direction == "up" else (x1 < x0 or x1 == 0.0) for x0, x1 in zip(xs, xs[1:]))
    assert model.get_env().env_method("get_wrapper_attr", "xi")[0].tolist() == cb.xi.tolist()
    pi = sb3_policy_table(model, world.n_states)
    assert pi.shape == (world.n_states, 4) and np.allclose(pi.sum(-1), 1.0)


def test_export_round_trip(tmp_path):
    world = load_world(ROOT / "envs" / "gridworld_6x6.json")
    r = torch.as_tensor(np.stack([_reward(world, seed=k, state_only=False) for k in range(3)]))
    ck = _fake_checkpoint(tmp_path / "ck" / "checkpoint.pt", world, r)
    npz, js = export_reward(ck, tmp_path / "exp", "sgda")
    a, b = load_reward_table(npz), load_reward_table(js)
    np.testing.assert_allclose(a["reward"], r.float().double().numpy())
    np.testing.assert_allclose(b["reward"], a["reward"])
    assert a["cells"][7].tolist() == list(world.cell_of_state(7)) and a["exit"].sum() == 2
    doc = json.loads(js.read_text())
    assert doc["world"]["exits"] and "exits" in doc["conventions"]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ValueError, match="bad.json: field 'format'"):
        load_reward_table(bad)


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_recipe_smoke(tmp_path, algo):
    sys.path.insert(0, str(ROOT / "recipes"))
    import sb3_retrain

    world = load_world(ROOT / "envs" / "gridworld_6x6.json")
    ck = _fake_checkpoint(tmp_path / "ck" / "checkpoint.pt", world, torch.as_tensor(world.reward())[None].double())
    out = tmp_path / algo
    s = sb3_retrain.main([f"reward={ck}", f"algo={algo}", "total_timesteps=300", "ppo.n_steps=150",
                          "ppo.batch_size=50", "dqn.learning_starts=100", "progress=false", f"output.dir={out}"])
    for f in ("summary.json", "config.yaml", "model.zip", "reward.npz", "reward.json"):
        assert (out / f).is_file(), f
    assert (out / "tensorboard").is_dir()
    assert s["expert"]["true_return"] > s["agent"]["policy"]["true_return"] - 1.0  # scored against the expert
    assert set(s["targets"]) == {"return_ge_90pct_expert", "cost_le_b_plus_10pct"}
    with pytest.raises(Exception, match="config key 'run'"):
        sb3_retrain.main([f"reward={ck}", "run=5", f"output.dir={tmp_path / (algo + '_again')}"])


def test_recipe_trains_the_reward_it_needs_on_a_fresh_checkout(tmp_path):
    """No reward given and no checkpoint under `search`: the recipe trains reward_config's recipe first (into
    <output>/train), then retrains on that reward, as recipes/transfer.py does."""
    sys.path.insert(0, str(ROOT / "recipes"))
    import sb3_retrain

    out = tmp_path / "out"
    s = sb3_retrain.main([f"search={tmp_path / 'empty'}", "train.max_iter=200", "run=1", "total_timesteps=150",
                          "ppo.n_steps=150", "ppo.batch_size=50", "progress=false", "tensorboard=false",
                          f"output.dir={out}"])
    ck = out / "train" / "checkpoint.pt"
    assert s["reward"] == str(ck) and ck.is_file() and s["run"] == 1
    assert json.loads((out / "train" / "summary.json").read_text())["runs"] == 2     # run=1 needs two runs
    assert (out / "summary.json").is_file()


@pytest.mark.slow
def test_ppo_learns_a_transferred_reward():
    """PPO on a noisy copy of the true state reward in the moved-obstacles world: >= 90 % of the target expert's
    true return with the constraint cost within b + 10 % (``learning_checks.ppo_transfer``, about 2 min)."""
    from learning_checks import assert_margins, ppo_transfer

    assert_margins(ppo_transfer(0))


def test_export_cli(tmp_path, capsys):
    from cirl_rl.export import main

    world = load_world(ROOT / "envs" / "gridworld_6x6.json")
    ck = _fake_checkpoint(tmp_path / "ck" / "checkpoint.pt", world, torch.zeros(2, world.n_states, 4).double())
    npz, js = main([str(ck)])
    assert npz == ck.parent / "reward.npz" and js.is_file() and load_reward_table(npz)["reward"].shape == (2, 36, 4)
    with pytest.raises(SystemExit) as e:
        main([str(tmp_path / "missing.pt")])
    assert e.value.code == 2 and "missing.pt" in capsys.readouterr().err
