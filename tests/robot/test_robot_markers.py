"""RViz markers of the policy, constraints and exits (pure Python dicts shaped like visualization_msgs)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from cirl_rl_robot.markers import ARROW, CUBE, CYLINDER, DELETEALL, fill_marker, world_markers


def test_markers_show_the_greedy_action_every_constrained_cell_and_every_exit(world, expert_pi):
    ms = world_markers(world, expert_pi, frame_id="world", stamp=(12, 34))
    assert ms[0]["action"] == DELETEALL
    arrows = [m for m in ms if m["ns"] == "policy"]
    walls = [m for m in ms if m["ns"].startswith("constraint/")]
    exits = [m for m in ms if m["ns"] == "exits"]
    blocked = world.constraint_masks().any(-1)
    ex = world.exit_mask()
    assert len(arrows) == int((~blocked & ~ex).sum()) and all(m["type"] == ARROW for m in arrows)
    assert len(walls) == int(world.constraint_masks().sum()) and all(m["type"] == CUBE for m in walls)
    assert len(exits) == int(ex.sum()) and all(m["type"] == CYLINDER for m in exits)
    assert {m["header"]["stamp"]["sec"] for m in ms} == {12}
    pi = np.asarray(expert_pi)
    for m in arrows:  # each arrow points along the argmax action and ends around its cell centre
        s = m["id"]
        a = int(pi[s].argmax())
        q = m["pose"]["orientation"]
        yaw = 2 * math.atan2(q["z"], q["w"])
        assert yaw == pytest.approx(math.atan2(*reversed([float(v) for v in world.actions[a]])), abs=1e-9)
        cx, cy = world.state_to_metres(s)
        L = m["scale"]["x"]
        mid = (m["pose"]["position"]["x"] + 0.5 * L * math.cos(yaw), m["pose"]["position"]["y"] + 0.5 * L * math.sin(yaw))
        assert mid == pytest.approx((cx, cy))
        assert L == pytest.approx(0.8 * world.gridsize * pi[s, a])
    for m in walls:
        assert world.metres_to_cell(m["pose"]["position"]["x"], m["pose"]["position"]["y"]) == \
            world.cell_of_state(m["id"])


def test_markers_without_a_policy_and_a_wrong_policy(world):
    assert not [m for m in world_markers(world) if m["ns"] == "policy"]
    with pytest.raises(ValueError, match="expected"):
        world_markers(world, np.ones((3, 4)))


def _ns(**kw):
    return SimpleNamespace(**kw)


def test_fill_marker_copies_every_field_onto_a_message_object(world, expert_pi):
    d = [m for m in world_markers(world, expert_pi) if m["ns"] == "exits"][0]
    msg = _ns(header=_ns(frame_id="", stamp=_ns(sec=0, nanosec=0)), ns="", id=0, type=0, action=0,
              pose=_ns(position=_ns(x=0, y=0, z=0), orientation=_ns(x=0, y=0, z=0, w=0)),
              scale=_ns(x=0, y=0, z=0), color=_ns(r=0, g=0, b=0, a=0), frame_locked=True)
    fill_marker(msg, d)
    assert (msg.ns, msg.id, msg.type, msg.header.frame_id) == ("exits", d["id"], CYLINDER, "world")
    assert (msg.pose.position.x, msg.pose.orientation.w, msg.scale.x, msg.color.g) == \
        (d["pose"]["position"]["x"], d["pose"]["orientation"]["w"], d["scale"]["x"], d["color"]["g"])
    assert msg.frame_locked is False
