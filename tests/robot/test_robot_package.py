"""The ROS 2 package: ament_python metadata, launch file, and a core that never imports rclpy."""

import ast
import py_compile
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "robot"
CORE = ["messages", "geometry", "safety", "controller", "recorder", "rollout", "sim", "harvest", "display",
        "policy", "dds", "bag", "markers", "shutdown", "watchdog", "topics", "agent", "continuous", "faults",
        "node", "node_config", "node_logic", "sim_robot", "sim_lab", "continuous_recorder", "continuous_sim",
        "dds_types", "dds_links"]
NODE_MODULES = ("node.py", "node_config.py", "node_logic.py", "ros_node.py")  # the rollout node, entry point first


def test_package_xml_is_an_ament_python_package_with_the_ros_dependencies():
    root = ET.parse(PKG / "package.xml").getroot()
    assert root.get("format") == "3" and root.findtext("name") == "cirl_rl_robot"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", "geometry_msgs", "sensor_msgs", "std_msgs", "std_srvs", "sycabot_interfaces",
            "launch", "launch_ros", "visualization_msgs"} <= deps
    assert (PKG / "resource" / "cirl_rl_robot").exists()  # the ament index marker
    assert (PKG / "setup.cfg").read_text().count("$base/lib/cirl_rl_robot") == 2


def test_setup_py_declares_the_node_entry_point_and_installs_the_launch_file():
    tree = ast.parse((PKG / "setup.py").read_text())
    src = ast.unparse(tree)
    assert "rollout = cirl_rl_robot.node:main" in src and "launch/*.launch.py" in src
    assert "resource/{package_name}" in src


def test_launch_file_and_node_compile_and_agree_on_parameters(tmp_path):
    for f in [PKG / "launch" / "rollout.launch.py"] + [PKG / "cirl_rl_robot" / n for n in NODE_MODULES]:
        py_compile.compile(str(f), cfile=str(tmp_path / (f.name + "c")), doraise=True)
    node_tree = ast.parse((PKG / "cirl_rl_robot" / "node_config.py").read_text())
    params = next(ast.literal_eval(n.value) for n in node_tree.body
                  if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "PARAMETERS")
    launch_tree = ast.parse((PKG / "launch" / "rollout.launch.py").read_text())
    args = next(n.value for n in launch_tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "ARGS")
    launch = {k.value: ast.literal_eval(v.elts[0]) for k, v in zip(args.keys, args.values)}
    assert set(launch) == set(params), set(launch) ^ set(params)  # every node parameter is a launch argument
    for name, default in params.items():  # and with the node's default
        text = launch[name]
        got = (text == "true") if isinstance(default, bool) else type(default)(text)
        assert got == default, (name, text, default)
    mw = next(ast.literal_eval(n.value) for n in launch_tree.body
              if isinstance(n, ast.Assign) and n.targets[0].id == "MIDDLEWARE")
    # the lab's middleware, selectable: Fast DDS (its default) with a discovery server, or Cyclone DDS
    assert mw["rmw"][:2] == ("rmw_fastrtps_cpp", "RMW_IMPLEMENTATION")
    assert mw["discovery_server"][:2] == ("", "ROS_DISCOVERY_SERVER") and mw["domain_id"][1] == "ROS_DOMAIN_ID"
    src = (PKG / "launch" / "rollout.launch.py").read_text()
    assert 'SetEnvironmentVariable("ROS_DISCOVERY_SERVER", LaunchConfiguration("discovery_server")' in src
    assert 'SetEnvironmentVariable("RMW_IMPLEMENTATION", LaunchConfiguration("rmw"))' in src
    yaml_names = {line.split(":")[0].strip() for line in (PKG / "config" / "rollout.yaml").read_text().splitlines()
                  if line.startswith("    ") and ":" in line}
    assert yaml_names == set(params)


def test_the_core_never_imports_rclpy():
    for name in CORE:
        tree = ast.parse((PKG / "cirl_rl_robot" / f"{name}.py").read_text())
        for node in ast.walk(tree):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(m.split(".")[0] in ("rclpy", "sycabot_interfaces", "launch_ros") for m in mods), name
    # and importing all of it (in a fresh interpreter) pulls in no ROS module
    code = ("import sys; sys.path[:0] = [%r, %r]; " % (str(ROOT), str(PKG))
            + "; ".join(f"import cirl_rl_robot.{n}" for n in CORE)
            + "; bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'sycabot_interfaces')]"
            + "; assert not bad, bad; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_the_node_wires_the_halt_the_guard_the_bag_and_the_markers():
    """The rclpy side cannot run here; check that it connects the core (static; test_robot_node_logic.py drives
    the core itself, test_ros_real.py the whole node)."""
    ros = (PKG / "cirl_rl_robot" / "ros_node.py").read_text()
    for needle in ("signal_handler_options=SignalHandlerOptions.NO", "on_shutdown(halt.on_context_shutdown)",
                   "ShutdownHalt(node.halt_now", "T.cmd_vel, self._on_motor", "core.on_guard", "core.on_tick",
                   "self.core.on_alive()", "fut.set_result(True)", "MarkerArray", "fill_marker(", "core.begin()",
                   "self.guard_timer.reset()", "core.on_watchdog(", "STOP_ALL, self._on_stop_topic"):
        assert needle in ros, needle
    core = (PKG / "cirl_rl_robot" / "node_logic.py").read_text()
    for needle in ("self.agent.guard(", "self.agent.finished(now)", "RolloutBag(", "parse_heartbeat(",
                   "world_markers(", "t_start=None", "self.agent.start(now)"):
        assert needle in core, needle
    # the entry point stays importable without ROS and hands over to the rclpy module
    src = (PKG / "cirl_rl_robot" / "node.py").read_text()
    assert "from .ros_node import main as ros_main" in src and 'if __name__ == "__main__":' in src


def test_the_robot_modules_and_functions_stay_small():
    """Issue #19: no module of the package over 500 lines and no function over 80 (split along the seams)."""
    for f in sorted((PKG / "cirl_rl_robot").glob("*.py")):
        src = f.read_text()
        assert len(src.splitlines()) <= 500, f"{f.name}: {len(src.splitlines())} lines"
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                start = min([node.lineno] + [d.lineno for d in node.decorator_list])
                assert node.end_lineno - start + 1 <= 80, f"{f.name}: {node.name} is {node.end_lineno - start + 1} lines"


@pytest.mark.parametrize("old,parts", [("sim", ("sim_robot", "sim_lab")),
                                       ("continuous", ("continuous_recorder", "continuous_sim")),
                                       ("node", ("node_config",)), ("dds", ("dds_types", "dds_links"))])
def test_the_split_modules_keep_their_old_names(old, parts):
    """The modules split along their seams still export every public name they had, as the same objects."""
    import importlib

    if old == "dds":
        pytest.importorskip("cyclonedds", reason="the cyclonedds package is not installed")
    mod = importlib.import_module(f"cirl_rl_robot.{old}")
    before = {"sim": {"MotorBus", "PoseLink", "ServerModel", "SimActuator", "SimClock", "SimJetbot", "SimMPC",
                      "SimModel", "SimResult", "SimRun", "WheelNoise", "run_sim_rollout", "simulate"},
              "continuous": {"ContinuousAgent", "ContinuousConfig", "ContinuousPhase", "ContinuousRecorder",
                             "arc_points", "continuous_config_from_parameters", "run_sim_continuous"},
              "node": {"PARAMETERS", "main", "display_mode", "DISPLAY_MODES", "EXECUTOR_STALL"},
              "dds": {"DdsRolloutLink", "DdsSimRobotLink", "Header_", "Image_", "MiddlewareUnavailable", "Motor_",
                      "Point_", "Pose2D_", "PoseStamped_", "Pose_", "Quaternion_", "RobotTopics", "String_",
                      "SycabotPose2D_", "Time_", "default_qos", "from_dds", "loopback_config", "main",
                      "open_participant", "ros_topic", "sensor_data_qos", "to_dds", "image_sample", "run_rollout",
                      "run_sim_robot"}}[old]
    assert before <= set(dir(mod)), before - set(dir(mod))
    assert set(mod.__all__) <= set(dir(mod))
    for part in parts:
        sub = importlib.import_module(f"cirl_rl_robot.{part}")
        for name in sub.__all__:
            if name in before:
                assert getattr(mod, name) is getattr(sub, name), (old, part, name)


ROS_NAME = re.compile(r"/SycaBot|SycaBot_|/mocap_node|/cirl_|cirl_W|MPC_start_control|/cmd_vel|/visualisation|"
                      r"^(cirl_rollout|cirl_watchdog|lab_graph)$")


def _code_strings(tree):
    """The string constants of a module that are not docstrings (f-string parts included)."""
    docs = {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    return [(n.lineno, n.value) for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs]


def test_topic_service_action_and_node_names_are_spelled_only_in_topics_py():
    """Issue #19: a rename is one edit in topics.py; the other modules read the names from it."""
    found = []
    for f in sorted((PKG / "cirl_rl_robot").glob("*.py")):
        if f.name == "topics.py":
            continue
        found += [f"{f.name}:{line}: {text!r}" for line, text in _code_strings(ast.parse(f.read_text()))
                  if ROS_NAME.search(text)]
    assert not found, found
    # and the check sees them where they are
    names = [t for _, t in _code_strings(ast.parse((PKG / "cirl_rl_robot" / "topics.py").read_text()))
             if ROS_NAME.search(t)]
    assert "/cirl_stop_all" in names and "cirl_rollout" in names and "/mocap_node/" in names
    from cirl_rl_robot.topics import robot_topics

    t = robot_topics(3)
    assert (t.pose, t.cmd_vel, t.action, t.reference) == ("/mocap_node/SycaBot_W3/pose", "/SycaBot_W3/cmd_vel",
                                                           "/SycaBot_W3/MPC_start_control", "/SycaBot_W3/visualisation")
    assert (t.bag_goal, t.bag_events, t.bag_meta) == ("/cirl_W3/goal", "/cirl_W3/events", "/cirl_W3/meta")
    assert t == robot_topics(3) and hash(t) == hash(robot_topics(3)) and t != robot_topics(1)
