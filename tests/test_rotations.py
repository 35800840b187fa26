"""The rotation helpers against Pinocchio's own conversions and known angles."""

import math

import numpy as np
import pinocchio as pin
import pytest

from controllers.rotations import (
    R_from_quat_wxyz,
    R_from_quat_xyzw,
    in_heading_frame,
    mean_angle,
    rot2,
    rot_z,
    wrap_angle,
    yaw_of,
)


def test_quaternions_in_both_orders_and_unnormalised():
    R = pin.rpy.rpyToMatrix(0.2, -0.4, 2.5)
    x, y, z, w = pin.Quaternion(R).coeffs()
    assert np.allclose(R_from_quat_xyzw(x, y, z, w), R)
    assert np.allclose(R_from_quat_wxyz(2 * w, 2 * x, 2 * y, 2 * z), R)      # normalised first


def test_yaw_wrap_and_mean():
    assert yaw_of(pin.rpy.rpyToMatrix(0.1, 0.2, 2.0)) == pytest.approx(2.0)
    assert yaw_of(rot_z(-3.0)) == pytest.approx(-3.0)
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi) and wrap_angle(-0.5) == pytest.approx(-0.5)
    assert mean_angle(math.pi - 0.1, -math.pi + 0.1) == pytest.approx(math.pi)   # across the cut
    assert np.allclose(rot2(0.7), rot_z(0.7)[:2, :2])


def test_a_point_in_the_heading_frame_ignores_roll_and_pitch():
    """A body at (1, 2, 0.9) facing +y (rolled and pitched too): a point 0.5 m along +y and 0.3 m
    up is 0.5 m ahead and 0.3 m up; one along -x is to its left. Several points at once."""
    R_WB = pin.rpy.rpyToMatrix(0.1, -0.2, math.pi / 2)
    p_WB = np.array([1.0, 2.0, 0.9])
    assert in_heading_frame(p_WB + [0.0, 0.5, 0.3], R_WB, p_WB) == pytest.approx([0.5, 0.0, 0.3])
    both = in_heading_frame([p_WB + [0.0, 0.5, 0.3], p_WB + [-0.2, 0.0, 0.0]], R_WB, p_WB)
    assert both == pytest.approx(np.array([[0.5, 0.0, 0.3], [0.0, 0.2, 0.0]]))


def test_yaw_of_quaternions_matches_the_rotation_matrix_yaw():
    from controllers.rotations import R_from_quat_wxyz, yaw_of, yaw_of_quat_wxyz

    q = np.random.default_rng(0).normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    np.testing.assert_allclose(yaw_of_quat_wxyz(*q.T), [yaw_of(R_from_quat_wxyz(*r)) for r in q], atol=1e-9)
