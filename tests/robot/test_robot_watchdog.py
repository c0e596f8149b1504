"""The Jetbot-side watchdog's logic (``watchdog.py``), driven with its own clock: no ROS needed.

The real-process behaviour (``kill -9`` of the rollout node, the wheels at zero within 0.3 s) is in
``test_ros_real.py``; here each rule is checked where it would break.
"""

import pytest
from cirl_rl_robot.messages import Motor
from cirl_rl_robot.watchdog import WatchdogConfig, WheelWatchdog, parse_heartbeat

GO = Motor(0.4, 0.4)


class Wire:
    def __init__(self):
        self.sent: list[Motor] = []

    def __call__(self, right, left):
        self.sent.append(Motor(right, left))


def _driving(cfg=WatchdogConfig()):
    wire = Wire()
    dog = WheelWatchdog(wire, cfg)
    dog.on_heartbeat("drive s1", 0.0)
    dog.on_pc_wheels(GO, 0.0)
    return dog, wire


def test_it_relays_the_pc_while_the_heartbeat_is_fresh_and_nothing_before_it():
    wire = Wire()
    dog = WheelWatchdog(wire)
    dog.on_pc_wheels(GO, 0.0)  # no heartbeat yet: not relayed, and no zero either (idle: the lab's other users)
    dog.tick(1.0)
    assert wire.sent == [] and dog.state == "idle"
    dog.on_heartbeat("drive s1", 1.0)
    dog.on_pc_wheels(GO, 1.05)
    assert wire.sent == [GO] and dog.state == "drive"


@pytest.mark.parametrize("timeout", [0.1, 0.2])
def test_silence_zeroes_the_wheels_within_the_timeout_plus_one_check(timeout):
    cfg = WatchdogConfig(timeout=timeout)
    dog, wire = _driving(cfg)
    t, dt = 0.0, 1.0 / cfg.guard_hz
    while dog.state == "drive":  # the node died at t = 0: no heartbeat, no command
        t += dt
        dog.tick(t)
    assert wire.sent[-1] == Motor() and t <= timeout + dt + 1e-9 and t > timeout
    assert "no heartbeat" in dog.reasons[-1][1]


def test_the_guard_answers_the_mpc_at_once_holds_then_lets_go_and_never_relays_that_session_again():
    dog, wire = _driving()
    dog.on_heartbeat("halt s1", 0.05)  # the node stopped (a second Ctrl-C may follow and kill it)
    assert dog.state == "guard" and wire.sent[-1] == Motor()
    n = len(wire.sent)
    dog.on_motor_observed(Motor(0.3, 0.2), 0.1)  # the MPC runs its goal on: answered by a zero at once
    assert len(wire.sent) == n + 1 and wire.sent[-1] == Motor() and dog.overrides == 1
    dog.on_motor_observed(Motor(), 0.11)  # a zero is not answered
    assert len(wire.sent) == n + 1
    for k in range(1, 100):  # zeros at guard_hz while guarding
        dog.tick(0.1 + k * 0.01)
    assert dog.state == "guard" and dog.zeros > 50
    dog.tick(0.1 + 1.0 + 1e-6)  # hold s after the last answered command: released
    assert dog.state == "idle"
    dog.on_heartbeat("drive s1", 1.2)  # the same session comes back (a WiFi drop healed): still refused
    dog.on_pc_wheels(GO, 1.2)
    assert GO not in wire.sent[n:] and dog.state == "idle"
    dog.on_heartbeat("drive s2", 1.3)  # a new rollout node arms it again
    dog.on_pc_wheels(GO, 1.31)
    assert wire.sent[-1] == GO and dog.state == "drive"


def test_a_stale_command_is_not_relayed_and_garbage_heartbeats_are_ignored():
    dog, wire = _driving()
    dog.on_pc_wheels(GO, 0.5)  # the heartbeat is 0.5 s old (the check has not run yet): dropped
    assert wire.sent == [GO]
    assert parse_heartbeat("drive") is None and parse_heartbeat("run s1") is None
    dog.on_heartbeat("nonsense", 0.5)
    assert dog.last_beat == 0.0


def test_a_timeout_that_cannot_meet_0_3_s_is_refused():
    with pytest.raises(ValueError, match="exceeds 0.3 s"):
        WatchdogConfig(timeout=0.3)
    with pytest.raises(ValueError, match="hold must be > 0"):
        WatchdogConfig(hold=0)


def test_the_jetbot_side_modules_are_python_3_6():
    """The watchdog runs on the Jetbot (Foxy, Python 3.6): no dataclasses, no postponed annotations, 3.6 syntax."""
    import ast
    from pathlib import Path

    pkg = Path(__file__).resolve().parents[2] / "robot" / "cirl_rl_robot"
    for name in ("watchdog", "watchdog_node", "topics", "__init__"):
        src = (pkg / f"{name}.py").read_text()
        tree = ast.parse(src, feature_version=(3, 6))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert node.module not in ("__future__", "dataclasses"), (name, node.module)
                assert node.level == 0 or node.module in ("watchdog", "topics"), (name, node.module)
            if isinstance(node, ast.Import):
                assert all(a.name in ("rclpy", "time", "math") for a in node.names), name
            if isinstance(node, ast.AnnAssign) or (isinstance(node, ast.FunctionDef) and (
                    node.returns is not None or any(a.annotation is not None for a in node.args.args))):
                raise AssertionError(f"{name}: annotations (keep 3.6 simple): line {node.lineno}")


def test_in_the_simulated_lab_the_jetbot_watchdog_keeps_a_stop_under_3_cm_with_wifi_latency(world, expert_pi):
    """The lab model with the MPC on the Jetbot and 20-80 ms of WiFi: the PC-side guard alone lets the MPC's commands
    run most of each period (the zero crosses the WiFi twice); the watchdog answers on the Jetbot."""
    from cirl_rl_robot.rollout import RolloutConfig
    from cirl_rl_robot.sim import SimModel, run_sim_rollout

    worst, answered = {}, 0
    for dog in (False, True):
        travel = []
        for k in range(8):
            after = 0.1 + 1.8 * k / 7  # stop times spread over the first move

            def hook(t, agent, robot, link, after=after):
                if agent.step == 0 and agent.phase.value == "moving" and t - agent.move_start >= after:
                    agent.request_stop("operator", t)

            res = run_sim_rollout(world, expert_pi, (13, 15), RolloutConfig(mode="mpc"), seed=k, hook=hook,
                                  model=SimModel.lab(motor_latency=(0.02, 0.08), jetbot_watchdog=dog))
            assert res.agent.cancel_accepted is False
            travel.append(res.extras["travel_after_stop_m"])
            answered += res.extras["watchdog_overrides"] or 0
        worst[dog] = max(travel)
    assert worst[True] <= 0.03 < worst[False], worst
    assert answered > 20  # it answered the MPC's commands on the Jetbot
