"""Pose -> cell, cell -> waypoint, yaw from quaternions, the one-cell move and its reference."""

import math

import numpy as np
import pytest
from cirl_rl_robot.geometry import (
    MoveTiming,
    angle_diff,
    cell_to_waypoint,
    one_cell_move,
    pose_to_cell,
    reference_at,
    target_cell,
    wrap_angle,
)
from cirl_rl_robot.messages import ControlGoal, Pose2D, PoseStamped, Time, quaternion_from_yaw, yaw_from_quaternion

UP, RIGHT, DOWN, LEFT = 2, 1, 0, 3  # lab maze actions: [0,-1], [1,0], [0,1], [-1,0]


def test_lab_maze_actions_are_what_the_tests_assume(world):
    assert world.shape == (16, 31) and world.gridsize == pytest.approx(0.2)
    assert world.actions.tolist() == [[0, -1], [1, 0], [0, 1], [-1, 0]]


@pytest.mark.parametrize("yaw", np.linspace(-math.pi + 1e-9, math.pi, 25))
def test_yaw_quaternion_round_trip(yaw):
    q = quaternion_from_yaw(yaw)
    assert yaw_from_quaternion(q.x, q.y, q.z, q.w) == pytest.approx(wrap_angle(yaw), abs=1e-12)
    # a non-normalised quaternion and the antipodal one give the same heading
    assert yaw_from_quaternion(3 * q.x, 3 * q.y, 3 * q.z, 3 * q.w) == pytest.approx(wrap_angle(yaw), abs=1e-12)
    assert angle_diff(yaw_from_quaternion(-q.x, -q.y, -q.z, -q.w), yaw) == pytest.approx(0.0, abs=1e-12)


def test_yaw_of_a_tilted_robot_and_a_degenerate_quaternion():
    # yaw 0.7 then a small roll: the heading about z stays 0.7
    cy, sy = math.cos(0.35), math.sin(0.35)
    cr, sr = math.cos(0.05), math.sin(0.05)
    w, x, y, z = cy * cr, cy * sr, sy * sr, sy * cr  # q_yaw * q_roll
    assert yaw_from_quaternion(x, y, z, w) == pytest.approx(0.7, abs=1e-9)
    with pytest.raises(ValueError, match="invalid"):
        yaw_from_quaternion(0, 0, 0, 0)


def test_pose_to_cell_round_trip_on_every_cell(world):
    for i in range(world.shape[0]):
        for j in range(world.shape[1]):
            wp = cell_to_waypoint(world, (i, j), theta=1.0)
            assert pose_to_cell(world, wp.x, wp.y) == (i, j)
            assert wp.theta == pytest.approx(1.0)
            # anywhere inside the 0.2 m cell maps to it ...
            for dx, dy in [(0.099, 0.0), (-0.099, 0.0), (0.0, 0.099), (0.0, -0.099), (0.07, -0.07)]:
                assert pose_to_cell(world, wp.x + dx, wp.y + dy) == (i, j)
            # ... and just across an edge to the neighbour (or off the map)
            right = (i + 1, j) if i + 1 < world.shape[0] else None
            assert pose_to_cell(world, wp.x + 0.101, wp.y) == right


def test_pose_to_cell_off_the_map(world):
    x0, x1, y0, y1 = world.bounds
    assert (x0, x1, y0, y1) == pytest.approx((-1.6, 1.6, -3.1, 3.1))
    for x, y in [(x0 - 0.01, 0.0), (x1 + 0.01, 0.0), (0.0, y0 - 0.01), (0.0, y1 + 0.01), (5, 5),
                 (float("nan"), 0.0), (0.0, float("inf"))]:
        assert pose_to_cell(world, x, y) is None
    assert pose_to_cell(world, x0 + 1e-6, y0 + 1e-6) == (0, 0)
    assert pose_to_cell(world, -1.5, -3.0) == (0, 0)  # the centre of cell (0, 0)
    assert pose_to_cell(world, 1.5, 3.0) == (15, 30)


def test_pose_stamped_to_cell_and_time_round_trip(world):
    msg = PoseStamped.from_xy_yaw(0.41, -0.19, -2.5, t=1234.5678901)
    assert pose_to_cell(world, msg.x, msg.y) == (10, 14)
    assert msg.yaw == pytest.approx(-2.5)
    assert msg.header.stamp == Time(1234, 567890100)
    assert msg.stamp == pytest.approx(1234.5678901, abs=1e-9)
    assert Time.from_seconds(2.9999999999).to_seconds() == pytest.approx(3.0)
    assert Time.from_seconds(2.9999999999).nanosec < 1_000_000_000


def test_target_cell_and_off_grid_moves(world):
    assert target_cell(world, (7, 8), UP) == (7, 9)
    assert target_cell(world, (7, 8), DOWN) == (7, 7)
    assert target_cell(world, (7, 8), RIGHT) == (8, 8)
    assert target_cell(world, (7, 8), LEFT) == (6, 8)
    assert target_cell(world, (0, 22), LEFT) is None  # the CMDP's stay
    assert target_cell(world, (15, 30), UP) is None


def test_one_cell_move_path_and_timestamps(world):
    x, y = world.cell_to_metres(7, 8)
    goal = one_cell_move(world, x, y, 0.0, (7, 9))
    assert goal.timestamps == (0.0, 0.5, 2.0)
    p0, p1, p2 = goal.path
    assert (p0.x, p0.y, p0.theta) == pytest.approx((x, y, 0.0))              # current pose at t=0
    assert (p1.x, p1.y, p1.theta) == pytest.approx((x, y, math.pi / 2))      # same position, facing the cell
    assert (p2.x, p2.y, p2.theta) == pytest.approx((x, y + 0.2, math.pi / 2))  # next centre, that heading
    # moving left while facing right: the turn goes to pi (either way round is the same heading)
    goal = one_cell_move(world, x, y, 0.0, (6, 8))
    assert abs(angle_diff(goal.path[1].theta, math.pi)) < 1e-12
    assert (goal.path[2].x, goal.path[2].y) == pytest.approx(world.cell_to_metres(6, 8))


def test_one_cell_move_from_an_off_centre_pose_heads_for_the_next_centre(world):
    cx, cy = world.cell_to_metres(7, 9)
    x, y = world.cell_to_metres(7, 8)
    x += 0.03  # drifted 3 cm to the right
    goal = one_cell_move(world, x, y, 1.2, (7, 9), MoveTiming(0.4, 1.5))
    assert goal.timestamps == (0.0, 0.4, 1.5)
    h = math.atan2(cy - y, cx - x)
    assert goal.path[1].theta == pytest.approx(h) and goal.path[2].theta == pytest.approx(h)
    assert (goal.path[1].x, goal.path[1].y) == pytest.approx((x, y))
    assert (goal.path[2].x, goal.path[2].y) == pytest.approx((cx, cy))


def test_reference_along_the_move(world):
    x, y = world.cell_to_metres(7, 8)
    goal = one_cell_move(world, x, y, 0.0, (7, 9))
    ref, v, w = reference_at(goal, 0.25)  # half-way through the turn
    assert (ref.x, ref.y, ref.theta) == pytest.approx((x, y, math.pi / 4))
    assert v == pytest.approx(0.0) and w == pytest.approx((math.pi / 2) / 0.5)
    ref, v, w = reference_at(goal, 1.25)  # half-way along the straight
    assert (ref.x, ref.y, ref.theta) == pytest.approx((x, y + 0.1, math.pi / 2))
    assert v == pytest.approx(0.2 / 1.5) and w == pytest.approx(0.0)
    ref, v, w = reference_at(goal, 5.0)  # holds the end
    assert (ref.x, ref.y) == pytest.approx((x, y + 0.2)) and v == 0.0 and w == 0.0
    assert reference_at(goal, -1.0)[0] == goal.path[0]


def test_control_goal_validates():
    with pytest.raises(ValueError, match="timestamp"):
        ControlGoal(path=(Pose2D(), Pose2D()), timestamps=(0.0,))
    with pytest.raises(ValueError, match="decrease"):
        ControlGoal(path=(Pose2D(), Pose2D()), timestamps=(1.0, 0.5))
    with pytest.raises(ValueError, match="t_turn"):
        MoveTiming(2.0, 1.0)
