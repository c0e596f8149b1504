"""What every recipe does around the trainer: the expert, its demonstrations, the output folder,
``summary.json`` and the figures. Kept here so that recipes read top to bottom in one screen."""

from __future__ import annotations

import datetime as _dt
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from . import constrained, exact
from .cmdp import TabularCMDP
from .config import Config, ConfigError
from .demos import load_demonstrations
from .envs.tabular import TabularEnv
from .estimation import first_episode_mask
from .features import is_state_only
from .hooks import pm5_convergence
from .io import atomic_write_json, atomic_write_text, torch_load
from .policy import TabularPolicy
from .trainer import CIRLTrainer, ExpertInfo
from .world import load_world


def user_errors() -> tuple[type[BaseException], ...]:
    """Errors caused by bad input (a file, a field, a config key): recipes print their message, no traceback."""
    from .cmdp import CMDPError
    from .demos import DemoWorldMismatchError
    from .projections import ProjectionError
    from .world import WorldError

    return (ConfigError, WorldError, CMDPError, DemoWorldMismatchError, ProjectionError,
            constrained.ConstraintInfeasibleError, FileNotFoundError)


def run_cli(main, argv) -> None:
    """Run a recipe's ``main(argv)``; bad input exits with status 2 and one readable message."""
    try:
        main(argv)
    except user_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


__all__ = [
    "first_episode_mask",
    "make_expert",
    "output_dir_for",
    "prepare",
    "resume_from",
    "run_cli",
    "sample_demonstrations",
    "summarise",
    "user_errors",
    "write_outputs",
]


def make_expert(cmdp: TabularCMDP, beta: float, method: str = "dual_ascent") -> ExpertInfo:
    """The constrained soft-optimal expert of eq. (2.1) for the CMDP's reward (§4.1.2).

    ``dual_ascent``: the thesis's dual ascent on ``xi`` over exact soft solves (Newton steps);
    ``convex``: the exact convex program (Clarabel). Both agree to 1e-5 in occupancy (tested).
    """
    if method == "dual_ascent":
        sol = constrained.dual_ascent_expert(cmdp, beta)
        return ExpertInfo(r=cmdp.r.clone(), pi=sol.pi, mu=sol.mu, xi=sol.xi)
    if method == "convex":
        sol = constrained.solve_entropy_cmdp(cmdp, beta)
        mu = exact.occupancy(cmdp.P, cmdp.nu0, sol.pi, cmdp.gamma)
        return ExpertInfo(r=cmdp.r.clone(), pi=sol.pi, mu=mu, xi=getattr(sol, "xi", None))
    raise ConfigError(f"config key 'expert.method': unknown {method!r}; choose 'dual_ascent' or 'convex'")


def sample_demonstrations(cmdp: TabularCMDP, pi: torch.Tensor, n: int, horizon: int, seed: int,
                          runs: int | None = None) -> TensorDict:
    """``n`` expert trajectories of at most ``horizon`` steps through :class:`TabularEnv` (per run if ``runs``).

    Each row holds one episode from ``s0 ~ nu0``; steps after it ends are padding with ``mask`` False.

    Returns:
        TensorDict ``[n, horizon]`` (or ``[runs, n, horizon]``) in the TorchRL layout plus ``mask``.
    """
    batch = [n] if runs is None else [runs, n]
    env = TabularEnv(cmdp, batch_size=batch, max_steps=horizon, seed=seed,
                     positions=cmdp.world is not None)
    g = torch.Generator().manual_seed(seed + 7919)
    lp = torch.log(torch.as_tensor(pi, dtype=torch.float64).clamp_min(0))
    if runs is not None and lp.ndim == 2:
        lp = lp.expand(runs, *lp.shape)
    policy = TabularPolicy(lp, generator=g)
    with torch.no_grad():
        td = env.rollout(horizon, policy, break_when_any_done=False)
    td.set("mask", first_episode_mask(td))
    return td


def output_dir_for(cfg: Config) -> Path:
    if cfg.output.get("dir"):
        return Path(cfg.output.dir)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("outputs") / str(cfg.get("config_name", "run")) / stamp


def prepare(cfg: Config) -> tuple[TabularCMDP, ExpertInfo, TensorDict, dict[str, Any]]:
    """World -> CMDP -> LP sanity check (§3.4.1) -> expert -> demonstrations, as the config says."""
    world = load_world(cfg.world)
    cmdp = TabularCMDP.from_world(world)
    lp = constrained.solve_lp(cmdp)  # raises ConstraintInfeasibleError naming the constraints
    expert = make_expert(cmdp, float(cfg.expert.beta), cfg.expert.method)
    info: dict[str, Any] = {"lp_value": float(lp.value)}
    costs = exact.expected_costs(expert.mu, cmdp.Psi, cmdp.gamma)
    print(f"{world.source}: {world.shape[0]}x{world.shape[1]} cells, {cmdp.n_actions} actions, "
          f"constraints {list(cmdp.constraint_ids)} with b={[round(x, 5) for x in cmdp.b.tolist()]}; "
          f"LP sanity check feasible (value {lp.value:.4f}); expert beta={cfg.expert.beta}: "
          f"xi={[round(x, 4) for x in (expert.xi.tolist() if expert.xi is not None else [])]}, "
          f"expected costs {[round(x, 5) for x in costs.tolist()]}", flush=True)
    if cfg.expert.get("demos"):
        d = load_demonstrations(cfg.expert.demos, world)
        demos = d.td
        info["demos"] = str(cfg.expert.demos)
    else:
        demos = sample_demonstrations(cmdp, expert.pi, int(cfg.expert.n_trajectories), int(cfg.expert.horizon),
                                      seed=int(cfg.expert.seed), runs=int(cfg.runs))
        info["demos"] = f"sampled: {int(cfg.runs)} x {int(cfg.expert.n_trajectories)} x {int(cfg.expert.horizon)}"
    return cmdp, expert, demos, info


#: config keys a resumed run may change: how long it runs, what it writes and shows
_RESUME_FREE = ("max_iter", "resume", "output", "hooks", "threads", "world")  # world: by fingerprint


def _flat(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        out.update(_flat(v, key + ".") if isinstance(v, dict) else {key: v})
    return out


def resume_from(trainer: CIRLTrainer, path: str | Path) -> CIRLTrainer:
    """Continue ``trainer`` from the checkpoint at ``path`` (the ``resume`` config key).

    The checkpoint must come from the same world and the same config, apart from ``max_iter``, the
    hooks, the output and ``threads``; the run then continues bit-identically to one that was never
    interrupted (tests/test_trainer.py). A mismatch is a :class:`ConfigError` naming the keys.
    """
    try:
        ck = torch_load(path, "checkpoint")
    except ValueError as e:
        raise ConfigError(f"config key 'resume': {e}") from None
    if not isinstance(ck, dict) or "state" not in ck or "config" not in ck:
        raise ConfigError(f"config key 'resume': {path} is not a cirl-rl training checkpoint (no state/config); "
                          f"pass the checkpoint.pt a recipe wrote")
    if ck.get("fingerprint") != trainer.cmdp.fingerprint():
        raise ConfigError(f"config key 'resume': {path} was trained on another world "
                          f"({(ck.get('world') or {}).get('name', 'unknown')}); resume with its world= setting")
    old, new = _flat(ck["config"]), _flat(trainer.cfg.to_dict())
    diff = sorted(k for k in set(old) | set(new) if not k.startswith(_RESUME_FREE) and old.get(k) != new.get(k))
    if diff:
        shown = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in diff[:6])
        raise ConfigError(f"config key 'resume': {path} was trained with another config ({shown}); "
                          f"resume with the same settings (only max_iter, hooks.*, output.* and threads may change)")
    done = int(ck["state"]["iteration"])
    if done > trainer.max_iter:
        raise ConfigError(f"config key 'resume': {path} is at iteration {done}, past max_iter={trainer.max_iter}; "
                          f"raise max_iter to continue")
    trainer.load_state_dict(ck["state"])
    return trainer


def _stats(x: np.ndarray) -> dict[str, Any]:
    x = np.asarray(x, dtype=np.float64)
    return {"per_run": x.tolist(), "mean": float(x.mean()), "std": float(x.std())}  # std over runs, ddof 0


def summarise(trainer: CIRLTrainer) -> dict[str, Any]:
    """``summary.json``: final metrics per run and as mean ± std (Table 4.2 / the issue's list)."""
    h = trainer.history
    steps = np.asarray(h["iteration"])
    final = {k: np.asarray(h[k][-1]) for k in h if k != "iteration"}
    l1 = np.stack(h["occupancy_l1"])
    conv = pm5_convergence(l1, steps) if len(steps) > 1 else np.zeros(trainer.R, dtype=np.int64)
    st = is_state_only(trainer.feature_class)
    tpi = trainer.time_per_iteration
    return {
        "algorithm": trainer.name,
        "config_name": trainer.cfg.get("config_name"),
        "world": str(trainer.cfg.world),
        "runs": trainer.R,
        "iterations": int(trainer.iteration),
        "reported_iterate": trainer.averaging_rule(),
        "stop_reason": trainer.stop_reason,
        "reward_gap": _stats(final["reward_gap"]),
        "occupancy_l1_exact_expert": _stats(final["occupancy_l1"]),
        "occupancy_l1_empirical_expert": _stats(final["occupancy_l1_empirical"]),
        "reward_distance": {**_stats(final["reward_distance"]),
                            "measured_over": "state vector r[S] (state-only features)" if st
                            else "state-action vector r[S*A]",
                            "definition": "min_k ||r - (r_E + k)||_2 (Table 4.2): the norm of the centred difference"},
        "constraint_violation": _stats(final["constraint_violation"]),
        "best_response_occupancy_l1": {**_stats(_best_response_l1(trainer)),
                                       "meaning": "occupancy L1 to the exact expert of the soft-optimal policy for the "
                                                  "learned r = Phi w - Psi xi (0: the expert is optimal for it)"},
        "iterations_to_convergence_pm5": {**_stats(conv), "rule": "per run: first evaluation after which occupancy L1 "
                                          "stays within +-5% of its final value (thesis §4.2.1)"},
        "iterations_to_convergence_pm5_mean_curve": int(pm5_convergence(l1.mean(1, keepdims=True), steps)[0])
        if len(steps) > 1 else 0,
        # the thesis scored against the Monte Carlo expert of eq. (2.9) (§4.1.4): the same rule on that L1
        "iterations_to_convergence_pm5_empirical_expert": {
            **_stats(pm5_convergence(np.stack(h["occupancy_l1_empirical"]), steps) if len(steps) > 1
                     else np.zeros(trainer.R)),
            "rule": "as iterations_to_convergence_pm5, on the occupancy L1 to the empirical expert (eq. 2.9), "
                    "the metric of the thesis's §4.1.4"},
        "time_per_iteration_s": {"all_runs": tpi, "per_run": tpi / trainer.R},
        "expert_sample_error_l1": _stats(
            (trainer.expert_mu_full - trainer.expert.mu).abs().sum((-1, -2)).numpy()),
    }


def _best_response_l1(trainer: CIRLTrainer) -> np.ndarray:
    """:func:`~cirl_rl.metrics.best_response_l1` of the reported reward and the last ``xi``, per run."""
    from .metrics import best_response_l1

    cm = trainer.cmdp
    with torch.no_grad():
        r = trainer.output_reward().double() - trainer.constraint().detach().double()
    return best_response_l1(cm.P, cm.nu0, r, trainer.expert.mu, cm.gamma, trainer.beta).numpy()


def write_outputs(trainer: CIRLTrainer, out: Path, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Resolved config, ``summary.json`` and figures into ``out`` (the checkpoint and events come from hooks)."""
    out.mkdir(parents=True, exist_ok=True)
    import yaml

    atomic_write_text(out / "config.yaml", yaml.safe_dump(trainer.cfg.to_dict(), sort_keys=False))
    summary = summarise(trainer)
    if extra:
        summary["info"] = extra
    atomic_write_json(out / "summary.json", summary)
    if trainer.cfg.output.get("figures", True):
        write_figures(trainer, out)
    return summary


def write_figures(trainer: CIRLTrainer, out: Path) -> None:
    """Learned reward and policy (as Figs. 4.3 / 4.6), expert beside it, and training curves."""
    from .plotting import plot_comparison, plot_curves

    world = trainer.cmdp.world
    h = trainer.history
    l1, dist = h["occupancy_l1"][-1], h["reward_distance"][-1]
    R_all, pi_all = trainer.output_reward().to(torch.float64), trainer.output_policy().to(torch.float64)
    panels = [{"reward": trainer.expert.r, "policy": trainer.expert.pi, "title": "expert (true reward)"}]
    for k, why in ((int(np.argmin(l1)), "best occupancy L1"), (int(np.argmin(dist)), "best reward distance")):
        if len(panels) == 2 and k == int(np.argmin(l1)):
            continue  # one run is best at both
        panels.append({"reward": R_all[k], "policy": pi_all[k],
                       "title": f"{trainer.name} run {k} ({why}: L1 {l1[k]:.3f}, r-dist {dist[k]:.2f})"})
    plot_comparison(world, panels, share_scale=False, path=out / "reward_policy.png")
    steps = np.asarray(h["iteration"])
    curves = {k: np.stack(h[k]).T for k in ("occupancy_l1", "occupancy_l1_empirical", "reward_distance",
                                             "reward_gap", "constraint_violation", "w_norm", "xi")}
    plot_curves(curves, steps=steps, path=out / "training_curves.png",
                log={"occupancy_l1": True, "occupancy_l1_empirical": True, "constraint_violation": False},
                title=f"{trainer.name}: mean ± std over {trainer.R} runs")


def print_summary(summary: dict[str, Any], out: Path, file=sys.stdout) -> None:
    def f(k):
        s = summary[k]
        return f"{s['mean']:.4g} ± {s['std']:.2g}"

    print(f"\n{summary['algorithm']} on {summary['world']}: {summary['runs']} runs x {summary['iterations']} iterations "
          f"({summary['stop_reason']})", file=file)
    for k in ("occupancy_l1_exact_expert", "occupancy_l1_empirical_expert", "reward_distance", "reward_gap",
              "constraint_violation", "best_response_occupancy_l1", "iterations_to_convergence_pm5",
              "expert_sample_error_l1"):
        print(f"  {k:32s} {f(k)}", file=file)
    t = summary["time_per_iteration_s"]
    print(f"  {'time per run-iteration':32s} {t['per_run'] * 1e3:.4f} ms", file=file)
    print(f"outputs in {out}", file=file)
