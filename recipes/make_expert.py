"""Make the constrained expert and its demonstrations (§4.1.2).

    python recipes/make_expert.py                                   # 6x6 world, beta 0.1, 1000 x 100
    python recipes/make_expert.py world=envs/lab_maze.json n=2000 horizon=150 out=outputs/expert_lab

Solves the entropy-regularised CMDP (eq. 2.1) exactly by dual ascent on xi (checked against the
LP sanity check, §3.4.1), samples N demonstrations of horizon T through the TorchRL TabularEnv,
and writes, atomically: <out>/demos.pt (TensorDict + world + fingerprint + config + expert),
<out>/expert.json (xi, expected costs, values) and <out>/expert.png. Every key is checked (and the
world read) before torch is imported: bad input exits with status 2 and one line, writing nothing.
"""

import math
import sys
import time
from pathlib import Path

from cirl_rl.config import ConfigError, apply_overrides
from cirl_rl.experiment import run_cli, world_of
from cirl_rl.io import check_output_dir, fmt_num
from cirl_rl.world import memory_budget

DEFAULTS = {"world": "envs/gridworld_6x6.json", "beta": 0.1, "gamma": None, "n": 1000, "horizon": 100,
            "seed": 0, "out": "outputs/expert"}
#: bytes a sampled step takes in the demonstrations TensorDict (17 entries, most of them 8 bytes)
_STEP_BYTES = 120


def _number(cfg: dict, key: str, lo: float, hi: float, integer: bool = False, lo_open: bool = False,
            hi_open: bool = False) -> float:
    v = cfg[key]
    if isinstance(v, str):  # YAML 1.1 reads 1e-3 as a string
        try:
            v = float(v)
        except ValueError:
            pass
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"config key '{key}' expects a number, got {v!r}")
    if not math.isfinite(v):
        raise ConfigError(f"config key '{key}' must be a finite number, got {fmt_num(v)}")
    if integer and not float(v).is_integer():
        raise ConfigError(f"config key '{key}' expects a whole number, got {fmt_num(v)}")
    if v < lo or (lo_open and v == lo) or v > hi or (hi_open and v == hi):
        rng = f"{'>' if lo_open else '>='} {fmt_num(lo)} and {'<' if hi_open else '<='} {fmt_num(hi)}"
        raise ConfigError(f"config key '{key}' must be {rng}, got {fmt_num(v)}")
    cfg[key] = int(v) if integer else float(v)
    return cfg[key]


def check(argv: list[str]):
    """The keys, the world and the output folder, before any heavy import. Returns ``(cfg, world)``."""
    cfg = apply_overrides(DEFAULTS, argv)
    _number(cfg, "beta", 0, 1e6, lo_open=True)
    if cfg["gamma"] is not None:
        _number(cfg, "gamma", 0, 0.995, lo_open=True)  # as a world file's gamma (cirl_rl.world._GAMMA_MAX)
    n = _number(cfg, "n", 1, 1e9, integer=True)
    horizon = _number(cfg, "horizon", 1, 1e9, integer=True)
    _number(cfg, "seed", 0, 2 ** 62, integer=True)
    if not isinstance(cfg["out"], str) or not cfg["out"].strip():
        raise ConfigError(f"config key 'out' expects a folder path, got {cfg['out']!r}")
    check_output_dir(cfg["out"], "out")
    need = n * horizon * _STEP_BYTES
    if need > memory_budget():
        raise ConfigError(f"config keys 'n' x 'horizon': {n} x {horizon} demonstration steps need about "
                          f"{need / 2 ** 30:.3g} GiB, more than the memory available; lower n or horizon")
    world = world_of(cfg)
    return cfg, world


def main(argv):
    cfg, world = check(argv)
    import torch

    from cirl_rl import constrained, exact
    from cirl_rl.cmdp import TabularCMDP
    from cirl_rl.demos import save_demonstrations
    from cirl_rl.experiment import sample_demonstrations
    from cirl_rl.io import atomic_write_json
    from cirl_rl.plotting import plot_world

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
    run_cli(main, sys.argv[1:])
