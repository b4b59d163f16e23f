"""Closed-form leg kinematics of the paper (Han et al. 2023, Eq. 8-12), numpy only.

Per leg, q_leg = (HAA, HFE, KFE) in rad; the HAA axis is +x at the hip, HFE and
KFE are about -y (the URDF's axes, which make Eq. 9 hold as printed). Positions
are in metres in the base frame unless the name says otherwise.

Sign variables: the printed Eq. 10 swaps alpha and beta for the leg order
LF, RF, RH, LH (see legs.py). Here alpha = SIGN_X (front/hind, on L2) and
beta = SIGN_Y (left/right, on L1 and L3), which agrees with the URDF.
"""
import numpy as np

from quad_stability.legs import FOOT_RADIUS, N_LEGS, SIGN_X, SIGN_Y, LegGeometry, leg_slice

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


def feet_positions_in_base(q12, geom=DEFAULT_GEOMETRY):
    """All four feet in the base frame (4, 3), rows in LEG_NAMES order."""
    q12 = np.asarray(q12, dtype=float)
    return np.array([foot_position_in_base(q12[leg_slice(i)], i, geom) for i in range(N_LEGS)])


def feet_jacobians_in_base(q12, geom=DEFAULT_GEOMETRY):
    """Per-leg blocks d p_foot_i / d q_leg_i (4, 3, 3)."""
    q12 = np.asarray(q12, dtype=float)
    return np.array([foot_jacobian_in_base(q12[leg_slice(i)], i, geom) for i in range(N_LEGS)])


def inverse_kinematics(p_feet_in_base, geom=DEFAULT_GEOMETRY):
    """IK of all four feet (4, 3): returns (q12, reachable (4,) bool)."""
    q12 = np.zeros(3 * N_LEGS)
    reachable = np.zeros(N_LEGS, dtype=bool)
    for i in range(N_LEGS):
        q12[leg_slice(i)], reachable[i] = leg_inverse_kinematics(p_feet_in_base[i], i, geom)
    return q12, reachable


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
