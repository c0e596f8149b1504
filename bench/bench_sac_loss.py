"""``sac.loss``: the time of one SAC-CIRL iteration with each loss, side by side, and where the time goes.

    python bench/bench_sac_loss.py                       # 6x6 world, the recipe's sizes, 7 alternating blocks
    python bench/bench_sac_loss.py --blocks 9 --iters 300 --threads 2

Two trainers of ``recipes/sac_cirl.py``'s config (5 runs x 4 envs, two layers of 64, minibatch 256), one with
``sac.loss=ensemble`` (the default, :mod:`cirl_rl.continuous.ensemble_loss`), one with ``sac.loss=torchrl`` (TorchRL's
``SACLoss``). After the warm-up, blocks of ``--iters`` iterations run alternately, so machine noise falls on both
alike; the figures are medians over blocks: the time per iteration, its parts (collector, critic step, actor step,
the rest) and the ratio. Hooks are off (no evaluation, TensorBoard or checkpoints).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: the timed parts: (name, the object, its method)
PARTS = (("collector", lambda tr: tr.collector, "next"), ("critic", lambda tr: tr.critic, "update"),
         ("actor", lambda tr: tr.parts, "policy_update"))


def _trainer(a, loss: str):
    from cirl_rl.app.continuous_experiment import prepare_continuous
    from cirl_rl.app.registry import make_trainer
    from cirl_rl.core.config import load_config

    cfg = load_config("sac_cirl", [f"world={a.world}", f"runs={a.runs}", f"sac.loss={loss}",
                                   f"sac.init_random_frames={a.warmup}", f"sac.batch_size={a.batch}",
                                   f"expert.n_trajectories={a.demos}", "hooks.tensorboard=false",
                                   "hooks.progress=false", "hooks.checkpoint_every=0", "output.figures=false"])
    cmdp, expert, demos, _ = prepare_continuous(cfg)
    return make_trainer(cfg, cmdp, expert, demos, "/tmp/bench_sac_loss")


def _timed(tr, clock: dict[str, float]) -> None:
    """Wrap the trainer's collector, critic step and actor step so that each adds its wall time to ``clock``."""
    for key, owner, name in PARTS:
        obj = owner(tr)
        f = getattr(obj, name)

        def timed(*args, _f=f, _key=key, **kw):
            t0 = time.perf_counter()
            out = _f(*args, **kw)
            clock[_key] += time.perf_counter() - t0
            return out
        setattr(obj, name, timed)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--world", default=str(ROOT / "envs" / "gridworld_6x6.json"))
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--warmup", type=int, default=400, help="random steps per run before learning")
    p.add_argument("--iters", type=int, default=200, help="iterations per timed block")
    p.add_argument("--blocks", type=int, default=7, help="timed blocks per loss (alternating)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--batch", type=int, default=256, help="minibatch per run (sac.batch_size)")
    p.add_argument("--demos", type=int, default=200, help="tracking-expert episodes (expert.n_trajectories)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    losses = ("ensemble", "torchrl")
    trainers, clocks = {}, {}
    for name in losses:
        trainers[name] = _trainer(a, name)
        clocks[name] = defaultdict(float)
        _timed(trainers[name], clocks[name])
        for _ in range(a.warmup // 4 + 50):                            # past the random frames, into learning
            trainers[name].step()
    rows: dict[str, dict[str, list[float]]] = {k: defaultdict(list) for k in losses}
    for _ in range(a.blocks):
        for name in losses:
            clocks[name].clear()
            t0 = time.perf_counter()
            for _ in range(a.iters):
                trainers[name].step()
            total = time.perf_counter() - t0
            rows[name]["total"].append(total / a.iters)
            for key, _, _ in PARTS:
                rows[name][key].append(clocks[name][key] / a.iters)
            rows[name]["rest"].append((total - sum(clocks[name].values())) / a.iters)
    print(f"{a.runs} runs, {a.blocks} blocks x {a.iters} iterations each, alternating; {a.threads} thread(s); "
          "ms per iteration, medians over blocks")
    cols = ("total", "collector", "critic", "actor", "rest")
    print(f"{'sac.loss':10s}" + "".join(f"{c:>11s}" for c in cols))
    med = {k: {c: 1e3 * statistics.median(rows[k][c]) for c in cols} for k in losses}
    for k in losses:
        print(f"{k:10s}" + "".join(f"{med[k][c]:11.2f}" for c in cols))
    ratio = med["torchrl"]["total"] / med["ensemble"]["total"]
    upd = (med["torchrl"]["critic"] + med["torchrl"]["actor"]) / (med["ensemble"]["critic"] + med["ensemble"]["actor"])
    print(f"torchrl / ensemble: {ratio:.2f}x an iteration, {upd:.2f}x the critic and actor steps")
    return {"ms_per_iteration": {k: med[k]["total"] for k in losses}, "ratio": ratio, "update_ratio": upd}


if __name__ == "__main__":
    main()
