"""Metrics of Sec. 4.4 and Eq. 18 on hand-computed numbers."""
import json
import math

import numpy as np
import pytest

from quad_stability.gait import GaitState
from quad_stability.metrics import (MINI_CHEETAH_MOTOR, MetricsAccumulator, MotorModel,
                                    cost_of_transport, feet_support_triangle, internal_force_N,
                                    joint_power_W, margin_summary, orientation_rmse,
                                    stability_margin, support_polygon_margin, torque_power_W,
                                    total_power_W)

RIGHT_TRIANGLE = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])  # legs 1 m
# feet (m) on a rectangle, x +-0.2, y +-0.1, leg order LF, RF, RH, LH
FEET = np.array([[0.2, 0.1, 0.0], [0.2, -0.1, 0.0], [-0.2, -0.1, 0.0], [-0.2, 0.1, 0.0]])


# ---------------------------------------------------------------- stability margins

@pytest.mark.parametrize("point, margin", [
    ((0.2, 0.2), 0.2),  # inside: nearest edges are the legs
    ((-0.1, 0.5), -0.1),  # outside, beyond the y axis leg
    ((1 / 3, 1 / 3), (1 - 2 / 3) / math.sqrt(2)),  # centroid: nearest is the hypotenuse
    ((1.0, 1.0), -1 / math.sqrt(2)),  # outside the hypotenuse
    ((0.5, 0.0), 0.0),  # on an edge
])
def test_stability_margin_right_triangle(point, margin):
    assert stability_margin(point, RIGHT_TRIANGLE) == pytest.approx(margin, abs=1e-12)
    # vertex order does not matter
    assert stability_margin(point, RIGHT_TRIANGLE[::-1]) == pytest.approx(margin, abs=1e-12)


def test_stability_margin_ignores_z_of_vertices():
    triangle = np.column_stack([RIGHT_TRIANGLE, [0.3, 0.0, -0.2]])
    assert stability_margin((0.2, 0.2, 0.3), triangle) == pytest.approx(0.2)


def test_support_polygon_four_feet():
    contact = [True] * 4
    assert support_polygon_margin((0.0, 0.0), FEET, contact) == pytest.approx(0.1)
    assert support_polygon_margin((0.1, 0.05), FEET, contact) == pytest.approx(0.05)
    assert support_polygon_margin((0.3, 0.0), FEET, contact) == pytest.approx(-0.1)
    # the feet's order does not matter (the hull is taken)
    assert support_polygon_margin((0.1, 0.05), FEET[[0, 2, 1, 3]], contact) == pytest.approx(0.05)


def test_support_polygon_four_feet_non_convex():
    feet = FEET.copy()
    feet[3] = (0.1, 0.0, 0.0)  # LH inside the others' triangle: the hull is that triangle
    # nearest hull edge x = 0.2 (0.05 m); the non-convex quadrilateral LF-RF-RH-LH
    # would give the edge LH-LF instead (0.05 / sqrt(2) m)
    assert support_polygon_margin((0.15, 0.0), feet, [True] * 4) == pytest.approx(0.05)


def test_support_polygon_three_feet():
    contact = [True, True, True, False]  # triangle LF, RF, RH; hypotenuse x - 2 y = 0
    assert support_polygon_margin((0.1, -0.02), FEET, contact) == pytest.approx(0.14 / math.sqrt(5))
    assert support_polygon_margin((0.0, 0.0), FEET, contact) == pytest.approx(0.0, abs=1e-12)
    assert support_polygon_margin((0.0, 0.1), FEET, contact) == pytest.approx(-0.2 / math.sqrt(5))


def test_support_polygon_two_feet_is_minus_distance_to_segment():
    trot = [True, False, True, False]  # LF, RH diagonal
    assert support_polygon_margin((0.0, 0.0), FEET, trot) == pytest.approx(0.0, abs=1e-12)
    assert support_polygon_margin((0.0, 0.1), FEET, trot) == pytest.approx(-0.2 / math.sqrt(5))
    assert support_polygon_margin((0.5, 0.1), FEET, trot) == pytest.approx(-0.3)  # past LF's end


def test_support_polygon_one_and_no_foot():
    assert support_polygon_margin((0.2, 0.4), FEET, [True, False, False, False]) == pytest.approx(-0.3)
    assert support_polygon_margin((0.0, 0.0), FEET, [False] * 4) == -math.inf


# ---------------------------------------------------------------- power and CoT

def test_joint_power_hand_computed():
    tau, qd = np.zeros(12), np.zeros(12)
    tau[0], qd[0] = 3.0, 2.0  # LF_HAA, gear 6: motoring
    tau[2], qd[2] = -4.0, 3.0  # LF_KFE, gear 9.33: braking
    # Joule: (tau / (N K_t))^2 R = (3 / 0.408)^2 0.173 and (4 / 0.63444)^2 0.173
    joule_haa, joule_kfe = 9.353374, 6.876778
    power = joint_power_W(tau, qd)
    assert power[0] == pytest.approx(6.0 + joule_haa, rel=1e-6)
    assert power[2] == pytest.approx(0.0 + joule_kfe, rel=1e-6)  # no regeneration: -12 W lost
    assert np.all(power[[1] + list(range(3, 12))] == 0.0)
    assert total_power_W(tau, qd) == pytest.approx(6.0 + joule_haa + joule_kfe, rel=1e-6)
    regen = joint_power_W(tau, qd, regenerative=True)
    assert regen[2] == pytest.approx(-12.0 + joule_kfe, rel=1e-6)
    assert total_power_W(tau, qd, regenerative=True) == pytest.approx(
        6.0 + joule_haa - 12.0 + joule_kfe, rel=1e-6)


def test_gear_ratios_per_joint():
    ratios = MINI_CHEETAH_MOTOR.gear_ratios()
    assert ratios.shape == (12,)
    assert np.allclose(ratios[[0, 1, 3, 4, 6, 7, 9, 10]], 6.0)
    assert np.allclose(ratios[[2, 5, 8, 11]], 9.33)


def test_joule_losses_at_zero_speed():
    motor = MotorModel(torque_constant_Nm_per_A=0.5, winding_resistance_ohm=2.0,
                       gear_ratio_per_leg=(1.0, 2.0, 4.0))
    tau = np.tile([1.0, 2.0, 4.0], 4)  # motor current 2 A on every joint: 8 W each
    assert np.allclose(joint_power_W(tau, np.zeros(12), motor), 8.0)


def test_cost_of_transport():
    assert cost_of_transport(100.0, 10.0, 0.5) == pytest.approx(2.038736, rel=1e-6)  # 100/(10 9.81 0.5)
    assert cost_of_transport(100.0, 10.0, -0.5) == pytest.approx(2.038736, rel=1e-6)
    assert cost_of_transport(100.0, 10.0, 0.5, g=10.0) == pytest.approx(2.0)
    assert cost_of_transport(100.0, 10.0, 0.0) == math.inf
    assert cost_of_transport(100.0, 10.0, 1e-5) == math.inf


# ---------------------------------------------------------------- RMSE

def test_orientation_rmse_wraps():
    actual = np.array([[0.1, 0.0, math.pi - 0.1], [-0.3, 0.0, -math.pi + 0.1]])
    desired = np.array([[0.0, 0.0, -math.pi + 0.1], [0.0, 0.0, math.pi - 0.1]])
    # yaw errors are -0.2 and +0.2 across +-pi, not +-(2 pi - 0.2)
    assert np.allclose(orientation_rmse(actual, desired), [math.sqrt(0.05), 0.0, 0.2])


# ---------------------------------------------------------------- accumulator

def test_accumulator_summary_hand_made():
    motor = MotorModel(1.0, 1.0, (1.0, 1.0, 1.0))  # P_j = max(tau qd, 0) + tau^2
    acc = MetricsAccumulator(mass_kg=2.0, motor=motor)
    square = np.array([[1, 1, 0], [1, -1, 0], [-1, -1, 0], [-1, 1, 0.0]])
    rpy, rpy_d = (0.0, 0.0, math.pi - 0.1), (0.0, 0.0, -math.pi + 0.1)
    ticks = [  # t, p_com_xy, triangle, contact, tau0, qd0, fz, qp_ok, solve_us
        (0.0, (0.2, 0.2), RIGHT_TRIANGLE, [True] * 4, 2.0, 3.0, [10, 20, 30, 40], True, 10.0),
        (0.1, (-0.1, 0.5), RIGHT_TRIANGLE, [True, False, True, False], 1.0, -1.0,
         [50, 999, 70, 999], False, 30.0),
        (0.2, (0.0, 0.0), None, [False] * 4, 5.0, 5.0, [5, 5, 5, 5], True, 20.0),
    ]
    for t, p, tri, contact, tau0, qd0, fz, ok, us in ticks:
        tau, qd = np.zeros(12), np.zeros(12)
        tau[0], qd[0] = tau0, qd0
        acc.add(t, p, tri, square, contact, tau, qd, fz, rpy, rpy_d,
                v_com=(0.5, 0.0, 0.01), v_cmd=(0.4, 0.0), qp_ok=ok, qp_solve_us=us)
    s = acc.summary()
    json.dumps(s, allow_nan=False)  # JSON-ready

    assert s["ticks"] == 3 and s["duration_s"] == pytest.approx(0.2)
    assert s["stability_margin"]["mean_m"] == pytest.approx((0.2 - 0.1) / 2)  # tick 3: no triangle
    assert s["stability_margin"]["positive_fraction"] == 0.5
    assert s["stability_margin"]["samples"] == 2
    # 4 feet: 0.8; LF-RH diagonal: -0.6/sqrt(2); no stance foot: skipped
    assert s["support_polygon_margin"]["mean_m"] == pytest.approx((0.8 - 0.6 / math.sqrt(2)) / 2)
    assert s["support_polygon_margin"]["positive_fraction"] == 0.5
    assert s["mean_fz_N"] == pytest.approx((100 + 120) / 6)
    # P = 6 + 4 = 10 W, then 0 + 1 = 1 W, each held 0.1 s; the last tick adds nothing
    assert s["energy_J"] == pytest.approx(1.1)
    assert s["average_power_W"] == pytest.approx(5.5)
    assert s["mean_speed_m_s"] == pytest.approx(0.5)
    assert s["cost_of_transport"] == pytest.approx(5.5 / (2.0 * 9.81 * 0.5))
    assert s["orientation_rmse_rad"] == pytest.approx({"roll": 0.0, "pitch": 0.0, "yaw": 0.2})
    assert s["velocity_rmse"] == pytest.approx({"x_m_s": 0.1, "y_m_s": 0.0})
    assert s["qp"]["solves"] == 3 and s["qp"]["failures"] == 1
    assert s["qp"]["solve_us_p50"] == pytest.approx(20.0)
    assert s["qp"]["solve_us_p99"] == pytest.approx(29.8)  # linear interpolation


def test_accumulator_standing_and_empty():
    empty = MetricsAccumulator(mass_kg=10.5).summary()
    json.dumps(empty, allow_nan=False)
    assert empty["ticks"] == 0 and empty["cost_of_transport"] is None
    acc = MetricsAccumulator(mass_kg=10.5)
    for k in range(3):
        acc.add(0.002 * k, (0, 0), RIGHT_TRIANGLE, FEET, [True] * 4, np.ones(12), np.zeros(12),
                np.full(4, 25.0), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(2), True, None)
    s = acc.summary()
    json.dumps(s, allow_nan=False)
    assert s["cost_of_transport"] is None  # standing: CoT is inf, None in JSON
    assert s["average_power_W"] > 0.0  # Joule losses of holding torque
    assert s["qp"]["solve_us_p50"] is None


# ---------------------------------------------------------------- the paper's triangle, forces, power by torque

def gait(contact, next_swing_leg):
    contact = np.array(contact, dtype=bool)
    return GaitState(t=0.0, phase=np.zeros(4), contact=contact, swing_progress=np.zeros(4),
                     time_left_s=np.full(4, 0.1), next_swing_leg=next_swing_leg, swing_duration_s=0.25,
                     stance_duration_s=0.75)


def test_walk_triangle_is_the_swing_foothold_and_the_stance_feet_that_stay():
    # RH swings towards (-0.1, -0.1); RF lifts off next: the triangle LF, RH's foothold, LH
    footholds = np.full((4, 3), np.nan)
    footholds[2] = (-0.1, -0.1, 0.0)
    tri = feet_support_triangle(gait([True, True, False, True], 1), FEET, footholds)
    assert sorted(map(tuple, np.round(tri, 12))) == [(-0.2, 0.1), (-0.1, -0.1), (0.2, 0.1)]
    # CoM (-0.05, 0): nearest edge LF - foothold, |(-0.3, -0.2) x (-0.25, -0.1)| / |(-0.3, -0.2)|, inside
    assert stability_margin((-0.05, 0.0), tri) == pytest.approx(0.02 / math.sqrt(0.13), abs=1e-12)
    # (the three stance feet would give -0.05 / sqrt(5); RH's real foot instead of its foothold +0.05 / sqrt(5))


def test_trot_triangle_is_the_stance_pair_and_the_front_swing_foothold():
    # LF, RH stand; RF (front) and LH swing: LF, RH and RF's foothold (0.25, -0.1)
    footholds = np.full((4, 3), np.nan)
    footholds[1] = (0.25, -0.1, 0.0)
    footholds[3] = (-0.15, 0.1, 0.0)  # LH's: not a vertex
    tri = feet_support_triangle(gait([True, False, True, False], 0), FEET, footholds)
    assert sorted(map(tuple, np.round(tri, 12))) == [(-0.2, -0.1), (0.2, 0.1), (0.25, -0.1)]
    # CoM (0.2, -0.05): nearest edge foothold - LF, |(-0.05, 0.2) x (-0.15, 0.1)| / |(-0.05, 0.2)|
    assert stability_margin((0.2, -0.05), tri) == pytest.approx(0.0075 / math.sqrt(0.0425), abs=1e-12)
    # a foothold not known yet: no triangle
    assert feet_support_triangle(gait([True, False, True, False], 0), FEET, np.full((4, 3), np.nan)) is None


def test_margin_summary_gives_points_and_the_positive_to_negative_ratio():
    s = margin_summary([0.01, 0.02, -0.01, 0.03, 0.0])  # 3 positive, 1 negative, 1 on the edge
    assert s["mean_m"] == pytest.approx(0.01)
    assert s["positive_fraction"] == pytest.approx(0.6) and s["positive_points"] == pytest.approx(60.0)
    assert s["positive_negative_ratio"] == pytest.approx(3.0)
    assert margin_summary([0.01])["positive_negative_ratio"] is None


def test_internal_force_is_zero_for_parallel_forces_and_counts_opposing_ones():
    f = np.zeros((4, 3))
    f[:, 2] = 25.0
    f[0, :2] = (1.0, 0.0)
    f[1, :2] = (2.0, 0.0)
    assert internal_force_N(f) == pytest.approx(0.0)
    f[2, :2] = (-1.0, 0.0)  # pushes against LF and RF: 4 N summed, 2 N net
    assert internal_force_N(f) == pytest.approx(2.0)
    f[3, :2] = (0.0, 3.0)  # |(2, 3)| net of 1 + 2 + 1 + 3
    assert internal_force_N(f) == pytest.approx(7.0 - math.sqrt(13.0))


def test_torque_power_is_proportional_to_the_torque_magnitudes():
    motor = MotorModel(0.5, 1.0, (2.0, 2.0, 4.0), bus_voltage_V=20.0)
    tau = np.zeros(12)
    tau[0], tau[2], tau[5] = 1.0, -2.0, 3.0  # LF_HAA, LF_KFE, RF_KFE
    # 20 V x (1 / (2 x 0.5) + 2 / (4 x 0.5) + 3 / (4 x 0.5)) A
    assert torque_power_W(tau, motor) == pytest.approx(20.0 * (1.0 + 1.0 + 1.5))
    assert torque_power_W(-tau, motor) == pytest.approx(torque_power_W(tau, motor))


def test_accumulator_gives_the_papers_metrics_beside_todays():
    motor = MotorModel(1.0, 1.0, (1.0, 1.0, 1.0), bus_voltage_V=2.0)  # P_tau = 2 sum |tau|
    acc = MetricsAccumulator(mass_kg=2.0, motor=motor)
    forces = np.zeros((4, 3))
    forces[0, :2], forces[2, :2] = (1.0, 0.0), (-1.0, 0.0)  # 2 N internal
    ticks = [  # t, contact, commanded fz, realized fz, feet triangle, tau0
        (0.0, [True, True, True, False], [30, 40, 50, 0], [29, 41, 45, 0], RIGHT_TRIANGLE, 1.0),
        (0.1, [True, False, True, False], [55, 0, 45, 0], [50, 3, 40, 1], None, -3.0),
        (0.2, [True, True, True, True], [20, 30, 20, 30], [25, 25, 25, 25], RIGHT_TRIANGLE + 1.0, 5.0),
    ]
    for t, contact, fz, fz_real, tri, tau0 in ticks:
        tau = np.zeros(12)
        tau[0] = tau0
        acc.add(t, (0.2, 0.2), None, FEET, contact, tau, np.zeros(12), fz, np.zeros(3), np.zeros(3),
                np.zeros(2), np.zeros(2), True, None, feet_triangle=tri, fz_realized=fz_real, f_world=forces)
    s = acc.summary()
    json.dumps(s, allow_nan=False)
    # margins 0.2 and -sqrt(0.8^2 + 0.8^2) (the CoM below-left of the shifted triangle's corner)
    feet = s["stability_margin_feet"]
    assert feet["samples"] == 2 and feet["mean_m"] == pytest.approx((0.2 - 0.8 * math.sqrt(2)) / 2)
    assert feet["positive_points"] == pytest.approx(50.0) and feet["positive_negative_ratio"] == pytest.approx(1.0)
    assert s["stability_margin"]["samples"] == 0  # no planner's triangle given
    # commanded: (120 + 100 + 100) / 9 stance feet; realized: (115 + 90 + 100) / 9 (swing feet not counted)
    assert s["mean_fz_commanded_N"] == pytest.approx(320 / 9) and s["mean_fz_N"] == s["mean_fz_commanded_N"]
    assert s["mean_fz_realized_N"] == pytest.approx(305 / 9)
    assert s["swing_feet_fz_realized_N"] == pytest.approx((0 + 4 + 0) / 3)  # RF, LH swing at tick 1
    assert s["mean_fz_rf_N"] == pytest.approx((40 + 30) / 2)  # RF stands in ticks 0 and 2
    assert s["internal_force_mean_N"] == pytest.approx(2.0)
    # 2 W, then 6 W, each held 0.1 s: 0.8 J over 0.2 s
    assert s["average_power_tau_W"] == pytest.approx(4.0)
