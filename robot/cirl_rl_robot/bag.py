"""Every rollout as a ROS 2 bag (rosbag2, written with the pure-Python ``rosbags`` package, no ROS).

:class:`RolloutBag` sits beside the TensorDict recording (``recorder.py``) and holds what went
over the wire, with the time each message was received or sent (the rollout's clock):

=====================================  ==========================================  ========================
topic                                  type                                        what
=====================================  ==========================================  ========================
``/mocap_node/SycaBot_W{id}/pose``     ``geometry_msgs/msg/PoseStamped``           every pose received
``/SycaBot_W{id}/cmd_vel``             ``sycabot_interfaces/msg/Motor``            every Motor seen or sent
``/cirl_W{id}/goal``                   ``sycabot_interfaces/action/Control_Goal``  every MPC goal sent
``/cirl_W{id}/events``                 ``std_msgs/msg/String``                     safety events, JSON
``/cirl_W{id}/meta``                   ``std_msgs/msg/String``                     world fingerprint, JSON
=====================================  ==========================================  ========================

The pose topic has the name and type of the lab's mocap topic, so ``load_demonstrations(bag,
world)`` (``cirl_rl.model.bag_demos``) reads such a bag like one made with ``ros2 bag record``. The bag
is complete once :meth:`RolloutBag.close` has run (``metadata.yaml`` is written then); the
TensorDict file is the one that survives a ``kill -9``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from .messages import ControlGoal, Motor, PoseStamped
from .topics import robot_topics

__all__ = ["MSG_DEFS", "RolloutBag", "bag_topics"]

MSG_DEFS = {
    "sycabot_interfaces/msg/Motor": "float64 right\nfloat64 left\n",
    "sycabot_interfaces/msg/Pose2D": "float64 x\nfloat64 y\nfloat64 theta\n",
    "sycabot_interfaces/action/Control_Goal": "sycabot_interfaces/msg/Pose2D[] path\nfloat64[] timestamps\n",
}


def bag_topics(robot_id: int) -> dict[str, tuple[str, str]]:
    """``name -> (topic, type)`` of a rollout bag."""
    t = robot_topics(robot_id)
    return {"pose": (t.pose, "geometry_msgs/msg/PoseStamped"),
            "motor": (t.cmd_vel, "sycabot_interfaces/msg/Motor"),
            "goal": (t.bag_goal, "sycabot_interfaces/action/Control_Goal"),
            "events": (t.bag_events, "std_msgs/msg/String"),
            "meta": (t.bag_meta, "std_msgs/msg/String")}


def _typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for name, text in MSG_DEFS.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def _ns(t: float) -> int:
    return max(0, int(round(float(t) * 1e9)))


class RolloutBag:
    """Writes a rollout's messages into the rosbag2 folder ``path`` (which must not exist yet).

    Args:
        path: the bag folder.
        robot_id: the SycaBot id (topic names).
        meta: JSON-able facts stored once on the meta topic (the world fingerprint, ...).
        t0: the rollout's start (s since the epoch), the meta message's stamp; None: the time of the first
            message written (a meta message stamped 0 started the bag in 1970: a bag of seconds read as 57 years).
    """

    def __init__(self, path: str | Path, robot_id: int = 1, meta: dict | None = None, t0: float | None = None):
        from rosbags.rosbag2 import Writer

        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path}: a bag is already there; give a new folder for the rollout's bag")
        self.ts = _typestore()
        self.writer = Writer(self.path, version=9)
        self.writer.open()
        self.topics = bag_topics(robot_id)
        self.conn = {k: self.writer.add_connection(topic, typ, typestore=self.ts)
                     for k, (topic, typ) in self.topics.items()}
        self.counts = {k: 0 for k in self.topics}
        self.closed = False
        self._t_last = 0.0
        self._meta_pending = meta or {}
        if t0 is not None:
            self._write_meta(float(t0))

    def _write_meta(self, t: float) -> None:
        meta, self._meta_pending = self._meta_pending, None
        self.meta(meta, t)

    def _write(self, key: str, msg: Any, t: float) -> None:
        if self.closed:
            return
        if self._meta_pending is not None and key != "meta":
            self._write_meta(t)
        self._t_last = max(self._t_last, float(t))
        self.writer.write(self.conn[key], _ns(t), self.ts.serialize_cdr(msg, self.topics[key][1]))
        self.counts[key] += 1

    def _string(self, text: str):
        return self.ts.types["std_msgs/msg/String"](data=text)

    def pose(self, msg: PoseStamped, t: float) -> None:
        T = self.ts.types
        h, p = msg.header, msg.pose
        ros = T["geometry_msgs/msg/PoseStamped"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(h.stamp.sec),
                                                                                     nanosec=int(h.stamp.nanosec)),
                                            frame_id=h.frame_id),
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=float(p.position.x), y=float(p.position.y),
                                                      z=float(p.position.z)),
                orientation=T["geometry_msgs/msg/Quaternion"](x=float(p.orientation.x), y=float(p.orientation.y),
                                                              z=float(p.orientation.z), w=float(p.orientation.w))))
        self._write("pose", ros, t)

    def motor(self, motor: Motor, t: float) -> None:
        self._write("motor", self.ts.types["sycabot_interfaces/msg/Motor"](right=float(motor.right),
                                                                           left=float(motor.left)), t)

    def goal(self, goal: ControlGoal, t: float) -> None:
        import numpy as np

        T = self.ts.types
        path = [T["sycabot_interfaces/msg/Pose2D"](x=float(p.x), y=float(p.y), theta=float(p.theta)) for p in goal.path]
        self._write("goal", T["sycabot_interfaces/action/Control_Goal"](
            path=path, timestamps=np.asarray(goal.timestamps, dtype=np.float64)), t)

    def event(self, text: str, t: float) -> None:
        self._write("events", self._string(json.dumps({"t": float(t), "event": text})), t)

    def meta(self, meta: dict, t: float) -> None:
        self._write("meta", self._string(json.dumps(meta, default=str)), t)

    def close(self) -> None:
        """Finish the bag (writes ``metadata.yaml``); safe to call twice."""
        if not self.closed:
            if self._meta_pending is not None:
                self._write_meta(time.time())
            self.writer.close()
            self.closed = True
