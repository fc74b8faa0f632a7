"""Coordinate frames and rotations, defined once for the whole project.

Frames
------
world (ENU)
    x east, y north, z up; metres. Gravity is ``(0, 0, -g)``. The ground is the plane z = 0.
body (FLU)
    x forward, y left, z up, origin at the centre of mass. Yaw is the rotation of body x from
    world x about world z, counter-clockwise positive.
camera (optical)
    x right, y down, z forward (along the optical axis), origin at the lens. The camera is rigidly
    mounted on the body and pitched down by ``pitch_down_deg``.

Quaternions are ``(x, y, z, w)`` as PyBullet stores them, and ``q`` of a body always rotates
vectors from the body frame into the world frame: ``v_world = R(q) @ v_body``.
"""

from __future__ import annotations

import math

import numpy as np

# Rotation taking camera-optical vectors into the body frame when the camera looks along body +x
# with zero pitch: optical z (forward) -> body x, optical x (right) -> body -y, optical y (down)
# -> body -z.
R_BODY_FROM_OPTICAL_LEVEL = np.array(
    [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]], dtype=np.float64
)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion ``q = (x, y, z, w)``."""
    x, y, z, w = (float(c) for c in q)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return np.array(
        [
            [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
            [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
            [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
        ]
    )


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` with ``w >= 0`` of a rotation matrix (3, 3)."""
    m = np.asarray(m, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0.0 else -q


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion of intrinsic Z-Y-X Euler angles in radians: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def euler_from_quat(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw in radians (Z-Y-X convention of :func:`quat_from_euler`)."""
    x, y, z, w = (float(c) for c in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of two ``(x, y, z, w)`` quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def rotation_angle_between(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle in radians of the relative rotation ``r_aᵀ r_b`` between two rotation matrices."""
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


def yaw_frame_matrix(yaw: float) -> np.ndarray:
    """Rotation (3, 3) of the yaw-only frame (heading frame): ``v_world = Rz(yaw) v_yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def camera_rotation(r_world_body: np.ndarray, pitch_down_deg: float) -> np.ndarray:
    """Rotation (3, 3) taking camera-optical vectors into the world frame.

    The camera looks along body +x, tilted down by ``pitch_down_deg`` (a positive rotation about
    body +y in FLU tips the optical axis towards the ground).
    """
    a = math.radians(pitch_down_deg)
    c, s = math.cos(a), math.sin(a)
    r_pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # Ry(+a) in FLU
    return r_world_body @ r_pitch @ R_BODY_FROM_OPTICAL_LEVEL


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap radians to ``[-pi, pi)``."""
    return (
        (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
        if isinstance(a, np.ndarray)
        else ((a + math.pi) % (2 * math.pi) - math.pi)
    )
