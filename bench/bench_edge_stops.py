"""Where a SAC-CIRL checkpoint's runs end: exits, stops at the map's edge, time-outs, by start cell, with a figure.

    python bench/bench_edge_stops.py outputs/sac_cirl/<stamp>/checkpoint.pt                # every run, 1000 episodes
    python bench/bench_edge_stops.py CKPT --runs 2 --episodes 500 --seed 3 --out bench_out/stops

Each run's actor (its mode, what the robot runs) drives ``--episodes`` episodes of the env it was trained in, from
the world's start distribution. The table gives, per run, the share of episodes that reached an exit, that the
supervisor stopped at the map's edge (``off_map``), and that timed out; then the start cells whose episodes stop
most often, as ``start -> stop cell: stops / episodes from that start``. With ``--out``, ``edge_stops.png`` draws
up to ``--paths`` stopped episodes of each run over the map (start: circle, stop: square), and ``summary.json``
holds the counts.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def run_outcomes(ck: Path, run: int, episodes: int, seed: int) -> dict:
    """One run's episodes: outcome shares, stops by (start cell, stop cell), and the stopped paths ``[T, 2]``."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from cirl_rl.continuous.policy_io import load_continuous_policy
    from cirl_rl.continuous.rollouts import _make_env, rollout

    pol = load_continuous_policy(ck, run=run)
    env = _make_env(pol.world, pol.params, (1, episodes), "cpu", seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = rollout(env, pol.actor, pol.params.max_steps)[0]
    n = torch.arange(episodes)
    last = td["mask"].long().sum(-1) - 1
    nxt = td["next"]
    off = nxt["off_map"][n, last].reshape(-1)
    term = nxt["terminated"][n, last].reshape(-1)
    start, end = td["cell"][:, 0], nxt["cell"][n, last]
    starts = Counter(int(s) for s in start)
    stops = Counter((int(a), int(b)) for a, b in zip(start[off], end[off]))
    paths = [td["pose"][i, : int(last[i]) + 1, :2].numpy() for i in off.nonzero().flatten().tolist()]
    return {"run": run, "success": float((term & ~off).float().mean()), "off_map": float(off.float().mean()),
            "timeout": float((~term).float().mean()),
            "stops": [{"start": a, "stop": b, "n": k, "episodes_from_start": starts[a]}
                      for (a, b), k in stops.most_common()],
            "paths": paths, "world": pol.world}


def torch_state(ck: Path) -> dict:
    """The checkpoint's actor weights ``state.policy`` (every tensor ``[R, ...]``); InputError naming the file."""
    from cirl_rl.continuous.policy_io import load_continuous_policy
    from cirl_rl.core.io import torch_load

    load_continuous_policy(ck, run=0)                                    # its checks and messages
    return torch_load(Path(ck), "training checkpoint")["state"]["policy"]


def draw(results: list[dict], path: Path, max_paths: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cirl_rl.model.plotting import plot_trajectory, plot_world

    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 4.4), squeeze=False)
    for ax, res in zip(axes[0], results):
        plot_world(res["world"], ax=ax, title=f"run {res['run']}: stopped {res['off_map']:.3f}, "
                                              f"exit {res['success']:.3f}")
        for xy in res["paths"][:max_paths]:
            plot_trajectory(ax, res["world"], xy, colour="#d62728", linewidth=1.0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--runs", type=int, nargs="*", default=None, help="runs to drive (default: all)")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--top", type=int, default=5, help="start cells listed per run")
    p.add_argument("--paths", type=int, default=40, help="stopped paths drawn per run")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    from cirl_rl.continuous.policy_io import load_continuous_policy
    from cirl_rl.core.io import InputError

    try:                                          # the file's errors (missing, not a checkpoint, a run) before any rollout
        R = int(next(iter(torch_state(a.checkpoint).values())).shape[0])
        runs = a.runs if a.runs else list(range(R))
        for r in runs:
            load_continuous_policy(a.checkpoint, run=r)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    results = [run_outcomes(a.checkpoint, r, a.episodes, a.seed) for r in runs]
    print(f"{a.checkpoint}: {a.episodes} episodes per run, the actor's mode")
    print(f"{'run':>4s} {'exit':>7s} {'stopped':>8s} {'timeout':>8s}  most stops (start -> stop: stops / episodes)")
    for res in results:
        top = ", ".join(f"{s['start']}->{s['stop']}: {s['n']}/{s['episodes_from_start']}" for s in res["stops"][:a.top])
        print(f"{res['run']:4d} {res['success']:7.3f} {res['off_map']:8.3f} {res['timeout']:8.3f}  {top or '-'}")
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        draw(results, a.out / "edge_stops.png", a.paths)
        (a.out / "summary.json").write_text(json.dumps(
            [{k: v for k, v in r.items() if k not in ("paths", "world")} for r in results], indent=1))
        print(f"figure: {a.out / 'edge_stops.png'}")
    return results


if __name__ == "__main__":
    main()
