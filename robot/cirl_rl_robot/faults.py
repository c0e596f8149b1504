"""The fault suite: many simulated episodes on the lab model with a lossy, jittery pose link.

Each episode runs :func:`~cirl_rl_robot.sim.run_sim_rollout` on :meth:`SimModel.lab` (the MPC
server rejects cancels and runs goals to their last timestamp, the motor node has no watchdog,
the identified wheels) and measures:

* ``entered``: cells of the robot's *true* path that are constrained (walls) or off the map;
* ``travel_after_stop_m``: how far the true robot went after a stop was decided;
* ``lost_steps``: recorded transitions missing from (or differing in) the file on disk;
* ``killed_ok``: a copy of the file taken mid-episode -- what a ``kill -9`` at that moment leaves,
  since every save is an atomic rename -- loads, is marked ``in_progress`` and holds the steps
  recorded until then.

``python bench/bench_robot_faults.py`` prints the numbers; ``tests/robot/test_robot_faults.py``
asserts them.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cirl_rl import torch_load
from cirl_rl.model.world import World

from .rollout import RolloutConfig
from .sim import SimModel, run_sim_rollout

__all__ = ["fault_starts", "run_episode", "run_fault_suite"]


def fault_starts(world: World, n: int, seed: int = 123) -> list[tuple[int, int]]:
    """``n`` distinct free, non-exit start cells, drawn with ``seed``."""
    free = np.flatnonzero(world.free_mask() & ~world.exit_mask())
    return [world.cell_of_state(int(s)) for s in np.random.default_rng(seed).choice(free, n, replace=False)]


def _file_matches(path: Path, mem) -> int:
    """Recorded steps missing from the file, or all of them when the file's tensors differ (no step: no file)."""
    T = len(mem["observation"][0]) if mem.batch_size[1] else 0
    if not path.exists():
        return T
    data = torch_load(path, "rollout file")
    if data["batch_size"][1] != T:
        return abs(T - int(data["batch_size"][1]))
    flat = mem.flatten_keys(".")
    same = set(data["demos"]) == set(flat.keys()) and all(torch.equal(data["demos"][k], flat[k]) for k in flat.keys())
    return 0 if same else T


def run_episode(world: World, probs, start, mode: str, greedy: bool, seed: int, out_dir: Path, drop: float = 0.2,
                jitter: float = 0.1, max_steps: int = 40, model: SimModel | None = None,
                operator_stop: tuple[int, float] | None = None) -> dict[str, Any]:
    """One episode (module docstring); ``operator_stop = (step, after)`` requests a stop ``after`` s into
    move ``step`` (the cut-short move with the server still publishing is the hard case)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{mode}_{'greedy' if greedy else 'sampled'}_{seed}_{start[0]}_{start[1]}.pt"
    snap = path.with_suffix(".killed.pt")
    kill_at = 1 + seed % 3  # take the "kill -9" copy once this many steps are on disk
    taken: dict[str, Any] = {}

    def hook(t, agent, robot, link):
        if (operator_stop is not None and agent.step == operator_stop[0] and agent.phase.value == "moving"
                and t - agent.move_start >= operator_stop[1]):
            agent.request_stop("operator stop (fault suite)", t)
        if not taken and agent.step >= kill_at and path.exists():
            shutil.copyfile(path, snap)
            taken.update(steps=agent.step)

    cfg = RolloutConfig(mode=mode, greedy=greedy, max_steps=max_steps)
    res = run_sim_rollout(world, probs, start, cfg, model=model or SimModel.lab(), drop=drop, jitter=jitter,
                          seed=seed, out_path=path, hook=hook)
    s = res.agent.summary()
    rec = res.agent.recorder
    killed_ok = None
    if taken:
        d = torch_load(snap, "rollout file")
        rob = d["config"]["robot"]
        killed_ok = bool(rob["status"] == "in_progress" and rob["truncated"] and d["batch_size"][1] == taken["steps"]
                         and bool(d["demos"]["next.truncated"][0, -1]))
    return {"mode": mode, "policy": "greedy" if greedy else "sampled", "seed": seed, "start": list(start),
            "operator_stop": None if operator_stop is None else list(operator_stop), "outcome": s["outcome"], "stop": None if s["stop"] is None else s["stop"]["reason"], "steps": s["steps"],
            "entered": res.extras["entered_constrained_cells"], "travel_after_stop_m": res.extras["travel_after_stop_m"],
            "lost_steps": _file_matches(path, rec.to_tensordict()), "killed_ok": killed_ok,
            "cancel_rejected": res.extras["cancels_rejected"], "dropped": res.link.dropped / max(1, res.link.sent),
            "states": rec.states().tolist()}


def run_fault_suite(world: World, policies: dict[str, tuple[Any, bool]], out_dir: Path, n_starts: int = 12,
                    modes=("mpc", "wheels"), seeds=(0,), operator_stops: bool = True, **kw) -> list[dict[str, Any]]:
    """Every (policy, mode, start, seed) episode; ``policies`` maps a name to ``(probs [S, A], greedy)``.

    With ``operator_stops``, every other start gets a stop request in the middle of one of its first
    moves (at a time that varies over the move), on top of the faults."""
    rows = []
    starts = fault_starts(world, n_starts)
    for name, (probs, greedy) in policies.items():
        for mode in modes:
            for k, start in enumerate(starts):
                for seed in seeds:
                    t0 = time.perf_counter()
                    op = (k % 3, 0.05 + (0.37 * k + 0.5 * seed) % 1.9) if operator_stops and k % 2 else None
                    row = run_episode(world, probs, start, mode, greedy, 1000 * seed + k, out_dir / name,
                                      operator_stop=op, **kw)
                    row.update(name=name, wall_s=time.perf_counter() - t0)
                    rows.append(row)
    return rows
