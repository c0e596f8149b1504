"""Runs the lab graph (``cirl_rl_robot.lab_graph``) and rollout nodes as real ROS 2 processes, and reads back what happened.

Each :class:`LabRun` has its own ``ROS_DOMAIN_ID`` and stays on localhost (``ROS_AUTOMATIC_DISCOVERY_RANGE``); every
process has a time limit and is killed at the end. The graph's JSON-lines log is the ground truth: the true poses
and wheel commands at 50 Hz, the goals and the watchdog's state changes.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
ENV = ROOT / ".ros" / "env.sh"
LAB = ROOT / "envs" / "lab_maze.json"


@dataclass
class Truth:
    """The graph's log of one robot."""

    t: np.ndarray
    xy: np.ndarray
    motor: np.ndarray
    events: list[tuple[float, str]] = field(default_factory=list)
    switches: list[tuple[float, str]] = field(default_factory=list)  # (exact time, "wheels zero" | "wheels on")

    def at(self, t: float) -> np.ndarray:
        return self.xy[min(len(self.t) - 1, int(np.searchsorted(self.t, t)))]

    def travel_after(self, t: float) -> float:
        """Largest distance from the pose at ``t`` reached after ``t`` (m)."""
        p = self.at(t)
        after = self.xy[self.t >= t]
        return float(np.max(np.hypot(*(after - p).T))) if len(after) else 0.0

    def zero_after(self, t: float) -> float | None:
        """Seconds from ``t`` until the motor node applied a zero and the wheels stayed stopped (the graph's exact
        ``wheels zero`` / ``wheels on`` events); None if they never stop."""
        changes = [(at, e) for at, e in self.switches if at >= t]
        if changes:
            if changes[-1][1] != "wheels zero":
                return None
            return float(changes[-1][0] - t)
        before = [e for at, e in self.switches if at < t]
        if before and before[-1] == "wheels zero":
            return 0.0
        return self._zero_after_rows(t)

    def _zero_after_rows(self, t: float) -> float | None:
        """From the 50 Hz rows (a log without switch events)."""
        idx = np.flatnonzero(self.t >= t)
        moving = np.flatnonzero(np.any(self.motor[idx] != 0.0, axis=1))
        if len(idx) == 0 or (len(moving) and moving[-1] == len(idx) - 1):
            return None
        k = idx[moving[-1] + 1] if len(moving) else idx[0]
        return float(self.t[k] - t)


class LabRun:
    """One lab graph and its rollout nodes, on domain ``domain``. Use as a context manager."""

    def __init__(self, tmp: Path, domain: int, robots: dict[int, tuple[float, float, float]], *,
                 watchdog: str = "inproc", pc_latency=(0.0, 0.0), mpc_pose_latency=(0.0, 0.0),
                 discovery_port: int | None = None, graph_args: tuple[str, ...] = ()):
        self.tmp, self.domain, self.robots = Path(tmp), int(domain), robots
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.log = self.tmp / "graph.jsonl"
        self.env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                    "PYTHONUNBUFFERED": "1"}
        self.env.pop("ROS_LOCALHOST_ONLY", None)
        self.procs: list[subprocess.Popen] = []
        if discovery_port is not None:
            self.env["ROS_DISCOVERY_SERVER"] = f"127.0.0.1:{discovery_port}"
            self._start([str(Path(sys.executable).parent / "fast-discovery-server"), "-i", "0", "-l", "127.0.0.1", "-p", str(discovery_port)],
                        "discovery")
            time.sleep(0.5)
        args = [sys.executable, "-m", "cirl_rl_robot.lab_graph", "--log", str(self.log), "--watchdog", watchdog,
                "--pc-latency", *map(str, pc_latency), "--mpc-pose-latency", *map(str, mpc_pose_latency),
                "--duration", "300", *graph_args]
        for rid, (x, y, yaw) in robots.items():
            args += ["--robot", f"{rid}:{x},{y},{yaw}"]
        self.graph = self._start(args, "graph")
        self.nodes: dict[int, subprocess.Popen] = {}

    def _start(self, argv: list[str], name: str) -> subprocess.Popen:
        out = open(self.tmp / f"{name}.out", "w")
        cmd = f"source {ENV} && exec " + " ".join(_q(a) for a in argv)
        p = subprocess.Popen(["bash", "-c", cmd], stdout=out, stderr=subprocess.STDOUT, env=self.env, cwd=ROOT,
                             start_new_session=True)
        self.procs.append(p)
        return p

    def start_watchdog(self, rid: int) -> subprocess.Popen:
        return self._start([sys.executable, "-m", "cirl_rl_robot.watchdog_node", "--ros-args", "-p",
                            f"robot_id:={rid}"], f"watchdog{rid}")

    def start_node(self, rid: int, checkpoint: Path, world: Path = LAB, **params) -> subprocess.Popen:
        P = {"checkpoint": str(checkpoint), "world": str(world), "robot_id": rid, "display": "off",
             "markers": False, "out_dir": str(self.tmp / "runs"), "watch_policy": False, **params}
        argv = [sys.executable, "-m", "cirl_rl_robot.node", "--ros-args"]
        for k, v in P.items():
            argv += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        p = self._start(argv, f"node{rid}")
        self.nodes[rid] = p
        return p

    def wait(self, rid: int, timeout: float = 90.0) -> int:
        return self.nodes[rid].wait(timeout=timeout)

    def signal(self, rid: int, sig: int) -> float:
        t = time.time()
        os.killpg(self.nodes[rid].pid, sig)  # bash exec'd into python: the group is the node
        return t

    def node_out(self, rid: int) -> str:
        return (self.tmp / f"node{rid}.out").read_text()

    def summary(self, rid: int) -> dict:
        found = sorted((self.tmp / "runs").glob(f"W{rid}_*/summary.json"))
        assert found, f"no summary.json of W{rid}:\n{self.node_out(rid)[-3000:]}"
        return json.loads(found[-1].read_text())

    def run_dir(self, rid: int) -> Path:
        return sorted((self.tmp / "runs").glob(f"W{rid}_*"))[-1]

    def truth(self, rid: int) -> Truth:
        rows = [json.loads(line) for line in self.log.read_text().splitlines() if line.strip()]
        mine = [r for r in rows if r.get("id") == rid]
        poses = [r for r in mine if "x" in r]
        return Truth(np.array([r["t"] for r in poses]), np.array([[r["x"], r["y"]] for r in poses]),
                     np.array([[r["r"], r["l"]] for r in poses]),
                     [(r["t"], r["event"]) for r in mine if "event" in r],
                     [(r["at"], r["event"]) for r in mine if "at" in r])

    def wait_for(self, cond, timeout: float, what: str) -> None:
        t0 = time.time()
        while time.time() - t0 < timeout:
            if cond():
                return
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")

    def moving(self, rid: int) -> bool:
        try:
            tr = self.truth(rid)
        except (json.JSONDecodeError, FileNotFoundError):
            return False
        return len(tr.motor) > 0 and bool(np.any(tr.motor[-1] != 0.0))

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _q(s: str) -> str:
    return "'" + str(s).replace("'", "'\"'\"'") + "'"


def cell_pose(world, cell, yaw: float = 0.0) -> tuple[float, float, float]:
    x, y = world.cell_to_metres(*cell)
    return float(x), float(y), float(yaw)


def true_cells_at_ends(world, truth: Truth, times) -> list[tuple[int, int] | None]:
    """The robot's true cell at each of ``times`` (the recorded moves' ends)."""
    return [world.metres_to_cell(*truth.at(t)) for t in times]


def dist(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def continuous_checkpoint(path: Path, world, v_loc: float = 3.0, w_loc: float = 0.0) -> Path:
    """A checkpoint-shaped file (what recipes/sac_cirl.py writes) whose actor's mode is a constant twist:
    the last layer's weight is zero and its bias puts (loc_v, loc_omega) at (v_loc, w_loc), so the
    TanhNormal mode is (v_max tanh(v_loc), omega_max tanh(w_loc))."""
    from cirl_rl.continuous.networks import make_actor
    from cirl_rl.continuous.unicycle import UnicycleParams

    p = UnicycleParams()
    low = torch.tensor([-p.v_max, -p.omega_max], dtype=torch.float32)
    actor = make_actor(1, 4, low, -low, 16, 1)
    st = {k: v.detach().clone() for k, v in actor.state_dict().items()}
    last = sorted(k for k in st if k.endswith(".weight"))[-1]
    st[last].zero_()
    bias = st[last[: -len("weight")] + "bias"]
    bias.zero_()
    bias[..., 0], bias[..., 1] = v_loc, w_loc
    env = {"dt": p.dt, "v_max": None, "omega_max": p.omega_max, "noise_rel": p.noise_rel, "noise_abs": p.noise_abs,
           "max_steps": p.max_steps, "gamma": None, "solid": [], "start_jitter": 0.0}
    torch.save({"format": "cirl_rl.checkpoint/1", "config": {"algorithm": "sac", "env": env,
                                                             "sac": {"hidden": 16, "depth": 1}},
                "world": world.to_dict(), "fingerprint": world.fingerprint(), "state": {"policy": st}}, path)
    return path


# the acceptance starts: short expert paths (2-3 moves) spread over the lab maze's rooms
ACCEPTANCE_STARTS = [(13, 15), (14, 14), (14, 16), (1, 13), (1, 15), (2, 14), (5, 2), (4, 1), (6, 1), (10, 28),
                     (9, 29), (11, 29)]


def run_batch(tmp: Path, domain: int, world, checkpoint: Path, starts, mode: str, *, stop_every: int = 2,
              stop_after: float = 0.9, wifi=(0.02, 0.08)) -> list[dict]:
    """One lab graph with a robot per start, one rollout node each; every ``stop_every``-th robot gets an operator
    stop ``stop_after`` s after its wheels first turn. Returns one row per episode with the measured figures."""
    robots = {k + 1: cell_pose(world, c) for k, c in enumerate(starts)}
    stops = [f"{rid}:{stop_after}" for rid in robots if stop_every and (rid - 1) % stop_every == 1]
    graph_args = tuple(a for s in stops for a in ("--stop-after", s))
    rows = []
    with LabRun(tmp, domain, robots, pc_latency=wifi, mpc_pose_latency=wifi, graph_args=graph_args) as run:
        for rid in robots:  # one at a time: 4 nodes importing torch at once starve a 2-core machine's timers
            run.start_node(rid, checkpoint, mode=mode)
            run.wait_for(lambda: "rollout of" in run.node_out(rid) or run.nodes[rid].poll() is not None, 60,
                         f"W{rid}'s node to start")
        for rid in robots:
            run.wait(rid, 120)
        constrained = world.constraint_masks().any(-1)
        for rid, start in zip(robots, starts):
            s, tr = run.summary(rid), run.truth(rid)
            cells = {world.metres_to_cell(x, y) for x, y in tr.xy}
            entered = sorted(c for c in cells if c is None or constrained[world.state_index(*c)])
            travel = tr.travel_after(s["stop"]["time"]) if s["stop"] else None
            rows.append({"mode": mode, "start": list(start), "outcome": s["outcome"], "steps": s["steps"],
                         "stop": s["stop"]["reason"] if s["stop"] else None, "travel_after_stop_m": travel,
                         "entered_constrained": entered, "not_arrived": len(s["moves_not_arrived"]),
                         "cancel_accepted": s["cancel_accepted"], "rc": run.nodes[rid].returncode})
    return rows
