"""Train a new agent with Stable-Baselines3 (PPO or DQN) on a learned reward in a target world (issue #12).

    python recipes/sb3_retrain.py                                            # PPO, SGDA-CIRL reward, moved obstacles
    python recipes/sb3_retrain.py algo=dqn world=envs/transfer/gridworld_6x6_onpath.json
    python recipes/sb3_retrain.py reward=outputs/x/checkpoint.pt run=2 total_timesteps=100000

The env pays the learned reward of one run (``LearnedRewardWrapper``) minus ``xi^T psi``; the target's
constraints are handled by a Lagrange multiplier that ``LagrangeCallback`` updates between rollouts
from the episodes' discounted costs. The trained agent is scored exactly in the target world: its
true discounted return and constraint cost, against the target's constrained expert.

Writes into the output folder: summary.json, config.yaml, model.zip, the reward table it trained on
(reward.npz / reward.json), TensorBoard events (tensorboard/).
"""

import datetime as _dt
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import yaml

import cirl_rl.envs  # noqa: F401  (registers the gymnasium ids)
from cirl_rl.app.experiment import output_dir_for, run_cli
from cirl_rl.core.config import ConfigError
from cirl_rl.core.io import atomic_write_json, atomic_write_text
from cirl_rl.model import transfer
from cirl_rl.model.checkpoint import load_checkpoint
from cirl_rl.model.export import export_reward, load_reward_table
from cirl_rl.model.world import load_world
from cirl_rl.tabular.reward_wrapper import LagrangeCallback, LearnedRewardWrapper, sb3_policy_table

ROOT = Path(__file__).resolve().parent.parent


def learned_reward(cfg, target, out: Path) -> tuple[np.ndarray, str]:
    """Run ``cfg.run``'s reward ``[S, A]`` on the target's states, and where it came from (a reward trained into
    ``out/train`` when none is given or found)."""
    src = cfg.reward
    if src is None:
        src = transfer.find_checkpoint(ROOT / cfg.search, cfg.reward_config, target.world)
        if src is None:  # a fresh checkout: train the reward first, as recipes/transfer.py does
            runs = max(int(cfg.train.runs), int(cfg.run) + 1)
            print(f"no checkpoint of config {cfg.reward_config} under {cfg.search}/ on the grid of {cfg.world}; "
                  f"training one now ({cfg.train.recipe} config={cfg.reward_config} world={cfg.train.world}, "
                  f"{runs} runs x {int(cfg.train.max_iter)} iterations)", flush=True)
            src = transfer.train_reward(cfg.train.recipe, cfg.reward_config, cfg.train.world, out / "train",
                                        int(cfg.train.max_iter), runs, ROOT)
    src = Path(src)
    if src.suffix in (".npz", ".json"):
        tab = load_reward_table(src)
        shape, acts = tuple(int(x) for x in tab["shape"]), np.asarray(tab["actions"]).tolist()
        if shape != target.world.shape or acts != target.world.actions.tolist():
            raise transfer.TransferError(f"{src}: field 'shape'/'actions' {shape}, {acts} differ from the target "
                                         f"{cfg.world}'s {target.world.shape}, {target.world.actions.tolist()}")
        rewards = torch.as_tensor(tab["reward"])
    else:
        ck = load_checkpoint(src)
        rewards = transfer.map_reward(ck.reward, ck.world, target.world)
    if not 0 <= int(cfg.run) < rewards.shape[0]:
        raise ConfigError(f"config key 'run': {cfg.run} out of range, {src} holds {rewards.shape[0]} runs")
    return rewards[int(cfg.run)].double().numpy(), str(src)


def make_model(cfg, env, out: Path):
    from stable_baselines3 import DQN, PPO

    tb = str(out / "tensorboard") if cfg.tensorboard else None
    common = dict(gamma=env.gamma, seed=int(cfg.seed), verbose=0, tensorboard_log=tb, device="cpu")
    if cfg.algo == "ppo":
        return PPO("MlpPolicy", env, **common, **cfg.ppo)
    if cfg.algo == "dqn":
        return DQN("MlpPolicy", env, **common, **cfg.dqn)
    raise ConfigError(f"config key 'algo': unknown {cfg.algo!r}; choose ppo or dqn")


def check(argv: list[str]):
    """The config (typed, ranged), the target world and a named reward file, before any work (``--check``)."""
    cfg = transfer.load_recipe_config(ROOT / "recipes" / "configs" / "sb3_retrain.yaml", argv)
    if cfg.output.dir:
        output_dir_for(cfg)                     # not a file, and no earlier run there to overwrite
    load_world(cfg.world)
    if cfg.reward:
        p = Path(cfg.reward)
        if p.suffix in (".npz", ".json"):
            load_reward_table(p)
        else:
            load_checkpoint(p)
    return cfg


def main(argv: list[str]) -> dict:
    t0 = time.perf_counter()
    cfg = check(argv)
    if cfg.algo not in ("ppo", "dqn"):
        raise ConfigError(f"config key 'algo': unknown {cfg.algo!r}; choose ppo or dqn")
    if int(cfg.total_timesteps) <= 0 or int(cfg.run) < 0:
        raise ConfigError(f"config keys 'total_timesteps' / 'run': need total_timesteps > 0 and run >= 0, got "
                          f"{cfg.total_timesteps} / {cfg.run}")
    torch.set_num_threads(int(cfg.threads))
    out = output_dir_for(cfg) if cfg.output.dir else \
        Path("outputs") / "sb3_retrain" / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    target = transfer.load_target(ROOT / cfg.world if not Path(cfg.world).exists() else cfg.world,
                                  float(cfg.beta))                                # LP check + target expert
    reward, src = learned_reward(cfg, target, out)
    env = LearnedRewardWrapper(gym.make("cirl_rl/Gridworld-v0", world=str(target.world.source),
                                        max_episode_steps=int(cfg.max_episode_steps)), reward)
    cb = LagrangeCallback(env.b, env.gamma, eta_xi=float(cfg.lagrange.eta_xi),
                          xi0=np.full(len(env.b), float(cfg.lagrange.xi0)), min_episodes=int(cfg.lagrange.min_episodes))
    model = make_model(cfg, env, out)
    print(f"{cfg.algo.upper()} on {cfg.world} with the learned reward of run {cfg.run} of {src}; "
          f"{int(cfg.total_timesteps)} steps", flush=True)
    t_train = time.perf_counter()
    model.learn(int(cfg.total_timesteps), callback=cb, progress_bar=bool(cfg.progress), tb_log_name=cfg.algo)
    t_train = time.perf_counter() - t_train
    model.save(out / "model.zip")

    # exact scores of the trained agent in the target world, under the true reward
    pi = sb3_policy_table(model, target.cmdp.n_states)
    greedy = np.eye(pi.shape[1])[pi.argmax(-1)]
    J_E, b = target.J_expert["entropy"], target.cmdp.b.numpy()
    agent = {}
    for name, p in (("policy", pi), ("greedy", greedy)):
        s = transfer.score(target, torch.as_tensor(p).unsqueeze(0), "entropy")
        costs = s["expected_costs"][0].numpy()
        agent[name] = {"true_return": float(s["J"][0]), "fraction_of_expert_return": float(s["J"][0]) / J_E,
                       "expected_costs": costs.tolist(), "cost_over_b": (costs / b).tolist(),
                       "regret": float(s["regret"][0]), "occupancy_l1": float(s["occupancy_l1"][0])}
    pi_E = torch.as_tensor(target.reference["entropy"]).unsqueeze(0)
    expert_costs = transfer.score(target, pi_E, "entropy")["expected_costs"][0].tolist()
    summary = {
        "algo": cfg.algo, "world": str(cfg.world), "reward": src, "run": int(cfg.run),
        "total_timesteps": int(cfg.total_timesteps), "seed": int(cfg.seed),
        "expert": {"true_return": J_E, "expected_costs": expert_costs, "b": b.tolist(), "beta": float(cfg.beta),
                   "lp_optimum_true_return": target.J_expert.get("lp")},
        "agent": agent,
        "lagrange": {"final_xi": cb.xi.tolist(), "dual_steps": len(cb.history), "history": cb.history},
        "targets": {"return_ge_90pct_expert": agent["policy"]["fraction_of_expert_return"] >= 0.9,
                    "cost_le_b_plus_10pct": bool(np.all(np.asarray(agent["policy"]["cost_over_b"]) <= 1.1))},
        "definitions": {"true_return": "E[sum_t gamma^t r_true] from nu0 of the agent's action probabilities, exact "
                                       "in the target world (no entropy term)",
                        "policy": "the agent's own action probabilities (PPO) or its greedy Q (DQN)",
                        "greedy": "argmax of those probabilities"},
        "wall_time_s": {"total": time.perf_counter() - t0, "training": t_train},
    }
    atomic_write_json(out / "summary.json", summary)
    atomic_write_text(out / "config.yaml", yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    if Path(src).suffix == ".pt":
        export_reward(src, out, "reward")
    a = agent["policy"]
    print(f"\nagent: true return {a['true_return']:.4f} = {100 * a['fraction_of_expert_return']:.1f} % of the target "
          f"expert's {J_E:.4f}; expected costs {[round(c, 4) for c in a['expected_costs']]} against b "
          f"{[round(x, 4) for x in b.tolist()]} (expert {[round(c, 4) for c in expert_costs]}); final xi "
          f"{[round(x, 3) for x in cb.xi.tolist()]}\ntraining {t_train:.0f} s; outputs in {out}")
    return summary


if __name__ == "__main__":
    try:
        run_cli(main, sys.argv[1:], check=check)
    except transfer.TransferError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
