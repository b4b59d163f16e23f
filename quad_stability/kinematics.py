"""Closed-form leg kinematics of the paper (Han et al. 2023, Eq. 8-12), numpy only.

Per leg, q_leg = (HAA, HFE, KFE) in rad; the HAA axis is +x at the hip, HFE and
KFE are about -y (the URDF's axes, which make Eq. 9 hold as printed). Positions
are in metres in the base frame unless the name says otherwise.

Sign variables: the printed Eq. 10 swaps alpha and beta for the leg order
LF, RF, RH, LH (see legs.py). Here alpha = SIGN_X (front/hind, on L2) and
beta = SIGN_Y (left/right, on L1 and L3), which agrees with the URDF.
"""
import functools
from types import SimpleNamespace

import numpy as np

from quad_stability.legs import FOOT_RADIUS, N_LEGS, SIGN_X, SIGN_Y, LegGeometry

DEFAULT_GEOMETRY = LegGeometry()


def _wrap_angle(angle_rad):
    """Angle in (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle_rad, 2.0 * np.pi)


def foot_position_in_base(q_leg, leg, geom=DEFAULT_GEOMETRY):
    """Foot of `leg` in the base frame (m), Eq. 9 with alpha = SIGN_X, beta = SIGN_Y."""
    q1, q2, q3 = q_leg
    s1, c1 = np.sin(q1), np.cos(q1)
    s2, c2 = np.sin(q2), np.cos(q2)
    s23, c23 = np.sin(q2 + q3), np.cos(q2 + q3)
    sx, sy = SIGN_X[leg], SIGN_Y[leg]
    # leg extension in the HFE sagittal plane: forward and downward (m)
    forward = geom.l4 * s2 + geom.l5 * s23
    down = geom.l4 * c2 + geom.l5 * c23
    return np.array([
        forward + sx * geom.l2,                          # Eq. 9, x
        sy * (geom.l3 * c1 + geom.l1) + s1 * down,       # Eq. 9, y
        sy * geom.l3 * s1 - c1 * down,                   # Eq. 9, z
    ])


def foot_jacobian_in_base(q_leg, leg, geom=DEFAULT_GEOMETRY):
    """d p_foot_in_base / d q_leg (m/rad), Eq. 12."""
    q1, q2, q3 = q_leg
    s1, c1 = np.sin(q1), np.cos(q1)
    s2, c2 = np.sin(q2), np.cos(q2)
    s23, c23 = np.sin(q2 + q3), np.cos(q2 + q3)
    sy = SIGN_Y[leg]
    forward = geom.l4 * s2 + geom.l5 * s23
    down = geom.l4 * c2 + geom.l5 * c23
    return np.array([
        [0.0, down, geom.l5 * c23],
        # Eq. 12 prints J[1,1] = -L4 s1 s2 + L5 s1 s23; the derivative of Eq. 9 is
        # -L4 s1 s2 - L5 s1 s23 (= -s1 * forward), used here (a sign typo in the paper).
        [-sy * geom.l3 * s1 + c1 * down, -s1 * forward, -geom.l5 * s1 * s23],
        [sy * geom.l3 * c1 + s1 * down, c1 * forward, geom.l5 * c1 * s23],
    ])


def leg_inverse_kinematics(p_foot_in_base, leg, geom=DEFAULT_GEOMETRY):
    """Inverse of Eq. 9 for one leg: returns (q_leg (3,), reachable).

    Branch: foot below the HAA axis in the leg's abduction plane, knee KFE >= 0
    (knee behind). An unreachable target gives the nearest reachable solution
    (leg length clamped, or the foot put on the HAA cylinder of radius L3) and
    reachable=False; the result is always finite.
    """
    p_foot_in_hip = np.asarray(p_foot_in_base, dtype=float) - geom.hip_in_base(leg)
    x, y, z = p_foot_in_hip
    sy = SIGN_Y[leg]
    reachable = True

    # HAA: (y, z) = Rx(q1) (sy L3, -down), from Eq. 9's y and z rows.
    r_yz_sq = y * y + z * z
    down_sq = r_yz_sq - geom.l3 ** 2
    if down_sq < 0.0:  # target inside the cylinder the HFE axis sweeps
        reachable = False
        down_sq = 0.0
    down = np.sqrt(down_sq)
    q1 = _wrap_angle(np.arctan2(z, y) - np.arctan2(-down, sy * geom.l3))

    # KFE: |(forward, down)|^2 = L4^2 + L5^2 + 2 L4 L5 c3 (law of cosines on Eq. 9).
    forward = x
    leg_length = np.hypot(forward, down)
    length_min, length_max = abs(geom.l4 - geom.l5), geom.l4 + geom.l5
    if leg_length > length_max or leg_length < length_min:
        reachable = False
        clamped = min(max(leg_length, length_min), length_max)
        if leg_length > 0.0:
            forward, down = forward * clamped / leg_length, down * clamped / leg_length
        else:
            forward, down = 0.0, clamped
        leg_length = clamped
    c3 = (leg_length ** 2 - geom.l4 ** 2 - geom.l5 ** 2) / (2.0 * geom.l4 * geom.l5)
    q3 = np.arccos(np.clip(c3, -1.0, 1.0))

    # HFE: forward = k1 s2 + k2 c2, down = k1 c2 - k2 s2 with k1 = L4 + L5 c3, k2 = L5 s3.
    k1 = geom.l4 + geom.l5 * np.cos(q3)
    k2 = geom.l5 * np.sin(q3)
    q2 = _wrap_angle(np.arctan2(forward, down) - np.arctan2(k2, k1))
    return np.array([q1, q2, q3]), reachable


# -- all four legs at once: the per-leg expressions above on (4,) arrays, one row per leg.
# numpy's elementwise sin, cos, arctan2, hypot, sqrt give the scalar results bit for bit;
# `x ** 2` does not quite (an array is squared exactly, a scalar goes through pow()), so
# the batched IK's q3 may differ from leg_inverse_kinematics' in the last bit.

@functools.lru_cache(maxsize=8)
def _leg_constants(geom):
    """Per-leg constants (4,) of `geom`, built once: sign products in the per-leg order of operations."""
    return SimpleNamespace(
        hip_in_base=np.array([geom.hip_in_base(i) for i in range(N_LEGS)]),  # (4, 3) m
        sx_l2=SIGN_X * geom.l2,
        sy_l3=SIGN_Y * geom.l3,
        minus_sy_l3=-SIGN_Y * geom.l3,
    )


def _leg_terms(q12, geom):
    """Per leg (4,): sin q1, cos q1, sin(q2 + q3), cos(q2 + q3), and the extension forward and
    down in the HFE sagittal plane (m), from a leg-major (12,) joint vector."""
    angles = np.asarray(q12, dtype=float).reshape(N_LEGS, 3).T.copy()  # (3, 4): q1, q2, q3 rows
    angles[2] += angles[1]  # q2 + q3
    (s1, s2, s23), (c1, c2, c23) = np.sin(angles), np.cos(angles)
    forward = geom.l4 * s2 + geom.l5 * s23
    down = geom.l4 * c2 + geom.l5 * c23
    return s1, c1, s23, c23, forward, down


def _feet_positions(terms, geom):
    s1, c1, _, _, forward, down = terms
    k = _leg_constants(geom)
    p_feet_in_base = np.empty((N_LEGS, 3))
    p_feet_in_base[:, 0] = forward + k.sx_l2                                # Eq. 9, x
    p_feet_in_base[:, 1] = SIGN_Y * (geom.l3 * c1 + geom.l1) + s1 * down    # Eq. 9, y
    p_feet_in_base[:, 2] = k.sy_l3 * s1 - c1 * down                         # Eq. 9, z
    return p_feet_in_base


def _feet_jacobians(terms, geom):
    s1, c1, s23, c23, forward, down = terms
    k = _leg_constants(geom)
    J = np.empty((N_LEGS, 3, 3))  # Eq. 12, with foot_jacobian_in_base's J[1,1]
    J[:, 0, 0] = 0.0
    J[:, 0, 1] = down
    J[:, 0, 2] = geom.l5 * c23
    J[:, 1, 0] = k.minus_sy_l3 * s1 + c1 * down
    J[:, 1, 1] = -s1 * forward
    J[:, 1, 2] = -geom.l5 * s1 * s23
    J[:, 2, 0] = k.sy_l3 * c1 + s1 * down
    J[:, 2, 1] = c1 * forward
    J[:, 2, 2] = geom.l5 * c1 * s23
    return J


def feet_positions_in_base(q12, geom=DEFAULT_GEOMETRY):
    """All four feet in the base frame (4, 3) m, rows in LEG_NAMES order (Eq. 9 per leg)."""
    return _feet_positions(_leg_terms(q12, geom), geom)


def feet_jacobians_in_base(q12, geom=DEFAULT_GEOMETRY):
    """Per-leg blocks d p_foot_i / d q_leg_i (4, 3, 3) m/rad (Eq. 12 per leg)."""
    return _feet_jacobians(_leg_terms(q12, geom), geom)


def feet_positions_and_jacobians_in_base(q12, geom=DEFAULT_GEOMETRY):
    """(feet_positions_in_base, feet_jacobians_in_base) of q12, the trigonometry computed once."""
    terms = _leg_terms(q12, geom)
    return _feet_positions(terms, geom), _feet_jacobians(terms, geom)


def shank_angular_velocities_in_base(q12, qd12):
    """Angular velocity of each shank (and its foot sphere) relative to the base, in the base
    frame (4, 3) rad/s: qd_HAA about x, plus (qd_HFE + qd_KFE) about the HFE/KFE axis, which is
    -y turned by the HAA angle, (0, -cos q1, -sin q1) (the URDF's axes, Eq. 9's angles)."""
    q = np.asarray(q12, dtype=float).reshape(N_LEGS, 3)
    qd = np.asarray(qd12, dtype=float).reshape(N_LEGS, 3)
    pitch_rate = qd[:, 1] + qd[:, 2]
    return np.column_stack((qd[:, 0], -pitch_rate * np.cos(q[:, 0]), -pitch_rate * np.sin(q[:, 0])))


def inverse_kinematics(p_feet_in_base, geom=DEFAULT_GEOMETRY):
    """IK of all four feet (4, 3) m in the base frame: returns (q12 (12,) rad, reachable (4,) bool).

    leg_inverse_kinematics on each row, the same branch and the same clamping of
    unreachable targets. A non-finite target gives NaN joints (as per leg).
    """
    k = _leg_constants(geom)
    p_foot_in_hip = np.asarray(p_feet_in_base, dtype=float).reshape(N_LEGS, 3) - k.hip_in_base
    x, y, z = p_foot_in_hip.T
    q = np.empty((3, N_LEGS))  # rows q1, q2, q3 (rad)

    # HAA: (y, z) = Rx(q1) (sy L3, -down), from Eq. 9's y and z rows.
    down_sq = (y * y + z * z) - geom.l3 ** 2
    inside = down_sq < 0.0  # target inside the cylinder the HFE axis sweeps
    down = np.sqrt(np.maximum(down_sq, 0.0))  # (NaN stays NaN)
    q[0] = np.arctan2(z, y) - np.arctan2(-down, k.sy_l3)

    # KFE: |(forward, down)|^2 = L4^2 + L5^2 + 2 L4 L5 c3 (law of cosines on Eq. 9).
    forward = x
    leg_length = np.hypot(forward, down)
    length_min, length_max = abs(geom.l4 - geom.l5), geom.l4 + geom.l5
    out_of_range = (leg_length > length_max) | (leg_length < length_min)
    if out_of_range.any():  # nearest reachable point along the same direction
        clamped = np.clip(leg_length, length_min, length_max)
        positive = leg_length > 0.0
        divisor = np.where(positive, leg_length, 1.0)
        forward = np.where(out_of_range, np.where(positive, forward * clamped / divisor, 0.0), forward)
        down = np.where(out_of_range, np.where(positive, down * clamped / divisor, clamped), down)
        leg_length = np.where(out_of_range, clamped, leg_length)
    c3 = (leg_length ** 2 - geom.l4 ** 2 - geom.l5 ** 2) / (2.0 * geom.l4 * geom.l5)
    q[2] = np.arccos(np.minimum(np.maximum(c3, -1.0), 1.0))

    # HFE: forward = k1 s2 + k2 c2, down = k1 c2 - k2 s2 with k1 = L4 + L5 c3, k2 = L5 s3.
    k1 = geom.l4 + geom.l5 * np.cos(q[2])
    k2 = geom.l5 * np.sin(q[2])
    q[1] = np.arctan2(forward, down) - np.arctan2(k2, k1)
    q[:2] = _wrap_angle(q[:2])
    return q.T.reshape(3 * N_LEGS), ~(inside | out_of_range)


def nominal_joint_positions(height=0.315, geom=DEFAULT_GEOMETRY):
    """Initial stand: the base `height` (m) above flat ground, each foot straight under its
    HFE axis (foot centres FOOT_RADIUS above the ground)."""
    p_feet_in_base = np.array([geom.nominal_foot_in_base(i, height - FOOT_RADIUS) for i in range(N_LEGS)])
    q12, _ = inverse_kinematics(p_feet_in_base, geom)
    return q12


def feet_positions_in_world(p_base_in_world, R_world_from_base, q12, geom=DEFAULT_GEOMETRY):
    """Eq. 8: W p_i = W p_base + W R_B B p_i, for all four feet (4, 3).

    The paper writes W p_com; here the base frame origin (the base centre) is used.
    """
    p_feet_in_base = feet_positions_in_base(q12, geom)
    return np.asarray(p_base_in_world, dtype=float) + p_feet_in_base @ np.asarray(R_world_from_base).T


def feet_jacobians_in_world(R_world_from_base, q12, geom=DEFAULT_GEOMETRY):
    """d p_i_in_world / d q_leg_i with the base held still (4, 3, 3): R J_i."""
    return np.asarray(R_world_from_base) @ feet_jacobians_in_base(q12, geom)


def inverse_kinematics_in_world(p_feet_in_world, p_base_in_world, R_world_from_base, geom=DEFAULT_GEOMETRY):
    """Joint positions that put the feet at p_feet_in_world (4, 3) for the given base pose
    (Eq. 8 inverted, then the analytic IK): (q12, reachable (4,) bool)."""
    p_rel = np.asarray(p_feet_in_world, dtype=float) - np.asarray(p_base_in_world, dtype=float)
    return inverse_kinematics(p_rel @ np.asarray(R_world_from_base), geom)
