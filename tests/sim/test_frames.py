import math

import numpy as np
import pytest

from jitgym.sim import frames


@pytest.mark.parametrize("rpy", [(0, 0, 0), (0.3, -0.2, 1.0), (-1.0, 0.5, -2.5), (0.0, 1.2, 3.0)])
def test_quaternion_matrix_euler_roundtrip(rpy):
    q = frames.quat_from_euler(*rpy)
    r = frames.quat_to_matrix(q)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    q2 = frames.matrix_to_quat(r)
    assert np.allclose(q2, q if q[3] >= 0 else -q, atol=1e-12)
    assert np.allclose(frames.euler_from_quat(q), rpy, atol=1e-12)


def test_yaw_rotates_body_x_counter_clockwise():
    r = frames.quat_to_matrix(frames.quat_from_euler(0, 0, math.pi / 2))
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # facing north


def test_positive_pitch_is_nose_down():
    r = frames.quat_to_matrix(frames.quat_from_euler(0, 0.3, 0))
    assert (r @ [1, 0, 0])[2] < 0


def test_camera_axes_level_and_pitched():
    rc = frames.camera_rotation(np.eye(3), 0.0)
    assert np.allclose(rc[:, 2], [1, 0, 0])  # optical z = body forward
    assert np.allclose(rc[:, 0], [0, -1, 0])  # optical x = body right
    assert np.allclose(rc[:, 1], [0, 0, -1])  # optical y = down
    rc = frames.camera_rotation(np.eye(3), 20.0)
    a = math.radians(20)
    assert np.allclose(rc[:, 2], [math.cos(a), 0, -math.sin(a)])
    assert np.isclose(np.linalg.det(rc), 1.0)


def test_rotation_angle_between():
    a = frames.quat_to_matrix(frames.quat_from_euler(0, 0, 0.2))
    b = frames.quat_to_matrix(frames.quat_from_euler(0, 0, 0.5))
    assert math.isclose(frames.rotation_angle_between(a, b), 0.3, abs_tol=1e-9)
