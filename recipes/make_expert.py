"""Make the constrained expert and its demonstrations (§4.1.2).

    python recipes/make_expert.py                                   # 6x6 world, beta 0.1, 1000 x 100
    python recipes/make_expert.py world=envs/lab_maze.json n=2000 horizon=150 out=outputs/expert_lab

Writes into ``out`` (default ``outputs/expert/<world name>``); a folder that already holds demonstrations is
refused unless ``overwrite=true``.

Solves the entropy-regularised CMDP (eq. 2.1) exactly by dual ascent on xi (checked against the
LP sanity check, §3.4.1), samples N demonstrations of horizon T through the TorchRL TabularEnv,
and writes, atomically: <out>/demos.pt (TensorDict + world + fingerprint + config + expert),
<out>/expert.json (xi, expected costs, values) and <out>/expert.png. Every key is checked (and the
world read) before torch is imported: bad input exits with status 2 and one line, writing nothing.
"""

import sys
import time
from pathlib import Path

from cirl_rl.app.experiment import run_cli, world_of
from cirl_rl.core.config import ConfigError
from cirl_rl.core.io import check_output_dir, fmt_num
from cirl_rl.model.world import memory_budget


def check(argv: list[str]):
    """The keys (:class:`cirl_rl.core.tool_schema.MakeExpertConfig`), the world and the output folder, before any heavy
    import. Returns ``(cfg, world)``."""
    from cirl_rl.core.cli import parse_tool_args
    from cirl_rl.core.tool_schema import MakeExpertConfig
    from cirl_rl.model.cost import STEP_BYTES

    cfg = parse_tool_args(argv, MakeExpertConfig, tool="make_expert")
    world = world_of(cfg)
    if cfg["out"] is None:                            # one folder per world: a second world never overwrites
        cfg["out"] = str(Path("outputs") / "expert" / Path(cfg["world"]).stem)
    out = check_output_dir(cfg["out"], "out")
    if (out / "demos.pt").exists() and not cfg["overwrite"]:
        raise ConfigError(f"config key 'out': {out} already holds demonstrations (demos.pt); choose another out=, "
                          f"or add overwrite=true to replace them")
    n, horizon = cfg["n"], cfg["horizon"]
    need = n * horizon * STEP_BYTES
    if need > memory_budget():
        fit = max(memory_budget() // (horizon * STEP_BYTES), 0)
        raise ConfigError(f"config keys 'n' x 'horizon': {n} x {horizon} demonstration steps need about "
                          f"{need / 2 ** 30:.3g} GiB, more than the memory available; lower n (at most {fit} fit "
                          f"at this horizon) or horizon")
    return cfg, world


def main(argv):
    cfg, world = check(argv)
    import torch

    from cirl_rl.app.experiment import sample_demonstrations
    from cirl_rl.core.io import atomic_write_json
    from cirl_rl.model import constrained, exact
    from cirl_rl.model.cmdp import TabularCMDP
    from cirl_rl.model.demos import save_demonstrations
    from cirl_rl.model.plotting import plot_world

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    cmdp = TabularCMDP.from_world(world, gamma=cfg["gamma"])
    lp = constrained.solve_lp(cmdp)                                  # infeasible -> error naming the constraints
    expert = constrained.dual_ascent_expert(cmdp, beta=float(cfg["beta"]))
    td = sample_demonstrations(cmdp, expert.pi, int(cfg["n"]), int(cfg["horizon"]), seed=int(cfg["seed"]))
    out = Path(cfg["out"])
    meta = {**cfg, "gamma": cmdp.gamma, "lp_value": float(lp.value), "xi": expert.xi.tolist(),
            "expected_costs": exact.expected_costs(expert.mu, cmdp.Psi, cmdp.gamma).tolist(),
            "b": cmdp.b.tolist(), "constraint_ids": list(cmdp.constraint_ids),
            "regularised_value": float(expert.value), "fingerprint": world.fingerprint()}
    # everything is computed; each file is written atomically, the demonstrations last
    plot_world(world, reward=cmdp.r, policy=expert.pi, path=out / "expert.png",
               title=f"expert, beta={fmt_num(cfg['beta'])} (xi={[round(x, 4) for x in expert.xi.tolist()]})")
    atomic_write_json(out / "expert.json", meta)
    save_demonstrations(out / "demos.pt", td, world, config=meta,
                        expert={"pi": expert.pi, "mu": expert.mu, "xi": expert.xi})
    n_exit = int(td.get(("next", "terminated")).any(-2).sum())
    print(f"expert on {world.source}: xi={[round(x, 4) for x in expert.xi.tolist()]}, expected costs "
          f"{[round(x, 5) for x in meta['expected_costs']]} <= b={[round(x, 5) for x in meta['b']]}")
    print(f"{td.batch_size[0]} demonstrations x {td.batch_size[1]} steps ({n_exit} reached an exit) "
          f"-> {out / 'demos.pt'}, {out / 'expert.png'}  [{time.perf_counter() - t0:.1f} s]")
    return out


if __name__ == "__main__":
    run_cli(main, sys.argv[1:], check=check)
