"""RViz markers of the policy, the constraints and the exits, built in pure Python.

:func:`world_markers` returns plain dicts with the fields of ``visualization_msgs/msg/Marker``
(``header``, ``ns``, ``id``, ``type``, ``action``, ``pose``, ``scale``, ``color``, ``lifetime``,
``frame_locked``), in the world (mocap) frame, metres:

* ``ns="policy"``: one ``ARROW`` per free, non-exit cell, along the most likely action, its length
  ``0.8 * gridsize * pi(a|s)`` (a deterministic policy gives full-length arrows);
* ``ns="constraint/<id>"``: one flat ``CUBE`` per cell of each constraint (the lab maze's walls);
* ``ns="exits"``: one flat green ``CYLINDER`` per exit cell.

The first marker is a ``DELETEALL``, so a republished array replaces the old one in RViz. The node
turns the dicts into ``visualization_msgs/msg/MarkerArray`` with :func:`fill_marker` and publishes
it (transient local) on ``/SycaBot_W{id}/cirl_markers``; view it in RViz with a MarkerArray display.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cirl_rl.model.world import World

__all__ = ["ARROW", "CUBE", "CYLINDER", "DELETEALL", "fill_marker", "world_markers"]

ARROW, CUBE, CYLINDER = 0, 1, 3  # visualization_msgs/msg/Marker types
ADD, DELETEALL = 0, 3            # and actions

_PALETTE = [(0.85, 0.2, 0.2), (0.9, 0.6, 0.1), (0.6, 0.2, 0.8), (0.2, 0.5, 0.9)]


def _marker(ns: str, mid: int, mtype: int, x: float, y: float, yaw: float, scale, color, frame_id: str,
            stamp: tuple[int, int]) -> dict[str, Any]:
    return {"header": {"frame_id": frame_id, "stamp": {"sec": int(stamp[0]), "nanosec": int(stamp[1])}},
            "ns": ns, "id": int(mid), "type": mtype, "action": ADD,
            "pose": {"position": {"x": float(x), "y": float(y), "z": 0.0},
                     "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}},
            "scale": {"x": float(scale[0]), "y": float(scale[1]), "z": float(scale[2])},
            "color": {"r": float(color[0]), "g": float(color[1]), "b": float(color[2]), "a": float(color[3])},
            "lifetime": {"sec": 0, "nanosec": 0}, "frame_locked": False}


def world_markers(world: World, policy=None, frame_id: str = "world", stamp: tuple[int, int] = (0, 0),
                  constraints: bool = True, exits: bool = True) -> list[dict[str, Any]]:
    """Marker dicts (module docstring) for ``world`` and an optional ``[S, A]`` ``policy``."""
    g = world.gridsize
    out = [{"header": {"frame_id": frame_id, "stamp": {"sec": int(stamp[0]), "nanosec": int(stamp[1])}},
            "ns": "", "id": 0, "type": ARROW, "action": DELETEALL}]
    ex = world.exit_mask()
    masks = world.constraint_masks()
    blocked = masks.any(-1) if masks.size else np.zeros(world.n_states, dtype=bool)
    if policy is not None:
        p = policy.detach().cpu().numpy() if hasattr(policy, "detach") else np.asarray(policy)
        if p.shape != (world.n_states, world.n_actions):
            raise ValueError(f"world_markers: policy has shape {list(p.shape)}, expected "
                             f"[{world.n_states}, {world.n_actions}] for world {world.source}")
        for s in range(world.n_states):
            if ex[s] or blocked[s]:
                continue
            a = int(np.argmax(p[s]))
            dx, dy = (float(v) for v in world.actions[a])
            x, y = world.state_to_metres(s)
            yaw = math.atan2(dy, dx)
            length = 0.8 * g * float(p[s, a])
            out.append(_marker("policy", s, ARROW, x - 0.5 * length * math.cos(yaw), y - 0.5 * length * math.sin(yaw),
                               yaw, (length, 0.12 * g, 0.12 * g), (0.1, 0.3, 0.9, 0.9), frame_id, stamp))
    if constraints:
        for k, cid in enumerate(world.constraint_ids):
            r, gg, b = _PALETTE[k % len(_PALETTE)]
            for s in np.flatnonzero(masks[:, k]):
                x, y = world.state_to_metres(int(s))
                out.append(_marker(f"constraint/{cid}", int(s), CUBE, x, y, 0.0, (g, g, 0.02 * g), (r, gg, b, 0.6),
                                   frame_id, stamp))
    if exits:
        for s in np.flatnonzero(ex):
            x, y = world.state_to_metres(int(s))
            out.append(_marker("exits", int(s), CYLINDER, x, y, 0.0, (0.8 * g, 0.8 * g, 0.02 * g),
                               (0.1, 0.8, 0.2, 0.8), frame_id, stamp))
    return out


def fill_marker(msg, d: dict[str, Any]):
    """Copy a marker dict onto a ``visualization_msgs/msg/Marker`` (or any object with its fields)."""
    msg.header.frame_id = d["header"]["frame_id"]
    msg.header.stamp.sec, msg.header.stamp.nanosec = d["header"]["stamp"]["sec"], d["header"]["stamp"]["nanosec"]
    msg.ns, msg.id, msg.type, msg.action = d["ns"], d["id"], d["type"], d["action"]
    if d["action"] == DELETEALL:
        return msg
    p, q = d["pose"]["position"], d["pose"]["orientation"]
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = p["x"], p["y"], p["z"]
    msg.pose.orientation.x, msg.pose.orientation.y = q["x"], q["y"]
    msg.pose.orientation.z, msg.pose.orientation.w = q["z"], q["w"]
    msg.scale.x, msg.scale.y, msg.scale.z = d["scale"]["x"], d["scale"]["y"], d["scale"]["z"]
    c = d["color"]
    msg.color.r, msg.color.g, msg.color.b, msg.color.a = c["r"], c["g"], c["b"], c["a"]
    msg.frame_locked = d["frame_locked"]
    return msg
