"""Joint torques from GRFs and joint PD, paper Section 3.5.3 (Eq. 24-26).

Joint vectors are (12,), leg-major in the order LF, RF, RH, LH, joints HAA,
HFE, KFE (legs.py). Torques in N m, angles in rad.
"""
import numpy as np

from quad_stability.legs import N_JOINTS, N_LEGS, leg_slice


def stance_feedforward_torque(J_feet_in_base, f_world, R_world_from_base, contact):
    """Eq. 25: tau_ff = -S_tau J^T f (12,).

    J_feet_in_base[i] (3, 3) maps leg i's joint rates to its foot velocity in
    the base frame; f_world[i] is the force of the ground on foot i in the
    world frame, so it is rotated into the base first (f_base = R^T f_world).
    The minus sign: the leg pushes on the ground with -f. S_tau keeps stance
    legs only; swing legs get zero.
    """
    J = np.asarray(J_feet_in_base, float).reshape(N_LEGS, 3, 3)
    R = np.asarray(R_world_from_base, float)
    f_in_base = np.asarray(f_world, float).reshape(N_LEGS, 3) @ R  # row-wise R^T f
    contact = np.asarray(contact, bool).reshape(N_LEGS)
    tau_ff = np.zeros(N_JOINTS)
    for leg in range(N_LEGS):
        if contact[leg]:
            tau_ff[leg_slice(leg)] = -J[leg].T @ f_in_base[leg]
    return tau_ff


def joint_pd_torque(q_d, q, qd_d, qd, kp, kd):
    """Eq. 26: tau_fb = kp (q_d - q) + kd (qd_d - qd) (12,), diagonal gains."""
    return (np.asarray(kp, float) * (np.asarray(q_d, float) - np.asarray(q, float))
            + np.asarray(kd, float) * (np.asarray(qd_d, float) - np.asarray(qd, float)))


def stance_swing_gains(contact, kp_stance, kd_stance, kp_swing, kd_swing):
    """Per-joint gains (12,) for Eq. 26: Table 2's low gains on stance legs,
    high gains on swing legs; each gain argument is an (HAA, HFE, KFE) triple."""
    contact = np.asarray(contact, bool).reshape(N_LEGS)
    stance_joint = np.repeat(contact, 3)
    kp = np.where(stance_joint, np.tile(np.asarray(kp_stance, float), N_LEGS),
                  np.tile(np.asarray(kp_swing, float), N_LEGS))
    kd = np.where(stance_joint, np.tile(np.asarray(kd_stance, float), N_LEGS),
                  np.tile(np.asarray(kd_swing, float), N_LEGS))
    return kp, kd


def total_torque(tau_ff, tau_fb, effort_limit):
    """Eq. 24: tau = tau_ff + tau_fb, clipped to +-effort_limit.

    Returns (tau (12,), saturated (12,) bool). Non-finite entries become 0 and
    are flagged as saturated, so the output is never NaN.
    """
    limit = np.abs(np.asarray(effort_limit, float))
    tau = np.asarray(tau_ff, float) + np.asarray(tau_fb, float)
    finite = np.isfinite(tau)
    tau = np.where(finite, tau, 0.0)
    saturated = ~finite | (np.abs(tau) > limit)
    return np.clip(tau, -limit, limit), saturated
