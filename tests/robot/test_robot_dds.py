"""The robot-side messages over a real DDS middleware (Cyclone DDS, the wire protocol of ROS 2).

Two separate processes, as on the robots: a simulated Jetbot with its motion capture
(publishes ``PoseStamped`` on ``rt/mocap_node/SycaBot_W1/pose``, obeys ``Motor`` on
``rt/SycaBot_W1/cmd_vel``, reads ``Pose2D`` on ``rt/SycaBot_W1/visualisation``) and the
rollout (policy, safety, recording, wheel-level tracking controller). Traffic stays on
127.0.0.1 on a domain id of its own. Where Cyclone DDS cannot start, the test is skipped and
says why.
"""

import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

dds = pytest.importorskip("cyclonedds", reason="the cyclonedds package is not installed (pip install cyclonedds)")

from cirl_rl_robot import dds as rdds
from cirl_rl_robot import messages as m

ROOT = Path(__file__).resolve().parents[2]


def test_types_and_topics_are_named_the_ros2_way():
    names = {t.__idl_typename__ for t in (rdds.PoseStamped_, rdds.Pose2D_, rdds.Motor_, rdds.SycabotPose2D_,
                                          rdds.Header_, rdds.Time_, rdds.String_, rdds.Image_)}
    assert names == {"geometry_msgs::msg::dds_::PoseStamped_", "geometry_msgs::msg::dds_::Pose2D_",
                     "sycabot_interfaces::msg::dds_::Motor_", "sycabot_interfaces::msg::dds_::Pose2D_",
                     "std_msgs::msg::dds_::Header_", "builtin_interfaces::msg::dds_::Time_",
                     "std_msgs::msg::dds_::String_", "sensor_msgs::msg::dds_::Image_"}
    t = rdds.RobotTopics(1)
    assert rdds.RobotTopics.dds(t.pose) == "rt/mocap_node/SycaBot_W1/pose"
    assert rdds.RobotTopics.dds(t.cmd_vel) == "rt/SycaBot_W1/cmd_vel"
    assert rdds.RobotTopics.dds(t.visualisation) == "rt/SycaBot_W1/visualisation"
    assert t.mpc_action == "/SycaBot_W1/MPC_start_control"
    from cirl_rl_robot.topics import RobotTopics, robot_topics

    assert isinstance(t, RobotTopics) and t == robot_topics(1) and rdds.RobotTopics() == t  # topics.py's names
    assert (t.pose, t.cmd_vel, t.stop_request, t.display) == (robot_topics(1).pose, robot_topics(1).cmd_vel,
                                                              robot_topics(1).stop_request, robot_topics(1).display)
    with pytest.raises(ValueError):
        rdds.ros_topic("relative/name")


def test_wire_format_is_plain_cdr_like_ros2():
    # ROS 2 samples are XCDR1 little endian: encapsulation 00 01 00 00, then the fields
    b = rdds.to_dds(m.Motor(right=0.25, left=-0.5)).serialize()
    assert b[:4] == b"\x00\x01\x00\x00" and struct.unpack("<2d", b[4:]) == (0.25, -0.5)
    b = rdds.to_dds(m.Pose2D(1.0, 2.0, 3.0)).serialize()
    assert struct.unpack("<3d", b[4:]) == (1.0, 2.0, 3.0)
    pose = m.PoseStamped.from_xy_yaw(0.3, -1.1, 2.0, t=17.25, frame_id="world")
    b = rdds.to_dds(pose).serialize()
    sec, nsec, n = struct.unpack("<iII", b[4:16])
    assert (sec, nsec) == (17, 250_000_000) and b[16:16 + n] == b"world\x00"
    assert rdds.from_dds(rdds.PoseStamped_.deserialize(b)) == pose


def _participant_or_skip(domain):
    try:
        dp = rdds.open_participant(domain, loopback=True)
    except rdds.MiddlewareUnavailable as e:
        pytest.skip(f"Cyclone DDS cannot start on this machine, so the cross-process test cannot run: {e}")
    return dp


def test_cross_process_exchange_over_dds(tmp_path, expert_file, world):
    domain = 100 + os.getpid() % 100  # a domain of its own: parallel runs on this machine do not mix
    _participant_or_skip(domain)      # fails fast (and skips) where the middleware cannot start here
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "robot"),
                                                        os.environ.get("PYTHONPATH", "")]))
    common = ["--domain", str(domain), "--loopback", "--robot-id", "1", "--world", str(world.source)]
    robot_cmd = [sys.executable, "-m", "cirl_rl_robot.dds", "robot", *common, "--start", "13", "15",
                 "--duration", "40", "--summary", str(tmp_path / "robot.json")]
    rollout_cmd = [sys.executable, "-m", "cirl_rl_robot.dds", "rollout", *common, "--checkpoint", str(expert_file),
                   "--out", str(tmp_path / "traj.pt"), "--summary", str(tmp_path / "rollout.json"),
                   "--max-steps", "4", "--startup-timeout", "15", "--timeout", "30"]
    t0 = time.time()
    robot = subprocess.Popen(robot_cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        roll = subprocess.run(rollout_cmd, env=env, capture_output=True, text=True, timeout=45)
    finally:
        robot.terminate()  # the robot process writes its summary on SIGTERM
        try:
            r_out, r_err = robot.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            robot.kill()
            r_out, r_err = robot.communicate()
    if roll.returncode == 3 or robot.returncode == 3:
        pytest.skip(f"Cyclone DDS could not start in a subprocess: {roll.stderr.strip() or r_err.strip()}")
    assert roll.returncode == 0, roll.stderr
    assert robot.returncode == 0, r_err
    rs = json.loads((tmp_path / "rollout.json").read_text())
    bs = json.loads((tmp_path / "robot.json").read_text())
    # PoseStamped crossed robot -> rollout; Motor and Pose2D crossed rollout -> robot
    assert rs["received_pose"] > 10 and bs["sent_pose"] >= rs["received_pose"]
    assert bs["received_motor"] > 10 and bs["motor_commands_applied"] > 10
    assert bs["received_reference"] > 10 and rs["sent_reference"] >= bs["received_reference"]
    # and they carried the right numbers: the robot drove the two cells to the exit at (15, 15)
    assert rs["outcome"] == "exit" and rs["cells"] == [[13, 15], [14, 15], [15, 15]], rs
    assert bs["cell"] == [15, 15]
    ref = bs["last_reference"]
    assert abs(ref[0] - 1.5) < 1e-9 and abs(ref[1] - 0.0) < 1e-9  # the last reference is the exit's centre
    from cirl_rl.model.demos import load_demonstrations

    d = load_demonstrations(tmp_path / "traj.pt", world)
    assert d.td.batch_size[1] == 2 and d.config["robot"]["transport"] == "dds"
    assert time.time() - t0 < 45


def test_an_unavailable_middleware_skips_with_a_stated_reason(monkeypatch):
    def broken(domain, loopback=False):
        raise rdds.MiddlewareUnavailable("cyclonedds cannot create a participant on domain 7: DDSException: no iface")

    monkeypatch.setattr(rdds, "open_participant", broken)
    with pytest.raises(pytest.skip.Exception, match="Cyclone DDS cannot start.*no iface"):
        _participant_or_skip(7)
