"""The robot fault suite on the simulated lab stack (``python bench/bench_robot_faults.py [--seeds 2]``).

Runs :func:`cirl_rl_robot.faults.run_fault_suite`: 12 start cells x modes mpc and wheels x a greedy
wall-avoiding expert and a sampled uniform policy x ``--seeds``, with 20 % of the poses dropped and
up to 100 ms of jitter (and an operator stop in the middle of a move for every other start, unless
``--no-operator-stops``), on the lab model (an MPC server that rejects cancels and runs goals to their
last timestamp, no motor watchdog, the identified wheel gains and dead zones). Prints the episodes,
their outcomes and stops, the largest travel after a stop, the constrained cells entered, the lost
steps and the mid-episode ("kill -9") copies checked; ``--json`` writes every episode.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "robot"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import numpy as np  # noqa: E402
from cirl_rl_robot.faults import run_fault_suite  # noqa: E402

from cirl_rl.model.cmdp import TabularCMDP  # noqa: E402
from cirl_rl.model.exact import soft_value_iteration  # noqa: E402
from cirl_rl.model.world import load_world  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", type=Path, default=ROOT / "envs" / "lab_maze.json")
    ap.add_argument("--starts", type=int, default=12)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--drop", type=float, default=0.2)
    ap.add_argument("--jitter", type=float, default=0.1)
    ap.add_argument("--no-operator-stops", action="store_true", help="only the pose faults, no operator stops")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    world = load_world(a.world)
    cmdp = TabularCMDP.from_world(world)
    expert = soft_value_iteration(cmdp.P, cmdp.r - cmdp.Psi.sum(-1) * 10.0, cmdp.gamma, beta=0.01).pi
    uniform = np.full((world.n_states, world.n_actions), 1.0 / world.n_actions)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        rows = run_fault_suite(world, {"expert": (expert, True), "uniform": (uniform, False)}, Path(d),
                               n_starts=a.starts, seeds=tuple(range(a.seeds)), drop=a.drop, jitter=a.jitter,
                               operator_stops=not a.no_operator_stops)
    wall = time.perf_counter() - t0
    travel = [r["travel_after_stop_m"] for r in rows if r["travel_after_stop_m"] is not None]
    killed = [r["killed_ok"] for r in rows if r["killed_ok"] is not None]
    print(f"episodes {len(rows)} from {len({tuple(r['start']) for r in rows})} start cells, "
          f"drop {a.drop:g}, jitter {a.jitter:g} s, lab model, {wall:.1f} s")
    for key in ("name", "mode"):
        for val in sorted({r[key] for r in rows}):
            sub = [r for r in rows if r[key] == val]
            out = collections.Counter(r["outcome"] for r in sub)
            print(f"  {key}={val}: {len(sub)} episodes, outcomes {dict(out)}")
    print(f"  stops: {dict(collections.Counter(r['stop'] for r in rows if r['stop']))}")
    print(f"  cancels rejected by the server: {sum(r['cancel_rejected'] for r in rows)}")
    print(f"max_travel_after_stop_m {max(travel) if travel else 0.0:.4f} over {len(travel)} stops "
          f"(median {np.median(travel) if travel else 0.0:.4f})")
    print(f"entered_constrained_cells {sum(len(r['entered']) for r in rows)}")
    print(f"lost_steps {sum(r['lost_steps'] for r in rows)}")
    print(f"killed copies readable and in progress: {sum(killed)} of {len(killed)}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    ok = (not travel or max(travel) <= 0.05) and not any(r["entered"] for r in rows) and \
        not any(r["lost_steps"] for r in rows) and all(killed)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
