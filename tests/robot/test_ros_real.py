"""Real ROS 2 Jazzy (issue #21, first part): the wheels and the lab's interfaces that ``robot/install_ros.sh`` builds
carry the lab's messages over Fast DDS on this machine, in real processes.

Runs where ``.ros/env.sh`` exists (``bash robot/install_ros.sh``); ``CIRL_ROS_REQUIRED=1`` (set by ``.ci/run``)
turns a missing install into a failure instead of a skip. Each test uses its own ``ROS_DOMAIN_ID`` on localhost
only, with a time limit.
"""

import json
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


# ============================================================================ the project's node against a lab graph
# (issue #21) lab_harness.LabRun starts cirl_rl_robot.lab_graph -- mocap at 50 Hz, a motor node without a watchdog,
# an MPC server that rejects cancels and drives to the path's last timestamp at input limit 0.6 -- and the rollout
# node, as real processes; the graph's log is the ground truth.
import signal  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from lab_harness import LAB, LabRun, cell_pose, continuous_checkpoint  # noqa: E402

from cirl_rl import torch_load  # noqa: E402
from cirl_rl.model.world import load_world  # noqa: E402

START = (13, 15)  # two moves from the exit (15, 15) under the expert
WIFI = (0.02, 0.08)  # s: the PC <-> Jetbot latency the stop must survive


@pytest.fixture(scope="module")
def lab():
    return load_world(LAB)


def _recorded(run: LabRun, rid: int) -> tuple[list, list]:
    """The recorded transitions' next cells and end times (trajectory.pt)."""
    f = run.run_dir(rid) / "trajectory.pt"
    if not f.exists():
        return [], []
    d = torch_load(f)
    s2 = d["demos"]["next.observation"][0].argmax(-1).tolist() if d["demos"]["next.observation"].dim() == 3 else \
        d["demos"]["next.observation"][0].tolist()
    return s2, [t1 for _, t1 in d["config"]["robot"]["times"]]


def _check_truthful(run: LabRun, rid: int, world, outcomes=("exit", "stopped")) -> dict:
    """The episode ended at an exit or in a safe stop; no constrained cell was entered; every recorded move arrived."""
    s = run.summary(rid)
    tr = run.truth(rid)
    assert s["outcome"] in outcomes, s
    constrained = world.constraint_masks().any(-1)
    cells = {world.metres_to_cell(x, y) for x, y in tr.xy}
    assert None not in cells and not any(constrained[world.state_index(*c)] for c in cells), cells
    assert s["moves_not_arrived"] == [] or s["outcome"] == "stopped", s["moves_not_arrived"]
    s2, ends = _recorded(run, rid)
    for st, t1 in zip(s2, ends):  # the recorded s' is where the robot truly was when the move was recorded
        got = world.metres_to_cell(*tr.at(t1))
        assert world.state_index(*got) == st, (world.cell_of_state(st), got)
    return s


@pytest.mark.parametrize("mode", ["mpc", "wheels"])
def test_the_node_drives_a_tabular_policy_to_the_exit_on_the_lab_graph(tmp_path, lab, expert_file, mode):
    with LabRun(tmp_path, 61 if mode == "mpc" else 62, {1: cell_pose(lab, START)}, pc_latency=WIFI,
                mpc_pose_latency=WIFI) as run:
        run.start_node(1, expert_file, mode=mode)
        assert run.wait(1, 90) == 0, run.node_out(1)[-3000:]
        s = _check_truthful(run, 1, lab)
        out = run.node_out(1)
    assert s["outcome"] == "exit" and s["steps"] >= 2 and s["cells"][-1] == [15, 15], s
    assert s["watchdog"]["used"] and s["file"] and s["bag"]
    assert "halt failed" not in out and "InvalidHandle" not in out, out[-2000:]


def test_a_sac_checkpoint_drives_in_wheel_mode_on_the_lab_graph(tmp_path):
    grid = load_world(LAB.parent / "gridworld_6x6.json")  # exit (3, 5) straight ahead of (3, 4) facing +y
    ckpt = continuous_checkpoint(tmp_path / "sac.pt", grid, v_loc=3.0)
    with LabRun(tmp_path, 63, {1: cell_pose(grid, (3, 4), np.pi / 2)}) as run:
        run.start_node(1, ckpt, world=LAB.parent / "gridworld_6x6.json", mode="mpc")  # a SAC actor drives the wheels
        assert run.wait(1, 90) == 0, run.node_out(1)[-3000:]
        s = run.summary(1)
        tr, out = run.truth(1), run.node_out(1)
    assert s["outcome"] == "exit" and s["watchdog"]["used"], s
    assert "continuous checkpoint: wheel mode" in out, out[-2000:]
    assert grid.metres_to_cell(*tr.xy[-1]) == (3, 5)


def _first_goal_plus(run: LabRun, rid: int, delay: float, timeout: float = 40.0) -> float:
    """Wait until the robot has been driving for ``delay`` s; returns the time."""
    try:
        run.wait_for(lambda: run.moving(rid), timeout, f"W{rid} to move")
    except AssertionError as e:       # say why: the node's, the watchdog's and the lab graph's last words
        outs = {f: (run.tmp / f).read_text()[-1500:] for f in (f"node{rid}.out", f"watchdog{rid}.out", "graph.out")
                if (run.tmp / f).exists()}
        raise AssertionError(f"{e}\n" + "\n".join(f"--- {f}:\n{o}" for f, o in outs.items())) from None
    time.sleep(delay)
    return time.time()


def test_the_stop_service_stops_within_3_cm_with_the_cancel_rejected_and_wifi_latency(tmp_path, lab, expert_file):
    with LabRun(tmp_path, 64, {1: cell_pose(lab, START)}, pc_latency=WIFI, mpc_pose_latency=WIFI) as run:
        run.start_node(1, expert_file, mode="mpc")
        # the operator: 0.8 s after the wheels first turn (in the middle of the first move), the stop service
        call = _ros("""
            import time, rclpy
            from std_srvs.srv import Trigger
            from sycabot_interfaces.msg import Motor
            rclpy.init(); n = rclpy.create_node("operator")
            moved = []
            n.create_subscription(Motor, "/SycaBot_W1/cmd_vel",
                                  lambda m: moved.append(time.time()) if (m.right or m.left) and not moved else None, 50)
            c = n.create_client(Trigger, "/SycaBot_W1/cirl_stop")
            assert c.wait_for_service(timeout_sec=30)
            while not moved or time.time() - moved[0] < 0.8:
                rclpy.spin_once(n, timeout_sec=0.01)
            f = c.call_async(Trigger.Request()); rclpy.spin_until_future_complete(n, f, timeout_sec=10)
            print("ANSWER", f.result().success, f.result().message)
        """, domain=64)
        assert run.wait(1, 60) == 0, run.node_out(1)[-3000:]
        s = _check_truthful(run, 1, lab)
        tr = run.truth(1)
    assert "ANSWER True stopped" in call.stdout, call.stdout + call.stderr[-1000:]
    assert s["outcome"] == "stopped" and s["stop"]["reason"] == "stop_request", s
    assert s["cancel_accepted"] is False  # the lab server rejected it; the guard and the watchdog held the wheels
    print(f"FIGURE stop service (mpc, cancel rejected, WiFi 20-80 ms): travel {tr.travel_after(s['stop']['time']):.4f} m")
    assert tr.travel_after(s["stop"]["time"]) <= 0.03, tr.travel_after(s["stop"]["time"])
    assert any("rollout node halted" in e for _, e in tr.events)
    assert s["guard_zeros"] > 50  # summary.json written after the guard: its count is final


def test_a_safety_stop_on_lost_mocap_holds_with_the_cancel_rejected(tmp_path, lab, expert_file):
    """The mocap loses the robot in the middle of a move: the node stops on the stale pose (a safety stop, not an
    operator's), the MPC rejects the cancel and drives on, the guard and the watchdog hold the wheels."""
    with LabRun(tmp_path, 80, {1: cell_pose(lab, START)}, pc_latency=WIFI, mpc_pose_latency=WIFI,
                graph_args=("--mocap-gap", "1:0.6")) as run:
        run.start_node(1, expert_file, mode="mpc")
        assert run.wait(1, 60) == 0, run.node_out(1)[-3000:]
        s = _check_truthful(run, 1, lab)
        tr = run.truth(1)
    assert s["outcome"] == "stopped" and s["stop"]["reason"] == "stale_pose", s
    assert s["cancel_accepted"] is False, s
    print(f"FIGURE stale-pose safety stop (mpc, cancel rejected): travel {tr.travel_after(s['stop']['time']):.4f} m")
    assert tr.travel_after(s["stop"]["time"]) <= 0.03, tr.travel_after(s["stop"]["time"])


def test_kill_9_in_wheels_mode_the_watchdog_node_zeroes_the_wheels_within_0_3_s(tmp_path, lab, expert_file):
    with LabRun(tmp_path, 65, {1: cell_pose(lab, START)}, watchdog="off") as run:
        run.start_watchdog(1)
        run.start_node(1, expert_file, mode="wheels")
        t_kill = run.signal(1, signal.SIGKILL) if _first_goal_plus(run, 1, 0.6) else None
        time.sleep(2.0)
        tr = run.truth(1)
        dog = (tmp_path / "watchdog1.out").read_text()
    zero = tr.zero_after(t_kill)
    print(f"FIGURE kill -9 (wheels, watchdog node): wheels zero after {zero} s, travel {tr.travel_after(t_kill):.4f} m")
    assert zero is not None and zero <= 0.3, (zero, dog[-1500:])
    assert tr.travel_after(t_kill) <= 0.05, tr.travel_after(t_kill)
    assert "no heartbeat" in dog, dog[-1500:]


def test_without_the_watchdog_wheels_mode_refuses_to_drive_unless_allowed(tmp_path, lab, expert_file):
    with LabRun(tmp_path, 66, {1: cell_pose(lab, START), 2: cell_pose(lab, START)}, watchdog="off") as run:
        run.start_node(1, expert_file, mode="wheels", server_timeout=2.0)
        run.start_node(2, expert_file, mode="wheels", allow_no_watchdog=True)
        assert run.wait(1, 60) == 0 and run.wait(2, 60) == 0, run.node_out(1)[-2000:] + run.node_out(2)[-2000:]
        refused, allowed = run.summary(1), run.summary(2)
        t1, out2 = run.truth(1), run.node_out(2)
    assert refused["outcome"] == "stopped" and refused["stop"]["reason"] == "no_watchdog", refused
    assert "ros2 run cirl_rl_robot watchdog" in refused["stop"]["detail"] and "allow_no_watchdog:=true" in refused["stop"]["detail"]
    assert not np.any(t1.motor != 0.0)  # it never drove
    assert allowed["outcome"] == "exit" and not allowed["watchdog"]["used"], allowed
    assert "no watchdog heartbeat" in out2


@pytest.mark.parametrize("signals", [(signal.SIGINT,), (signal.SIGINT, signal.SIGINT), (signal.SIGTERM,)],
                         ids=["sigint", "sigint-twice", "sigterm"])
def test_signals_stop_the_robot_and_keep_the_record(tmp_path, lab, expert_file, signals):
    domain = {1: 67, 2: 68}[len(signals)] if signals[0] == signal.SIGINT else 69
    with LabRun(tmp_path, domain, {1: cell_pose(lab, START)}, pc_latency=WIFI, mpc_pose_latency=WIFI) as run:
        run.start_node(1, expert_file, mode="mpc")
        _first_goal_plus(run, 1, 0.8)
        t_first = run.signal(1, signals[0])
        for sig in signals[1:]:
            time.sleep(0.3)
            run.signal(1, sig)
        rc = run.wait(1, 60)
        time.sleep(2.5)  # the MPC's goal runs to its end: the wheels must stay at zero
        s = _check_truthful(run, 1, lab, outcomes=("interrupted",))
        tr, out = run.truth(1), run.node_out(1)
    assert rc == 0, out[-2000:]
    assert s["outcome"] == "interrupted", s
    limit = 0.05 if len(signals) > 1 else 0.03
    print(f"FIGURE {'+'.join(signal.Signals(x).name for x in signals)}: travel after the first {tr.travel_after(t_first):.4f} m")
    assert tr.travel_after(t_first) <= limit, tr.travel_after(t_first)
    assert "halt failed" not in out, out[-2000:]
    if len(signals) == 1:
        assert s["cancel_accepted"] is False and s["guard_zeros"] > 50, s  # written after the guard


def test_the_node_runs_through_a_fast_dds_discovery_server(tmp_path, lab, expert_file):
    with LabRun(tmp_path, 70, {1: cell_pose(lab, START)}, discovery_port=11888) as run:
        run.start_node(1, expert_file, mode="mpc")
        assert run.wait(1, 90) == 0, run.node_out(1)[-3000:]
        s = _check_truthful(run, 1, lab)
    assert s["outcome"] == "exit", s


def test_a_recorded_bag_reads_back_with_rosbags_and_trains(tmp_path, lab, expert_file):
    from cirl_rl.model.bag_demos import load_bag_demonstrations

    with LabRun(tmp_path, 71, {1: cell_pose(lab, START)}) as run:
        run.start_node(1, expert_file, mode="mpc", markers=True, display="topic")  # the RViz markers, the projector
        assert run.wait(1, 90) == 0, run.node_out(1)[-3000:]
        s = run.summary(1)
        bag = Path(s["bag"])
    from rosbags.rosbag2 import Reader

    with Reader(bag) as r:  # stamped from the rollout's start, not 1970
        assert abs(r.start_time * 1e-9 - time.time()) < 600 and r.duration * 1e-9 < 120
    demos = load_bag_demonstrations(bag, lab)
    cells = [lab.cell_of_state(int(v)) for v in demos.td["observation"][0].argmax(-1)] if \
        demos.td["observation"].dim() == 3 else None
    assert demos.td.batch_size[0] == 1 and (cells is None or list(cells[0]) == list(START))
    p = subprocess.run([sys.executable, "recipes/sgda_cirl.py", f"world={LAB}", f"expert.demos={bag}",
                        "expert.target=empirical", "runs=1", "max_iter=200", f"output.dir={tmp_path / 'train'}"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert list((tmp_path / "train").rglob("summary.json")), p.stdout[-1500:]


def test_acceptance_24_episodes_end_at_an_exit_or_in_a_safe_stop(tmp_path, lab, expert_file):
    """Issue #21's acceptance: 12 start cells x mpc/wheels on real rclpy, 20-80 ms of WiFi latency on both sides,
    every other episode stopped by an operator mid-move (the cancel rejected): 0 constrained cells entered,
    travel after a stop <= 3 cm, 0 recorded moves that did not arrive. Batches of 4 robots share one graph."""
    from lab_harness import ACCEPTANCE_STARTS, run_batch

    rows = []
    for k, mode in enumerate(["mpc"] * 3 + ["wheels"] * 3):  # 4 robots a graph: 2 cores for 5 processes
        starts = ACCEPTANCE_STARTS[4 * (k % 3): 4 * (k % 3) + 4]
        rows += run_batch(tmp_path / f"b{k}", 73 + k, lab, expert_file, starts, mode)
    print(json.dumps(rows, indent=None))
    assert len(rows) == 24
    for r in rows:
        assert r["rc"] == 0 and r["outcome"] in ("exit", "stopped"), r
        assert r["entered_constrained"] == [] and r["not_arrived"] == 0, r
        if r["stop"] == "stop_request":
            assert r["travel_after_stop_m"] <= 0.03, r
            if r["mode"] == "mpc":
                assert r["cancel_accepted"] is False, r
    assert sum(r["stop"] == "stop_request" for r in rows) >= 10 and sum(r["outcome"] == "exit" for r in rows) >= 10
