"""What ``recipes/sac_cirl.py`` does around the trainer: the tabular expert, its continuous demonstrations and
their scores, ``summary.json`` and the figures (the continuous counterpart of :mod:`cirl_rl.app.experiment`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..continuous.build import env_params, tracker_kwargs
from ..continuous.expert import collect_demonstrations, load_continuous_demonstrations, rollout_metrics
from ..core.config import Config
from ..core.io import InputError, atomic_write_json, atomic_write_text
from .entry import world_of
from .setup import _cached_expert
from .summary import _stats, common_summary, convergence_summary

__all__ = ["expert_scores", "prepare_continuous", "print_continuous_summary", "summarise_continuous",
           "write_continuous_figures",
           "write_continuous_outputs"]


def expert_scores(demos, gamma: float, budget: torch.Tensor) -> dict[str, Any]:
    """The expert's success rate, true discounted return and cost over its demonstrations (what the learner is
    scored against)."""
    m = rollout_metrics(demos, gamma)
    cost = m["discounted_cost"].to(torch.float64).reshape(-1)
    b = budget.to(torch.float64).reshape(-1)
    se = m["discounted_cost_se"].to(torch.float64).reshape(-1)
    return {"success_rate": float(m["success_rate"]), "off_map_rate": float(m["off_map_rate"]),
            "cell_stop_rate": float(m["cell_stop_rate"]),
            "discounted_return": float(m["discounted_return"]),
            "discounted_cost": [float(x) for x in cost], "budget": [float(x) for x in b],
            "cost_vs_budget": [float(c / x) if x > 0 else None for c, x in zip(cost, b)],
            "cost_standard_error": [float(x) for x in se],
            "episode_length": float(m["episode_length"]), "episodes": int(demos.shape[0])}


def _with_worst(x: np.ndarray, worst: str) -> dict[str, Any]:
    """``_stats`` plus the worst run's value and index (``worst``: ``min`` or ``max``)."""
    x = np.asarray(x, dtype=np.float64)
    i = int(np.argmin(x) if worst == "min" else np.argmax(x))
    return {**_stats(x), "worst": float(x[i]), "worst_run": i}


def prepare_continuous(cfg: Config):
    """World -> CMDP -> LP check -> tabular expert -> continuous demonstrations (tracking expert) and their scores.

    ``expert.demos`` names a continuous demonstrations file (checked against the world and the env params);
    otherwise ``expert.n_trajectories`` episodes of the tracking expert are rolled (seed ``expert.seed``).
    """
    import dataclasses

    from ..continuous.unicycle import UnicycleEnv
    from ..model.cmdp import TabularCMDP

    world = world_of(cfg)
    cmdp = TabularCMDP.from_world(world)
    lp_value, expert = _cached_expert(cfg, cmdp, world)
    budget_info = _set_budget(cfg, world, cmdp, expert)
    learner = env_params(cfg)
    # the demonstrations are 10 Hz, as the robots': one physics step a row, the same episode length in seconds
    params = dataclasses.replace(learner, action_repeat=1, max_steps=learner.max_steps * learner.action_repeat)
    torch.set_num_threads(int(cfg.get("threads", 1) or 1))
    if cfg.expert.demos:
        try:
            demos, _, _ = load_continuous_demonstrations(cfg.expert.demos, world, params)
        except InputError as e:
            raise type(e)(f"config key 'expert.demos': {e}") from None
        source = str(cfg.expert.demos)
    else:
        demos = collect_demonstrations(world, expert.pi, int(cfg.expert.n_trajectories), params,
                                       seed=int(cfg.expert.seed), **tracker_kwargs(cfg))
        source = f"tracking expert: {int(cfg.expert.n_trajectories)} episodes, seed {int(cfg.expert.seed)}"
        if cfg.expert.get("handoff") is not None:
            source += f", passing through the centres (expert.handoff {cfg.expert.handoff})"
    probe = UnicycleEnv(world, params)                                 # scored per physics step
    scores = expert_scores(demos, float(probe.gamma), probe.budget)
    print(f"{world.source}: continuous {world.shape[0]}x{world.shape[1]} m/{world.gridsize} cells, dt {params.dt} s, "
          f"gamma {probe.gamma:.4f}/step; LP check feasible ({lp_value:.4f}); expert ({source}): success "
          f"{scores['success_rate']:.3f}, return {scores['discounted_return']:.3f}, cost "
          f"{[round(c, 4) for c in scores['discounted_cost']]} vs b {[round(b, 4) for b in scores['budget']]}",
          flush=True)
    if budget_info:
        print(f"  budget (env.budget: tracker): {[round(x, 5) for x in budget_info['budget_seconds']]} s, the tracker's "
              f"{[round(x, 3) for x in budget_info['seconds_per_cell_step']]} s per cell-step (cell time "
              f"{budget_info['cell_time_s']:.3f} s: {[round(x, 5) for x in budget_info['cell_time_budget_seconds']]} s)",
              flush=True)
    return cmdp, expert, demos, {"lp_value": lp_value, "demos": source, "expert": scores, "budget": budget_info}


def _set_budget(cfg: Config, world, cmdp, expert) -> dict[str, Any] | None:
    """``env.budget: tracker``: derive the thresholds (:func:`cirl_rl.continuous.budget.tracker_budget`) and write
    them into ``env.budget_seconds``, so that the env, the checkpoint, ``config.yaml`` and a resume all carry them.
    Returns what the derivation measured (``None`` when the thresholds are given or the rule is ``cell_time``)."""
    if cfg.env.budget != "tracker" or cfg.env.get("budget_seconds") is not None:
        return None
    from ..continuous.budget import tracker_budget

    budget, info = tracker_budget(world, cmdp, expert.pi, expert.mu, env_params(cfg), int(cfg.env.budget_episodes),
                                  seed=int(cfg.expert.seed) + 7919, **tracker_kwargs(cfg))
    cfg.env.budget_seconds = list(budget)
    return info


def final_evaluation(trainer) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The final policy's metrics per run ``[R]``: ``env.final_eval_episodes`` fresh episodes per run (their own seed,
    not the periodic evaluations' replayed ones), or the last periodic evaluation's when that is 0.

    A run's constraint cost is heavy-tailed (most episodes cost 0, a few cross a constrained cell), so the 32
    episodes of a periodic evaluation leave a standard error near ``b`` itself; 1000 episodes bring it to a
    fraction of ``b``, which is what a per-run verdict needs."""
    from ..continuous.evaluation import FINAL_EVAL_SEED, evaluate_continuous

    n = int(trainer.cfg.env.get("final_eval_episodes", 0) or 0)
    h = trainer.history
    if n <= 0 or not h.get("iteration"):
        return ({k: np.asarray(h[k][-1], dtype=np.float64) for k in h if k != "iteration"},
                {"episodes": int(trainer.cfg.env.eval_episodes), "source": "the last periodic evaluation"})
    seed = int(trainer.cfg.seed) + FINAL_EVAL_SEED
    m = evaluate_continuous(trainer, episodes=n, seed=seed)
    info = {"episodes": n, "seed": seed, "source": "fresh episodes after training (env.final_eval_episodes)"}
    last_weights = getattr(trainer.parts.state, "last_iterate", None)
    if last_weights is not None:                     # sac.select deployed other iterates: the last one's, beside
        deployed = {k: v.detach().clone() for k, v in trainer.policy.state_dict().items()}
        trainer.policy.load_state_dict(last_weights)
        try:
            last = evaluate_continuous(trainer, episodes=n, seed=seed)
        finally:
            trainer.policy.load_state_dict(deployed)
        info["last_iterate"] = {k: _stats(last[k].detach().cpu().numpy().astype(np.float64))
                                for k in ("success_rate", "off_map_rate", "cell_stop_rate", "discounted_return",
                                          "discounted_cost", "cost_standard_error")}
    return {k: v.detach().cpu().numpy().astype(np.float64) for k, v in m.items()}, info


def summarise_continuous(trainer, info: dict[str, Any]) -> dict[str, Any]:
    """Final metrics per run with mean ± std, the expert's, and the ratios the targets are stated in: those of
    :func:`final_evaluation`, with the last periodic evaluation's beside them (``last_evaluation``)."""
    from ..model import metrics

    h = trainer.history
    final, final_info = final_evaluation(trainer)
    last = {k: _stats(np.asarray(h[k][-1], dtype=np.float64)) for k in h if k != "iteration"}
    ex = info["expert"]
    per_run = {k: _stats(v) for k, v in final.items()}
    zero = metrics.reward_distance(metrics.state_reward(torch.zeros_like(trainer.expert.r)),
                                   metrics.state_reward(trainer.expert.r))
    ratios = {  # each with its worst run: a user deploys one run, not the mean
        "success_vs_expert": _with_worst(final["success_rate"] / max(ex["success_rate"], 1e-12), "min"),
        "return_vs_expert": _with_worst(final["discounted_return"] / ex["discounted_return"], "min"),
        "cost_vs_budget": _with_worst(final["discounted_cost"] / max(max(ex["budget"], default=0.0), 1e-12), "max"),
    }
    worst = {"success_rate": _with_worst(final["success_rate"], "min"),
             "discounted_return": _with_worst(final["discounted_return"], "min"),
             "discounted_cost": _with_worst(final["discounted_cost"], "max")}
    frames = trainer.iterations_run * int(trainer.cfg.env.num_envs) * int(trainer.cfg.sac.frames_per_batch)
    return {
        **common_summary(trainer), "config": trainer.cfg.get("config_name"),
        "frames_per_run": trainer.iteration * int(trainer.cfg.env.num_envs) * int(trainer.cfg.sac.frames_per_batch),
        "wall_s": trainer.elapsed, "ms_per_iteration": 1e3 * trainer.time_per_iteration,
        "us_per_frame": 1e6 * trainer.elapsed / max(frames * trainer.R, 1),
        "final": per_run, "final_evaluation": final_info, "last_evaluation": last,
        "selection": trainer.parts.state.selection,
        "worst_run": worst, "expert": ex, "vs_expert": ratios,
        "reward_distance_zero_reward": float(zero), "lp_value": info.get("lp_value"), "demos": info.get("demos"),
        "reward_features": trainer.cfg.reward.features,
        "budget": info.get("budget") or {"rule": trainer.cfg.env.budget if trainer.cfg.env.get("budget_seconds") is None
                                          else "given (env.budget_seconds)",
                                          "budget_seconds": ex["budget"]},
        **convergence_summary(trainer),
    }


def write_continuous_figures(trainer, out: Path, episodes: int = 6, summary: dict[str, Any] | None = None) -> None:
    """``reward_map.png`` (the learned reward at the cell centres beside ``r_E``), ``trajectories.png`` (the actor's
    deterministic paths over the maze, one panel per run) and ``training_curves.png`` (every run drawn, ``xi``'s
    trace included)."""
    import matplotlib.pyplot as plt
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from ..continuous.expert import _make_env, rollout
    from ..model.plotting import plot_comparison, plot_curves, plot_trajectory, plot_world, save_figure

    world, h = trainer.cmdp.world, trainer.history
    r = trainer.output_reward().to(torch.float64)
    dist = np.asarray(h["reward_distance"][-1])
    best = int(np.argmin(dist))
    plot_comparison(world, [{"reward": trainer.expert.r, "title": "expert (true reward r_E)"},
                            {"reward": r[best], "title": f"{trainer.name} run {best}: r_w at the cell centres "
                                                          f"(distance {dist[best]:.2f})"}],
                    share_scale=False, path=out / "reward_map.png")
    env = _make_env(world, trainer.parts.state.params, (trainer.R, episodes), "cpu", int(trainer.cfg.seed) + 4242)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = rollout(env, trainer.policy, int(trainer.parts.state.params.max_steps))
    R, (nx, ny) = trainer.R, world.shape       # x runs along a panel's width, y along its height
    cols = min(R, 5)
    rows = -(-R // cols)
    scale = 0.45 * 12 / max(12, nx, ny)        # a panel at most about 6 inches on its long side
    fig = plt.figure(figsize=(cols * (1.2 + scale * nx), rows * (1.0 + scale * ny)))
    succ = (summary or {}).get("final", {}).get("success_rate", {}).get("per_run") or h["success_rate"][-1]
    its = ((summary or {}).get("selection") or {}).get("iteration")
    for run in range(R):                      # every run: a user deploys one run, not the mean
        ax = fig.add_subplot(rows, cols, run + 1)
        plot_world(world, reward=r[run], ax=ax, colorbar=False,
                   title=f"run {run}: success {float(succ[run]):.2f}" + (f" (iteration {its[run]})" if its else ""))
        for m in range(episodes):
            mask = td["mask"][run, m]
            xy = td["pose"][run, m][mask][:, :2]
            end = td["next", "pose"][run, m][mask][-1:, :2]
            plot_trajectory(ax, world, torch.cat([xy, end]).numpy(), colour=f"C{m % 10}")
    fig.suptitle(f"{trainer.name}: {episodes} deterministic episodes per run")
    save_figure(fig, out / "trajectories.png")
    plt.close(fig)
    steps = np.asarray(h["iteration"])
    curves = {k: np.stack(h[k]).T for k in ("success_rate", "off_map_rate", "cell_stop_rate", "discounted_return",
                                             "discounted_cost", "reward_distance", "epic", "w_norm", "xi") if k in h}
    if not trainer.parts.state.params.stop_constraints:
        curves.pop("cell_stop_rate", None)
    ex = trainer.parts.state.expert_scores or {}
    ref = {k: ex[k] for k in ("success_rate", "discounted_return") if k in ex}
    if ex.get("budget"):
        ref["discounted_cost"] = max(ex["budget"])
    plot_curves(curves, steps=steps, path=out / "training_curves.png", reference=ref, show_runs=True,
                title=f"{trainer.name}: mean ± std over {trainer.R} runs, each run thin")


def write_continuous_outputs(trainer, out: Path, info: dict[str, Any]) -> dict[str, Any]:
    """``summary.json``, ``config.yaml`` and (``output.figures``) the figures; returns the summary."""
    import yaml

    out.mkdir(parents=True, exist_ok=True)
    summary = summarise_continuous(trainer, info)
    atomic_write_json(out / "summary.json", summary)
    atomic_write_text(out / "config.yaml", yaml.safe_dump(trainer.cfg.to_dict(), sort_keys=False))
    if trainer.cfg.output.figures:
        trainer.parts.state.expert_scores = info["expert"]
        write_continuous_figures(trainer, out, summary=summary)
    return summary


def print_continuous_summary(summary: dict[str, Any], out: Path) -> None:
    """The targets' figures, one line each."""
    f, v = summary["final"], summary["vs_expert"]
    fe = summary.get("final_evaluation", {})
    print(f"{summary['algorithm']} ({summary['runs']} runs, {summary['iterations']} iterations, "
          f"{summary['frames_per_run']} frames per run, {summary['wall_s']:.0f} s; final evaluation "
          f"{fe.get('episodes', '?')} episodes per run):")
    for k, label in (("success_rate", "success rate"), ("off_map_rate", "stopped at the edge"),
                     ("cell_stop_rate", "stopped at a cell"),
                     ("discounted_return", "discounted return"),
                     ("discounted_cost", "discounted cost"), ("cost_standard_error", "its std error"),
                     ("reward_distance", "reward distance"),
                     ("epic", "EPIC distance"), ("xi", "xi at the end")):
        if k in f:
            print(f"  {label:18s} {f[k]['mean']:.4g} ± {f[k]['std']:.2g}")
    print(f"  vs expert: success {v['success_vs_expert']['mean']:.3f}, return {v['return_vs_expert']['mean']:.3f}; "
          f"cost / b {v['cost_vs_budget']['mean']:.3f}; zero-reward distance {summary['reward_distance_zero_reward']:.3f}")
    print(f"  worst run: success {v['success_vs_expert']['worst']:.3f} (run {v['success_vs_expert']['worst_run']}), "
          f"return {v['return_vs_expert']['worst']:.3f} (run {v['return_vs_expert']['worst_run']}), cost / b "
          f"{v['cost_vs_budget']['worst']:.3f} (run {v['cost_vs_budget']['worst_run']})")
    sel = summary.get("selection") or {}
    if sel.get("iteration") is not None:
        print(f"  deployed iterate (sac.select: {sel['rule']}): {sel['iteration']}"
              + (f", feasible {sel['feasible']}" if sel.get("feasible") is not None else ""))
    ex = summary["expert"]
    if ex.get("cost_vs_budget"):
        print(f"  the expert's cost / b {[None if c is None else round(c, 3) for c in ex['cost_vs_budget']]} "
              f"(standard error {[round(s / b, 3) if b else None for s, b in zip(ex['cost_standard_error'], ex['budget'])]})")
    print(f"outputs in {out}")
