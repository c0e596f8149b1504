"""Real ROS 2 Jazzy (issue #21, first part): the wheels and the lab's interfaces that ``robot/install_ros.sh`` builds
carry the lab's messages over Fast DDS on this machine, in real processes.

Runs where ``.ros/env.sh`` exists (``bash robot/install_ros.sh``); ``CIRL_ROS_REQUIRED=1`` (set by ``.ci/run``)
turns a missing install into a failure instead of a skip. Each test uses its own ``ROS_DOMAIN_ID`` on localhost
only, with a time limit.
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ENV = ROOT / ".ros" / "env.sh"

if not ENV.exists():
    if os.environ.get("CIRL_ROS_REQUIRED") == "1":
        raise RuntimeError(f"{ENV} is missing: run bash robot/install_ros.sh (CIRL_ROS_REQUIRED=1)")
    pytest.skip("ROS 2 Jazzy is not installed here: bash robot/install_ros.sh", allow_module_level=True)


def _ros(code: str, domain: int, timeout: float = 60) -> subprocess.CompletedProcess:
    """``code`` in a Python process with the ROS environment, on domain ``domain``, localhost only."""
    script = f"source {ENV} && exec {sys.executable} -c {_quote(textwrap.dedent(code))}"
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    env.pop("ROS_LOCALHOST_ONLY", None)
    return subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=timeout, env=env)


def _quote(s: str) -> str:
    return "'" + s.replace("'", "'\"'\"'") + "'"


def test_a_motor_command_crosses_fast_dds_with_the_lab_field_names():
    p = _ros("""
        import time, rclpy
        from rclpy.node import Node
        from sycabot_interfaces.msg import Motor
        rclpy.init()
        n = Node("probe")
        got = []
        n.create_subscription(Motor, "/SycaBot_W1/cmd_vel", lambda m: got.append((m.right, m.left)), 10)
        pub = n.create_publisher(Motor, "/SycaBot_W1/cmd_vel", 10)
        t0 = time.time()
        while time.time() - t0 < 10 and not got:
            pub.publish(Motor(right=0.125, left=-0.25))
            rclpy.spin_once(n, timeout_sec=0.05)
        print("GOT", got[0] if got else None, rclpy.get_rmw_implementation_identifier())
        n.destroy_node(); rclpy.shutdown()
    """, domain=91)
    assert p.returncode == 0, p.stderr[-1500:]
    assert "GOT (0.125, -0.25) rmw_fastrtps_cpp" in p.stdout, p.stdout + p.stderr[-800:]


def test_the_control_action_round_trips_a_path_and_its_timestamps():
    """A server (in one process) that accepts a Control goal and answers success with the path's length; a client
    (in another) sends a three-point path with timestamps: the fields the lab's MPC reads, on the wire."""
    server = """
        import rclpy
        from rclpy.action import ActionServer
        from rclpy.node import Node
        from sycabot_interfaces.action import Control
        rclpy.init()
        n = Node("mpc")
        def run(goal):
            req = goal.request
            print("PATH", [(p.x, p.y, p.theta) for p in req.path], list(req.timestamps), flush=True)
            goal.succeed()
            return Control.Result(success=len(req.path) == len(req.timestamps))
        ActionServer(n, Control, "/SycaBot_W1/MPC_start_control", run)
        import time
        t0 = time.time()
        while time.time() - t0 < 20:
            rclpy.spin_once(n, timeout_sec=0.1)
    """
    client = """
        import rclpy
        from rclpy.action import ActionClient
        from rclpy.node import Node
        from sycabot_interfaces.action import Control
        from sycabot_interfaces.msg import Pose2D
        rclpy.init()
        n = Node("pc")
        c = ActionClient(n, Control, "/SycaBot_W1/MPC_start_control")
        assert c.wait_for_server(timeout_sec=15), "no server"
        goal = Control.Goal(path=[Pose2D(x=float(i), y=0.5, theta=0.0) for i in range(3)], timestamps=[0.0, 1.0, 2.0])
        f = c.send_goal_async(goal)
        rclpy.spin_until_future_complete(n, f, timeout_sec=10)
        r = f.result().get_result_async()
        rclpy.spin_until_future_complete(n, r, timeout_sec=10)
        print("RESULT", r.result().result.success)
    """
    env = {**os.environ, "ROS_DOMAIN_ID": "92", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    env.pop("ROS_LOCALHOST_ONLY", None)
    srv = subprocess.Popen(["bash", "-c", f"source {ENV} && exec {sys.executable} -c {_quote(textwrap.dedent(server))}"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        p = _ros(client, domain=92)
    finally:
        srv.kill()
        out, err = srv.communicate(timeout=10)
    assert p.returncode == 0, p.stderr[-1500:]
    assert "RESULT True" in p.stdout, p.stdout + p.stderr[-800:]
    assert "PATH [(0.0, 0.5, 0.0), (1.0, 0.5, 0.0), (2.0, 0.5, 0.0)] [0.0, 1.0, 2.0]" in out, out + err[-800:]
