"""The drawing of a robot (omnirobot.figures.robot_shape, docs/animation.md §1): outlines
to scale, checked against the geometry of docs/model.md §12 written out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnirobot.figures.robot_shape import CIRCLE_VERTICES, robot_outline, robot_shape
from omnirobot.plant.omni import RobotParams

# Outlines are a few rotations and additions of numbers of order 1 m: 1e-12 m is far
# above their round-off (~1e-16 m) and far below anything visible.
TOL = 1e-12


def _world(pose, b):
    x, y, phi = pose
    c, s = math.cos(phi), math.sin(phi)
    return np.array([x + c * b[0] - s * b[1], y + s * b[0] + c * b[1]])


def test_paper_robot_to_scale():
    p = RobotParams()
    pose = (0.7, -0.2, 0.4)
    out = robot_outline(p, pose)
    # the body: a closed circle through the three wheel centres, radius L
    assert out.body.shape == (CIRCLE_VERTICES + 1, 2)
    np.testing.assert_allclose(out.body[0], out.body[-1], atol=TOL)
    np.testing.assert_allclose(np.hypot(*(out.body - pose[:2]).T), p.L, atol=TOL)
    # wheels at delta = 30, 150, 270 deg, rolling along delta + 90 deg (conventions §8)
    for i, delta in enumerate((30.0, 150.0, 270.0)):
        d = math.radians(delta)
        centre = _world(pose, (p.L * math.cos(d), p.L * math.sin(d)))
        np.testing.assert_allclose(out.wheel_centres[i], centre, atol=TOL)
        roll = np.array([math.cos(d + math.pi / 2 + pose[2]), math.sin(d + math.pi / 2 + pose[2])])
        np.testing.assert_allclose(out.rolling[i], roll, atol=TOL)
        rect = out.wheels[i]
        np.testing.assert_allclose(rect[0], rect[-1], atol=TOL)
        # side 0-1 runs along the rolling direction, length 2r; side 1-2 along the axle, r
        np.testing.assert_allclose(rect[0] - rect[1], 2 * p.r * roll, atol=TOL)
        np.testing.assert_allclose(np.linalg.norm(rect[1] - rect[2]), p.r, atol=TOL)
        np.testing.assert_allclose(rect[:4].mean(axis=0), centre, atol=TOL)
        # an omni wheel's ground roller turns along the rolling direction: length 2r
        np.testing.assert_allclose(out.rollers[i][1] - out.rollers[i][0], 2 * p.r * roll, atol=TOL)
    # the heading triangle points along the body x axis, tip on the body outline
    np.testing.assert_allclose(out.heading[0], _world(pose, (p.L, 0.0)), atol=TOL)
    np.testing.assert_allclose(out.centre, pose[:2], atol=TOL)
    # the whole drawing lies within the stated radius
    shape = robot_shape(p)
    assert shape.radius == pytest.approx(math.hypot(p.L + p.r / 2, p.r), rel=1e-12)


def test_mecanum_rectangle_and_rollers():
    p = RobotParams(platform="mecanum4", half_length=0.2, half_width=0.15)
    shape = robot_shape(p, wheel_width=0.03)
    assert not shape.round_body
    corners = {tuple(np.round(v, 12)) for v in shape.body[:-1]}
    assert corners == {(0.2, 0.15), (0.2, -0.15), (-0.2, 0.15), (-0.2, -0.15)}
    assert shape.heading[0].tolist() == [0.2, 0.0]
    for i, gamma in enumerate((-45.0, 45.0, 45.0, -45.0)):
        seg = shape.rollers[i][1] - shape.rollers[i][0]
        # e = cos(gamma) a + sin(gamma) d with d = +x, a = +y; clipped by the half width
        g = math.radians(gamma)
        e = np.array([math.sin(g), math.cos(g)])
        np.testing.assert_allclose(seg, 2 * (0.015 / math.cos(g)) * e, atol=TOL)


def test_many_poses_equal_one_at_a_time():
    p = RobotParams(platform="omni4")
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [-0.5, 0.25, -1.0]])
    many = robot_outline(p, poses)
    assert many.wheels.shape == (3, 4, 5, 2)
    for k, pose in enumerate(poses):
        one = robot_outline(p, pose)
        for name in ("body", "wheels", "rollers", "heading", "centre", "wheel_centres"):
            np.testing.assert_allclose(getattr(many, name)[k], getattr(one, name), atol=TOL)


def test_bad_arguments():
    with pytest.raises(ValueError, match="pose: must have shape"):
        robot_outline(RobotParams(), (1.0, 2.0))
    with pytest.raises(ValueError, match="wheel_width: must be finite and > 0"):
        robot_shape(RobotParams(), wheel_width=0.0)
