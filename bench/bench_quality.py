"""Quality figures of SGDA-CIRL and GDA-CIRL on the 6x6 world against the issue's targets.

    python bench/bench_quality.py                       # default SGDA (10 x 200k) and GDA (10 x 20k)
    python bench/bench_quality.py --only sgda --extra optim.eta_w=0.01
    python bench/bench_quality.py --table-b1            # also the thesis's Table B.1 configs

Runs the recipes with their default configs (plus --extra overrides), then prints the mean ± std
over runs of each metric of summary.json, the occupancy L1 at 20 000 iterations from the
evaluation history, and whether each target is met. Outputs go to outputs/bench_quality/<timestamp>/.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "recipes"))
from sgda_cirl import main as run_recipe

from cirl_rl.core.io import torch_load

TARGETS = {
    "sgda": [("occupancy_l1_exact_expert", "<=", 0.05), ("occupancy_l1_at_20k", "<=", 0.08),
             ("iterations_to_convergence_pm5", "<", 9217), ("reward_distance", "<=", 0.40),
             ("constraint_violation", "<=", 1e-3)],
    "gda": [("occupancy_l1_exact_expert", "<=", 0.05), ("reward_distance", "<=", 0.40)],
}


def l1_at(out: Path, it: int) -> np.ndarray:
    h = torch_load(out / "checkpoint.pt")["state"]["history"]
    steps = h["iteration"].numpy()
    k = int(np.searchsorted(steps, it))
    return h["occupancy_l1"][min(k, len(steps) - 1)].numpy()


def report(name: str, summary: dict, out: Path, targets) -> None:
    vals = {k: summary[k] for k in summary if isinstance(summary[k], dict) and "mean" in summary[k]}
    l1_20k = l1_at(out, 20_000)
    vals["occupancy_l1_at_20k"] = {"mean": float(l1_20k.mean()), "std": float(l1_20k.std())}
    print(f"\n{name}: {summary['runs']} runs x {summary['iterations']} iterations "
          f"({summary['time_per_iteration_s']['per_run'] * 1e3:.4f} ms per run-iteration incl. hooks)")
    for key, op, thr in targets:
        v = vals[key]
        ok = v["mean"] <= thr if op == "<=" else v["mean"] < thr
        print(f"  {key:32s} {v['mean']:10.4g} ± {v['std']:<9.3g} target {op} {thr:<8g} {'met' if ok else 'NOT met'}")
    for key in ("occupancy_l1_empirical_expert", "best_response_occupancy_l1", "reward_gap", "expert_sample_error_l1"):
        print(f"  {key:32s} {vals[key]['mean']:10.4g} ± {vals[key]['std']:.3g}")
    conv = np.asarray(vals["iterations_to_convergence_pm5"]["per_run"])
    emp = summary["iterations_to_convergence_pm5_empirical_expert"]
    print(f"  ±5 % convergence per run: median {np.median(conv):.0f}, min {conv.min():.0f}; "
          f"of the mean curve: {summary['iterations_to_convergence_pm5_mean_curve']}; "
          f"on the L1 to the empirical expert (thesis §4.1.4): {emp['mean']:.0f} ± {emp['std']:.0f}")
    print(f"  reward distance measured over: {summary['reward_distance']['measured_over']}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["sgda", "gda"], default=None)
    ap.add_argument("--extra", nargs="*", default=[])
    ap.add_argument("--table-b1", action="store_true")
    args = ap.parse_args()
    jobs = []
    if args.only in (None, "sgda"):
        jobs.append(("SGDA-CIRL (default config)", "sgda_cirl", [], "sgda"))
        if args.table_b1:
            jobs.append(("SGDA-CIRL (Table B.1)", "sgda_cirl", ["config=sgda_cirl_table_b1"], "sgda"))
    if args.only in (None, "gda"):
        jobs.append(("GDA-CIRL L2 (default config)", "gda_cirl", [], "gda"))
        if args.table_b1:
            jobs.append(("GDA-CIRL L2 (Table B.1)", "gda_cirl", ["config=gda_cirl_table_b1_l2"], "gda"))
    for title, cfg, ov, kind in jobs:
        stamp = time.strftime("%Y%m%d-%H%M%S")           # a fresh folder per run: a second run never collides
        out = ROOT / "outputs" / "bench_quality" / stamp / f"{cfg}{'_' + ov[0].split('=')[1] if ov else ''}"
        t = time.perf_counter()
        summary = run_recipe(ov + args.extra + [f"output.dir={out}", "hooks.progress=false"], default_config=cfg)
        print(f"[{title}: {time.perf_counter() - t:.0f} s wall]")
        report(title, summary, out, TARGETS[kind])
        (out / "bench_quality.json").write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
