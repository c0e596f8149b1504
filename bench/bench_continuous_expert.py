"""The continuous expert's figures: success rate, true discounted return and cost, episode length, wall time.

The world's constrained tabular expert (``make_expert``, beta 0.1 as in ``recipes/configs/sgda_cirl.yaml``)
driven cell to cell by :class:`~cirl_rl.continuous.expert.TrackingExpert` in
:class:`~cirl_rl.continuous.unicycle.UnicycleEnv` with default parameters; ``n`` episodes in one batch.
These are the figures the continuous learner is scored against (issue #13). Prints; not a test.

Usage::

    python bench/bench_continuous_expert.py                    # 6x6 world, 1000 episodes
    python bench/bench_continuous_expert.py --world envs/lab_maze.json --solid walls --n 200
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cirl_rl import exact  # noqa: E402
from cirl_rl.app.experiment import make_expert  # noqa: E402
from cirl_rl.continuous.expert import collect_demonstrations, rollout_metrics  # noqa: E402
from cirl_rl.continuous.unicycle import UnicycleParams, cell_time, continuous_budget, resolved_gamma  # noqa: E402
from cirl_rl.model.cmdp import TabularCMDP  # noqa: E402
from cirl_rl.model.world import load_world  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default=str(ROOT / "envs" / "gridworld_6x6.json"))
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--beta", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solid", nargs="*", default=[], help="constraint ids whose segments are walls")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    world = load_world(a.world)
    params = UnicycleParams(solid=tuple(a.solid))
    cmdp = TabularCMDP.from_world(world)
    t0 = time.perf_counter()
    e = make_expert(cmdp, a.beta)
    t_solve = time.perf_counter() - t0
    t0 = time.perf_counter()
    td = collect_demonstrations(world, e.pi, a.n, params, seed=a.seed)
    t_collect = time.perf_counter() - t0
    m = rollout_metrics(td, resolved_gamma(world, params))
    tau = cell_time(world, params)
    tab_cost = exact.expected_costs(e.mu, cmdp.Psi, cmdp.gamma)
    tab_ret = float((e.mu * cmdp.r).sum()) / (1.0 - cmdp.gamma)
    print(f"{world.source}: {a.n} expert episodes, T = {td.batch_size[1]} steps; tabular solve {t_solve:.2f} s, "
          f"collection {t_collect:.2f} s ({int(td['mask'].sum())} valid env-steps)")
    print(f"  success rate       {float(m['success_rate']):.4f}")
    print(f"  discounted return  {float(m['discounted_return']):.4f}  (gamma {resolved_gamma(world, params):.5f}; "
          f"tabular expert {tab_ret:.4f} at gamma {cmdp.gamma}; normalised (1 - gamma) R: "
          f"{(1 - resolved_gamma(world, params)) * float(m['discounted_return']):.4f} vs {(1 - cmdp.gamma) * tab_ret:.4f})")
    print(f"  discounted cost    {[round(x, 5) for x in m['discounted_cost'].tolist()]} s  vs budget "
          f"{[round(x, 5) for x in continuous_budget(world, params).tolist()]} s  (tabular expert's cost x tau "
          f"{[round(x * tau, 5) for x in tab_cost.tolist()]})")
    print(f"  episode length     {float(m['episode_length']):.2f} steps ({float(m['episode_length']) * params.dt:.2f} s)")


if __name__ == "__main__":
    main()
