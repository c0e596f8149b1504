"""``sac.loss``: the time of one SAC-CIRL iteration with each loss, side by side, and where the time goes.

    python bench/bench_sac_loss.py                       # 6x6 world, the recipe's sizes, 7 alternating blocks
    python bench/bench_sac_loss.py --blocks 9 --iters 300 --threads 2
    python bench/bench_sac_loss.py --config sac_cirl_lab --variant "plain=sac.fourier=0 sac.cell_embedding=false" \
        --variant "fourier=sac.fourier=1 sac.cell_embedding=false" --variant "lab=sac.fourier=1"   # the input maps

``--variant NAME=OVERRIDES`` (repeatable) times any config variants the same way instead of the two losses; the
ratios are against the first.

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


def _trainer(a, overrides: list[str]):
    from cirl_rl.app.continuous_experiment import prepare_continuous
    from cirl_rl.app.registry import make_trainer
    from cirl_rl.core.config import load_config

    world = [f"world={a.world}"] if a.world else []
    cfg = load_config(a.config, world + [f"runs={a.runs}", f"sac.init_random_frames={a.warmup}",
                                         f"sac.batch_size={a.batch}", f"expert.n_trajectories={a.demos}",
                                         "hooks.tensorboard=false", "hooks.progress=false", "hooks.checkpoint_every=0",
                                         "output.figures=false"] + overrides)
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
    p.add_argument("--config", default="sac_cirl", help="the config the variants start from")
    p.add_argument("--world", default=None, help="default: the config's world")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--warmup", type=int, default=400, help="random steps per run before learning")
    p.add_argument("--iters", type=int, default=200, help="iterations per timed block")
    p.add_argument("--blocks", type=int, default=7, help="timed blocks per loss (alternating)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--batch", type=int, default=256, help="minibatch per run (sac.batch_size)")
    p.add_argument("--demos", type=int, default=200, help="tracking-expert episodes (expert.n_trajectories)")
    p.add_argument("--variant", action="append", default=None, metavar="NAME=OVERRIDES",
                   help="a named set of config overrides, space-separated (repeatable; default: the two sac.loss)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    specs = a.variant or ["ensemble=sac.loss=ensemble", "torchrl=sac.loss=torchrl"]
    variants: dict[str, list[str]] = {}
    for spec in specs:
        name, sep, over = spec.partition("=")
        if not sep or not name or name in variants:
            p.error(f"--variant {spec!r}: give NAME=OVERRIDES with a new NAME, e.g. \"fourier=sac.fourier=1\"")
        variants[name] = over.split()
    losses = tuple(variants)
    if len(losses) < 2:
        p.error("give at least two --variant to compare")
    trainers, clocks = {}, {}
    for name in losses:
        trainers[name] = _trainer(a, variants[name])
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
    width = max(10, *(len(k) + 1 for k in losses))
    print(f"{'variant' if a.variant else 'sac.loss':{width}s}" + "".join(f"{c:>11s}" for c in cols))
    med = {k: {c: 1e3 * statistics.median(rows[k][c]) for c in cols} for k in losses}
    for k in losses:
        print(f"{k:{width}s}" + "".join(f"{med[k][c]:11.2f}" for c in cols))
    first = losses[0]
    ratios, updates = {}, {}
    for k in losses[1:]:
        ratios[k] = med[k]["total"] / med[first]["total"]
        updates[k] = (med[k]["critic"] + med[k]["actor"]) / (med[first]["critic"] + med[first]["actor"])
        print(f"{k} / {first}: {ratios[k]:.2f}x an iteration, {updates[k]:.2f}x the critic and actor steps")
    second = losses[1]
    return {"ms_per_iteration": {k: med[k]["total"] for k in losses}, "ratio": ratios[second],
            "update_ratio": updates[second], "ratios": ratios}


if __name__ == "__main__":
    main()
