"""Joint torques from GRFs and joint PD, paper Section 3.5.3 (Eq. 24-26).

Joint vectors are (12,), leg-major in the order LF, RF, RH, LH, joints HAA,
HFE, KFE (legs.py). Torques in N m, angles in rad.
"""
import numpy as np

from quad_stability.legs import N_JOINTS, N_LEGS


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
    stance = np.asarray(contact, bool).reshape(N_LEGS, 1)
    tau_ff = (-J.transpose(0, 2, 1) @ f_in_base[:, :, None])[:, :, 0]  # -J_i^T f_i, all legs at once
    return np.where(stance, tau_ff, 0.0).reshape(N_JOINTS)


def joint_pd_torque(q_d, q, qd_d, qd, kp, kd):
    """Eq. 26: tau_fb = kp (q_d - q) + kd (qd_d - qd) (12,), diagonal gains."""
    return (np.asarray(kp, float) * (np.asarray(q_d, float) - np.asarray(q, float))
            + np.asarray(kd, float) * (np.asarray(qd_d, float) - np.asarray(qd, float)))


def stance_swing_gains(contact, kp_stance, kd_stance, kp_swing, kd_swing):
    """Per-joint gains (12,) for Eq. 26: Table 2's low gains on stance legs,
    high gains on swing legs; each gain argument is an (HAA, HFE, KFE) triple."""
    stance = np.asarray(contact, bool).reshape(N_LEGS, 1)
    kp = np.where(stance, np.asarray(kp_stance, float), np.asarray(kp_swing, float))  # (4, 3): leg, joint
    kd = np.where(stance, np.asarray(kd_stance, float), np.asarray(kd_swing, float))
    return kp.reshape(N_JOINTS), kd.reshape(N_JOINTS)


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
