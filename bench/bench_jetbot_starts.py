"""A SAC-CIRL checkpoint on the simulated Jetbot from 12 start cells spread over the map (issue #22's robot target).

    python bench/bench_jetbot_starts.py outputs/sac_cirl/<stamp>/checkpoint.pt            # every run
    python bench/bench_jetbot_starts.py CKPT --runs 0 2 --cells 12 --seed 0 --out bench_out/jetbot

Each run of the checkpoint drives the simulated Jetbot (``robot/cirl_rl_robot/continuous_sim.py``: the lab's
wheel model and wheel noise, 10 Hz ticks, the lossy pose link) in wheel mode under the safety supervisor, from
each start cell. The start cells are spread over the map by farthest-point sampling over the free cells (no
exit, no constrained cell), from the free cell nearest the map's centre; each start's heading is drawn from
``--seed``. The printed table counts, per run, the rollouts that reached an exit, that the supervisor stopped
before the map's edge (``off_map``) or before a constrained cell, and those whose true path entered a
constrained cell. ``--out`` also gets ``summary.json`` and one ``path.png`` per rollout of run 0.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "robot"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))


def spread_cells(world, n: int) -> list[tuple[int, int]]:
    """``n`` free cells (neither exit nor constrained) spread over the map: farthest-point sampling in metres,
    from the free cell nearest the map's centre (deterministic; ties by cell order)."""
    import numpy as np

    nx, ny = world.shape
    ex, con = world.exit_mask(), world.constraint_masks()
    free = [(i, j) for i in range(nx) for j in range(ny)
            if not ex[world.state_index(i, j)] and not any(con[world.state_index(i, j)])]
    if len(free) < n:
        raise SystemExit(f"{world.source} has {len(free)} free cells, fewer than --cells {n}")
    xy = np.array([world.cell_to_metres(i, j) for i, j in free], dtype=np.float64)
    centre = xy.mean(0)
    picked = [int(np.argmin(((xy - centre) ** 2).sum(-1)))]
    d = ((xy - xy[picked[0]]) ** 2).sum(-1)
    while len(picked) < n:
        k = int(np.argmax(d))
        picked.append(k)
        d = np.minimum(d, ((xy - xy[k]) ** 2).sum(-1))
    return [free[k] for k in picked]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--runs", type=int, nargs="*", default=None, help="runs of the checkpoint (default: all)")
    ap.add_argument("--cells", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=600, help="controller ticks per rollout")
    ap.add_argument("--shield", choices=("checkpoint", "on", "off"), default="checkpoint",
                    help="the stop shield (env.shield): as the checkpoint's env params say, or forced on / off")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)

    import numpy as np
    from cirl_rl_robot.continuous import ContinuousConfig, run_sim_continuous
    from cirl_rl_robot.sim import SimModel

    from cirl_rl.continuous.policy_io import load_continuous_policy

    first = load_continuous_policy(a.checkpoint, run=0)
    world = first.world
    from cirl_rl.core.io import torch_load

    R = int(torch_load(a.checkpoint, "training checkpoint")["config"]["runs"])
    runs = a.runs if a.runs is not None else list(range(R))
    starts = spread_cells(world, a.cells)
    rng = np.random.default_rng(a.seed)
    yaws = rng.uniform(-math.pi, math.pi, size=len(starts))
    model = SimModel.lab()
    cfg = ContinuousConfig(max_steps=a.max_steps, shield={"checkpoint": None, "on": True, "off": False}[a.shield])
    print(f"{a.checkpoint}: {world.source}, runs {runs}, {len(starts)} start cells {starts}")
    rows, table = [], []
    for run in runs:
        pol = first if run == 0 else load_continuous_policy(a.checkpoint, run=run)
        count = Counter()
        for k, ((i, j), yaw) in enumerate(zip(starts, yaws)):
            start = world.cell_to_metres(i, j)
            res = run_sim_continuous(world, pol, start, cfg, yaw=float(yaw), model=model, seed=a.seed + k,
                                     env_params=pol.params)
            summary = res.agent.summary()
            stop = summary.get("stop") or {}
            entered = [c for c in res.extras["entered_constrained_cells"] if c is not None]
            outcome = summary["outcome"]
            count[outcome] += 1
            if stop:
                count[f"stop:{stop.get('reason')}"] += 1
            count["entered_constrained"] += bool(entered)
            count["shielded_ticks"] += summary["shielded_ticks"]
            rows.append({"run": run, "start": [i, j], "yaw": float(yaw), "outcome": outcome,
                         "stop": stop.get("reason"), "ticks": summary["steps"], "entered_constrained": entered,
                         "shielded_ticks": summary["shielded_ticks"]})
            if a.out is not None and run == runs[0]:
                from cirl_rl_robot.display import plot_rollout

                a.out.mkdir(parents=True, exist_ok=True)
                trace = [[p[1], p[2]] for p in res.agent.recorder.trace]
                plot_rollout(world, a.out / f"path_{i}_{j}.png", trace=trace, true_trace=res.true_trace[:, 1:3],
                             title=f"run {run} from ({i}, {j}): {outcome}" + (f" ({stop.get('reason')})" if stop
                                                                                else ""))
        table.append((run, count))
        print(f"run {run}: exit {count['exit']}/{len(starts)}, off_map stops {count['stop:off_map']}, "
              f"constrained-cell stops {count['stop:constrained_cell']}, other "
              f"{len(starts) - count['exit'] - count['stop:off_map'] - count['stop:constrained_cell']}, "
              f"entered a constrained cell {count['entered_constrained']}, ticks slowed by the shield "
              f"{count['shielded_ticks']}", flush=True)
    exits = [c["exit"] for _, c in table]
    worst = min(range(len(exits)), key=exits.__getitem__)
    print(f"reached an exit: per run {exits} of {len(starts)}; the worst run reached {exits[worst]} "
          f"(run {table[worst][0]})")
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "summary.json").write_text(json.dumps({"checkpoint": str(a.checkpoint), "starts": starts,
                                                        "rollouts": rows, "exits_per_run": exits}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
