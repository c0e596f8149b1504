"""Rollouts as ROS 2 bags, read back with rosbags; bags (the node's, or a plain `ros2 bag record` of the
mocap topic) as demonstrations."""

import json

import numpy as np
import pytest
import torch
from cirl_rl_robot.bag import RolloutBag, bag_topics
from cirl_rl_robot.rollout import RolloutConfig
from cirl_rl_robot.sim import run_sim_rollout
from rosbags.highlevel import AnyReader

from cirl_rl.model.bag_demos import is_rosbag2, load_bag_demonstrations, trace_to_steps
from cirl_rl.model.demos import DemoWorldMismatchError, load_demonstrations


@pytest.fixture(scope="module")
def bagged(tmp_path_factory, world, expert_pi):
    """A simulated MPC rollout with faults and a stop request in its 4th move, recorded as a bag."""
    d = tmp_path_factory.mktemp("bag")

    def stop(t, agent, robot, link):
        if agent.step == 3 and agent.phase.value == "moving" and t - agent.move_start > 0.8:
            agent.request_stop("operator", t)

    bag = RolloutBag(d / "bag", 1, {"fingerprint": world.fingerprint(), "world": world.source})
    res = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(mode="mpc"), drop=0.2, jitter=0.1, seed=4,
                          bag=bag, hook=stop)
    bag.close()
    return d / "bag", bag, res


def test_a_rollout_bag_reads_back_with_its_topics_and_message_counts(bagged):
    path, bag, res = bagged
    agent = res.agent
    with AnyReader([path]) as r:
        topics = {c.topic: c.msgtype for c in r.connections}
        counts = {c.topic: c.msgcount for c in r.connections}
        events = [json.loads(r.deserialize(raw, c.msgtype).data)["event"]
                  for c, _, raw in r.messages(connections=[c for c in r.connections if c.topic.endswith("events")])]
        motors = [r.deserialize(raw, c.msgtype) for c, _, raw in
                  r.messages(connections=[c for c in r.connections if c.topic.endswith("cmd_vel")])]
        goals = [r.deserialize(raw, c.msgtype) for c, _, raw in
                 r.messages(connections=[c for c in r.connections if c.topic.endswith("goal")])]
    assert topics == {t: typ for t, typ in bag_topics(1).values()}
    T = bag_topics(1)
    assert counts[T["pose"][0]] == agent.poses_received > 50  # every pose received, also out-of-order ones
    assert counts[T["goal"][0]] == res.extras["goals"] == 4    # three moves and the one cut short
    assert counts[T["motor"][0]] == len(motors) > 40 and counts[T["meta"][0]] == 1
    assert counts[T["events"][0]] == len(agent.events) and any(e.startswith("stop: stop_request") for e in events)
    assert any("rejected the cancel" in e for e in events)
    # the Motor topic holds the MPC's commands and the guard's zeros after the stop
    nonzero = [m for m in motors if m.right or m.left]
    assert nonzero and len(motors) - len(nonzero) >= res.extras["guard_zeros"] // 2
    assert list(goals[0].timestamps) == [0.0, 0.5, 2.0] and len(goals[0].path) == 3


def test_a_rollout_bag_becomes_the_rollouts_demonstrations(bagged, world):
    path, _, res = bagged
    assert is_rosbag2(path)
    d = load_demonstrations(path, world)  # load_demonstrations dispatches the bag
    rec = res.agent.recorder
    assert d.td.batch_size == torch.Size([1, len(rec.steps)]) and len(rec.steps) == 3
    assert d.td["observation"][0].tolist() == [st.s for st in rec.steps]
    assert d.td["action"][0].tolist() == [st.a for st in rec.steps]
    assert d.td["next", "observation"][0].tolist() == [st.s2 for st in rec.steps]
    assert bool(d.td["next", "truncated"][0, -1]) and not d.td["next", "terminated"].any()
    # the layout is the recorder's (the same function builds both)
    mem = rec.to_tensordict()
    assert set(d.td.keys(True, True)) == set(mem.keys(True, True))
    assert torch.equal(d.td["next", "reward"], mem["next", "reward"])
    assert d.config["pose_topic"] == "/mocap_node/SycaBot_W1/pose" and d.config["meta"]["world"] == world.source


def test_a_bag_from_another_world_is_refused(bagged, world6):
    path, _, _ = bagged
    with pytest.raises(DemoWorldMismatchError, match="recorded in world"):
        load_demonstrations(path, world6)


def _record_like_ros2_bag(path, trace):
    """A bag with only the mocap topic, as `ros2 bag record /mocap_node/SycaBot_W2/pose` makes it."""
    from cirl_rl_robot.messages import PoseStamped
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    with Writer(path, version=9) as w:
        c = w.add_connection("/mocap_node/SycaBot_W2/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for t, x, y, yaw in trace:
            m = PoseStamped.from_xy_yaw(x, y, yaw, t)
            q = m.pose.orientation
            msg = T["geometry_msgs/msg/PoseStamped"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=m.header.stamp.sec,
                                                                                         nanosec=m.header.stamp.nanosec),
                                                frame_id="world"),
                pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                                 orientation=T["geometry_msgs/msg/Quaternion"](x=q.x, y=q.y, z=q.z,
                                                                                                w=q.w)))
            w.write(c, int(t * 1e9), ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def test_a_plain_mocap_bag_of_a_driven_robot_becomes_demonstrations(world, expert_pi, tmp_path, greedy_path):
    """Someone drives the robot (here: the simulated wheels rollout's true path) while `ros2 bag record` runs."""
    res = run_sim_rollout(world, expert_pi, (12, 2), RolloutConfig(mode="wheels"), seed=2)
    _record_like_ros2_bag(tmp_path / "driven", res.true_trace)
    d = load_demonstrations(tmp_path / "driven", world)
    path = greedy_path(world, expert_pi, (12, 2))
    assert d.td["observation"][0].tolist() + [int(d.td["next", "observation"][0, -1])] == path
    assert d.td["action"][0].tolist() == [st.a for st in res.agent.recorder.steps]
    assert bool(d.td["next", "terminated"][0, -1]) and d.config["meta"] is None
    with pytest.raises(ValueError, match="give the world"):
        load_bag_demonstrations(tmp_path / "driven", None)


def test_trace_segmentation_debounces_borders_and_cuts_at_jumps(world):
    c = world.cell_to_metres
    x0, y0 = c(7, 8)
    x1, y1 = c(8, 8)
    x3, y3 = c(8, 10)  # two cells away: a pose outage
    rows = [(0.0, x0, y0, 0), (0.1, x0, y0, 0), (0.2, x1, y1, 0),  # one pose across the border: noise
            (0.3, x0, y0, 0), (0.4, x1, y1, 0), (0.5, x1, y1, 0),  # now it moved
            (0.6, x3, y3, 0), (0.7, x3, y3, 0), (0.8, *c(8, 11), 0), (0.9, *c(8, 11), 0)]
    eps = trace_to_steps(world, np.array(rows))
    s = world.state_index
    assert [(e["s"], e["s2"], e["truncated"]) for e in eps] == [([s(7, 8)], [s(8, 8)], True),
                                                                ([s(8, 10)], [s(8, 11)], True)]


def test_a_bag_with_two_robots_is_refused_with_the_topics(tmp_path, world):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    with Writer(tmp_path / "two", version=9) as w:
        for k in (1, 2):
            w.add_connection(f"/mocap_node/SycaBot_W{k}/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
    with pytest.raises(ValueError, match="SycaBot_W1/pose.*SycaBot_W2/pose"):
        load_demonstrations(tmp_path / "two", world)


def test_the_recipes_expert_demos_key_takes_a_bag_folder(bagged):
    from cirl_rl import InputError
    from cirl_rl.app.experiment import input_file

    path, _, _ = bagged
    assert input_file({"expert": {"demos": str(path)}}, "expert.demos", "demonstrations file") == path
    with pytest.raises(InputError, match="is a directory"):  # any other folder is still refused
        input_file({"expert": {"demos": str(path.parent)}}, "expert.demos", "demonstrations file")
