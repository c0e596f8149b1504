"""Sampling throughput of the tabular simulators (``python bench/bench_env.py [--threads 1] [--repeats 7]``).

Prints, for env batches of 1, 200 and 4096 on the 6x6 world (uniform policy, ``T`` steps per env):

* ``TabularEnv.rollout``             -- EnvBase.step + step_mdp per step;
* ``Collector(TabularEnv)``           -- TorchRL's collector on top of that;
* ``TabularCollector`` full / minimal -- the fused sampler (same layout / minimal keys);

as transitions per second (median of ``--repeats`` timed repeats after a warm-up), and the
per-batch time of ``TabularCollector`` (and of ``Collector``) at ``R=10, N=20, T=10`` on the 6x6
world and the lab maze. Keep ``--threads 1``: on a busy 2-core machine torch's intra-op threads
made ``TabularEnv`` up to 18x slower in one measurement (``TabularCollector`` does not use them).
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from pathlib import Path

import torch

from cirl_rl.model.cmdp import TabularCMDP
from cirl_rl.model.world import load_world
from cirl_rl.tabular.collectors import TabularCollector
from cirl_rl.tabular.env import TabularEnv
from cirl_rl.tabular.policy import TabularPolicy

ROOT = Path(__file__).resolve().parent.parent


def timed(fn, repeats: int, warmup: int = 2) -> tuple[float, float]:
    """(median, min) seconds of ``fn()`` over ``repeats`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--steps", type=int, default=20, help="T, steps per env per batch / rollout")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore", FutureWarning)
    from torchrl.collectors import Collector

    cmdp = TabularCMDP.from_world(load_world(ROOT / "envs" / "gridworld_6x6.json"))
    S, A, T = cmdp.n_states, cmdp.n_actions, args.steps
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, 6x6 world (S={S}), T={T} steps, "
          f"median of {args.repeats}")
    print(f"{'sampler':34s} {'batch':>6s} {'transitions/s':>14s} {'ms/batch':>9s} {'us/step':>8s}")

    def row(name, B, fn):
        med, _ = timed(fn, args.repeats)
        print(f"{name:34s} {B:6d} {B * T / med:14,.0f} {med * 1e3:9.2f} {med / T * 1e6:8.0f}")

    for B in (1, 200, 4096):
        pol = TabularPolicy.uniform(None, S, A)
        env = TabularEnv(cmdp, batch_size=[B], max_steps=100, seed=0)
        row("TabularEnv.rollout", B, lambda: env.rollout(T, pol, break_when_any_done=False))
        col = Collector(env, pol, frames_per_batch=B * T, total_frames=-1, auto_register_policy_transforms=False)
        it = iter(col)
        row("Collector(TabularEnv)", B, lambda: next(it))
        col.shutdown()
        for minimal in (False, True):
            tc = TabularCollector(cmdp, pol, [B], frames_per_batch=T, max_steps=100, seed=0, minimal=minimal)
            row(f"TabularCollector {'minimal' if minimal else 'full'}", B, tc.rollout)

    print("\nTabularCollector per batch, R=10 runs x N=20 trajectories x T=10 steps (2000 transitions),"
          " uniform [R, S, A] policy, max_steps=100:")
    for name in ("gridworld_6x6.json", "lab_maze.json"):
        m = TabularCMDP.from_world(load_world(ROOT / "envs" / name))
        pol = TabularPolicy.uniform(10, m.n_states, m.n_actions)
        for minimal in (False, True):
            tc = TabularCollector(m, pol, [10, 20], frames_per_batch=10, max_steps=100, seed=0, minimal=minimal)
            med, best = timed(tc.rollout, max(args.repeats, 200), warmup=20)
            print(f"  {name:20s} S={m.n_states:4d} {'minimal' if minimal else 'full   '}: "
                  f"median {med * 1e6:6.0f} us, min {best * 1e6:6.0f} us per batch")
        env = TabularEnv(m, batch_size=[10, 20], max_steps=100, seed=0)
        it = iter(Collector(env, pol, frames_per_batch=2000, total_frames=-1, auto_register_policy_transforms=False))
        med, best = timed(lambda: next(it), args.repeats)
        print(f"  {name:20s} S={m.n_states:4d} Collector(TabularEnv): median {med * 1e6:6.0f} us, "
              f"min {best * 1e6:6.0f} us per batch")


if __name__ == "__main__":
    main()
