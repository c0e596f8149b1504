"""Sweep speed (#14): settings along R against seeds along R, per-run time from R = 10 to 1000, Ray Tune overhead.

    python bench/bench_sweep.py                      # all three parts
    python bench/bench_sweep.py --part along         # 100 settings x 1 seed vs 100 seeds of one setting
    python bench/bench_sweep.py --part scaling       # per-run time per iteration at R = 10, 100, 1000
    python bench/bench_sweep.py --part ray           # 4 trials x 10 seeds: Ray Tune vs one after the other
    python bench/bench_sweep.py --part profile       # where the time of one R = 1000 iteration goes

SGDA-CIRL on the 6x6 world with the default config (20 + 4 exploring trajectories x 10 steps per run and
iteration). The timed parts build every trainer first, then time them interleaved (repeat k of each config
back to back) and print medians, so that a change of load on this shared machine hits all alike. Evaluation,
logging and checkpoint hooks are off: the iteration itself. The expert data are reduced (100 demonstrations
per run, the empirical dual target instead of the simulated cloned one) so that R = 1000 builds in seconds
and a few GB; the iteration does not depend on them.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from cirl_rl.app.experiment import prepare
from cirl_rl.app.registry import make_trainer as build_trainer
from cirl_rl.core.config import load_config

QUIET = ["hooks.tensorboard=false", "hooks.progress=false", "hooks.converge=false", "hooks.checkpoint_every=0", "hooks.eval_every=10000000",
         "expert.n_trajectories=100", "expert.target=empirical"]


def make_trainer(runs: int, extra=()):
    cfg = load_config("sgda_cirl", [f"runs={runs}"] + QUIET + list(extra))
    cmdp, expert, demos, _ = prepare(cfg)
    return build_trainer(cfg, cmdp, expert, demos, tempfile.mkdtemp(prefix="cirl_bench_"))


def per_iteration(tr, iters: int) -> float:
    t = time.perf_counter()
    for _ in range(iters):
        tr.step()
        tr.iteration += 1
    return (time.perf_counter() - t) / iters


def interleaved(trainers: dict, iters: dict, repeats: int, spread: dict | None = None) -> dict[str, float]:
    """Median seconds per iteration of each trainer over ``repeats`` interleaved repeats; ``spread`` (if given)
    receives each trainer's (min, max) over the repeats."""
    for name, tr in trainers.items():          # warm-up
        per_iteration(tr, max(5, iters[name] // 10))
    times = {k: [] for k in trainers}
    for _ in range(repeats):
        for name, tr in trainers.items():
            times[name].append(per_iteration(tr, iters[name]))
    if spread is not None:
        spread.update({k: (min(v), max(v)) for k, v in times.items()})
    return {k: statistics.median(v) for k, v in times.items()}


def part_along(repeats: int, iters: int) -> None:
    eta_w = [round(0.05 * 1.4 ** i, 4) for i in range(10)]
    eta_pi = [round(0.1 + 0.09 * i, 3) for i in range(10)]
    grid_w = [w for w in eta_w for _ in eta_pi]               # 100 settings, one run each
    grid_pi = [p for _ in eta_w for p in eta_pi]
    trainers = {
        "100 seeds, one setting (scalars)": make_trainer(100),
        "100 settings x 1 seed (eta_w x eta_pi lists)": make_trainer(
            100, [f"optim.eta_w={json.dumps(grid_w)}", f"optim.eta_pi={json.dumps(grid_pi)}"]),
        "100 settings x 1 seed (all 8 per-run keys lists)": make_trainer(
            100, [f"optim.eta_w={json.dumps(grid_w)}", f"optim.eta_pi={json.dumps(grid_pi)}",
                  f"optim.eta_q={json.dumps([0.6 - 0.001 * i for i in range(100)])}",
                  f"optim.eta_xi={json.dumps([1.0 - 0.001 * i for i in range(100)])}",
                  f"optim.schedule_t0={json.dumps([1000 + i for i in range(100)])}",
                  f"beta={json.dumps([0.1 - 0.0001 * i for i in range(100)])}",
                  f"projection.radius={json.dumps([2.0 - 0.001 * i for i in range(100)])}",
                  f"collector.explore_eps={json.dumps([0.3 + 0.001 * i for i in range(100)])}"]),
    }
    med = interleaved(trainers, {k: iters for k in trainers}, repeats)
    base = med["100 seeds, one setting (scalars)"]
    print(f"\nalong R, R = 100, 6x6, median of {repeats} x {iters} iterations (interleaved)")
    for k, v in med.items():
        print(f"  {k:50s} {v * 1e3:7.3f} ms/iteration  {v / 100 * 1e3:.4f} ms/run-iteration  ratio {v / base:.3f}")


def part_scaling(repeats: int, iters: int, Rs=(10, 100, 1000)) -> dict[int, float]:
    """Per-run time per iteration at each R (interleaved repeats; at least 50 iterations per repeat, so that the
    larger R are not timed on a handful of iterations); returns the medians in ms per run-iteration."""
    trainers = {R: make_trainer(R) for R in Rs}
    its = {R: max(50, iters * 10 // R) for R in Rs}           # about the same work per repeat at small R
    spread: dict = {}
    med = interleaved(trainers, its, repeats, spread)
    print(f"\nper-run time per iteration, SGDA 6x6 default config, median of {repeats} repeats (interleaved)")
    prev = None
    for R, v in med.items():
        lo, hi = spread[R]
        step = "" if prev is None else f"  {(v / R) / prev - 1:+.1%} from the previous R"
        print(f"  R = {R:5d}: {v * 1e3:8.3f} ms/iteration  {v / R * 1e3:.4f} ms/run-iteration "
              f"(repeats {lo / R * 1e3:.4f}-{hi / R * 1e3:.4f}; {its[R]} iterations){step}")
        prev = v / R
    return {R: v / R * 1e3 for R, v in med.items()}


def part_profile(R: int = 1000, iters: int = 30) -> None:
    """Time of each piece of the iteration at R (cumulative over ``iters``), by cProfile."""
    import cProfile
    import pstats

    tr = make_trainer(R)
    per_iteration(tr, 5)
    pr = cProfile.Profile()
    pr.enable()
    per_iteration(tr, iters)
    pr.disable()
    print(f"\nprofile of {iters} iterations at R = {R} (tottime, top 25)")
    pstats.Stats(pr).sort_stats("tottime").print_stats(25)


def part_ray(seeds: int, max_iter: int, keep: bool) -> None:
    """4 trials (collector.explore_batch, a layout key: cannot ride along R) x ``seeds`` seeds: the sweep on Ray
    Tune (num_cpus = this machine's CPUs) against the same trials one after the other in one process; then each
    Ray trial's summary.json against its serial twin (the same config run alone)."""
    from cirl_rl.app.sweep import ray_available

    if not ray_available():
        print("part ray: skipped, Ray Tune is not installed (it is an optional extra: pip install -e \".[sweep]\")")
        return
    out = Path(tempfile.mkdtemp(prefix="cirl_sweep_bench_"))
    common = ["grid.collector.explore_batch=[0,2,4,8]", f"seeds={seeds}", f"max_iter={max_iter}",
              "hooks.eval_every=500", "hooks.tensorboard=false", "output.figures=false", "confirm=false",
              "expert.cloned_transitions=200000"]
    walls = {}
    for engine in ("serial", "ray"):
        t = time.perf_counter()
        subprocess.run([sys.executable, str(ROOT / "recipes" / "sweep.py"), *common, f"engine={engine}",
                        f"ray.num_cpus={os.cpu_count()}", f"out={out / engine}"], check=True, cwd=ROOT,
                       stdout=subprocess.DEVNULL)
        walls[engine] = time.perf_counter() - t
    same = []
    for t in sorted(p.name for p in (out / "serial" / "trials").iterdir()):
        a = json.loads((out / "serial" / "trials" / t / "summary.json").read_text())
        b = json.loads((out / "ray" / "trials" / t / "summary.json").read_text())
        keys = ("occupancy_l1_exact_expert", "reward_distance", "constraint_violation", "best_response_occupancy_l1")
        same.append(all(a[k]["per_run"] == b[k]["per_run"] for k in keys))
    print(f"\nRay Tune vs one process: 4 trials x {seeds} seeds x {max_iter} iterations, {os.cpu_count()} CPUs")
    print(f"  one after the other (engine=serial): {walls['serial']:7.1f} s wall (the sweep command, start to end)")
    ratio = walls["ray"] / walls["serial"]
    print(f"  Ray Tune, local (engine=ray):        {walls['ray']:7.1f} s wall  ratio {ratio:.2f}")
    print(f"  each Ray trial's summary.json == the same config run alone: {same}")
    if not keep:
        shutil.rmtree(out, ignore_errors=True)
    else:
        print(f"  outputs in {out}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("along", "scaling", "ray", "profile", "all"), default="all")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--iters", type=int, default=100, help="iterations per repeat at R = 100 (scaled by 100/R)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--max-iter", type=int, default=5000, help="iterations of each Ray/serial trial")
    ap.add_argument("--keep", action="store_true", help="keep the Ray part's sweep folders")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    if a.part in ("along", "all"):
        part_along(a.repeats, a.iters)
    if a.part in ("scaling", "all"):
        part_scaling(a.repeats, a.iters)
    if a.part == "profile":
        part_profile()
    if a.part in ("ray", "all"):
        part_ray(a.seeds, a.max_iter, a.keep)


if __name__ == "__main__":
    main()
