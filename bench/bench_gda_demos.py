"""GDA-CIRL's reward distance with the L2 ball against the number of expert demonstrations.

    python bench/bench_gda_demos.py                          # 1 000, 10 000, 30 000 demos, 10 runs x 100k
    python bench/bench_gda_demos.py --demos 1000 3000 --iters 40000 --fig /tmp/gda_demos.png

GDA-CIRL (Algorithm 1) uses the exact model, so the only noise in its result is the expert-sample
error of the dual target. This prints, per number of demonstrations, the mean over runs of the
reward distance at 20k iterations, its minimum along training (and where), its value at the end,
and the occupancy L1 to the exact expert; then draws the reward-distance curves. It shows whether
the issue's target (reward distance <= 0.40 with the L2 ball) is reachable with 1 000
demonstrations: the limit is the target's sampling error, not the optimiser.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from matplotlib.figure import Figure

from cirl_rl.app.experiment import prepare
from cirl_rl.app.registry import make_trainer
from cirl_rl.core.config import load_config
from cirl_rl.model.plotting import save_figure

QUIET = ["hooks.tensorboard=false", "hooks.progress=false", "hooks.converge=false", "hooks.checkpoint_every=0"]


def curve(n_demos: int, iters: int, runs: int, extra: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cfg = load_config("gda_cirl", QUIET + [f"expert.n_trajectories={n_demos}", f"max_iter={iters}",
                                           f"runs={runs}", "hooks.eval_every=1000"] + extra)
    cmdp, expert, demos, _ = prepare(cfg)
    tr = make_trainer(cfg, cmdp, expert, demos, "/tmp/cirl_bench_gda_demos").run()
    h = tr.history
    return np.asarray(h["iteration"]), np.stack(h["reward_distance"]), np.stack(h["occupancy_l1"])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=int, nargs="+", default=[1000, 10000, 30000])
    ap.add_argument("--iters", type=int, default=100_000)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--extra", nargs="*", default=[], help="config overrides for gda_cirl")
    ap.add_argument("--fig", default=str(ROOT / "outputs" / "bench_gda_demos" / "gda_l2_demos.png"),
                    help="where the figure goes (docs/figures/gda_l2_demos.png is the tracked copy: pass it to update it)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    fig = Figure(figsize=(6.4, 3.8), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    print(f"GDA-CIRL, L2 ball (config gda_cirl {' '.join(args.extra)}), {args.runs} runs x {args.iters} iterations")
    print(f"{'demos':>7} {'rd@20k':>8} {'min rd':>8} {'at':>8} {'rd end':>8} {'L1 end':>8} {'wall s':>7}")
    for n in args.demos:
        t = time.perf_counter()
        it, rd, l1 = curve(n, args.iters, args.runs, args.extra)
        m = rd.mean(1)
        k20 = min(int(np.searchsorted(it, 20_000)), len(it) - 1)
        kmin = int(m.argmin())
        print(f"{n:7d} {m[k20]:8.3f} {m[kmin]:8.3f} {it[kmin]:8d} {m[-1]:8.3f} {l1[-1].mean():8.4f} "
              f"{time.perf_counter() - t:7.1f}", flush=True)
        ax.plot(it, m, label=f"{n} demonstrations")
        ax.fill_between(it, rd.min(1), rd.max(1), alpha=0.15)
    ax.axhline(0.40, color="k", ls="--", lw=0.8, label="target 0.40")
    ax.set_xlabel("iteration")
    ax.set_ylabel("reward distance (mean, min-max over runs)")
    ax.set_title("GDA-CIRL, L2 ball: the limit is the expert-sample error")
    ax.legend(fontsize=8)
    print("figure:", save_figure(fig, args.fig))


if __name__ == "__main__":
    main()
