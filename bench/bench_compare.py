"""This checkout's training speed against another checkout's (e.g. before a redesign), side by side.

    python bench/bench_compare.py --other /tmp/cirl_before                 # SGDA-CIRL default, R = 10
    python bench/bench_compare.py --other ../old --config gda_cirl --runs 10

Each repeat runs the same timing job once per checkout, alternating (A B A B ...), in fresh
subprocesses whose ``PYTHONPATH`` points at the checkout; the job builds the trainer from the
named config and times ``CIRLTrainer.step`` (no hooks), after a warm-up. Prints the medians per
run-iteration and their ratio, and the checkout's final occupancy L1 (the same seeds must give the
same numbers when the change is a pure refactor).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

JOB = r"""
import json, sys, time, torch
from cirl_rl.config import load_config
from cirl_rl.experiment import prepare
from cirl_rl.trainer import CIRLTrainer
name, runs, iters = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
torch.set_num_threads(1)
cfg = load_config(name, [f"runs={runs}", "hooks.tensorboard=false", "hooks.progress=false",
                         "hooks.checkpoint_every=0", "output.figures=false"])
cmdp, expert, demos, _ = prepare(cfg)
tr = CIRLTrainer(cfg, cmdp, expert, demos, "/tmp/bench_compare_out")
for _ in range(200):
    tr.step()
t0 = time.perf_counter()
for _ in range(iters):
    tr.step()
dt = (time.perf_counter() - t0) / iters / runs
from cirl_rl import exact, metrics
pi = tr.output_policy().double()
l1 = metrics.occupancy_l1(exact.occupancy(cmdp.P, cmdp.nu0, pi, cmdp.gamma), expert.mu)
print(json.dumps({"ms_per_run_iteration": dt * 1e3, "occupancy_l1": l1.tolist()}))
"""


def run(checkout: Path, config: str, runs: int, iters: int) -> dict:
    env = {"PYTHONPATH": str(checkout), "PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    import os

    env = {**os.environ, **env}
    out = subprocess.run([sys.executable, "-c", JOB, config, str(runs), str(iters)], cwd=checkout, env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--other", required=True, type=Path, help="the other checkout (its root folder)")
    ap.add_argument("--config", default="sgda_cirl")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--iters", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    this, other = [], []
    for k in range(a.repeats):
        for checkout, acc in ((ROOT, this), (a.other.resolve(), other)) if k % 2 == 0 else \
                ((a.other.resolve(), other), (ROOT, this)):
            acc.append(run(checkout, a.config, a.runs, a.iters))
    m_this = statistics.median(x["ms_per_run_iteration"] for x in this)
    m_other = statistics.median(x["ms_per_run_iteration"] for x in other)
    diff = max(abs(x - y) for x, y in zip(this[0]["occupancy_l1"], other[0]["occupancy_l1"]))
    print(f"{a.config}, R = {a.runs}, {a.iters} timed iterations x {a.repeats} alternating repeats")
    def alls(xs):
        return ", ".join(f"{x['ms_per_run_iteration']:.4f}" for x in xs)

    print(f"  this checkout   {m_this:.4f} ms per run-iteration (all: {alls(this)})")
    print(f"  {a.other}  {m_other:.4f} ms per run-iteration (all: {alls(other)})")
    print(f"  ratio this / other: {m_this / m_other:.3f}; occupancy L1 after warm-up + timing, largest difference "
          f"over the runs: {diff:.2e} (0: the same iterates)")
    return {"this_ms": m_this, "other_ms": m_other, "ratio": m_this / m_other, "l1_difference": diff}


if __name__ == "__main__":
    main()
