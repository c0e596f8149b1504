"""Every learning check of the test suite, for seeds 0-9 and 1 and 2 torch threads: pass rate and smallest margin.

The checks are ``tests/learning_checks.py``'s, the same functions (and thresholds) that the default tier runs at
seed 0. Each (check, seed, threads) runs in a fresh process, so that nothing cached or seeded carries over.

    python bench/bench_seeds.py                          # every check, seeds 0-9, threads 1 and 2
    python bench/bench_seeds.py --checks sac_tiny --seeds 0 1 2 --threads 1
    python bench/bench_seeds.py --jobs 2                 # two processes at a time (each at its own thread count)
    python bench/bench_seeds.py --slow                   # and the slow tier's checks (6x6 world, PPO transfer)

Prints one line per run as it ends, then per check and row: the pass rate and the smallest margin (relative to
the threshold) over every seed and thread count. Exit status 1 if any row failed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

_CHILD = """
import json, sys, torch
sys.path[:0] = [{root!r}, {tests!r}]
torch.set_num_threads({threads})
from learning_checks import CHECKS, SLOW_CHECKS
rows = {{**CHECKS, **SLOW_CHECKS}}[{check!r}]({seed})
print("ROWS " + json.dumps([[r.name, r.value, r.threshold, r.upper] for r in rows]))
"""


def run_one(check: str, seed: int, threads: int) -> tuple[list | None, float, str]:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    code = _CHILD.format(root=str(ROOT), tests=str(ROOT / "tests"), threads=threads, check=check, seed=seed)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)
    dt = time.perf_counter() - t0
    for line in p.stdout.splitlines():
        if line.startswith("ROWS "):
            return json.loads(line[5:]), dt, ""
    return None, dt, (p.stderr.strip().splitlines() or ["no output"])[-1]


def main(argv=None) -> int:
    from learning_checks import CHECKS, SLOW_CHECKS, Margin

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checks", nargs="*", default=None, choices=list(CHECKS) + list(SLOW_CHECKS),
                    help="default: the default tier's checks (with --slow: the slow tier's too)")
    ap.add_argument("--slow", action="store_true", help="add the slow tier's checks (6x6 world, 20k iterations)")
    ap.add_argument("--seeds", nargs="*", type=int, default=list(range(10)))
    ap.add_argument("--threads", nargs="*", type=int, default=[1, 2])
    ap.add_argument("--jobs", type=int, default=1, help="processes at a time")
    a = ap.parse_args(argv)
    if a.checks is None:
        a.checks = list(CHECKS) + (list(SLOW_CHECKS) if a.slow else [])
    jobs = [(c, s, t) for c in a.checks for t in a.threads for s in a.seeds]
    results: dict[tuple, list] = {}
    failed_runs = 0

    def one(job):
        rows, dt, err = run_one(*job)
        c, s, t = job
        if rows is None:
            print(f"{c:24s} seed {s} threads {t}: ERROR {err} ({dt:.0f} s)", flush=True)
            return job, None
        ms = [Margin(*r) for r in rows]
        worst = min(ms, key=lambda m: m.margin)
        print(f"{c:24s} seed {s} threads {t}: {'pass' if all(m.ok for m in ms) else 'FAIL'} "
              f"({dt:.0f} s; smallest margin {worst})", flush=True)
        return job, ms

    with ThreadPoolExecutor(max(1, a.jobs)) as ex:
        for job, ms in ex.map(one, jobs):
            if ms is None:
                failed_runs += 1
            else:
                results[job] = ms

    print("\ncheck / row                                          pass rate   smallest margin (seed, threads)")
    any_fail = failed_runs > 0
    for c in a.checks:
        runs = {(s, t): results[(c, s, t)] for (cc, s, t) in results if cc == c}
        if not runs:
            continue
        names = [m.name for m in next(iter(runs.values()))]
        print(f"{c}: {sum(all(m.ok for m in ms) for ms in runs.values())}/{len(runs)} runs pass")
        for i, name in enumerate(names):
            cells = [(ms[i], key) for key, ms in runs.items()]
            ok = sum(m.ok for m, _ in cells)
            m, key = min(cells, key=lambda x: x[0].margin)
            any_fail |= ok < len(cells)
            print(f"  {name[:50]:50s} {ok:3d}/{len(cells):<3d}    {m.margin_text:>8s}  ({m.value:.4g} vs {m.threshold:.4g};"
                  f" seed {key[0]}, {key[1]} thread{'s' if key[1] > 1 else ''})")
    return 1 if any_fail else 0


if __name__ == "__main__":
    sys.exit(main())
