"""The GRF/torque controller of one control tick (Fig. 2, right half): Eq. 15-26.

Inputs are the estimated base state, the joint measurements, the contact
states and the plan; the output is the joint drives' command: q_d, qd_d, the
feed-forward torque tau_ff (Eq. 25) and the PD gains of Eq. 26, which the drives
close at their own rate. It is the core of the grf_controller node and of the
ROS-free closed loop.

The tick's critical path: the command of tick k is computed from the joints and
IMU of tick k, but from the estimate and plan of tick k-1 (the estimator and
planner compute tick k meanwhile), each carried forward one tick
(`carried_forward`): the position by the estimated velocity, the orientation and
rate from this tick's IMU, the plan's points by their velocities.
"""
import math
from dataclasses import dataclass

import numpy as np

from quad_stability import kinematics
from quad_stability.grf_qp import GrfQp, QpResult, desired_accelerations, desired_wrench
from quad_stability.legs import N_LEGS
from quad_stability.params import (MAX_ANGULAR_VELOCITY_ERROR_RAD_S, MAX_COM_POSITION_ERROR_M,
                                   MAX_COM_VELOCITY_ERROR_M_S, MAX_FOOT_LEVER_ARM_M, MAX_ORIENTATION_ERROR_RAD)
from quad_stability.rotations import rotation_to_rpy, wrap_angle, yaw_rotation
from quad_stability.torque import joint_pd_torque, stance_feedforward_torque, stance_swing_gains, total_torque


@dataclass
class BaseState:
    """Estimated base state, world frame (odom) unless named otherwise."""

    p_com_in_world: np.ndarray  # (3,) m
    v_com_in_world: np.ndarray  # (3,) m/s
    R_world_from_base: np.ndarray  # (3, 3)
    omega_in_world: np.ndarray  # (3,) rad/s


@dataclass
class Reference:
    """What the planner asks for at this tick, world frame."""

    p_com_in_world: np.ndarray  # (3,)
    v_com_in_world: np.ndarray  # (3,)
    yaw: float
    yaw_rate: float
    p_feet_in_world: np.ndarray  # (4, 3): swing legs on their spline, stance legs where they stand
    v_feet_in_world: np.ndarray  # (4, 3)

    def carried_forward(self, dt_s: float) -> "Reference":
        """The reference dt_s later, to first order (positions by their velocities)."""
        return Reference(self.p_com_in_world + self.v_com_in_world * dt_s, self.v_com_in_world,
                         self.yaw + self.yaw_rate * dt_s, self.yaw_rate,
                         self.p_feet_in_world + self.v_feet_in_world * dt_s, self.v_feet_in_world)


def base_state_carried_forward(p_com_in_world, v_com_in_world, R_world_from_base_now, omega_in_base_now,
                               dt_s: float) -> BaseState:
    """The estimate of one tick ago (position, velocity) moved dt_s on by its velocity, with the
    orientation and body rate of this tick's IMU (the estimator passes the IMU's through)."""
    R = np.asarray(R_world_from_base_now, float)
    return BaseState(np.asarray(p_com_in_world, float) + np.asarray(v_com_in_world, float) * dt_s,
                     np.asarray(v_com_in_world, float), R, R @ np.asarray(omega_in_base_now, float))


@dataclass
class ControlOutput:
    """The drives' command (q_d, qd_d, tau_ff, kp, kd) and what it gives at this tick's joints."""

    tau: np.ndarray  # (12,) N m, Eq. 24 at this tick's joint state, within the limits
    tau_ff: np.ndarray  # (12,) Eq. 25
    tau_fb: np.ndarray  # (12,) Eq. 26 at this tick's joint state (the drives re-evaluate it every step)
    q_d: np.ndarray  # (12,) rad
    qd_d: np.ndarray  # (12,) rad/s
    kp: np.ndarray  # (12,) N m/rad, Table 2's stance or swing gains per joint
    kd: np.ndarray  # (12,) N m s/rad
    f_world: np.ndarray  # (4, 3) N, ground on foot
    wrench_d: np.ndarray  # (6,) Eq. 16's b as the QP got it (force N, moment N m about the CoM, world), limited
    qp: QpResult
    saturated: np.ndarray  # (12,) bool
    ik_reachable: np.ndarray  # (4,) bool
    inputs_limited: bool  # an error of Eq. 15 or the wrench of Eq. 16 was past its plausibility limit


class GrfController:
    def __init__(self, params: dict, effort_limit: np.ndarray):
        """`params`: the grf_controller parameters (params.resolve('grf_controller', ...))."""
        p = params
        self.mass = p["mass_kg"]
        self.inertia_in_base = np.diag(p["inertia_diag"])
        self.gains = {k: np.asarray(p[k], float) for k in
                      ("kp_com", "kd_com", "kp_base", "kd_base", "kp_swing", "kd_swing", "kp_stance", "kd_stance")}
        self.effort_limit = np.asarray(effort_limit, float)
        self.safe_mode_kd = p["safe_mode_kd"]
        self.qp = GrfQp(S_diag=p["qp_S"], W_leg_diag=p["qp_W_leg"], delta=p["qp_delta"], mu=p["friction_mu"],
                        fz_min=p["fz_min_N"], fz_max=p["fz_max_N"], eco=p["eco"],
                        regularization=p["qp_regularization"])
        # What the feet can give (params.py, MAX_FOOT_LEVER_ARM_M): the limit on each force and moment
        max_force_n = N_LEGS * p["fz_max_N"]
        self.max_wrench = np.array([max_force_n] * 3 + [max_force_n * MAX_FOOT_LEVER_ARM_M] * 3)

    def compute(self, base: BaseState, q: np.ndarray, qd: np.ndarray, contact: np.ndarray,
                ref: Reference) -> ControlOutput:
        R = base.R_world_from_base
        rpy = np.array(rotation_to_rpy(R))
        rpy_d = np.array([0.0, 0.0, ref.yaw])  # roll and pitch held level (Sec. 3.2: omega_x,y,d = 0)
        omega_d = np.array([0.0, 0.0, ref.yaw_rate])
        # Eq. 15's errors; implausible ones (params.py) are limited before the QP.
        limited = np.zeros(5, bool)
        e_p, limited[0] = _limit_norm(ref.p_com_in_world - base.p_com_in_world, MAX_COM_POSITION_ERROR_M)
        e_v, limited[1] = _limit_norm(ref.v_com_in_world - base.v_com_in_world, MAX_COM_VELOCITY_ERROR_M_S)
        e_rpy, limited[2] = _limit_each(wrap_angle(rpy_d - rpy), MAX_ORIENTATION_ERROR_RAD)
        e_omega, limited[3] = _limit_norm(omega_d - base.omega_in_world, MAX_ANGULAR_VELOCITY_ERROR_RAD_S)
        g = self.gains
        a_d, omega_dot_d = desired_accelerations(  # Eq. 15
            e_p, e_v, e_rpy, e_omega, g["kp_com"], g["kd_com"], g["kp_base"], g["kd_base"])
        b = desired_wrench(self.mass, a_d, omega_dot_d, self.inertia_in_base, R)  # Eq. 16, right side
        b, limited[4] = _limit_each(b, self.max_wrench)
        p_feet_in_base, J = kinematics.feet_positions_and_jacobians_in_base(q)
        r_feet_in_world = p_feet_in_base @ R.T  # CoM -> foot (Eq. 8 without the translation)
        qp = self.qp.solve(r_feet_in_world, contact, b)  # Eq. 17-23
        tau_ff = stance_feedforward_torque(J, qp.f_world, R, contact)  # Eq. 25

        q_d, qd_d, reachable = self._joint_targets(base, ref, contact, q)
        kp, kd = stance_swing_gains(contact, g["kp_stance"], g["kd_stance"], g["kp_swing"], g["kd_swing"])
        tau_fb = joint_pd_torque(q_d, q, qd_d, qd, kp, kd)  # Eq. 26
        tau, saturated = total_torque(tau_ff, tau_fb, self.effort_limit)  # Eq. 24
        return ControlOutput(tau, tau_ff, tau_fb, q_d, qd_d, kp, kd, qp.f_world, b, qp, saturated, reachable,
                             bool(limited.any()))

    def _joint_targets(self, base: BaseState, ref: Reference, contact, q):
        """q_d, qd_d by IK of the foot references (Sec. 3.3.3).

        Swing feet: their spline point relative to the measured base. Stance feet:
        where they stand relative to the *desired* base pose, so that the low-gain
        stance PD pulls the same way as the GRFs.
        """
        R = base.R_world_from_base
        R_d = yaw_rotation(ref.yaw)  # level, at the desired heading
        stance = np.asarray(contact, bool).reshape(N_LEGS, 1)
        p_feet_d = np.asarray(ref.p_feet_in_world, float)
        # rows v @ R = (R^T v)^T: world -> base for all four legs at once
        p_targets = np.where(stance, (p_feet_d - ref.p_com_in_world) @ R_d, (p_feet_d - base.p_com_in_world) @ R)
        v_targets = np.where(stance, -np.asarray(ref.v_com_in_world, float) @ R_d,
                             (np.asarray(ref.v_feet_in_world, float) - base.v_com_in_world) @ R)
        q_d, reachable = kinematics.inverse_kinematics(p_targets)
        # A target the IK cannot resolve (a NaN, or a finite but absurd estimate or reference
        # whose squares overflow) gives NaN joints and so a NaN Jacobian: such a leg holds its
        # measured joints (its PD then only damps) instead of the tick failing.
        q_d_legs = q_d.reshape(N_LEGS, 3)
        unresolved = ~np.isfinite(q_d_legs).all(axis=1)
        if unresolved.any():
            q_d_legs[unresolved] = np.asarray(q, float).reshape(N_LEGS, 3)[unresolved]
            reachable[unresolved] = False
        J_d = kinematics.feet_jacobians_in_base(q_d)
        qd_d = _least_squares_joint_rates(J_d, v_targets)
        return q_d, qd_d, reachable

    def safe_torque(self, qd: np.ndarray) -> np.ndarray:
        """Damped safe mode: pure joint damping, within the limits, never NaN."""
        qd = np.nan_to_num(np.asarray(qd, float))
        return np.clip(-self.safe_mode_kd * qd, -self.effort_limit, self.effort_limit)

    def safe_command(self):
        """Safe mode's drive command (q_d, qd_d, tau_ff, kp, kd): pure damping, safe_mode_kd."""
        zeros = np.zeros(12)
        return zeros, zeros, zeros, zeros, np.full(12, self.safe_mode_kd)


def _limit_each(x, limit):
    """(x clipped to +-limit per component, whether any was beyond); NaN stays NaN (the QP refuses it)."""
    clipped = np.clip(x, -limit, limit)
    return clipped, bool(np.any(np.abs(x) > limit))


def _limit_norm(x, max_norm):
    """(x scaled down to norm max_norm if longer, whether it was); a huge x (whose norm
    overflows) is clipped per component first. NaN stays NaN (the QP refuses it)."""
    norm = math.sqrt(x @ x)
    if norm <= max_norm or math.isnan(norm):
        return x, False
    x = np.clip(x, -max_norm, max_norm)
    return x * (max_norm / max(math.sqrt(x @ x), max_norm)), True


# Legs whose Jacobian has |det J| > this * |J|_F^3 have s_min / s_max >= this (s_min =
# det / (s_max s_mid) >= det / s_max^2 and s_max <= |J|_F), i.e. condition number <= 1e4:
# there lstsq's pseudo-inverse (rcond 1e-6) is the plain inverse, and LU gives the same
# result to ~1e-12 relative.
_WELL_CONDITIONED = 1e-4


def _least_squares_joint_rates(J_feet, v_feet, rcond=1e-6):
    """qd (12,) with J_i qd_i = v_i in the least-squares sense per leg (Eq. 11 inverted), as
    np.linalg.lstsq(J_i, v_i, rcond) per leg: the four 3 x 3 systems solved in one batched
    call; a leg near a singular Jacobian (straight knee, foot on the HAA axis) goes through
    lstsq itself (its rcond cut-off). A leg whose J or v is not finite gets zero rates.
    """
    J_feet = np.asarray(J_feet, float).reshape(N_LEGS, 3, 3)
    v_feet = np.asarray(v_feet, float).reshape(N_LEGS, 3)
    finite = np.isfinite(J_feet).all(axis=(1, 2)) & np.isfinite(v_feet).all(axis=1)
    J_finite = J_feet if finite.all() else np.where(finite[:, None, None], J_feet, 0.0)
    frobenius_sq = (J_finite * J_finite).sum(axis=(1, 2))
    well = np.abs(np.linalg.det(J_finite)) > _WELL_CONDITIONED * frobenius_sq ** 1.5  # False where J = 0
    if well.all():  # the usual case: one LU solve of the four legs
        return np.linalg.solve(J_feet, v_feet[:, :, None]).reshape(3 * N_LEGS)
    # LU on the well-conditioned legs (the others solve I qd = 0 here), lstsq on the rest.
    qd = np.linalg.solve(np.where(well[:, None, None], J_finite, np.eye(3)),
                         np.where(well[:, None], v_feet, 0.0)[:, :, None])[:, :, 0]
    for leg in np.flatnonzero(finite & ~well):
        qd[leg] = np.linalg.lstsq(J_feet[leg], v_feet[leg], rcond=rcond)[0]
    return qd.reshape(3 * N_LEGS)
