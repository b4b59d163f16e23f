"""Rotations: quaternions, ZYX roll-pitch-yaw, skew matrices. numpy only.

Quaternion order in this package is (x, y, z, w), as ROS, pybullet and
pinocchio's Quaternion.coeffs() (pinocchio's Quaternion(w, x, y, z)
*constructor* takes w first: build pinocchio quaternions from a matrix or
from coeffs, not by position).

A rotation matrix R named R_world_from_base maps base-frame vectors into the
world: v_in_world = R @ v_in_base. Roll-pitch-yaw are ZYX Euler angles:
R = Rz(yaw) @ Ry(pitch) @ Rx(roll), the paper's (phi, theta, psi) of Eq. 15
and pinocchio.rpy's convention.
"""
import numpy as np


def quat_to_rotation(quat_xyzw):
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w); normalised first."""
    # as Python floats: the same IEEE arithmetic as numpy scalars, without their overhead
    x, y, z, w = (np.asarray(quat_xyzw, dtype=float) / np.linalg.norm(quat_xyzw)).tolist()
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ])


def rotation_to_quat(R):
    """Quaternion (x, y, z, w) of a rotation matrix, with w >= 0."""
    R = np.asarray(R, dtype=float)
    trace = np.trace(R)
    # Use the largest of (w, x, y, z) as the divisor: keeps the division well conditioned.
    if trace > max(R[0, 0], R[1, 1], R[2, 2]):
        w = 0.5 * np.sqrt(1.0 + trace)
        q = np.array([(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
                      (R[1, 0] - R[0, 1]) / (4 * w), w])
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        x = 0.5 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([x, (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x),
                      (R[2, 1] - R[1, 2]) / (4 * x)])
    elif R[1, 1] >= R[2, 2]:
        y = 0.5 * np.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        q = np.array([(R[0, 1] + R[1, 0]) / (4 * y), y, (R[1, 2] + R[2, 1]) / (4 * y),
                      (R[0, 2] - R[2, 0]) / (4 * y)])
    else:
        z = 0.5 * np.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        q = np.array([(R[0, 2] + R[2, 0]) / (4 * z), (R[1, 2] + R[2, 1]) / (4 * z), z,
                      (R[1, 0] - R[0, 1]) / (4 * z)])
    q /= np.linalg.norm(q)
    return q if q[3] >= 0.0 else -q


def rotation_to_rpy(R):
    """ZYX Euler angles (roll, pitch, yaw) in rad of R = Rz(yaw) Ry(pitch) Rx(roll).

    pitch in [-pi/2, pi/2]; roll and yaw in (-pi, pi].
    """
    R = np.asarray(R, dtype=float)
    roll = np.arctan2(R[2, 1], R[2, 2])
    pitch = np.arctan2(-R[2, 0], np.hypot(R[2, 1], R[2, 2]))
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def _rotation_x(angle_rad):
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rotation_y(angle_rad):
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def yaw_rotation(yaw_rad):
    """Rotation about world z by yaw (rad), Rz(yaw) (3, 3)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_rotation(rpy):
    """R = Rz(yaw) Ry(pitch) Rx(roll) from rpy = (roll, pitch, yaw) in rad."""
    roll, pitch, yaw = rpy
    return yaw_rotation(yaw) @ _rotation_y(pitch) @ _rotation_x(roll)


def rpy_to_quat(rpy):
    """Quaternion (x, y, z, w) of ZYX roll-pitch-yaw."""
    return rotation_to_quat(rpy_to_rotation(rpy))


def skew(v):
    """Cross-product matrix [v]x, so skew(a) @ b = a x b (the paper's omega_x of Eq. 13)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def wrap_angle(angle_rad):
    """Angle(s) wrapped into [-pi, pi)."""
    return np.mod(np.asarray(angle_rad, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
