"""Travel after a stop with the cancel rejected, on the simulated lab, with and without the Jetbot watchdog.

    python bench/bench_robot_stop.py [--stops 12]

For each WiFi latency (PC <-> Jetbot; the MPC and the watchdog are on the Jetbot), a stop request at ``--stops``
times spread over the first move from cell (13, 15) of the lab maze, in ``mpc`` mode. Prints the largest and the
median travel of the true robot after the stop. The PC-side guard alone answers the MPC's commands across the
WiFi twice; the watchdog (``cirl_rl_robot/watchdog.py``) answers on the Jetbot.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "robot"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import numpy as np  # noqa: E402
from cirl_rl_robot.rollout import RolloutConfig  # noqa: E402
from cirl_rl_robot.sim import SimModel, run_sim_rollout  # noqa: E402

from cirl_rl.model.cmdp import TabularCMDP  # noqa: E402
from cirl_rl.model.exact import soft_value_iteration  # noqa: E402
from cirl_rl.model.world import load_world  # noqa: E402


def travel_after_stops(world, pi, wifi, watchdog: bool, n: int) -> list[float]:
    out = []
    for k in range(n):
        after = 0.1 + 1.9 * k / max(1, n - 1)

        def hook(t, agent, robot, link, after=after):
            if agent.step == 0 and agent.phase.value == "moving" and t - agent.move_start >= after:
                agent.request_stop("operator (bench)", t)

        res = run_sim_rollout(world, pi, (13, 15), RolloutConfig(mode="mpc"), seed=k, hook=hook,
                              model=SimModel.lab(motor_latency=wifi, jetbot_watchdog=watchdog))
        out.append(res.extras["travel_after_stop_m"] or 0.0)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stops", type=int, default=12)
    args = ap.parse_args(argv)
    world = load_world(ROOT / "envs" / "lab_maze.json")
    c = TabularCMDP.from_world(world)
    pi = soft_value_iteration(c.P, c.r - c.Psi.sum(-1) * 10.0, c.gamma, beta=0.01).pi
    print(f"{'WiFi latency':>14} | {'PC-side guard only':>22} | {'with the Jetbot watchdog':>24}")
    for wifi in [(0.002, 0.008), (0.01, 0.04), (0.02, 0.08)]:
        cols = []
        for dog in (False, True):
            t = np.array(travel_after_stops(world, pi, wifi, dog, args.stops)) * 100
            cols.append(f"max {t.max():.2f} cm, median {np.median(t):.2f}")
        print(f"{1000 * wifi[0]:>5.0f}-{1000 * wifi[1]:.0f} ms | {cols[0]:>22} | {cols[1]:>24}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
