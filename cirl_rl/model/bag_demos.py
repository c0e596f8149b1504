"""Demonstrations from a ROS 2 bag (rosbag2): the motion-capture poses become cell transitions.

A bag recorded in the lab -- by the robot layer's rollout node (``robot/``, which writes one per
rollout) or by ``ros2 bag record /mocap_node/SycaBot_W1/pose`` while someone drives a robot --
is read with the pure-Python ``rosbags`` package (no ROS needed) and turned into the
demonstrations layout of :mod:`cirl_rl.model.demos` (``[N, T]``, the simulator's TensorDict keys), so
``python recipes/sgda_cirl.py world=envs/lab_maze.json expert.demos=<bag> expert.target=empirical``
trains from it (``load_demonstrations`` dispatches a bag to :func:`load_bag_demonstrations`).

How poses become steps:

* the pose topic is the bag's ``geometry_msgs/msg/PoseStamped`` topic (one robot per bag);
* each pose goes to its cell with ``World.metres_to_cell``, the map the robot layer uses;
* a cell counts as entered once ``min_dwell`` consecutive poses lie in it (mocap noise on a cell
  border does not make steps);
* consecutive entered cells ``c, c'`` that are one action apart make the step ``(s, a, s')``;
  any other jump (a diagonal, or cells skipped during a pose outage) ends the episode there
  (truncated) and a new one starts at ``c'``; entering an exit ends it (terminated), and the
  next episode starts when the robot is next seen in a non-exit cell;
* the position of a step is the first pose seen in its cell, ``("next", "position")`` the first
  pose in the next cell.

A bag written by the rollout node also holds a ``std_msgs/msg/String`` topic ``/cirl_W{id}/meta``
with the world's fingerprint; it is checked against the world, as for any demonstrations file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from .world import World

__all__ = ["episode_tensordict", "exit_tails", "is_rosbag2", "load_bag_demonstrations", "pose_trace",
           "trace_to_steps"]

POSE_TYPE = "geometry_msgs/msg/PoseStamped"


def is_rosbag2(path: str | Path) -> bool:
    """A rosbag2 folder (``metadata.yaml`` inside) or a single ``.db3`` / ``.mcap`` file."""
    p = Path(path)
    return (p.is_dir() and (p / "metadata.yaml").exists()) or p.suffix in (".db3", ".mcap")


def exit_tails(world: World) -> tuple[torch.Tensor, torch.Tensor]:
    """``(r_tail [S], psi_tail [S, K])``: ``gamma / (1 - gamma) * mean_a`` of the reward / cost on exits, else 0."""
    g = world.gamma / (1.0 - world.gamma)
    ex = torch.as_tensor(world.exit_mask())
    r = torch.as_tensor(world.reward(), dtype=torch.float64).mean(-1)
    psi = torch.as_tensor(world.constraint_masks(), dtype=torch.float64)
    return torch.where(ex, g * r, 0.0), torch.where(ex.unsqueeze(-1), g * psi, 0.0)


def episode_tensordict(world: World, s, a, s2, position, next_position, terminated, truncated: bool) -> TensorDict:
    """``[1, T]`` TensorDict of one episode in the simulator's layout (``TabularEnv`` with positions).

    ``s, a, s2`` are ``[T]`` ints, ``position, next_position`` ``[T, 2]`` metres, ``terminated``
    ``[T]`` bools; ``truncated`` flags the last step when it is not terminated.
    """
    T = len(s)
    K = len(world.constraint_ids)
    psi = torch.as_tensor(world.constraint_masks(), dtype=torch.float64)  # [S, K], the same for every action
    r = torch.as_tensor(world.reward(), dtype=torch.float64)              # [S, A]
    r_tail, psi_tail = exit_tails(world)
    s = torch.as_tensor(list(s), dtype=torch.int64).reshape(1, T)
    a = torch.as_tensor(list(a), dtype=torch.int64).reshape(1, T)
    s2 = torch.as_tensor(list(s2), dtype=torch.int64).reshape(1, T)
    term = torch.as_tensor(list(terminated), dtype=torch.bool).reshape(1, T, 1)
    trunc = torch.zeros(1, T, 1, dtype=torch.bool)
    if T and truncated and not bool(term[0, -1, 0]):
        trunc[0, -1, 0] = True
    t = torch.arange(T, dtype=torch.int64).reshape(1, T, 1)
    pos = torch.as_tensor(np.asarray(position, dtype=np.float32).reshape(T, 2)).reshape(1, T, 2)
    pos2 = torch.as_tensor(np.asarray(next_position, dtype=np.float32).reshape(T, 2)).reshape(1, T, 2)
    fs, fs2, fa = s.reshape(-1), s2.reshape(-1), a.reshape(-1)
    cost = (psi[fs] + psi_tail[fs2]).to(torch.float32).reshape(1, T, K)
    reward = (r[fs, fa] + r_tail[fs2]).to(torch.float32).reshape(1, T, 1)
    prev_cost = torch.cat([torch.zeros(1, min(T, 1), K), cost[:, :-1]], dim=1) if T else torch.zeros(1, 0, K)
    false = torch.zeros(1, T, 1, dtype=torch.bool)
    return TensorDict({
        "observation": s, "action": a, "step_count": t, "position": pos, "constraint_cost": prev_cost,
        "done": false.clone(), "terminated": false.clone(), "truncated": false.clone(),
        "mask": torch.ones(1, T, dtype=torch.bool),
        "next": TensorDict({"observation": s2, "position": pos2, "constraint_cost": cost, "reward": reward,
                            "terminated": term, "truncated": trunc, "done": term | trunc, "step_count": t + 1},
                           batch_size=[1, T]),
    }, batch_size=[1, T])


def _reader(path: Path):
    try:
        from rosbags.highlevel import AnyReader
    except ImportError as e:  # pragma: no cover - a declared dependency
        raise ImportError(f"{path}: reading a ROS 2 bag needs the 'rosbags' package; pip install rosbags") from e
    return AnyReader([path])


def pose_trace(path: str | Path, topic: str | None = None) -> tuple[np.ndarray, str, list[dict]]:
    """``([N, 4] t, x, y, yaw, topic, meta)``: the poses of the bag's PoseStamped topic, in receipt order.

    ``t`` is the header stamp in seconds; ``meta`` the JSON records of any ``/cirl_*/meta`` topic.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such bag; give the rosbag2 folder (the one holding metadata.yaml)")
    try:
        reader = _reader(path)
        reader.open()
    except ImportError:
        raise
    except Exception as e:
        raise ValueError(f"{path}: cannot be read as a ROS 2 bag ({type(e).__name__}: {e}); an interrupted "
                         f"recording may need `ros2 bag reindex {path}` first") from None
    try:
        poses = [c for c in reader.connections if c.msgtype == POSE_TYPE]
        if topic is not None:
            poses = [c for c in poses if c.topic == topic]
        topics = sorted({c.topic for c in poses})
        if len(topics) != 1:
            have = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
            raise ValueError(f"{path}: needs exactly one {POSE_TYPE} topic{'' if topic is None else ' ' + topic} "
                             f"to make demonstrations, found {topics or 'none'} among {have}; record one robot's "
                             f"mocap pose topic per bag (ros2 bag record /mocap_node/SycaBot_W1/pose)")
        rows = []
        for conn, _, raw in reader.messages(connections=poses):
            m = reader.deserialize(raw, conn.msgtype)
            q = m.pose.orientation
            yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
            rows.append((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.pose.position.x, m.pose.position.y, yaw))
        meta = []
        metas = [c for c in reader.connections if c.topic.endswith("/meta") and c.msgtype == "std_msgs/msg/String"]
        for conn, _, raw in (reader.messages(connections=metas) if metas else ()):  # [] would mean all
            try:
                meta.append(json.loads(reader.deserialize(raw, conn.msgtype).data))
            except (ValueError, TypeError):
                pass
    finally:
        reader.close()
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4), topics[0], meta


def trace_to_steps(world: World, trace: np.ndarray, min_dwell: int = 2) -> list[dict[str, Any]]:
    """Episodes of ``(s, a, s')`` steps from a ``[N, 4]`` pose trace (module docstring for the rules).

    Returns a list of episodes, each ``{"s", "a", "s2", "position", "next_position", "terminated",
    "truncated"}`` (lists of length ``T >= 1``).
    """
    exits = world.exit_mask()
    moves = {tuple(int(v) for v in d): k for k, d in enumerate(world.actions)}
    cells: list[tuple[tuple[int, int], tuple[float, float]]] = []  # confirmed cells, with their first pose
    run_cell, run_n, run_first = None, 0, None
    for _, x, y, _ in trace:
        c = world.metres_to_cell(float(x), float(y)) if math.isfinite(x) and math.isfinite(y) else None
        if c != run_cell:
            run_cell, run_n, run_first = c, 0, (float(x), float(y))
        run_n += 1
        if c is not None and run_n == min_dwell and (not cells or cells[-1][0] != c):
            cells.append((c, run_first))
    episodes: list[dict[str, Any]] = []
    ep = None
    for (c, p), (c2, p2) in zip(cells, cells[1:]):
        s, s2 = world.state_index(*c), world.state_index(*c2)
        if exits[s]:  # waiting to leave an exit: no episode runs
            continue
        a = moves.get((c2[0] - c[0], c2[1] - c[1]))
        if ep is None:
            ep = {"s": [], "a": [], "s2": [], "position": [], "next_position": [], "terminated": [], "truncated": False}
        if a is None:  # not one action apart: the episode ends at c, truncated
            if ep["s"]:
                ep["truncated"] = True
                episodes.append(ep)
            ep = None
            continue
        ep["s"].append(s), ep["a"].append(a), ep["s2"].append(s2)
        ep["position"].append(p), ep["next_position"].append(p2)
        ep["terminated"].append(bool(exits[s2]))
        if exits[s2]:
            episodes.append(ep)
            ep = None
    if ep is not None and ep["s"]:
        ep["truncated"] = True
        episodes.append(ep)
    return episodes


def load_bag_demonstrations(path: str | Path, world: World | None, topic: str | None = None, min_dwell: int = 2):
    """A rosbag2 recording as :class:`~cirl_rl.model.demos.Demonstrations` ``[N, T_max]`` (padding: ``mask`` False).

    Raises:
        ValueError: no world given, no or several pose topics, or no step in the bag.
        DemoWorldMismatchError: the bag's meta topic names another world fingerprint.
    """
    from .demo_data import Demonstrations, DemoWorldMismatchError

    path = Path(path)
    if world is None:
        raise ValueError(f"{path}: a ROS 2 bag holds poses, not cells; give the world it was recorded in "
                         f"(world=envs/lab_maze.json)")
    trace, used, meta = pose_trace(path, topic)
    fps = {m.get("fingerprint") for m in meta if m.get("fingerprint")}
    if fps and fps != {world.fingerprint()}:
        raise DemoWorldMismatchError(
            f"{path}: the bag was recorded in world {sorted(fps)} but is loaded against world "
            f"{world.fingerprint()} ({world.source}); load the world it came from")
    on_map = [world.metres_to_cell(float(x), float(y)) is not None for _, x, y, _ in trace]
    if trace.shape[0] and sum(on_map) < 0.5 * len(on_map):
        x0, x1, y0, y1 = world.bounds
        raise ValueError(f"{path}: {len(on_map) - sum(on_map)} of {len(on_map)} poses on {used} lie outside the "
                         f"grid of {world.source} (x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}]); the mocap frame "
                         f"must be the world's frame")
    episodes = trace_to_steps(world, trace, min_dwell)
    if not episodes:
        raise ValueError(f"{path}: {trace.shape[0]} poses on {used} give no move from one cell to a neighbouring one; "
                         f"nothing to train from")
    tds = [episode_tensordict(world, e["s"], e["a"], e["s2"], e["position"], e["next_position"], e["terminated"],
                              e["truncated"]) for e in episodes]
    T = max(td.batch_size[1] for td in tds)

    def pad(td: TensorDict) -> TensorDict:
        t = td.batch_size[1]
        if t == T:
            return td
        return td.apply(lambda x: torch.cat([x, torch.zeros((1, T - t, *x.shape[2:]), dtype=x.dtype)], dim=1),
                        batch_size=[1, T])

    td = torch.cat([pad(td) for td in tds], dim=0)
    config = {"source": "rosbag2", "bag": str(path), "pose_topic": used, "poses": int(trace.shape[0]),
              "episodes": len(episodes), "min_dwell": min_dwell, "gamma": world.gamma,
              "meta": meta[0] if meta else None}
    return Demonstrations(td=td, world=world, fingerprint=world.fingerprint(), config=config)
