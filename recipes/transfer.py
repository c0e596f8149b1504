"""Reward transfer (thesis §4.2.2, Fig. 4.5): learned rewards solved in new CMDPs, scored under the true reward.

    python recipes/transfer.py                                     # every shipped 6x6 target, default checkpoints
    python recipes/transfer.py checkpoints=[outputs/a/checkpoint.pt] worlds=[envs/transfer/gridworld_6x6_moved.json]
    python recipes/transfer.py "checkpoints={sgda: outputs/x/checkpoint.pt}" solvers=[entropy]

For every checkpoint (any algorithm, R runs each) and every target world: the target CMDP solved for
each run's reward (``entropy``: constrained soft-optimal at the expert's beta; ``lp``: the unregularised
LP), scored against the target's own constrained expert under the true reward (regret, occupancy L1,
violation), with the true reward (regret 0) and the zero reward (the ceiling) beside them. Without
checkpoints it takes each algorithm's latest run under outputs/, or trains one briefly, and says which.

Writes into the output folder: summary.json, transfer_table.md, config.yaml, regret_<solver>.png,
policies_<world>.png (Fig. 4.5 style), regret_vs_distance.png.
"""

import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from cirl_rl.app.experiment import output_dir_for, run_cli
from cirl_rl.core.config import ConfigError
from cirl_rl.core.io import atomic_write_json, atomic_write_text
from cirl_rl.model import transfer
from cirl_rl.model.checkpoint import load_checkpoint
from cirl_rl.model.world import load_world

ROOT = Path(__file__).resolve().parent.parent


def resolve_checkpoints(cfg, grid, source_world: str, out: Path) -> dict[str, tuple[Path, str]]:
    """name -> (checkpoint, how it was found): given, found under ``search``, or trained briefly now."""
    given = cfg.checkpoints
    if isinstance(given, str):
        given = [given]
    if isinstance(given, list):  # named by the algorithm whose config trained them, else by that config
        by_config = {spec["config"]: name for name, spec in cfg.algorithms.items()}
        named = {}
        for p in given:
            ck = load_checkpoint(p)
            name = by_config.get(ck.config.get("config_name"), str(ck.config.get("config_name") or Path(p).parent.name))
            while name in named:
                name += "'"
            named[name] = (Path(p), "given")
        return named
    if isinstance(given, dict):
        return {str(k): (Path(p), "given") for k, p in given.items()}
    if given is not None:
        raise ConfigError(f"config key 'checkpoints': expected null, a path, a list of paths or {{name: path}}, "
                          f"got {given!r}")
    found = {}
    for name, spec in cfg.algorithms.items():
        if not (ROOT / spec["recipe"]).exists():
            print(f"{name}: {spec['recipe']} does not exist (yet); skipped")
            continue
        p = transfer.find_checkpoint(ROOT / cfg.search if not Path(cfg.search).is_absolute() else cfg.search,
                                     spec["config"], grid)
        if p is not None:
            found[name] = (p, _describe(p, spec["config"], cfg.search))
        else:
            print(f"{name}: no checkpoint of config {spec['config']} under {cfg.search}/; training one briefly "
                  f"({int(cfg.train.runs)} runs x {int(cfg.train.max_iter)} iterations)", flush=True)
            found[name] = (transfer.train_reward(spec["recipe"], spec["config"], source_world, out / "train" / name,
                                                 int(cfg.train.max_iter), int(cfg.train.runs), ROOT),
                           f"trained now: config {spec['config']}, {int(cfg.train.max_iter)} iterations")
    return found


def _describe(path: Path, config_name: str, search: str) -> str:
    """What an implicit choice picked: its config, runs and iterations, and whether its sizes are the config's."""
    ck = load_checkpoint(path)
    what = f"found under {search}/: config {config_name}"
    over = transfer.overridden_sizes(ck.config.to_dict() if hasattr(ck.config, "to_dict") else dict(ck.config),
                                     config_name)
    if over:
        shown = ", ".join(f"{k}={a} (the config's {b})" for k, (a, b) in over.items())
        return (what + f"; NOTE: not the config's own sizes ({shown}), the only run of that config found: pass "
                       f"checkpoints= to choose, or train it with its recipe")
    return what + " with the config's own sizes"


def check_config(cfg) -> None:
    """Reject bad values before anything is loaded, naming the key."""
    where = "recipes/configs/transfer.yaml (or its override)"
    if not isinstance(cfg.worlds, list) or not cfg.worlds or not all(isinstance(w, str) for w in cfg.worlds):
        raise ConfigError(f"{where}: config key 'worlds': expected a non-empty list of world files, e.g. "
                          f"worlds=[envs/transfer/gridworld_6x6_moved.json], got {cfg.worlds!r}")
    if not isinstance(cfg.solvers, list) or not cfg.solvers or any(s not in transfer.SOLVERS for s in cfg.solvers):
        raise ConfigError(f"{where}: config key 'solvers': expected a non-empty list from {list(transfer.SOLVERS)}, "
                          f"got {cfg.solvers!r}")
    if cfg.beta is not None and not (isinstance(cfg.beta, (int, float)) and cfg.beta > 0):
        raise ConfigError(f"{where}: config key 'beta': expected null (the checkpoints' expert beta) or a number "
                          f"> 0, got {cfg.beta!r}")
    if not isinstance(cfg.algorithms, dict) or not all(isinstance(v, dict) and {"recipe", "config"} <= set(v)
                                                       for v in cfg.algorithms.values()):
        raise ConfigError(f"{where}: config key 'algorithms': expected {{name: {{recipe: <path>, config: <name>}}}}, "
                          f"got {cfg.algorithms!r}")


def check(argv: list[str]):
    """The config (typed, ranged) and the files it names, before any work (``--check`` stops here)."""
    cfg = transfer.load_recipe_config(ROOT / "recipes" / "configs" / "transfer.yaml", argv)
    check_config(cfg)
    for w in cfg.worlds:
        load_world(w)
    given = cfg.checkpoints
    for p in ([given] if isinstance(given, str) else list(given.values()) if isinstance(given, dict)
              else list(given) if isinstance(given, list) else []):
        load_checkpoint(p)
    return cfg


def main(argv: list[str]) -> dict:
    t0 = time.perf_counter()
    cfg = check(argv)
    torch.set_num_threads(int(cfg.threads))
    out = output_dir_for(cfg)
    out.mkdir(parents=True, exist_ok=True)
    worlds = [load_world(w) for w in cfg.worlds]                                      # validate every file first
    src_file = worlds[0].spec.get("source", "envs/gridworld_6x6.json")
    ckpts = {n: (load_checkpoint(p), how) for n, (p, how) in
             resolve_checkpoints(cfg, worlds[0], src_file, out).items()}
    for name, (ck, how) in ckpts.items():
        print(f"{name}: {ck.source} ({how}; {ck.runs} runs x {ck.iteration} iterations)")
    t_solve = time.perf_counter()

    results, J_expert, kinds, targets, policies = {s: {} for s in cfg.solvers}, {}, {}, {}, {}
    source = next(iter(ckpts.values()))[0].world
    for w in worlds:
        wname = Path(w.source).stem
        kinds[wname] = transfer.world_kind(source, w)
        for name, (ck, _) in ckpts.items():
            beta = float(cfg.beta if cfg.beta is not None
                         else (ck.config.get("expert") or {}).get("beta") or ck.config.get("beta"))
            key = (wname, beta)
            if key not in targets:
                targets[key] = transfer.load_target(w, beta, cfg.solvers)            # LP check + true expert
            res = transfer.evaluate({name: ck.reward}, ck.world, targets[key], cfg.solvers,
                                    baselines=name == next(iter(ckpts)))
            for solver, per in res.items():
                for row, v in per.items():
                    results[solver].setdefault(wname, {})[row] = {
                        k: transfer.stats(v["scores"][k]) for k in ("regret", "J", "occupancy_l1", "violation")}
                    policies[(solver, wname, row)] = (v["policies"], ck.reward if row == name else
                                                      (targets[key].cmdp.r if row == "true_reward" else None))
            J_expert[wname] = dict(targets[key].J_expert)
    wnames = [Path(w.source).stem for w in worlds]
    algs = list(ckpts)
    new_c = [w for w in wnames if kinds[w] == "new_constraints"]

    # aggregates, reward distance, and the targets
    dist = {n: transfer.reward_distance(ck.reward, ck.world.reward()) for n, (ck, _) in ckpts.items()}
    epic = {n: transfer.epic(ck.reward, ck.world) for n, (ck, _) in ckpts.items()}
    agg, points, thesis_points = {}, {}, {}
    for solver in cfg.solvers:
        agg[solver] = {}
        for row in algs + ["true_reward", "zero_reward"]:
            a = {}
            for kind in ("new_constraints", "new_dynamics"):
                ws = [w for w in wnames if kinds[w] == kind]
                if ws:
                    per_run = np.mean([results[solver][w][row]["regret"]["per_run"] for w in ws], axis=0)
                    a[f"mean_regret_{kind}"] = transfer.stats(per_run)
            agg[solver][row] = a
    for n in algs:
        if new_c:
            reg = np.asarray(agg["entropy" if "entropy" in cfg.solvers else cfg.solvers[0]][n]
                             ["mean_regret_new_constraints"]["per_run"])
            points[n], thesis_points[n] = (epic[n].numpy(), reg), (dist[n].numpy(), reg)
    checks = {}
    for solver in cfg.solvers:  # the targets, per solver (Fig. 4.5 used the LP)
        mr = {n: agg[solver][n].get("mean_regret_new_constraints", {}).get("mean") for n in agg[solver]}
        if "sgda_cirl" not in mr or not new_c:
            continue
        c = checks[solver] = {}
        if "gda_cirl" in mr:
            c["sgda_le_2x_gda"] = bool(mr["sgda_cirl"] <= 2 * mr["gda_cirl"])
        c["sgda_le_0.05x_zero_ceiling"] = bool(mr["sgda_cirl"] <= 0.05 * mr["zero_reward"])
        if "q_cirl" in mr:
            below = {w: bool(results[solver][w]["sgda_cirl"]["regret"]["mean"]
                             < results[solver][w]["q_cirl"]["regret"]["mean"]) for w in new_c}
            c["sgda_below_q_cirl_every_new_constraint_world"] = all(below.values())
            c["sgda_below_q_cirl_per_world"] = below
        else:
            c["sgda_below_q_cirl_every_new_constraint_world"] = "not measured: no Q-CIRL checkpoint"
    checks["max_violation_exact_solves"] = max(results[s][w][r]["violation"]["per_run"][k]
                                               for s in cfg.solvers for w in wnames for r in results[s][w]
                                               for k in range(len(results[s][w][r]["violation"]["per_run"])))
    checks["violation_le_1e-3"] = bool(checks["max_violation_exact_solves"] <= 1e-3)
    t_end = time.perf_counter()

    summary = {
        "checkpoints": {n: {"path": ck.source, "found": how, "config_name": ck.config.get("config_name"),
                            "runs": ck.runs, "iterations": ck.iteration} for n, (ck, how) in ckpts.items()},
        "solvers": list(cfg.solvers),
        "worlds": {w: {"file": str(f), "kind": kinds[w], "J_expert": J_expert[w]} for w, f in zip(wnames, cfg.worlds)},
        "definitions": {"J_true": "E[sum_t gamma^t r_true(s_t, a_t)] from nu0, no entropy term (r_true^T mu / (1 - gamma))",
                        "regret": "J_true(pi_E') - J_true(pi'), pi_E' the target's constrained expert (entropy: soft at "
                                  "the expert's beta; lp: the LP optimum of the true reward)",
                        "violation": "max_k (E[sum_t gamma^t psi_k] - b_k)_+, expected-cost units",
                        "epic": "EPIC (Gleave et al., 2021) to r_E on the source world's model: invariant to potential "
                                "shaping and scale, in [0, 1] (a random reward ~0.7)",
                        "reward_distance": "min_k ||r - (r_E + k)||_2 / sqrt(A) over [S, A] on the source world "
                                           "(the thesis's; secondary: not invariant to shaping)"},
        "results": results,
        "aggregate": agg,
        "epic": {n: transfer.stats(d) for n, d in epic.items()},
        "reward_distance": {n: transfer.stats(d) for n, d in dist.items()},
        "regret_vs_epic_spearman": {n: transfer.spearman(*points[n]) for n in points},
        "regret_vs_epic_spearman_all": _spearman_all(points),
        "regret_vs_distance_spearman": {n: transfer.spearman(*thesis_points[n]) for n in thesis_points},
        "regret_vs_distance_spearman_all": _spearman_all(thesis_points),
        "targets": checks,
        "wall_time_s": {"total": t_end - t0, "solve_and_score": t_end - t_solve},
    }
    atomic_write_json(out / "summary.json", summary)
    atomic_write_text(out / "config.yaml", yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    rows = algs + ["true_reward", "zero_reward"]
    md = [f"# Transfer: {', '.join(algs)} -> {len(wnames)} target worlds\n",
          "\n## the learned rewards on the source world (mean ± std over runs)\n",
          "| reward | EPIC | thesis distance |\n|---|---|---|\n" + "\n".join(
              f"| {n} | {float(epic[n].mean()):.3g} ± {float(epic[n].std(unbiased=False)):.2g} | "
              f"{float(dist[n].mean()):.3g} ± {float(dist[n].std(unbiased=False)):.2g} |" for n in algs) + "\n"]
    for solver in cfg.solvers:
        for metric in ("regret", "occupancy_l1", "violation"):
            md += [f"\n## {metric}, {solver} solver (mean ± std over runs)\n",
                   transfer.markdown_table(results[solver], wnames, rows, metric,
                                           "{:.2e} ± {:.1e}" if metric == "violation" else "{:.3g} ± {:.2g}")]
    atomic_write_text(out / "transfer_table.md", "\n".join(md) + "\n")
    if cfg.output.get("figures", True):
        write_figures(cfg, out, results, policies, wnames, algs, worlds, points)
    print("\n".join(md[:5]))
    print(f"\ntargets: {checks}\nwall time {t_end - t0:.1f} s (solve and score {t_end - t_solve:.1f} s); "
          f"outputs in {out}")
    return summary


def _spearman_all(points):
    if not points:
        return None
    return transfer.spearman(np.concatenate([p[0] for p in points.values()]),
                             np.concatenate([p[1] for p in points.values()]))


def write_figures(cfg, out, results, policies, wnames, algs, worlds, points):
    from cirl_rl.model.plotting import plot_comparison

    for solver in cfg.solvers:
        transfer.plot_regret_bars(results[solver], wnames, algs, out / f"regret_{solver}.png",
                                  title=f"regret in the target worlds ({solver} solver), mean ± std over runs")
    fig_solver = "lp" if "lp" in cfg.solvers else cfg.solvers[0]  # Fig. 4.5: the LP's deterministic policies
    for w, wname in zip(worlds, wnames):
        pi_E, r_E = policies[(fig_solver, wname, "true_reward")]
        panels = [{"reward": r_E, "policy": pi_E[0], "title": "target expert (true reward)"}]
        for alg in algs:
            pi, r = policies[(fig_solver, wname, alg)]
            reg = np.asarray(results[fig_solver][wname][alg]["regret"]["per_run"])
            k = int(np.argsort(reg)[len(reg) // 2])  # the median run
            panels.append({"reward": r[k], "policy": pi[k], "title": f"{alg} reward, run {k} (regret {reg[k]:.3f})"})
        plot_comparison(w, panels, share_scale=False, path=out / f"policies_{wname}.png",
                        suptitle=f"{wname}: policies for the learned rewards ({fig_solver} solver)")
    if points:
        transfer.plot_regret_vs_distance(points, out / "regret_vs_distance.png",
                                         title="each run: EPIC distance vs transfer regret",
                                         xlabel="EPIC distance to r_E (source world; shaping-invariant)")


if __name__ == "__main__":
    try:
        run_cli(main, sys.argv[1:], check=check)
    except transfer.TransferError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
