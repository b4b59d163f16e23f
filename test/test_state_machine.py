"""Motion state machine (paper Sec. 3.3.3) driven by a synthetic robot that
follows the plan exactly: each tick's measured CoM, yaw and feet are the
previous tick's references."""
import math

import numpy as np
import pytest

from quad_stability.com_plan import signed_distance_to_polygon
from quad_stability.gait import GaitPattern
from quad_stability.legs import FOOT_RADIUS, LEG_NAMES, LegGeometry
from quad_stability.state_machine import LocomotionPlanner

DT = 0.002
D = 0.05
BODY_HEIGHT = 0.315


def simulate(planner, v_cmd, t_end, p_com0=(0.0, 0.0), yaw0=0.0):
    geometry = LegGeometry()
    c, s = math.cos(yaw0), math.sin(yaw0)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    feet = np.array([rot @ geometry.nominal_foot_in_base(i, 0.0) for i in range(4)])
    feet[:, :2] += p_com0
    feet[:, 2] = FOOT_RADIUS  # foot positions are sphere centres (legs.FOOT_RADIUS)
    p_com = np.array([p_com0[0], p_com0[1], BODY_HEIGHT])
    v_com = np.zeros(3)
    yaw = yaw0
    plans = []
    for k in range(int(round(t_end / DT)) + 1):
        plan = planner.update(k * DT, p_com, v_com, yaw, feet, v_cmd)
        p_com, v_com, yaw, feet = plan.p_com_d, plan.v_com_d, plan.yaw_d, plan.p_feet_d
        plans.append(plan)
    return plans


def at(plans, t):
    return plans[int(round(t / DT))]


def com_xy(plans):
    return np.array([p.p_com_d[:2] for p in plans])


@pytest.fixture(scope="module")
def walk_sync():
    return simulate(LocomotionPlanner(GaitPattern.walk(), "synchronous", margin_d=D), (0.2, 0.0, 0.0), 5.0)


def test_plan_shapes_and_height(walk_sync):
    plan = walk_sync[100]
    assert plan.contact.shape == (4,) and plan.contact.dtype == bool
    assert plan.p_com_d.shape == plan.v_com_d.shape == plan.a_com_d.shape == (3,)
    assert plan.p_feet_d.shape == plan.v_feet_d.shape == plan.a_feet_d.shape == (4, 3)
    assert plan.triangle.shape == (3, 2)
    assert all(p.p_com_d[2] == pytest.approx(BODY_HEIGHT) and p.v_com_d[2] == 0.0 for p in walk_sync)


def test_com_reference_continuous(walk_sync):
    p = com_xy(walk_sync)
    v = np.array([pl.v_com_d[:2] for pl in walk_sync])
    assert np.abs(np.diff(p, axis=0)).max() < 0.01  # no position jumps (< 1 cm per 2 ms tick)
    assert np.abs(np.diff(v, axis=0)).max() < 0.05  # no velocity jumps either
    # The reported velocity is the derivative of the reported position.
    np.testing.assert_allclose(np.diff(p, axis=0) / DT, 0.5 * (v[1:] + v[:-1]), atol=2e-3)


@pytest.mark.parametrize("pattern, v_cmd", [
    (GaitPattern.walk(), (0.2, 0.0, 0.0)),
    (GaitPattern.walk(), (0.2, 0.1, 0.0)),
    (GaitPattern.trot(), (0.4, 0.2, 0.0)),
])
def test_synchronous_mean_velocity_matches_command(pattern, v_cmd):
    plans = simulate(LocomotionPlanner(pattern, "synchronous"), v_cmd, 5.0)
    # Same gait phase at both ends: whole cycles from t = 1 s to t = 5 s.
    v_mean = (at(plans, 5.0).p_com_d[:2] - at(plans, 1.0).p_com_d[:2]) / 4.0
    v_xy = np.array(v_cmd[:2])
    assert np.linalg.norm(v_mean - v_xy) < 0.05 * np.linalg.norm(v_xy)


def test_lift_offs_follow_walk_order_and_rebuild_swing_and_triangle(walk_sync):
    order = []
    for k, plan in enumerate(walk_sync):
        lifted = [i for i, name in enumerate(LEG_NAMES) if f"{name} lift-off" in plan.events]
        for leg in lifted:
            order.append(LEG_NAMES[leg])
            assert "triangle recomputed" in plan.events
            assert not plan.contact[leg]
            if k > 0:
                before = walk_sync[k - 1]
                # The swing starts at the current foot, at rest, and heads for a new foothold.
                np.testing.assert_allclose(plan.p_feet_d[leg], before.p_feet_d[leg], atol=1e-12)
                np.testing.assert_allclose(plan.v_feet_d[leg], 0.0, atol=1e-12)
                assert plan.footholds[leg][0] > before.footholds[leg][0] + 0.1
            # Synchronous walk: the swing leg's planned foothold is a triangle vertex.
            assert leg in plan.triangle_legs
            vertex = plan.triangle[list(plan.triangle_legs).index(leg)]
            np.testing.assert_allclose(vertex, plan.footholds[leg][:2])
            assert plan.gait.next_swing_leg not in plan.triangle_legs
    assert order[:8] == ["LF", "RH", "RF", "LH"] * 2


def test_swing_reaches_foothold_with_step_height(walk_sync):
    for k, plan in enumerate(walk_sync[1:], start=1):
        for leg, name in enumerate(LEG_NAMES):
            if f"{name} touch-down" in plan.events:
                np.testing.assert_allclose(plan.p_feet_d[leg], walk_sync[k - 1].footholds[leg], atol=1e-9)
                np.testing.assert_allclose(plan.v_feet_d[leg], 0.0, atol=1e-12)
    z_lf = [p.p_feet_d[0, 2] for p in walk_sync[: int(0.25 / DT)]]
    assert max(z_lf) == pytest.approx(FOOT_RADIUS + 0.06, abs=1e-4)  # apex at 0.125 s, between ticks
    # Stance feet stay put.
    for plan in walk_sync:
        assert np.all(plan.v_feet_d[plan.contact] == 0.0)


def test_synchronous_target_inside_triangle_with_margin_d(walk_sync):
    planned = [k for k, p in enumerate(walk_sync) if "CoM trajectory planned" in p.events]
    assert len(planned) == 21  # every 0.25 s
    for n, k in enumerate(planned):
        plan = walk_sync[k]
        target = plan.com_target
        margin = signed_distance_to_polygon(target.p_xy, plan.triangle)
        assert 0.5 * D < margin <= D + 1e-9
        assert np.linalg.norm(target.p_xy - target.p0) == pytest.approx(D)
        assert ("target pulled in" in plan.events) == target.pulled_in
        if n + 1 < len(planned):
            # The CoM reaches the target when the support next changes.
            np.testing.assert_allclose(walk_sync[planned[n + 1]].p_com_d[:2], target.p_xy, atol=1e-12)


def test_trot_synchronous_target_in_travel_direction():
    # At 0.2 m/s the stance diagonal is the longest edge; P0 + d x lies inside.
    plans = simulate(LocomotionPlanner(GaitPattern.trot(), "synchronous"), (0.2, 0.0, 0.0), 3.0)
    planned = [p for p in plans if "CoM trajectory planned" in p.events]
    assert len(planned) == 13  # every 0.25 s
    for plan in planned[1:]:
        assert plan.com_target.pulled_in is False
        np.testing.assert_allclose(plan.com_target.direction, [1.0, 0.0])
        assert signed_distance_to_polygon(plan.com_target.p_xy, plan.triangle) > 0
        # Vertices: the two stance feet and the front swing leg's planned foothold.
        stance = set(np.flatnonzero(plan.contact).tolist())
        (swing_vertex,) = set(plan.triangle_legs.tolist()) - stance
        assert swing_vertex in (0, 1) and not plan.contact[swing_vertex]
        assert len(stance) == 2 and stance <= set(plan.triangle_legs.tolist())


def test_asynchronous_com_still_while_a_leg_swings():
    pattern = GaitPattern.walk(duty=0.85)
    plans = simulate(LocomotionPlanner(pattern, "asynchronous"), (0.2, 0.0, 0.0), 5.0)
    moving = 0
    for plan in plans:
        speed = np.linalg.norm(plan.v_com_d[:2])
        if not plan.contact.all():
            assert speed < 1e-9, plan.t
        elif speed > 1e-3:
            moving += 1
    assert moving > 0
    v_mean = (at(plans, 5.0).p_com_d[0] - at(plans, 1.0).p_com_d[0]) / 4.0
    assert v_mean == pytest.approx(0.2, rel=0.05)
    # While a leg swings the CoM stands inside the three stance feet.
    for plan in plans[int(1.0 / DT):]:
        if not plan.contact.all():
            assert signed_distance_to_polygon(plan.p_com_d, plan.p_feet_d[plan.contact]) > 0


def test_asynchronous_needs_a_four_support_window():
    with pytest.raises(ValueError, match="four-leg support"):
        LocomotionPlanner(GaitPattern.walk(duty=0.75), "asynchronous")
    with pytest.raises(ValueError, match="four-leg support"):
        LocomotionPlanner(GaitPattern.trot(duty=0.5), "asynchronous")
    LocomotionPlanner(GaitPattern.trot(duty=0.6), "asynchronous")
    with pytest.raises(ValueError, match="scheme"):
        LocomotionPlanner(GaitPattern.walk(), "sync")


def test_none_scheme_integrates_command_straight():
    plans = simulate(LocomotionPlanner(GaitPattern.walk(), "none"), (0.2, 0.1, 0.0), 3.0, p_com0=(1.0, 2.0))
    for plan in plans[::50]:
        np.testing.assert_allclose(plan.p_com_d[:2], [1.0 + 0.2 * plan.t, 2.0 + 0.1 * plan.t], atol=1e-9)
        np.testing.assert_allclose(plan.v_com_d[:2], [0.2, 0.1])
    assert all(p.triangle.shape == (3, 2) for p in plans)  # still computed for the metrics


def test_none_scheme_integrates_command_on_an_arc():
    v, wz, yaw0 = 0.2, 0.5, 0.3
    plans = simulate(LocomotionPlanner(GaitPattern.trot(), "none"), (v, 0.0, wz), 4.0, yaw0=yaw0)
    for plan in plans[::100]:
        t = plan.t
        yaw = yaw0 + wz * t
        expected = (v / wz) * np.array([math.sin(yaw) - math.sin(yaw0), math.cos(yaw0) - math.cos(yaw)])
        np.testing.assert_allclose(plan.p_com_d[:2], expected, atol=1e-6)
        assert plan.yaw_d == pytest.approx(yaw)
        assert plan.yaw_rate_d == wz
        np.testing.assert_allclose(plan.v_com_d[:2], v * np.array([math.cos(yaw), math.sin(yaw)]), atol=1e-12)


def test_zero_command_steps_in_place():
    plans = simulate(LocomotionPlanner(GaitPattern.walk(), "synchronous"), (0.0, 0.0, 0.0), 5.0)
    drift = np.linalg.norm(com_xy(plans), axis=1)
    assert drift.max() < 1.1 * D  # one target offset, no drift
    feet_end = plans[-1].p_feet_d
    geometry = LegGeometry()
    nominal = np.array([geometry.nominal_foot_in_base(i, 0.0) for i in range(4)])
    nominal[:, 2] = FOOT_RADIUS
    assert np.abs(feet_end - nominal).max() < 0.03


def test_turn_in_place_rotates_the_footprint():
    wz = 0.3
    plans = simulate(LocomotionPlanner(GaitPattern.walk(), "synchronous"), (0.0, 0.0, wz), 4.0)
    feet = plans[-1].p_feet_d
    diagonal = feet[0, :2] - feet[2, :2]  # RH -> LF
    angle = math.atan2(diagonal[1], diagonal[0]) - math.atan2(0.222, 0.38)
    assert angle == pytest.approx(wz * 4.0, abs=0.15)
    assert plans[-1].yaw_d == pytest.approx(wz * 4.0)


def test_time_must_not_go_backwards():
    planner = LocomotionPlanner(GaitPattern.walk())
    feet = np.zeros((4, 3))
    planner.update(1.0, [0, 0, BODY_HEIGHT], np.zeros(3), 0.0, feet, (0, 0, 0))
    with pytest.raises(ValueError, match="backwards"):
        planner.update(0.9, [0, 0, BODY_HEIGHT], np.zeros(3), 0.0, feet, (0, 0, 0))
