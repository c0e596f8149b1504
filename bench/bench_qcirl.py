"""Speed of one Q-CIRL iteration (Algorithm 3) against the thesis-style loop, in one process.

    python bench/bench_qcirl.py                    # 6x6 world, R = 10 and R = 1, then the projection
    python bench/bench_qcirl.py --repeats 9 --iters 2000 --project-iters 4000

Prints the median (over interleaved repeats) wall time per run-iteration of ``CIRLTrainer.step`` on the
``q_cirl_implicit`` config, the thesis's free ``Q_r`` (the wall time of one iteration of all R runs divided by R: 20 + 4 exploring
trajectories x 10 steps per run, IQ-Learn on all 1000 demonstrations, TD on Q_Psi, soft policy
iteration, sampled occupancy, xi step) and the ratio against the thesis-style loop
(``bench/thesis_baseline.py::ThesisStyleQCIRL``: per-step rollouts through the registered Gymnasium
env, a batch of 20 expert trajectories, ``np.add.at`` for Q_Psi, the IQ-Learn step by torch autograd as
appendix A.3), timed in the same command, interleaved with ours so that load changes hit both; the
ratio is the median of the per-repeat ratios. Each row also gives the process's CPU time per
run-iteration (what a quiet machine's wall time would be, near enough, on a CPU shared with other jobs)
and its ratio. The lean row swaps the env for an inline numpy sampler;
SGDA-CIRL's default config, in the same interleaving, is the load reference. Evaluation, logging and
checkpoint hooks are off for these rows: this is the iteration itself.

Then the full recipe of that config (``python recipes/q_cirl.py config=q_cirl_implicit``: set-up, 200k iterations with the default
evaluation / TensorBoard / checkpoint hooks, outputs and figures) projected from a shorter run with
the same hooks: set-up + 200k x (loop time per iteration) + the end (summary, figures).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gymnasium as gym
from thesis_baseline import ThesisStyleQCIRL

import cirl_rl.envs  # noqa: F401  (registers the gym ids)
from cirl_rl.app.experiment import prepare, write_outputs
from cirl_rl.app.registry import make_trainer as build_trainer
from cirl_rl.core.config import load_config

QUIET = ["hooks.tensorboard=false", "hooks.progress=false", "hooks.converge=false", "hooks.checkpoint_every=0", "hooks.eval_every=10000000"]
GYM_IDS = {"gridworld_6x6.json": "cirl_rl/Gridworld-v0", "lab_maze.json": "cirl_rl/LabMaze-v0"}
THESIS_MS = 2.04  # Table 4.1: Q-CIRL, seconds per iteration 0.00204


def time_loop(step, iters: int, cpu: list | None = None) -> float:
    """Wall seconds per call; appends the process's CPU seconds per call to ``cpu`` (load-robust: on a shared
    CPU the wall time also counts the waits for a core)."""
    t, c = time.perf_counter(), time.process_time()
    for _ in range(iters):
        step()
    if cpu is not None:
        cpu.append((time.process_time() - c) / iters)
    return (time.perf_counter() - t) / iters


def make_trainer(world, runs, extra=(), out=None):
    cfg = load_config("q_cirl_implicit", [f"world={world}", f"runs={runs}"] + list(extra))
    cmdp, expert, demos, info = prepare(cfg)
    return build_trainer(cfg, cmdp, expert, demos, out or tempfile.mkdtemp(prefix="cirl_bench_q_")), cmdp, cfg, info


def make_trainer_sgda(world, runs):
    cfg = load_config("sgda_cirl", [f"world={world}", f"runs={runs}"] + QUIET)
    cmdp, expert, demos, _ = prepare(cfg)
    return build_trainer(cfg, cmdp, expert, demos, tempfile.mkdtemp(prefix="cirl_bench_q_"))


def expert_trajectories(tr) -> list[np.ndarray]:
    """Run 0's demonstrations as the thesis's buffer rows ``(s, a, s', d)``, one array per trajectory."""
    d = tr.expert_data.demos[0]
    cols = [d.get(k).reshape(d.batch_size[0], -1).numpy() for k in
            ("observation", "action", ("next", "observation"), ("next", "terminated"))]
    mask = d.get("mask").numpy() if "mask" in d.keys() else np.ones(cols[0].shape, dtype=bool)
    rows = np.stack([c.astype(np.int64) for c in cols], axis=-1)          # [N, T, 4]
    return [rows[i][mask[i]] for i in range(rows.shape[0]) if mask[i].any()]


def make_baseline(tr, cmdp, cfg, seed=0, gym_env=True):
    """The thesis-style Q-CIRL loop on the same world, demonstrations and step sizes (Table B.1's sampling);
    ``gym_env=False`` samples with an inline numpy sampler instead of the Gymnasium env (a leaner loop)."""
    kw = cfg.loss.q_kwargs
    return ThesisStyleQCIRL(
        P=cmdp.P.numpy(), nu0=cmdp.nu0.numpy(), Psi=cmdp.Psi.numpy(), b=cmdp.b.numpy(), terminal=cmdp.terminal.numpy(),
        gamma=cmdp.gamma, beta=float(cfg.beta), eta_qr=float(cfg.optim.eta_q), eta_qc=float(cfg.optim.eta_qc),
        eta_xi=float(cfg.optim.eta_xi), expert=expert_trajectories(tr), alpha=float(kw.get("alpha", 0.5)),
        batch_size=int(cfg.collector.batch_size), max_steps=int(cfg.collector.frames_per_batch), seed=seed,
        env=gym.make(GYM_IDS[Path(cmdp.world.source).name], world=cmdp) if gym_env else None)


def project_recipe(world, iters: int, total: int = 200_000, figures: bool = True) -> dict:
    """The default recipe (its hooks, outputs and figures) for ``iters`` iterations, projected to ``total``."""
    out = tempfile.mkdtemp(prefix="cirl_bench_q_recipe_")
    t0 = time.perf_counter()
    extra = ["hooks.progress=false", f"max_iter={iters}"] + ([] if figures else ["output.figures=false"])
    tr, cmdp, cfg, info = make_trainer(world, 10, extra, out=out)
    setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    tr.run()
    run = time.perf_counter() - t1
    t2 = time.perf_counter()
    write_outputs(tr, Path(out), info)
    end = time.perf_counter() - t2 + (run - tr.elapsed)
    per_iter = tr.elapsed / max(tr.iterations_run, 1)
    return {"setup": setup, "per_iter": per_iter, "end": end, "total": setup + total * per_iter + end,
            "iters": tr.iterations_run, "evals": len(tr.history.get("iteration", []))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--iters", type=int, default=1000, help="trainer iterations per repeat (the baseline: 1/10)")
    ap.add_argument("--world", default="envs/gridworld_6x6.json")
    ap.add_argument("--project-iters", type=int, default=3000, help="iterations of the recipe run that is projected "
                    "to 200k (0: skip)")
    ap.add_argument("--no-figures", action="store_true", help="the projected run writes no figures (quicker)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    world = args.world
    ours = {R: make_trainer(world, R, QUIET)[0] for R in (10, 1)}
    sgda = make_trainer_sgda(world, 10)
    tr, cmdp, cfg, _ = make_trainer(world, 1, QUIET)
    base, lean = make_baseline(tr, cmdp, cfg), make_baseline(tr, cmdp, cfg, gym_env=False)
    loops = {10: ours[10].step, 1: ours[1].step, "sgda": sgda.step, "thesis": base.update, "lean": lean.update}
    per = {10: 10, 1: 1, "sgda": 10, "thesis": 1, "lean": 1}
    n_iter = {k: (args.iters if k in (10, 1, "sgda") else max(args.iters // 10, 20)) for k in loops}
    for k, f in loops.items():
        time_loop(f, 20)
    times = {k: [] for k in loops}
    cpu = {k: [] for k in loops}
    for _ in range(args.repeats):  # interleaved, so load changes hit all of them
        for k, f in loops.items():
            times[k].append(time_loop(f, n_iter[k], cpu[k]) / per[k])
            cpu[k][-1] /= per[k]
    med = {k: statistics.median(v) for k, v in times.items()}

    def ratio(k, ref):
        return statistics.median([b / o for o, b in zip(times[k], times[ref], strict=True)])

    for R in (10, 1):
        print(f"Q-CIRL {Path(world).stem:14s} R={R:<3d} ours {med[R] * 1e3:7.4f} ms/run-iter | thesis-style (gym env, "
              f"autograd IQ-Learn) {med['thesis'] * 1e3:6.3f} ms/iter x{ratio(R, 'thesis'):5.1f} | lean numpy loop "
              f"{med['lean'] * 1e3:6.3f} ms/iter x{ratio(R, 'lean'):5.1f}  (medians of {args.repeats}; "
              f"min {min(times[R]) * 1e3:.4f}, max {max(times[R]) * 1e3:.4f}; CPU time {statistics.median(cpu[R]) * 1e3:.4f} "
              f"vs {statistics.median(cpu['thesis']) * 1e3:.3f}, x{statistics.median(cpu['thesis']) / statistics.median(cpu[R]):.1f})",
              flush=True)
    print(f"reference: SGDA-CIRL default config R=10 in the same loop {med['sgda'] * 1e3:7.4f} ms/run-iter "
          f"(Q-CIRL / SGDA-CIRL = {statistics.median([o / s for o, s in zip(times[10], times['sgda'], strict=True)]):.2f}); "
          f"thesis Table 4.1: Q-CIRL {THESIS_MS} ms/iter (x{THESIS_MS / 1e3 / med[10]:.1f} at R=10)", flush=True)
    if args.project_iters:
        p = project_recipe(world, args.project_iters, figures=not args.no_figures)
        print(f"recipe python recipes/q_cirl.py config=q_cirl_implicit (10 runs x 200k, default hooks): projected {p['total'] / 60:.1f} min = "
              f"set-up {p['setup']:.1f} s + 200k x {p['per_iter'] * 1e3:.3f} ms/iter "
              f"({p['per_iter'] * 1e3 / 10:.4f} ms/run-iter with hooks, from {p['iters']} iterations, "
              f"{p['evals']} evaluations) + end {p['end']:.1f} s{' (no figures)' if args.no_figures else ''}", flush=True)
    print("\ntargets: Q-CIRL <= 0.1 ms/run-iter and >= 15x the thesis-style loop at R=10 (6x6)")


if __name__ == "__main__":
    main()
