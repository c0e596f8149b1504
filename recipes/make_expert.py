"""Make the constrained expert and its demonstrations (§4.1.2).

    python recipes/make_expert.py                                   # 6x6 world, beta 0.1, 1000 x 100
    python recipes/make_expert.py world=envs/lab_maze.json n=2000 horizon=150 out=outputs/expert_lab

Solves the entropy-regularised CMDP (eq. 2.1) exactly by dual ascent on xi (checked against the
LP sanity check, §3.4.1), samples N demonstrations of horizon T through the TorchRL TabularEnv,
and writes, atomically: <out>/demos.pt (TensorDict + world + fingerprint + config + expert),
<out>/expert.json (xi, expected costs, values) and <out>/expert.png.
"""

import sys
import time
from pathlib import Path

import torch

from cirl_rl import constrained, exact
from cirl_rl.cmdp import TabularCMDP
from cirl_rl.config import apply_overrides
from cirl_rl.demos import save_demonstrations
from cirl_rl.experiment import run_cli, sample_demonstrations
from cirl_rl.io import atomic_write_json
from cirl_rl.plotting import plot_world
from cirl_rl.world import load_world

DEFAULTS = {"world": "envs/gridworld_6x6.json", "beta": 0.1, "gamma": None, "n": 1000, "horizon": 100,
            "seed": 0, "out": "outputs/expert"}


def main(argv):
    cfg = apply_overrides(DEFAULTS, argv)
    t0 = time.perf_counter()
    world = load_world(cfg["world"])
    cmdp = TabularCMDP.from_world(world, gamma=cfg["gamma"])
    lp = constrained.solve_lp(cmdp)                                  # infeasible -> error naming the constraints
    expert = constrained.dual_ascent_expert(cmdp, beta=float(cfg["beta"]))
    td = sample_demonstrations(cmdp, expert.pi, int(cfg["n"]), int(cfg["horizon"]), seed=int(cfg["seed"]))
    out = Path(cfg["out"])
    meta = {**cfg, "gamma": cmdp.gamma, "lp_value": float(lp.value), "xi": expert.xi.tolist(),
            "expected_costs": exact.expected_costs(expert.mu, cmdp.Psi, cmdp.gamma).tolist(),
            "b": cmdp.b.tolist(), "constraint_ids": list(cmdp.constraint_ids),
            "regularised_value": float(expert.value), "fingerprint": world.fingerprint()}
    save_demonstrations(out / "demos.pt", td, world, config=meta,
                        expert={"pi": expert.pi, "mu": expert.mu, "xi": expert.xi})
    atomic_write_json(out / "expert.json", meta)
    plot_world(world, reward=cmdp.r, policy=expert.pi, path=out / "expert.png",
               title=f"expert, beta={cfg['beta']} (xi={expert.xi.tolist()})")
    n_exit = int(td.get(("next", "terminated")).any(-2).sum())
    print(f"expert on {world.source}: xi={[round(x, 4) for x in expert.xi.tolist()]}, expected costs "
          f"{[round(x, 5) for x in meta['expected_costs']]} <= b={[round(x, 5) for x in meta['b']]}")
    print(f"{td.batch_size[0]} demonstrations x {td.batch_size[1]} steps ({n_exit} reached an exit) "
          f"-> {out / 'demos.pt'}, {out / 'expert.png'}  [{time.perf_counter() - t0:.1f} s]")
    return out


if __name__ == "__main__":
    torch.set_num_threads(1)
    run_cli(main, sys.argv[1:])
