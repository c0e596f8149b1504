"""This checkout's training speed against another checkout's (e.g. before a redesign), side by side.

    python bench/bench_compare.py --other /tmp/cirl_before                 # SGDA-CIRL default, R = 10
    python bench/bench_compare.py --other ../old --config gda_cirl --runs 10
    python bench/bench_compare.py --other /tmp/cirl_before --runs 10,100,1000 --quick-expert --repeats 7
    python bench/bench_compare.py --other /tmp/cirl_before --config sac_cirl --runs 2 --iters 100 \
        --set "world=/tmp/tiny_room.json sac.hidden=64 sac.batch_size=128 env.num_envs=4 expert.n_trajectories=32"

Each repeat runs the same timing job once per checkout, alternating (A B A B ...), in fresh
subprocesses whose ``PYTHONPATH`` points at the checkout; the job builds the trainer from the
named config and times ``CIRLTrainer.step`` (no hooks), after a warm-up. Prints the medians per
run-iteration and their ratio, and the checkout's final occupancy L1 (the same seeds must give the
same numbers when the change is a pure refactor). ``--runs`` takes a list (one trainer per R in each
subprocess, timed one after the other; ``iters`` is scaled by ``10 / R`` with a floor of 20, about the same
work per R); ``--quick-expert`` reduces the expert data as ``bench/bench_sweep.py`` does (100
demonstrations per run, the empirical dual target) so that R = 1000 builds in seconds.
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
import json, sys, time
# only the checkout on PYTHONPATH: an editable install's finder would serve the modules a checkout lacks (an old
# flat layout has no cirl_rl.app) from the installed tree, and mix the two
sys.meta_path[:] = [f for f in sys.meta_path if not getattr(f, "__module__", "").startswith("__editable__")]
import torch
from cirl_rl.config import load_config          # the old paths: both layouts have them (shims since 0.2)
from cirl_rl.experiment import prepare
from cirl_rl import exact, metrics
try:
    from cirl_rl.app.registry import make_trainer    # the layered package
except ImportError:
    from cirl_rl.trainer import CIRLTrainer as make_trainer   # a checkout before it
name, runs, iters, quick = sys.argv[1], [int(r) for r in sys.argv[2].split(",")], int(sys.argv[3]), sys.argv[4] == "1"
more = [a for a in sys.argv[5].split(" ") if a]
torch.set_num_threads(1)
out = {}
for R in runs:
    extra = ["expert.n_trajectories=100", "expert.target=empirical"] if quick else []
    cfg = load_config(name, [f"runs={R}", "hooks.tensorboard=false", "hooks.progress=false",
                             "hooks.checkpoint_every=0", "output.figures=false"] + extra + more)
    if cfg.algorithm == "sac":   # the continuous set-up (its old path works in both layouts)
        from cirl_rl.continuous.experiment import prepare_continuous as prepare
    cmdp, expert, demos, _ = prepare(cfg)
    tr = make_trainer(cfg, cmdp, expert, demos, "/tmp/bench_compare_out")
    n = max(20, iters * 10 // R)
    for _ in range(max(20, n // 10)):
        tr.step()
    t0 = time.perf_counter()
    for _ in range(n):
        tr.step()
    dt = (time.perf_counter() - t0) / n / R
    if cfg.algorithm == "sac":   # a network policy: its dual iterates stand for the result
        l1 = tr.constraint.xi.detach().double().sum(-1)
    else:
        pi = tr.output_policy().double()
        l1 = metrics.occupancy_l1(exact.occupancy(cmdp.P, cmdp.nu0, pi, cmdp.gamma), expert.mu)
    out[R] = {"ms_per_run_iteration": dt * 1e3, "occupancy_l1": l1.tolist()}
    del tr
import cirl_rl
assert cirl_rl.__file__.startswith(sys.argv[6]), (cirl_rl.__file__, sys.argv[6])
assert all(m.__file__.startswith(sys.argv[6]) for k, m in sys.modules.items()
           if k.startswith("cirl_rl") and getattr(m, "__file__", None)), "modules from another tree"
print(json.dumps(out))
"""


def run(checkout: Path, config: str, runs: str, iters: int, quick: bool, more: str = "") -> dict:
    env = {"PYTHONPATH": str(checkout), "PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    import os

    env = {**os.environ, **env}
    out = subprocess.run([sys.executable, "-c", JOB, config, runs, str(iters), "1" if quick else "0", more,
                          str(checkout.resolve())], cwd=checkout,
                         env=env, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"bench_compare: the timing job failed in {checkout}:\n{out.stderr[-3000:]}")
    return {int(k): v for k, v in json.loads(out.stdout.strip().splitlines()[-1]).items()}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--other", required=True, type=Path, help="the other checkout (its root folder)")
    ap.add_argument("--config", default="sgda_cirl")
    ap.add_argument("--runs", default="10", help="R, or a comma-separated list of R (e.g. 10,100,1000)")
    ap.add_argument("--iters", type=int, default=2000, help="timed iterations at R = 10 (scaled by 10 / R, >= 20)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick-expert", action="store_true", help="100 demonstrations, empirical target (fast build)")
    ap.add_argument("--set", default="", help="more key=value overrides, space-separated (e.g. a world= and sizes)")
    a = ap.parse_args(argv)
    this, other = [], []
    for k in range(a.repeats):
        for checkout, acc in ((ROOT, this), (a.other.resolve(), other)) if k % 2 == 0 else \
                ((a.other.resolve(), other), (ROOT, this)):
            acc.append(run(checkout, a.config, a.runs, a.iters, a.quick_expert, a.set))
    result = {}
    print(f"{a.config}, {a.repeats} alternating repeats (medians; ms per run-iteration)")
    for R in this[0]:
        m_this = statistics.median(x[R]["ms_per_run_iteration"] for x in this)
        m_other = statistics.median(x[R]["ms_per_run_iteration"] for x in other)
        diff = max(abs(x - y) for x, y in zip(this[0][R]["occupancy_l1"], other[0][R]["occupancy_l1"]))

        def alls(xs):
            return ", ".join(f"{x[R]['ms_per_run_iteration']:.4f}" for x in xs)

        print(f"R = {R}, {max(20, a.iters * 10 // R)} timed iterations per repeat")
        print(f"  this checkout   {m_this:.4f} ms per run-iteration (all: {alls(this)})")
        print(f"  {a.other}  {m_other:.4f} ms per run-iteration (all: {alls(other)})")
        print(f"  ratio this / other: {m_this / m_other:.3f}; occupancy L1 after warm-up + timing, largest difference "
              f"over the runs: {diff:.2e} (0: the same iterates)")
        result[R] = {"this_ms": m_this, "other_ms": m_other, "ratio": m_this / m_other, "l1_difference": diff}
    return result


if __name__ == "__main__":
    main()
