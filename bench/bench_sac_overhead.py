"""The cost of CIRL over plain SAC: wall time per frame of SAC-CIRL against plain TorchRL SAC, one command.

    python bench/bench_sac_overhead.py                     # 6x6 world, 5 runs x 4 envs, 7 alternating blocks
    python bench/bench_sac_overhead.py --blocks 9 --iters 300 --world envs/lab_maze.json

Three learners on the same env (``UnicycleEnv`` ``[R, N]``), the same networks (:mod:`cirl_rl.continuous.networks`),
the same frames per update and the same minibatch:

* ``sac_cirl``: ``recipes/sac_cirl.py``'s trainer (the CIRL loop: relabelling with ``r_w - xi^T psi``, the episode
  estimator of ``phi_pi`` and ``c_pi``, the dual steps on ``w`` and ``xi``);
* ``plain_loop``: a plain TorchRL SAC written the usual way (``Collector`` -> replay buffer -> ``SACLoss`` ->
  one Adam step on the summed losses -> ``SoftUpdate``), on the env's true reward;
* ``plain_trainer``: the CIRL trainer with ``sac.reward=env`` (no relabelling, no dual steps).

After the warm-up, blocks of ``--iters`` iterations run alternately (A B C A B C ...), so machine noise falls
on all three alike; the figure is the median over blocks of the time per frame, and the ratios of the medians.
Evaluation, TensorBoard, checkpoints and the progress bar are off (the hooks are not what is compared).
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


def _cfg_args(a) -> list[str]:
    return [f"world={a.world}", f"runs={a.runs}", f"env.num_envs={a.envs}", f"sac.hidden={a.hidden}",
            f"sac.batch_size={a.batch}", f"sac.init_random_frames={a.warmup}", f"expert.n_trajectories={a.demos}",
            "hooks.tensorboard=false", "hooks.progress=false", "hooks.checkpoint_every=0", "output.figures=false"]


def _trainer(a, extra: list[str]):
    from cirl_rl.app.continuous_experiment import prepare_continuous
    from cirl_rl.app.registry import make_trainer
    from cirl_rl.core.config import load_config

    cfg = load_config("sac_cirl", _cfg_args(a) + extra)
    cmdp, expert, demos, _ = prepare_continuous(cfg)
    return make_trainer(cfg, cmdp, expert, demos, "/tmp/bench_sac_overhead")


class PlainSAC:
    """Plain TorchRL SAC on the env's reward, the same pieces as SAC-CIRL's (the textbook loop)."""

    def __init__(self, tr):
        from torchrl.collectors import Collector
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        from torchrl.objectives import SACLoss, SoftUpdate

        from cirl_rl.continuous.networks import make_actor, make_qvalue
        from cirl_rl.continuous.unicycle import UnicycleEnv

        cfg, s = tr.cfg, tr.cfg.sac
        R, N = tr.R, int(cfg.env.num_envs)
        env = UnicycleEnv(tr.cmdp.world, tr.parts.state.params, batch_size=(R, N), seed=int(cfg.seed))
        low, high = env.action_spec.space.low[0, 0], env.action_spec.space.high[0, 0]
        self.actor = make_actor(R, 4, low, high, int(s.hidden), int(s.depth))
        q = make_qvalue(R, 4, 2, int(s.hidden), int(s.depth))
        self.loss = SACLoss(self.actor, q, num_qvalue_nets=2, fixed_alpha=True, alpha_init=float(cfg.beta),
                            loss_function="l2", target_entropy=-2.0)
        self.loss.make_value_estimator(gamma=float(env.gamma))
        self.target = SoftUpdate(self.loss, tau=float(s.tau))
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=float(s.lr_q), foreach=True)
        self.replay = TensorDictReplayBuffer(storage=LazyTensorStorage(int(s.buffer_size)), batch_size=int(s.batch_size))
        self.collector = Collector(env, self.actor, frames_per_batch=R * N * int(s.frames_per_batch), total_frames=-1,
                                   init_random_frames=R * int(s.init_random_frames),
                                   auto_register_policy_transforms=False)
        self.warmup, self.seen = max(int(s.init_random_frames), int(s.batch_size)), 0

    def step(self) -> None:
        batch = self.collector.next()
        R = batch.shape[0]
        items = batch.reshape(R, -1).transpose(0, 1).contiguous()
        self.replay.extend(items)
        self.seen += items.shape[0]
        if self.seen < self.warmup:
            return
        mb = self.replay.sample().transpose(0, 1).contiguous()
        out = self.loss(mb)
        self.optim.zero_grad(set_to_none=True)
        (out["loss_actor"] + out["loss_qvalue"]).backward()
        self.optim.step()
        self.target.step()


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--world", default=str(ROOT / "envs" / "gridworld_6x6.json"))
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--envs", type=int, default=4)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--warmup", type=int, default=400, help="random steps per run before learning")
    p.add_argument("--demos", type=int, default=50)
    p.add_argument("--iters", type=int, default=200, help="iterations per timed block")
    p.add_argument("--blocks", type=int, default=7, help="timed blocks per learner (alternating)")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    cirl = _trainer(a, [])
    plain_tr = _trainer(a, ["sac.reward=env"])
    plain = PlainSAC(cirl)
    learners = {"sac_cirl": cirl.step, "plain_loop": plain.step, "plain_trainer": plain_tr.step}
    warm = -(-a.warmup // a.envs) + 50
    for f in learners.values():                                        # past the random frames, into learning
        for _ in range(warm):
            f()
    frames = a.iters * a.runs * a.envs
    times: dict[str, list[float]] = {k: [] for k in learners}
    for _ in range(a.blocks):
        for name, f in learners.items():
            t0 = time.perf_counter()
            for _ in range(a.iters):
                f()
            times[name].append((time.perf_counter() - t0) / frames)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"{a.runs} runs x {a.envs} envs, hidden {a.hidden}, batch {a.batch}; {a.blocks} blocks x {a.iters} "
          f"iterations each, alternating; {a.threads} thread(s)")
    print(f"{'learner':15s} {'us/frame (median)':>18s} {'min':>8s} {'ms/iteration':>13s}")
    for k in learners:
        print(f"{k:15s} {1e6 * med[k]:18.1f} {1e6 * min(times[k]):8.1f} {1e3 * med[k] * a.runs * a.envs:13.2f}")
    ratio = {"cirl_vs_plain_loop": med["sac_cirl"] / med["plain_loop"],
             "cirl_vs_plain_trainer": med["sac_cirl"] / med["plain_trainer"]}
    print(f"SAC-CIRL / plain TorchRL SAC loop: {ratio['cirl_vs_plain_loop']:.3f}x (target <= 1.3x); "
          f"SAC-CIRL / the loop with sac.reward=env: {ratio['cirl_vs_plain_trainer']:.3f}x")
    return {"median_s_per_frame": med, **ratio}


if __name__ == "__main__":
    main()
