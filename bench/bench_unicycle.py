"""Throughput of UnicycleEnv through ``EnvBase.step`` (prints figures; not a test).

For each world (the open 6x6 room, the lab maze with its 22 walls solid) and each batch size, the
random actions are drawn beforehand, then ``--repeats`` timed blocks of ``--steps`` calls of
``td = env.step(td)["next"]`` (with the action set in between) run; the median and the minimum
block give microseconds per call and env-steps per second. The machine may be shared, so the
minimum is the less noisy figure.

Usage::

    python bench/bench_unicycle.py                       # N = 4096 and N = 1 on the CPU
    python bench/bench_unicycle.py --device cuda         # also on a GPU
    python bench/bench_unicycle.py --n 1 64 4096 --steps 50 --repeats 7
    python bench/bench_unicycle.py --threads 1            # one torch thread (a loaded, shared machine)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cirl_rl.continuous.unicycle import UnicycleEnv, UnicycleParams  # noqa: E402
from cirl_rl.model.world import load_world  # noqa: E402

WORLDS = {"6x6": ("gridworld_6x6.json", ()), "lab": ("lab_maze.json", ("walls",))}


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def time_steps(world, params, n: int, steps: int, repeats: int, device: str) -> list[float]:
    """Seconds per ``env.step`` call, one figure per timed block (after one warm-up block)."""
    env = UnicycleEnv(world, params, batch_size=(n,), device=device, seed=0)
    g = torch.Generator(device=device).manual_seed(0)
    hi = torch.tensor([params.v_max, params.omega_max], device=device)
    acts = (2 * torch.rand(steps, n, 2, generator=g, device=device) - 1) * hi
    td = env.reset()
    out = []
    for r in range(repeats + 1):
        _sync(device)
        t0 = time.perf_counter()
        for k in range(steps):
            td.set("action", acts[k])
            td = env.step(td).get("next")
        _sync(device)
        if r:
            out.append((time.perf_counter() - t0) / steps)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[4096, 1], help="batch sizes")
    ap.add_argument("--steps", type=int, default=100, help="env.step calls per timed block")
    ap.add_argument("--repeats", type=int, default=9, help="timed blocks")
    ap.add_argument("--device", nargs="+", default=None,
                    help="devices (default: cpu, plus cuda when available)")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    ap.add_argument("--worlds", nargs="+", default=list(WORLDS), choices=list(WORLDS))
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    devices = args.device or (["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"])
    print(f"UnicycleEnv via EnvBase.step; torch {torch.__version__}, {torch.get_num_threads()} CPU threads")
    print(f"{'world':6s} {'device':6s} {'N':>6s} {'us/step med':>12s} {'us/step min':>12s} "
          f"{'Msteps/s med':>13s} {'Msteps/s max':>13s}")
    for dev in devices:
        for name in args.worlds:
            fname, solid = WORLDS[name]
            world = load_world(ROOT / "envs" / fname)
            params = UnicycleParams(solid=solid)
            for n in args.n:
                ts = time_steps(world, params, n, args.steps, args.repeats, dev)
                med, lo = statistics.median(ts), min(ts)
                print(f"{name:6s} {dev:6s} {n:6d} {med * 1e6:12.1f} {lo * 1e6:12.1f} "
                      f"{n / med / 1e6:13.4g} {n / lo / 1e6:13.4g}")   # significant digits: N = 1 is ~5e-4


if __name__ == "__main__":
    main()
