"""Wall time of the exact solvers on the 6x6 world and the lab maze (496 states).

    python bench/bench_exact.py [--repeats 7] [--beta 0.1] [--gradient-lab]

Prints the median of ``--repeats`` runs (after one warm-up) of: soft value iteration, soft policy
iteration, linear-solve soft evaluation, occupancy, the LP (Clarabel + HiGHS vertex), the entropy-
regularised convex program (Clarabel, exponential cones) and the dual-ascent expert (Newton), plus
the thesis's plain gradient rule on the 6x6 world (on the lab maze it needs thousands of soft
solves; ``--gradient-lab`` times it once).

Thresholds: both worlds use ``b = 5e-3 / (1 - gamma) = 0.05`` on the expected discounted cost, the
thesis's 5e-3 on the normalised occupancy. Read as an expected cost, 5e-3 is infeasible in both
worlds (the 5% action noise alone forces 0.0118 and 0.0137); the table's first lines say so.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cirl_rl.model import exact
from cirl_rl.model.cmdp import TabularCMDP
from cirl_rl.model.constrained import dual_ascent_expert, min_expected_costs, solve_entropy_cmdp, solve_lp
from cirl_rl.model.world import load_world

WORLDS = {"6x6": ROOT / "envs" / "gridworld_6x6.json", "lab_maze": ROOT / "envs" / "lab_maze.json"}


def median_time(fn, repeats: int, warmup: bool = True) -> tuple[float, object]:
    out = fn() if warmup else None
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), out


def fmt(seconds: float) -> str:
    return f"{seconds * 1e3:10.2f} ms" if seconds < 1 else f"{seconds:10.2f} s "


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--beta", type=float, default=0.1)
    ap.add_argument("--gradient-lab", action="store_true",
                    help="also time the gradient rule on the lab maze (minutes)")
    args = ap.parse_args()
    if args.repeats < 5:
        ap.error("--repeats must be >= 5")
    beta = args.beta
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, beta {beta}, median of {args.repeats}")
    rows = []
    for name, path in WORLDS.items():
        m = TabularCMDP.from_world(load_world(path))
        mins = min_expected_costs(m)
        m = m.with_thresholds(torch.full((m.n_constraints,), 5e-3 / (1 - m.gamma), dtype=torch.float64))
        print(f"{name}: S={m.n_states} A={m.n_actions} K={m.n_constraints} gamma={m.gamma} b={m.b.tolist()} "
              f"(minimum achievable expected cost {[round(v, 6) for v in mins.tolist()]})")
        P, r, g = m.P, m.r, m.gamma
        pi = exact.soft_value_iteration(P, r, g, beta).pi
        cases = [
            ("soft value iteration", lambda: exact.soft_value_iteration(P, r, g, beta), lambda o: f"{o.iterations} it"),
            ("soft policy iteration", lambda: exact.soft_policy_iteration(P, r, g, beta),
             lambda o: f"{o.iterations} it"),
            ("linear-solve evaluation", lambda: exact.soft_policy_evaluation(P, r, pi, g, beta), lambda o: ""),
            ("occupancy", lambda: exact.occupancy(P, m.nu0, pi, g), lambda o: ""),
            ("LP (Clarabel + HiGHS vertex)", lambda: solve_lp(m),
             lambda o: f"value {o.value:.6f}, xi {o.xi.tolist()[0]:.4f}, {len(o.randomised_states)} randomised"),
            ("LP (Clarabel only)", lambda: solve_lp(m, vertex=False), lambda o: f"value {o.value:.6f}"),
            ("convex program (eq. 2.1)", lambda: solve_entropy_cmdp(m, beta),
             lambda o: f"value {o.value:.8f}, xi {o.xi.tolist()[0]:.6f}, {o.status}"),
            ("dual-ascent expert (Newton)", lambda: dual_ascent_expert(m, beta),
             lambda o: f"value {o.value:.8f}, xi {o.xi.tolist()[0]:.6f}, {o.iterations} it"),
        ]
        if name == "6x6" or args.gradient_lab:
            cases.append(("dual-ascent expert (gradient)", lambda: dual_ascent_expert(m, beta, method="gradient"),
                          lambda o: f"xi {o.xi.tolist()[0]:.6f}, {o.iterations} it"))
        for label, fn, note in cases:
            once = label.endswith("(gradient)") and name != "6x6"  # minutes: one timed run
            t, out = median_time(fn, 1, warmup=False) if once else median_time(fn, args.repeats)
            rows.append((name, label + (" [1 run]" if once else ""), t, note(out)))
        da, cv = dual_ascent_expert(m, beta), solve_entropy_cmdp(m, beta)
        rows.append((name, "|mu_expert - mu_convex|_1", None, f"{(da.mu - cv.mu).abs().sum().item():.2e}"))
    print()
    print(f"{'world':<9} {'computation':<36} {'median':>13}  notes")
    print("-" * 100)
    for name, label, t, note in rows:
        print(f"{name:<9} {label:<36} {fmt(t) if t is not None else '':>13}  {note}")


if __name__ == "__main__":
    main()
