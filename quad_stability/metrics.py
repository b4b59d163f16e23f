"""Evaluation metrics of Han et al. 2023, Section 4.4 and Eq. 18. numpy only.

Stability margin (Sec. 4.4, after Gonzalez de Santos et al. 1998): the signed
distance from the CoM's ground projection to the nearest edge of the support
triangle, positive inside, negative outside. Two triangles are measured:

  stability_margin       the planner's triangle (the caller passes it; its
                         vertices are on the planner's commanded-path footholds)
  stability_margin_feet  the paper's (Sec. 3.3.1, 4.4): `feet_support_triangle`,
                         com_plan.support_triangle on the REAL feet and the swing
                         legs' planned Eq. 2 footholds. Walk (one leg swings): the
                         legs other than the next swing leg, i.e. the swinging
                         leg's planned foothold and the two stance feet that do not
                         lift off next ("the stance positions in the next phase",
                         Fig. 5b). Trot (two legs swing): the two stance feet and
                         the forward (front) swing leg's planned foothold (Fig. 5c).
                         Four feet down: the three other than the next swing leg.
                         So the triangle jumps at each lift-off and touch-down, and
                         the margin dips below zero there, as the paper notes.

Each margin summary gives the mean, the positive fraction of the ticks, the same
in percentage points (positive_points = 100 x fraction) and the positive:negative
time ratio (positive ticks / negative ticks; None without a negative tick).
support_polygon_margin is the same against the convex hull of the stance feet
actually on the ground.

Forces. mean_fz_commanded_N (= mean_fz_N): the QP's f_d,z (Eq. 17) averaged over
the stance feet and ticks; mean_fz_realized_N: the same for the simulator's
contact normal force (swing_feet_fz_realized_N: the contact force on the feet the
schedule has in swing, summed per tick, mean over ticks: weight the realized mean
per stance foot does not see, on a foot that drags or lands early); mean_fz_rf_N: the QP's f_d,z of the RF leg over its stance
ticks (Fig. 8 plots RF). internal_force_mean_N: per tick sum_i |f_i,xy| -
|sum_i f_i,xy| of the QP's forces (>= 0; zero when all horizontal forces point
the same way, positive when feet push against each other), mean over ticks.

Energy model. The paper cites Zhou et al. 2021 for the electrical power P of
Eq. 18 without giving it; this module uses, per joint j, a geared DC motor:

    motor current   i_j = tau_j / (N_j K_t)              (A)
    mechanical      P_mech_j = tau_j * qd_j               (W, at the joint = at the motor)
    Joule losses    P_joule_j = i_j^2 R = (tau_j / (N_j K_t))^2 R
    electrical      P_j = max(P_mech_j, 0) + P_joule_j    (no regeneration, default)
                    P_j = P_mech_j + P_joule_j             (regenerative=True; may be < 0)
    total           P = sum_j P_j

with K_t the motor torque constant, R the winding resistance and N_j the gear
ratio. Without regeneration, negative work (braking) is dissipated, not
returned to the battery, yet the braking current still heats the winding.
Not modelled: gearbox friction, driver and electronics losses, idle power.

The paper's own reading (Sec. 3.5.2: "P is proportional to the joint torque"):
average_power_tau_W, with each joint's current i_j = |tau_j| / (N_j K_t) drawn
from the bus at its voltage V:  P_tau = sum_j V |tau_j| / (N_j K_t), linear in
|tau| and blind to speed and to i^2 R (a drive whose supply current is the motor
current: a linear amplifier, not a PWM drive). Its relative changes are those
of the summed torque magnitudes weighted by 1 / N_j.

Cost of transport, Eq. 18: CoT = P / (m g v).
"""
from dataclasses import dataclass

import numpy as np

from quad_stability.com_plan import signed_distance_to_polygon, support_triangle
from quad_stability.legs import LEG_NAMES, N_LEGS
from quad_stability.rotations import wrap_angle


# ---------------------------------------------------------------- stability margins

def _ccw_by_angle(vertices_xy):
    """Vertices (n, 2) sorted counter-clockwise by their angle around the centroid."""
    vertices_xy = np.asarray(vertices_xy, dtype=float)
    offset = vertices_xy - vertices_xy.mean(axis=0)
    return vertices_xy[np.argsort(np.arctan2(offset[:, 1], offset[:, 0]))]


def stability_margin(p_com_xy, triangle_vertices):
    """Sec. 4.4 margin (m): signed distance from the CoM projection to the support
    triangle's nearest edge, positive inside. triangle_vertices (3, 2), any order."""
    p = np.asarray(p_com_xy, dtype=float)[:2]
    triangle = np.asarray(triangle_vertices, dtype=float)[:, :2]
    return float(signed_distance_to_polygon(p, _ccw_by_angle(triangle)))


def feet_support_triangle(gait_state, p_feet_in_world, p_footholds_in_world):
    """The paper's support triangle (3, 2) (Sec. 3.3.1, Fig. 5b-c; see the module docstring):
    stance vertices on the real feet p_feet_in_world (4, 3), a swing leg's vertex its planned
    Eq. 2 foothold p_footholds_in_world (4, 3) (rows of stance legs are not read). None if a
    vertex it needs is not finite (a foothold not known)."""
    vertices, _ = support_triangle(gait_state, p_feet_in_world, p_footholds_in_world)
    return vertices if np.all(np.isfinite(vertices)) else None


def internal_force_N(f_world):
    """sum_i |f_i,xy| - |sum_i f_i,xy| (N) of forces f_world (4, 3): the horizontal force the
    feet spend pushing against each other (>= 0 by the triangle inequality)."""
    fxy = np.asarray(f_world, dtype=float).reshape(-1, 3)[:, :2]
    return float(np.sum(np.linalg.norm(fxy, axis=1)) - np.linalg.norm(fxy.sum(axis=0)))


def support_polygon_margin(p_com_xy, p_feet_in_world, contact):
    """Signed distance (m) from the CoM projection to the convex hull of the stance feet.

    3-4 stance feet: the hull polygon (positive inside; com_plan takes the hull,
    so a foot inside the others' triangle is ignored). 2 feet (or collinear
    feet): minus the distance to the segment between them. 1 foot: minus the
    distance to it. No stance foot: -inf.
    """
    p = np.asarray(p_com_xy, dtype=float)[:2]
    stance_xy = np.asarray(p_feet_in_world, dtype=float)[np.asarray(contact, dtype=bool), :2]
    if len(stance_xy) == 0:
        return -np.inf
    if len(np.unique(stance_xy, axis=0)) == 1:
        return -float(np.linalg.norm(p - stance_xy[0]))
    return float(signed_distance_to_polygon(p, _ccw_by_angle(stance_xy)))


# ---------------------------------------------------------------- energy (Eq. 18)

@dataclass(frozen=True)
class MotorModel:
    """Geared DC motor per joint; Mini-Cheetah-like defaults (Katz 2018 actuator)."""

    # Mini Cheetah motor's torque constant (N m/A): converts motor torque to current.
    torque_constant_Nm_per_A: float = 0.068
    # Its winding (phase) resistance (ohm): sets the Joule losses i^2 R.
    winding_resistance_ohm: float = 0.173
    # Planetary 6:1 at the hip joints; the knee adds a 1.55:1 belt stage: 6 x 1.55 = 9.33.
    gear_ratio_per_leg: tuple = (6.0, 6.0, 9.33)  # HAA, HFE, KFE
    # The Mini Cheetah's 24 V bus: the voltage of the torque-proportional reading (torque_power_W).
    bus_voltage_V: float = 24.0

    def gear_ratios(self):
        """(12,) gear ratio of each joint, legs.JOINT_NAMES order."""
        return np.tile(np.asarray(self.gear_ratio_per_leg, dtype=float), N_LEGS)


MINI_CHEETAH_MOTOR = MotorModel()
RF = LEG_NAMES.index("RF")


def joint_power_W(tau12, qd12, motor=MINI_CHEETAH_MOTOR, regenerative=False):
    """(12,) electrical power of each joint (W); see the module docstring for the model.

    tau12: joint torques (N m), qd12: joint velocities (rad/s).
    """
    tau = np.asarray(tau12, dtype=float)
    qd = np.asarray(qd12, dtype=float)
    p_mech = tau * qd
    if not regenerative:
        p_mech = np.maximum(p_mech, 0.0)
    current_A = tau / (motor.gear_ratios() * motor.torque_constant_Nm_per_A)
    p_joule = current_A ** 2 * motor.winding_resistance_ohm
    return p_mech + p_joule


def total_power_W(tau12, qd12, motor=MINI_CHEETAH_MOTOR, regenerative=False):
    """Electrical power of the robot (W): the sum of joint_power_W."""
    return float(np.sum(joint_power_W(tau12, qd12, motor, regenerative)))


def torque_power_W(tau12, motor=MINI_CHEETAH_MOTOR):
    """The paper's reading "P is proportional to the joint torque" (W): sum_j V |tau_j| / (N_j K_t),
    each joint's current drawn at the bus voltage (module docstring)."""
    current_A = np.abs(np.asarray(tau12, dtype=float)) / (motor.gear_ratios() * motor.torque_constant_Nm_per_A)
    return float(motor.bus_voltage_V * np.sum(current_A))


def cost_of_transport(average_power_W, mass_kg, speed_m_s, g=9.81, min_speed_m_s=1e-3):
    """Eq. 18: CoT = P / (m g v), dimensionless.

    Returns inf when |speed| < min_speed_m_s (standing still transports nothing:
    the cost per metre is unbounded); speed is taken as a magnitude.
    """
    speed = abs(float(speed_m_s))
    if speed < min_speed_m_s:
        return float("inf")
    return float(average_power_W) / (float(mass_kg) * g * speed)


# ---------------------------------------------------------------- tracking errors

def orientation_rmse(rpy_actual, rpy_desired):
    """(3,) RMSE (rad) of roll, pitch, yaw over N samples (N, 3), errors wrapped to [-pi, pi)."""
    error = wrap_angle(np.asarray(rpy_actual, dtype=float) - np.asarray(rpy_desired, dtype=float))
    return np.sqrt(np.mean(error.reshape(-1, 3) ** 2, axis=0))


# ---------------------------------------------------------------- accumulator

def _json_float(x):
    """Plain float for a JSON summary; None for nan/inf (JSON has neither)."""
    x = float(x)
    return x if np.isfinite(x) else None


def margin_summary(margins):
    """mean_m, positive_fraction, positive_points (percent of the ticks), positive_negative_ratio
    (positive ticks / negative ticks, None without a negative one) and samples of margins (m)."""
    margins = np.asarray(margins, dtype=float)
    if margins.size == 0:
        return {"mean_m": None, "positive_fraction": None, "positive_points": None,
                "positive_negative_ratio": None, "samples": 0}
    positive, negative = int(np.count_nonzero(margins > 0.0)), int(np.count_nonzero(margins < 0.0))
    fraction = positive / margins.size
    return {"mean_m": _json_float(np.mean(margins)),
            "positive_fraction": float(fraction),
            "positive_points": 100.0 * fraction,
            "positive_negative_ratio": positive / negative if negative else None,
            "samples": int(margins.size)}


def _mean_or_none(total, count):
    return _json_float(total / count) if count else None


class MetricsAccumulator:
    """Collects one sample per control tick; summary() gives a JSON-ready dict.

    Means over ticks weight every tick equally (a fixed control rate is assumed);
    energy is time-integrated with the tick times: the power of tick k is held
    until tick k+1 (a zero-order hold, as the torque command is), so the last
    tick adds no energy and average_power_W = energy_J / (t_last - t_first).
    """

    def __init__(self, mass_kg, motor=MINI_CHEETAH_MOTOR, regenerative=False, g=9.81):
        self.mass_kg = float(mass_kg)
        self.motor = motor
        self.regenerative = regenerative
        self.g = g
        self.t = []
        self.stability_margins = []
        self.support_margins = []
        self.fz_stance_sum_N = 0.0
        self.fz_stance_count = 0
        self.power_W = []
        self.power_tau_W = []
        self.stability_margins_feet = []
        self.fz_realized_sum_N = 0.0
        self.fz_realized_count = 0
        self.fz_realized_swing_N = []
        self.fz_rf_sum_N = 0.0
        self.fz_rf_count = 0
        self.internal_forces_N = []
        self.rpy = []
        self.rpy_d = []
        self.speed_xy_m_s = []
        self.v_error_xy_m_s = []
        self.qp_ok = []
        self.qp_solve_us = []

    def add(self, t, p_com_xy, triangle, p_feet, contact, tau, qd, fz, rpy, rpy_d,
            v_com, v_cmd, qp_ok, qp_solve_us, feet_triangle=None, fz_realized=None, f_world=None):
        """One control tick.

        t (s); p_com_xy (2,) m, world; triangle (3, 2) m, the planner's support
        triangle, or None when there is none (its margin is then skipped);
        p_feet (4, 3) m, world; contact (4,) bool; tau, qd (12,) N m, rad/s;
        fz (4,) N, vertical force of the ground on each foot; rpy, rpy_d (3,) rad;
        v_com (2,) or (3,) m/s, world; v_cmd (2,) or (3,) m/s, the commanded CoM
        velocity in the world (only x, y compared); qp_ok bool; qp_solve_us (us) or None.
        fz is the QP's (commanded) f_z. Optional: feet_triangle (3, 2) m, feet_support_triangle's
        (None: the tick has no stability_margin_feet); fz_realized (4,) N, the simulator's contact
        normal force on each foot; f_world (4, 3) N, the QP's forces (for the internal force).
        """
        contact = np.asarray(contact, dtype=bool)
        self.t.append(float(t))
        if triangle is not None:
            self.stability_margins.append(stability_margin(p_com_xy, triangle))
        if contact.any():  # no stance foot (flight): no polygon, the tick is skipped
            self.support_margins.append(support_polygon_margin(p_com_xy, p_feet, contact))
        if feet_triangle is not None:
            self.stability_margins_feet.append(stability_margin(p_com_xy, feet_triangle))
        fz = np.asarray(fz, dtype=float)
        self.fz_stance_sum_N += float(np.sum(fz[contact]))
        self.fz_stance_count += int(np.count_nonzero(contact))
        if contact[RF]:
            self.fz_rf_sum_N += float(fz[RF])
            self.fz_rf_count += 1
        if fz_realized is not None:
            self.fz_realized_sum_N += float(np.sum(np.asarray(fz_realized, dtype=float)[contact]))
            self.fz_realized_count += int(np.count_nonzero(contact))
            self.fz_realized_swing_N.append(float(np.sum(np.asarray(fz_realized, dtype=float)[~contact])))
        if f_world is not None:
            self.internal_forces_N.append(internal_force_N(f_world))
        self.power_W.append(total_power_W(tau, qd, self.motor, self.regenerative))
        self.power_tau_W.append(torque_power_W(tau, self.motor))
        self.rpy.append(np.asarray(rpy, dtype=float))
        self.rpy_d.append(np.asarray(rpy_d, dtype=float))
        v_com_xy = np.asarray(v_com, dtype=float)[:2]
        self.speed_xy_m_s.append(float(np.linalg.norm(v_com_xy)))
        self.v_error_xy_m_s.append(v_com_xy - np.asarray(v_cmd, dtype=float)[:2])
        self.qp_ok.append(bool(qp_ok))
        if qp_solve_us is not None and np.isfinite(qp_solve_us):
            self.qp_solve_us.append(float(qp_solve_us))

    def summary(self):
        """Dict of plain floats/ints (None where undefined), ready for json.dump."""
        n = len(self.t)
        t = np.asarray(self.t)
        duration_s = float(t[-1] - t[0]) if n else 0.0
        energy_J = float(np.sum(np.asarray(self.power_W[:-1]) * np.diff(t))) if n > 1 else 0.0
        average_power_W = energy_J / duration_s if duration_s > 0.0 else float("nan")
        energy_tau_J = float(np.sum(np.asarray(self.power_tau_W[:-1]) * np.diff(t))) if n > 1 else 0.0
        average_power_tau_W = energy_tau_J / duration_s if duration_s > 0.0 else float("nan")
        # CoT speed: mean horizontal path speed |v_xy| over the ticks.
        mean_speed = float(np.mean(self.speed_xy_m_s)) if n else 0.0
        cot = cost_of_transport(average_power_W, self.mass_kg, mean_speed, self.g)
        if n:
            rmse_rpy = orientation_rmse(np.array(self.rpy), np.array(self.rpy_d))
            rmse_v = np.sqrt(np.mean(np.array(self.v_error_xy_m_s) ** 2, axis=0))
        else:
            rmse_rpy = np.full(3, np.nan)
            rmse_v = np.full(2, np.nan)
        solve_us = np.asarray(self.qp_solve_us)
        return {
            "ticks": n,
            "duration_s": duration_s,
            "stability_margin": margin_summary(self.stability_margins),
            "support_polygon_margin": margin_summary(self.support_margins),
            "stability_margin_feet": margin_summary(self.stability_margins_feet),
            "mean_fz_N": _mean_or_none(self.fz_stance_sum_N, self.fz_stance_count),
            "mean_fz_commanded_N": _mean_or_none(self.fz_stance_sum_N, self.fz_stance_count),
            "mean_fz_realized_N": _mean_or_none(self.fz_realized_sum_N, self.fz_realized_count),
            "swing_feet_fz_realized_N": _json_float(np.mean(self.fz_realized_swing_N))
            if self.fz_realized_swing_N else None,
            "mean_fz_rf_N": _mean_or_none(self.fz_rf_sum_N, self.fz_rf_count),
            "internal_force_mean_N": _json_float(np.mean(self.internal_forces_N)) if self.internal_forces_N else None,
            "average_power_W": _json_float(average_power_W),
            "average_power_tau_W": _json_float(average_power_tau_W),
            "energy_J": energy_J,
            "mean_speed_m_s": mean_speed,
            "cost_of_transport": _json_float(cot),
            "orientation_rmse_rad": {k: _json_float(v) for k, v in zip(("roll", "pitch", "yaw"), rmse_rpy)},
            "velocity_rmse": {k: _json_float(v) for k, v in zip(("x_m_s", "y_m_s"), rmse_v)},
            "qp": {
                "solves": n,
                "failures": int(n - sum(self.qp_ok)),
                "solve_us_p50": float(np.percentile(solve_us, 50)) if solve_us.size else None,
                "solve_us_p99": float(np.percentile(solve_us, 99)) if solve_us.size else None,
            },
        }
