"""Speed of one SGDA-CIRL / GDA-CIRL iteration, against the thesis-style numpy loop, in one process.

    python bench/bench_sgda.py                 # 6x6 and lab maze, R = 1 and R = 10
    python bench/bench_sgda.py --repeats 9 --iters 2000

Prints the median (over repeats) time per run-iteration: the wall time of one iteration of all
R runs divided by R, at the Table B.1 sampling setting (20 trajectories x 10 steps per run), and
the ratio against the thesis-style baseline (bench/thesis_baseline.py: per-step rollouts through
the registered env made with gymnasium.make, as appendix A.1 does,
np.add.at), timed in the same command, interleaved with ours so that load changes hit both.
Evaluation, logging and checkpoint hooks are off: this is the iteration itself.

Two rows per setting: "B.1" samples exactly the 20 x 10 transitions of Table B.1
(``collector.explore_batch=0``), the speed target's setting; "default" adds the default config's 4
exploring trajectories per run for the Q step (24 x 10 transitions sampled).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gymnasium as gym
from thesis_baseline import ThesisStyleSGDA

import cirl_rl.envs  # noqa: F401  (registers the gym ids)
from cirl_rl.app.experiment import prepare
from cirl_rl.app.registry import make_trainer as build_trainer
from cirl_rl.core.config import load_config

QUIET = ["hooks.tensorboard=false", "hooks.progress=false", "hooks.converge=false", "hooks.checkpoint_every=0", "hooks.eval_every=10000000"]


def time_loop(step, iters: int) -> float:
    t = time.perf_counter()
    for _ in range(iters):
        step()
    return (time.perf_counter() - t) / iters


def make_trainer(name, world, runs, extra=()):
    cfg = load_config(name, [f"world={world}", f"runs={runs}", "expert.n_trajectories=1000"] + QUIET + list(extra))
    cmdp, expert, demos, _ = prepare(cfg)
    return build_trainer(cfg, cmdp, expert, demos, "/tmp/cirl_bench"), cmdp, cfg


def make_baseline(tr, cmdp, cfg, gym_env=True):
    """The thesis-style loop; ``gym_env=True`` samples through the Gymnasium env one step at a time."""
    Phi = tr.reward.Phi.double().numpy()
    return ThesisStyleSGDA(
        P=cmdp.P.numpy(), nu0=cmdp.nu0.numpy(), Phi=Phi, Psi=cmdp.Psi.numpy(), b=cmdp.b.numpy(),
        terminal=cmdp.terminal.numpy(), gamma=cmdp.gamma, beta=float(cfg.beta), eta_q=float(cfg.optim.eta_q),
        eta_pi=float(cfg.optim.eta_pi), eta_w=float(cfg.optim.eta_w), eta_xi=float(cfg.optim.eta_xi),
        radius=float(cfg.projection.radius), sigma_E=tr.parts.phi_E[0].double().numpy(),
        batch_size=int(cfg.collector.batch_size), max_steps=_frames(cfg),
        env=gym.make(GYM_IDS[Path(cmdp.world.source).name], world=cmdp) if gym_env else None)


def _frames(cfg) -> int:
    """Steps per trajectory and iteration: the baseline samples the same 20 x 10 transitions (at most:
    its episodes stop at an exit, so it does a little less work than ours)."""
    c = cfg.collector
    return int(c.get("frames_per_batch") or c.max_steps)


# appendix A.1, line 2: env = make("gridworld-v0", cfg=cfg.env) -- the registered env with its wrappers
GYM_IDS = {"gridworld_6x6.json": "cirl_rl/Gridworld-v0", "lab_maze.json": "cirl_rl/LabMaze-v0"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--iters", type=int, default=1000)
    ap.add_argument("--worlds", nargs="+", default=["envs/gridworld_6x6.json", "envs/lab_maze.json"])
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    for world in args.worlds:
        base = lean = None
        for runs in (1, 10):
            tr, cmdp, cfg = make_trainer("sgda_cirl", world, runs, ["collector.explore_batch=0"])
            dflt = make_trainer("sgda_cirl", world, runs)[0]
            if base is None:
                base, lean = make_baseline(tr, cmdp, cfg), make_baseline(tr, cmdp, cfg, gym_env=False)
            ours, mine, theirs, leans = [], [], [], []
            time_loop(tr.step, 50), time_loop(dflt.step, 50), time_loop(base.update, 20), time_loop(lean.update, 20)
            for _ in range(args.repeats):  # interleaved, so load changes hit all of them
                ours.append(time_loop(tr.step, args.iters) / runs)
                mine.append(time_loop(dflt.step, args.iters) / runs)
                theirs.append(time_loop(base.update, max(args.iters // 5, 50)))
                leans.append(time_loop(lean.update, max(args.iters // 5, 50)))
            b, ln = statistics.median(theirs), statistics.median(leans)
            for label, xs in (("B.1    ", ours), ("default", mine)):
                o = statistics.median(xs)
                ratio = statistics.median([bb / oo for oo, bb in zip(xs, theirs, strict=True)])
                ratio_lean = statistics.median([bb / oo for oo, bb in zip(xs, leans, strict=True)])
                print(f"SGDA-CIRL {Path(world).stem:14s} R={runs:<3d} {label} ours {o * 1e3:7.4f} ms/run-iter | "
                      f"thesis-style (gym env) {b * 1e3:6.3f} ms/iter x{ratio:5.1f} | lean numpy loop "
                      f"{ln * 1e3:6.3f} ms/iter x{ratio_lean:5.1f}  (medians of {args.repeats})", flush=True)
        tr, cmdp, cfg = make_trainer("gda_cirl", world, 10)
        g = [time_loop(tr.step, max(args.iters // (10 if cmdp.n_states > 100 else 1), 20)) / 10 for _ in range(args.repeats)]
        print(f"{'GDA-CIRL ' + Path(world).stem + ' R=10':34s} ours {statistics.median(g) * 1e3:8.4f} ms/run-iter "
              f"(min {min(g) * 1e3:.4f}, max {max(g) * 1e3:.4f})", flush=True)
    print("\ntargets (B.1 rows): SGDA <= 0.1 ms/run-iter and >= 15x the thesis-style loop at R=10 (6x6); "
          "GDA R=10 <= 0.05 ms/run-iter")


if __name__ == "__main__":
    main()
