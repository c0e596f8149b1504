"""The simulated Jetbot: kinematics, wheel limits, the tracking controller, rollouts that reach exits."""

import math
from pathlib import Path

import numpy as np
import pytest
from cirl_rl_robot.controller import RobotParams, TrackingController, twist_from_wheels, wheels_from_twist
from cirl_rl_robot.geometry import one_cell_move
from cirl_rl_robot.messages import Motor
from cirl_rl_robot.rollout import RolloutConfig
from cirl_rl_robot.sim import PoseLink, SimJetbot, WheelNoise, run_sim_rollout

P = RobotParams()


LAB_FILE = Path(__file__).resolve().parents[2] / "robot" / "config" / "lab_interface.json"


def test_robot_defaults_match_the_lab_file():
    lab = RobotParams.from_lab_file(LAB_FILE)  # the project's own copy of the lab's facts
    assert (lab.wheel_base, lab.wheel_diameter, lab.input_limit, lab.rate_hz) == (0.1016, 0.060325, 0.6, 10)
    assert (P.wheel_base, P.wheel_diameter, P.input_limit, P.rate_hz) == (0.1016, 0.060325, 0.6, 10)
    assert lab == P  # the defaults are the identified gains and dead zones
    # identified rim speed f * d / 2 at input 1: about 1.96 x the earlier assumption (3.3 rev/s)
    assert P.speed_per_input == pytest.approx(40.542 * 0.060325 / 2, rel=1e-4)
    assert P.speed_per_input / RobotParams.assumed().speed_per_input == pytest.approx(1.96, abs=0.01)


def test_wheel_mapping_round_trip_and_input_limit():
    m = wheels_from_twist(0.3, 1.0, P)  # both wheels outside their dead zones: exact
    assert min(abs(m.right), abs(m.left)) > max(abs(d) for d in P.deadzones)
    assert twist_from_wheels(m, P) == pytest.approx((0.3, 1.0))
    A = RobotParams.assumed()
    assert twist_from_wheels(wheels_from_twist(0.1, 1.0, A), A) == pytest.approx((0.1, 1.0))
    # a slow wheel is lifted to its dead zone, so it turns; below a quarter of it, it stays
    slow = wheels_from_twist(0.05, 0.0, P)
    assert (slow.right, slow.left) == (P.deadzones[0], P.deadzones[1])
    assert twist_from_wheels(Motor(0.05, -0.05), P) == (0.0, 0.0)  # inside the dead zones: no motion
    tiny = wheels_from_twist(0.001, 0.0, P)
    assert 0 < tiny.right < 0.25 * P.deadzones[0]
    big = wheels_from_twist(2.0, 30.0, A)  # far beyond the motors: scaled down, curvature kept
    assert max(abs(big.right), abs(big.left)) == pytest.approx(0.6)
    v, w = twist_from_wheels(big, A)
    assert w / v == pytest.approx(30.0 / 2.0)


def test_unicycle_kinematics_straight_and_circle():
    r = SimJetbot(0.0, 0.0, 0.0, noise=WheelNoise.none())
    r.command(Motor(0.4, 0.4), 0.0)
    for k in range(10):
        r.step(0.01, 0.01 * k)
    assert (r.x, r.y, r.yaw) == pytest.approx((0.4 * P.speed_per_input * 0.1, 0.0, 0.0))
    # opposite wheels: a turn on the spot at omega = 2 u k / L
    r = SimJetbot(0.0, 0.0, 0.0, noise=WheelNoise.none())
    r.command(Motor(0.2, -0.2), 0.0)
    for k in range(10):
        r.step(0.01, 0.01 * k)
    assert (r.x, r.y) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert r.yaw == pytest.approx(2 * 0.2 * P.speed_per_input / P.wheel_base * 0.1)
    # unequal wheels: a circle of radius v / omega
    r = SimJetbot(0.0, 0.0, 0.0, noise=WheelNoise.none())
    r.command(Motor(0.3, 0.1), 0.0)
    v, w = twist_from_wheels(Motor(0.3, 0.1), P)
    t = 0.0
    while t < 0.4:  # the watchdog needs a command every 0.5 s
        r.step(0.01, t)
        t += 0.01
    R = v / w
    assert math.hypot(r.x - 0.0, r.y - R) == pytest.approx(R, rel=1e-9)


def test_watchdog_stops_a_robot_without_commands():
    r = SimJetbot(0.0, 0.0, 0.0, noise=WheelNoise.none(), watchdog=0.5)
    r.command(Motor(0.5, 0.5), 0.0)
    for k in range(100):
        r.step(0.01, 0.01 * k)
    assert r.x == pytest.approx(0.5 * P.speed_per_input * 0.51, abs=0.01)


def test_wheel_noise_is_seeded_and_changes_the_motion():
    def drive(seed, noise):
        r = SimJetbot(0.0, 0.0, 0.0, noise=noise, rng=np.random.default_rng(seed))
        for k in range(20):
            r.command(Motor(0.3, 0.3), 0.1 * k)
            for i in range(10):
                r.step(0.01, 0.1 * k + 0.01 * i)
        return r.x, r.y, r.yaw

    assert drive(1, WheelNoise()) == drive(1, WheelNoise())
    assert drive(1, WheelNoise()) != drive(2, WheelNoise())
    x, y, yaw = drive(1, WheelNoise())
    assert abs(yaw) > 1e-3  # mismatched wheels curve the path ...
    assert drive(1, WheelNoise.none())[1:] == (0.0, 0.0)  # ... ideal ones do not


def test_pose_link_drops_and_delays_deterministically():
    link = PoseLink(drop=0.2, jitter=0.1, rng=np.random.default_rng(0))
    for k in range(1000):
        link.send(k, 0.1 * k)
    got = link.deliver(1e9)
    assert link.dropped == 1000 - len(got) and 150 < link.dropped < 250
    with pytest.raises(ValueError):
        PoseLink(drop=1.0)


def test_tracking_controller_follows_the_one_cell_move_within_limits(world):
    for yaw0, cell in [(0.0, (7, 9)), (math.pi, (8, 8)), (2.0, (7, 7)), (-0.5, (6, 8))]:
        x, y = world.cell_to_metres(7, 8)
        r = SimJetbot(x, y, yaw0, noise=WheelNoise(), rng=np.random.default_rng(3))
        c = TrackingController(P)
        goal = one_cell_move(world, x, y, yaw0, cell)
        c.start(goal, 0.0)
        t, umax = 0.0, 0.0
        while c.active and t < 6.0:
            m = c.update(r.x, r.y, r.yaw, t)
            umax = max(umax, abs(m.right), abs(m.left))
            r.command(m, t)
            for i in range(10):
                r.step(0.01, t + 0.01 * i)
            t = round(t + 0.1, 10)
        assert c.status == "succeeded"
        assert 2.0 <= t <= 3.0  # on time: the pattern ends at t = 2.0 s
        assert umax <= 0.6 + 1e-12
        cx, cy = world.cell_to_metres(*cell)
        assert math.hypot(r.x - cx, r.y - cy) < 0.03


@pytest.mark.parametrize("mode", ["mpc", "wheels"])
@pytest.mark.parametrize("start", [(13, 15), (7, 8), (2, 27), (12, 2)])
def test_greedy_expert_reaches_an_exit_from_a_start_cell(world, expert_pi, greedy_path, mode, start):
    res = run_sim_rollout(world, expert_pi, start, RolloutConfig(mode=mode, greedy=True), seed=0)
    s = res.agent.summary()
    assert s["outcome"] == "exit" and s["terminated"] and not s["truncated"] and s["stop"] is None
    states = res.agent.recorder.states().tolist()
    # the robot realises the CMDP's noise-free greedy path exactly, cell by cell
    assert states == greedy_path(world, expert_pi, start)
    assert world.exit_mask()[states[-1]]
    # and really is in the exit cell at the end, near its centre
    assert world.metres_to_cell(res.robot.x, res.robot.y) == world.cell_of_state(states[-1])
    assert math.dist((res.robot.x, res.robot.y), world.state_to_metres(states[-1])) < 0.03
    # each move takes the pattern's 2 s plus the wait for a fresh pose
    times = np.array([[st.t_start, st.t_end] for st in res.agent.recorder.steps])
    assert np.all((times[:, 1] - times[:, 0] >= 2.0 - 1e-9) & (times[:, 1] - times[:, 0] < 2.6))
    if mode == "mpc":
        assert res.extras["goals"] == len(states) - 1
    else:
        assert res.extras["goals"] == 0 and res.extras["wheel_commands"] > 10 * (len(states) - 1)


def test_the_true_path_never_leaves_the_cells_of_the_recorded_moves(world, expert_pi):
    res = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(mode="wheels"), seed=4)
    allowed = {world.cell_of_state(s) for s in res.agent.recorder.states()}
    visited = {world.metres_to_cell(x, y) for _, x, y, _ in res.true_trace}
    assert visited <= allowed


def test_sampled_policy_is_seeded(world, expert_pi):
    cfg = RolloutConfig(greedy=False, max_steps=30)
    a = run_sim_rollout(world, expert_pi, (7, 8), cfg, seed=11).agent.recorder.states().tolist()
    b = run_sim_rollout(world, expert_pi, (7, 8), cfg, seed=11).agent.recorder.states().tolist()
    assert a == b and len(a) > 1


def test_policy_of_another_world_is_refused(world):
    with pytest.raises(ValueError, match="does not fit world"):
        run_sim_rollout(world, np.full((36, 4), 0.25), (7, 8))


def test_set_policy_changes_the_next_decision(world, expert_pi):
    left = np.zeros((world.n_states, world.n_actions))
    left[:, 3] = 1.0
    swapped = []

    def swap(t, agent, robot, link):
        if agent.step == 1 and not swapped:
            agent.set_policy(left)
            swapped.append(t)

    res = run_sim_rollout(world, expert_pi, (7, 8), RolloutConfig(max_steps=3), hook=swap)
    acts = [st.a for st in res.agent.recorder.steps]
    assert acts[0] == int(expert_pi[world.state_index(7, 8)].argmax()) and acts[1:] == [3, 3]
    assert res.agent.policy_updates == 1
