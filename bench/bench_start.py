"""Start-up of the default job (issue #11): ``python bench/bench_start.py [--repeats 3] [--skip-start]``.

Prints, old (the former ``TabularCollector`` stream, kept below as :func:`old_simulated_occupancy`) against
new (:func:`cirl_rl.tabular.collectors.simulated_occupancy`), interleaved, medians over ``--repeats``:

1. ``simulated_occupancy`` on the default job's dual target: the cloned expert of the default
   ``recipes/sgda_cirl.py`` (10 runs), ``expert.cloned_transitions = 2M`` per run, ``max_steps = 100``:
   seconds per call, and each estimate's L1 error to the exact truncated occupancy of the cloned policy
   (:func:`truncated_occupancy`), mean over the runs; call ``i`` uses seed ``i`` for both;
2. the cold-start time of ``recipes/sgda_cirl.py`` (default config) to its first iteration, measured after
   the imports (torch, TorchRL, cirl_rl) with ``CIRL_RL_CACHE=off``, in a fresh process per repeat, and how
   much of it ``simulated_occupancy`` took.

The machine is shared: timings move with the load; the ratio of the interleaved medians is the figure.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def old_simulated_occupancy(cmdp, pi, n_transitions: int, max_steps, seed: int, n_envs: int, frames: int):
    """The former ``collectors._simulated_occupancy`` (before issue #11), verbatim: ``n_envs`` auto-resetting
    ``TabularCollector`` envs per run stream ``frames``-step batches; after a warm-up of ``2 * max_steps``
    steps (at least 200) the renewal ratio over the next ``n_transitions`` transitions per run."""
    import torch

    from cirl_rl.model.estimation import empirical_occupancy
    from cirl_rl.tabular.collectors import TabularCollector

    R = list(pi.shape[:-2])
    n_envs, frames = max(1, min(int(n_envs), int(n_transitions))), int(frames)
    col = TabularCollector(cmdp, pi, batch_size=[*R, n_envs], frames_per_batch=frames, max_steps=max_steps,
                           seed=seed, minimal=True, track_traj_ids=False)
    warm = -(-max(200, 2 * (int(max_steps) if max_steps is not None else 100)) // frames)
    for _ in range(warm):
        col.rollout()
    bound = (int(max_steps) if max_steps is not None else 10 ** 9) + 1
    total, starts = 0.0, 0
    for _ in range(max(1, -(-int(n_transitions) // (n_envs * frames)))):
        td = col.rollout()
        mu, n0 = empirical_occupancy(td, cmdp.n_states, cmdp.n_actions, cmdp.gamma, step_bound=bound,
                                     normalise=False)
        total = total + mu
        starts = starts + n0.to(torch.float64)
    if not bool((torch.as_tensor(starts) > 0).all()):
        raise ValueError("simulated_occupancy: a run saw no episode start")
    return total / torch.as_tensor(starts)[..., None, None]


def truncated_occupancy(cmdp, pi, T: int):
    """The exact expectation of the estimator, ``mu[*R, S, A]``: ``(1 - gamma) sum_{t < T} gamma^t Pr(s_t, a_t,
    not yet in an exit)`` plus ``gamma^(t+1) Pr(enter exit s at step t) / A`` on the exits."""
    import torch

    P, g, term = cmdp.P.double(), float(cmdp.gamma), cmdp.terminal
    pi = pi.double()
    d = cmdp.nu0.double().expand(pi.shape[:-1]).clone()
    mu = torch.zeros_like(pi)
    for t in range(T):
        joint = d.unsqueeze(-1) * pi
        mu += (1 - g) * g ** t * joint
        nxt = torch.einsum("...sa,sap->...p", joint, P)
        mu += (g ** (t + 1) * nxt * term).unsqueeze(-1) / cmdp.n_actions
        d = nxt * ~term
    return mu


def default_target_inputs():
    """The default job's CMDP, its cloned expert policy ``[10, S, A]`` and the settings ``expert_target`` uses."""
    from cirl_rl.app.experiment import prepare
    from cirl_rl.core.config import load_config
    from cirl_rl.model.estimation import cloned_policy

    cfg = load_config("sgda_cirl", [])
    cmdp, _, demos, _ = prepare(cfg)
    pi_hat = cloned_policy(demos, cmdp.n_states, cmdp.n_actions)
    return cmdp, pi_hat, int(cfg.expert.cloned_transitions), int(cfg.collector.max_steps)


def bench_occupancy(repeats: int) -> None:
    from cirl_rl.tabular import collectors

    cmdp, pi, n, T = default_target_inputs()
    exact = truncated_occupancy(cmdp, pi, T)
    print(f"simulated_occupancy, default job: {pi.shape[0]} runs x {n} transitions, max_steps={T}, "
          f"{repeats} calls each (seed = call index), interleaved")
    res = {"old": ([], []), "new": ([], [])}
    for i in range(repeats):
        for name, fn in (("old", old_simulated_occupancy), ("new", collectors._simulated_occupancy)):
            t0 = time.perf_counter()
            mu = fn(cmdp, pi, n, T, i, 10000, 10)
            dt = time.perf_counter() - t0
            l1 = float((mu - exact).abs().sum((-1, -2)).mean())
            res[name][0].append(dt)
            res[name][1].append(l1)
            print(f"  {name} seed {i}: {dt:7.3f} s   mean L1 to the exact truncated occupancy {l1:.5f}", flush=True)
    mo, mn = statistics.median(res["old"][0]), statistics.median(res["new"][0])
    print(f"  median: old {mo:.3f} s, new {mn:.3f} s, speed-up {mo / mn:.1f}x; "
          f"{pi.shape[0] * n / mn / 1e6:.1f}M transitions/s new")
    print(f"  L1 error, mean over runs and seeds: old {statistics.fmean(res['old'][1]):.5f}, "
          f"new {statistics.fmean(res['new'][1]):.5f}")


def _child(which: str) -> None:
    """One cold start: the imports, then the default recipe until its first iteration begins."""
    t_imp = time.perf_counter()
    import importlib.util

    import cirl_rl.core.trainer as trainer_mod
    import cirl_rl.tabular.collectors as collectors

    spec = importlib.util.spec_from_file_location("sgda_recipe", ROOT / "recipes" / "sgda_cirl.py")
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    t0 = time.perf_counter()
    sim = collectors._simulated_occupancy if which == "new" else old_simulated_occupancy
    spent = []

    def timed_sim(*args):
        ts = time.perf_counter()
        out = sim(*args)
        spent.append(time.perf_counter() - ts)
        return out

    collectors._simulated_occupancy = timed_sim
    reached = []

    class Reached(Exception):
        pass

    def first_step(self):
        reached.append(time.perf_counter())
        raise Reached

    trainer_mod.CIRLTrainer.step = first_step
    with tempfile.TemporaryDirectory() as d:
        try:
            recipe.main(["max_iter=1", f"output.dir={d}/out", "hooks.progress=false", "hooks.tensorboard=false"])
        except Reached:
            pass
    print(json.dumps({"imports_s": t0 - t_imp, "first_iteration_s": reached[0] - t0, "simulated_s": sum(spent)}))


def bench_start(repeats: int) -> None:
    env = {**os.environ, "CIRL_RL_CACHE": "off", "PYTHONPATH": str(ROOT)}
    print(f"cold start of recipes/sgda_cirl.py to its first iteration (CIRL_RL_CACHE=off, fresh process, "
          f"after the imports), {repeats} each, interleaved")
    res = {"old": [], "new": []}
    for _ in range(repeats):
        for which in ("old", "new"):
            p = subprocess.run([sys.executable, __file__, "--child", which], env=env, cwd=ROOT,
                               capture_output=True, text=True, check=True)
            r = json.loads(p.stdout.strip().splitlines()[-1])
            res[which].append(r)
            print(f"  {which}: {r['first_iteration_s']:6.2f} s to the first iteration "
                  f"(simulated_occupancy {r['simulated_s']:.2f} s; imports {r['imports_s']:.1f} s)", flush=True)
    for which in ("old", "new"):
        med = statistics.median(r["first_iteration_s"] for r in res[which])
        sim = statistics.median(r["simulated_s"] for r in res[which])
        print(f"  median {which}: {med:.2f} s to the first iteration, of which simulated_occupancy {sim:.2f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-start", action="store_true", help="only the simulated_occupancy comparison")
    ap.add_argument("--skip-occupancy", action="store_true", help="only the cold start")
    ap.add_argument("--child", choices=["old", "new"], help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        _child(a.child)
        return
    os.environ["CIRL_RL_CACHE"] = "off"
    import torch

    torch.set_num_threads(1)
    if not a.skip_occupancy:
        bench_occupancy(a.repeats)
    if not a.skip_start:
        bench_start(a.repeats)


if __name__ == "__main__":
    main()
