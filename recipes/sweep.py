"""Hyperparameter sweeps (grid or random search) over any config key, seeds per setting.

    python recipes/sweep.py base=sgda_cirl grid.optim.eta_w=[0.1,0.3,1] grid.optim.eta_pi=[0.2,0.5] seeds=5
    python recipes/sweep.py random.optim.eta_w=[0.01,1] random.optim.eta_q=[0.1,1] samples=20 seeds=3 max_iter=20000
    python recipes/sweep.py grid.world=[envs/gridworld_6x6.json,envs/lab_maze.json] grid.optim.eta_w=[0.1,1]  # Ray
    python recipes/sweep.py ... ray.address=auto      # the trials on a Ray cluster
    python recipes/sweep.py resume=outputs/sweeps/sgda_cirl/<stamp>   # continue an interrupted sweep

Step sizes, schedule t0, beta, projection radius and exploration eps ride along the run dimension (one process,
one set of tensors); other keys become Ray Tune trials (pip install -e ".[sweep]"). Writes results.csv,
results.md, sweep.png, heatmap.png, best.yaml (python recipes/sgda_cirl.py config=<out>/best.yaml); see
docs/sweeps.md.
"""

import sys

from cirl_rl.app.experiment import run_cli
from cirl_rl.app.sweep import parse_args, run_sweep


def main(argv: list[str]) -> dict:
    spec = parse_args(argv)                    # grid.* / random.* keys, seeds, options; the rest: base overrides
    result = run_sweep(spec)                   # along R in one process, the other keys as Ray Tune trials
    best, out = result["best"], result["out"]
    keys = result["trial_keys"] + result["along"]
    print(f"\nbest of {len(result['rows'])} settings: " + ", ".join(f"{k}={best[k]}" for k in keys)
          + f"  {spec.metric} {best[spec.metric]:.4g} ± {best[spec.metric + '_std']:.2g}")
    print(f"results in {out}/results.md; python recipes/sgda_cirl.py config={out}/best.yaml")
    return result


def check(argv: list[str]) -> None:
    parse_args(argv)                           # the sweep's arguments, before torch loads


if __name__ == "__main__":
    run_cli(main, sys.argv[1:], check=check)
