"""CoM planning (paper Sec. 3.3): support triangle, Eq. 3-7 target, quintic, margin."""
import math

import numpy as np
import pytest

from quad_stability.com_plan import (
    QuinticTrajectory, com_target, longest_edge_midpoint, signed_distance_to_polygon, support_triangle)
from quad_stability.gait import GaitPattern, GaitSchedule

LF, RF, RH, LH = range(4)
D = 0.05
# Longest edge P1P2 on the x axis, P0 = (0.2, 0), opposite vertex P3 = (0.2, 0.3).
TRI = np.array([[0.0, 0.0], [0.4, 0.0], [0.2, 0.3]])


# --- Eq. 3: longest edge -------------------------------------------------

def test_p0_is_midpoint_of_longest_edge():
    p0, i, j, k = longest_edge_midpoint(TRI)
    np.testing.assert_allclose(p0, [0.2, 0.0])
    assert {i, j} == {0, 1} and k == 2


@pytest.mark.parametrize("shift", [0, 1, 2])
def test_longest_edge_any_vertex_order(shift):
    tri = np.roll(np.array([[0.0, 0.0], [1.0, 0.1], [0.3, 0.5]]), shift, axis=0)
    p0, i, j, k = longest_edge_midpoint(tri)
    lengths = [np.linalg.norm(tri[a] - tri[b]) for a, b in [(0, 1), (1, 2), (2, 0)]]
    assert np.linalg.norm(tri[i] - tri[j]) == pytest.approx(max(lengths))
    np.testing.assert_allclose(p0, 0.5 * (tri[i] + tri[j]))
    assert {i, j, k} == {0, 1, 2}


# --- Eq. 4-7: target ------------------------------------------------------

def check_inside_at_distance_d(target, vertices, direction):
    assert not target.pulled_in
    assert np.linalg.norm(target.p_xy - target.p0) == pytest.approx(D)  # Eq. 4
    np.testing.assert_allclose(target.direction, direction / np.linalg.norm(direction))  # Eq. 6-7
    assert signed_distance_to_polygon(target.p_xy, vertices) > 0.0


def test_target_straight_into_triangle():
    target = com_target(TRI, [0.0, 0.2], D)
    check_inside_at_distance_d(target, TRI, np.array([0.0, 1.0]))
    np.testing.assert_allclose(target.p_xy, [0.2, 0.05])
    assert signed_distance_to_polygon(target.p_xy, TRI) == pytest.approx(D)


def test_target_oblique_direction_sign_of_sin_follows_vy():
    target = com_target(TRI, [0.1, 0.1], D)
    check_inside_at_distance_d(target, TRI, np.array([1.0, 1.0]))
    np.testing.assert_allclose(target.p_xy, [0.2 + D / math.sqrt(2), D / math.sqrt(2)])
    # A triangle below the edge: travel with vy < 0 goes into it (sin theta < 0).
    tri_below = TRI * [1.0, -1.0]
    target = com_target(tri_below, [0.1, -0.1], D)
    check_inside_at_distance_d(target, tri_below, np.array([1.0, -1.0]))
    assert target.p_xy[1] < 0


def test_target_outside_is_pulled_in_towards_p3():
    target = com_target(TRI, [0.0, -0.2], D)  # travel away from the triangle
    assert target.pulled_in
    np.testing.assert_allclose(target.direction, [0.0, 1.0])
    np.testing.assert_allclose(target.p_xy, [0.2, 0.05])


def test_target_along_the_edge_is_pulled_in():
    target = com_target(TRI, [0.2, 0.0], D)  # P0 + d x lies on the edge itself
    assert target.pulled_in
    np.testing.assert_allclose(target.p_xy, [0.2, 0.05])


def test_no_travel_direction_is_pulled_in():
    target = com_target(TRI, [0.0, 0.0], D)
    assert target.pulled_in
    np.testing.assert_allclose(target.p_xy, [0.2, 0.05])


def test_pull_in_distance_is_capped_at_half_way_to_p3():
    flat = np.array([[0.0, 0.0], [0.4, 0.0], [0.2, 0.06]])  # |P3 - P0| = 0.06
    target = com_target(flat, [0.0, 1.0], D)  # P0 + d y is 9.6 mm inside: too close to an edge
    assert target.pulled_in
    np.testing.assert_allclose(target.p_xy, [0.2, 0.03])
    assert signed_distance_to_polygon(target.p_xy, flat) > 0


def test_eq5_violation_is_pulled_in():
    # Obtuse triangle; moving back-left from P0 stays inside but away from P3.
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.9, 0.2]])
    p0, p3 = np.array([0.5, 0.0]), tri[2]
    unpulled = p0 + D * np.array([-1.0, 0.5]) / np.linalg.norm([-1.0, 0.5])
    assert signed_distance_to_polygon(unpulled, tri) > D / 4  # inside enough ...
    assert np.linalg.norm(p3 - unpulled) > np.linalg.norm(p3 - p0)  # ... but breaks Eq. 5
    target = com_target(tri, [-1.0, 0.5], D)
    assert target.pulled_in
    np.testing.assert_allclose(target.direction, (p3 - p0) / np.linalg.norm(p3 - p0))
    assert np.linalg.norm(target.p_xy - p0) == pytest.approx(D)
    assert np.linalg.norm(p3 - target.p_xy) <= np.linalg.norm(p3 - p0)


# --- Quintic ------------------------------------------------------------------

def test_quintic_boundary_conditions():
    q = QuinticTrajectory([0.0, 1.0], [0.3, 0.8], 1.0, 0.5)
    p, v, a = q.evaluate(1.0)
    np.testing.assert_allclose(p, [0.0, 1.0])
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    p, v, a = q.evaluate(1.5)
    np.testing.assert_allclose(p, [0.3, 0.8])
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    p, v, _ = q.evaluate(1.25)
    np.testing.assert_allclose(p, [0.15, 0.9])
    np.testing.assert_allclose(v, 1.875 * np.array([0.3, -0.2]) / 0.5)  # minimum-jerk peak speed


def test_quintic_clamped_and_any_dimension():
    q = QuinticTrajectory(2.0, 3.0, 0.0, 1.0)
    assert q.evaluate(-1.0)[0] == pytest.approx(2.0)
    assert q.evaluate(5.0)[0] == pytest.approx(3.0)
    assert q.evaluate(5.0)[1] == 0.0
    q3 = QuinticTrajectory(np.zeros(3), np.ones(3), 0.0, 1.0)
    assert q3.evaluate(0.5)[0].shape == (3,)
    with pytest.raises(ValueError, match="duration_s"):
        QuinticTrajectory(0.0, 1.0, 0.0, 0.0)


def test_quintic_derivatives_continuous():
    q = QuinticTrajectory([0.0, 0.0, 0.0], [0.2, -0.1, 0.05], 0.3, 0.25)
    h = 1e-6
    for t in np.linspace(0.2, 0.6, 41):  # across both ends
        p, v, a = q.evaluate(t)
        pp, vp, _ = q.evaluate(t + h)
        pm, vm, _ = q.evaluate(t - h)
        np.testing.assert_allclose((pp - pm) / (2 * h), v, atol=1e-6)
        np.testing.assert_allclose((vp - vm) / (2 * h), a, atol=1e-3)
        assert np.linalg.norm(pp - pm) < 1e-5  # no jumps


# --- Signed distance -------------------------------------------------------

UNIT = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


@pytest.mark.parametrize("point, expected", [
    ((0.2, 0.2), 0.2),
    ((0.25, 0.1), 0.1),
    ((0.45, 0.45), (1.0 - 0.9) / math.sqrt(2)),
    ((-0.3, 0.5), -0.3),
    ((2.0, 0.0), -1.0),
    ((1.0, 1.0), -1.0 / math.sqrt(2)),
    ((-3.0, -4.0), -5.0),
    ((0.5, 0.0), 0.0),
])
def test_signed_distance_known_triangle(point, expected):
    for vertices in (UNIT, UNIT[::-1], np.roll(UNIT, 1, axis=0)):
        assert signed_distance_to_polygon(point, vertices) == pytest.approx(expected, abs=1e-12)


def test_signed_distance_square_in_any_order():
    square = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    assert signed_distance_to_polygon([0.5, 0.4], square) == pytest.approx(0.4)
    assert signed_distance_to_polygon([1.5, 0.5], square) == pytest.approx(-0.5)


def test_signed_distance_segment_and_degenerate():
    segment = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert signed_distance_to_polygon([0.5, 0.3], segment) == pytest.approx(-0.3)
    assert signed_distance_to_polygon([2.0, 0.0], segment) == pytest.approx(-1.0)
    assert signed_distance_to_polygon([0.5, 0.0], segment) == 0.0
    assert signed_distance_to_polygon([0.5, 0.0], [[0.0, 0.0]]) == float("-inf")
    assert signed_distance_to_polygon([0.5, 0.0], np.zeros((0, 2))) == float("-inf")
    # 3D points: only x-y count.
    assert signed_distance_to_polygon([0.2, 0.2, 5.0], np.c_[UNIT, [1.0, 2.0, 3.0]]) == pytest.approx(0.2)


# --- Support triangle ------------------------------------------------------

FEET = np.array([[0.19, 0.111, 0.0], [0.19, -0.111, 0.0], [-0.19, -0.111, 0.0], [-0.19, 0.111, 0.0]])
HOLDS = FEET + [0.1, 0.0, 0.0]


def test_walk_triangle_swing_leg_at_foothold_without_next_swing_leg():
    state = GaitSchedule(GaitPattern.walk()).state(0.1)  # LF swinging, RH next
    vertices, legs = support_triangle(state, FEET, HOLDS)
    assert legs.tolist() == [LF, RF, LH]
    np.testing.assert_allclose(vertices, [HOLDS[LF, :2], FEET[RF, :2], FEET[LH, :2]])


def test_trot_triangle_uses_forward_swing_leg():
    schedule = GaitSchedule(GaitPattern.trot(period_s=1.0))
    vertices, legs = support_triangle(schedule.state(0.1), FEET, HOLDS)  # LF + RH swing
    assert legs.tolist() == [LF, RF, LH]
    np.testing.assert_allclose(vertices[0], HOLDS[LF, :2])
    vertices, legs = support_triangle(schedule.state(0.6), FEET, HOLDS)  # RF + LH swing
    assert legs.tolist() == [LF, RF, RH]
    np.testing.assert_allclose(vertices, [FEET[LF, :2], HOLDS[RF, :2], FEET[RH, :2]])


def test_four_support_triangle_excludes_next_swing_leg():
    state = GaitSchedule(GaitPattern.walk(duty=0.85)).state(0.2)  # all stance, RH next
    assert state.contact.all() and state.next_swing_leg == RH
    vertices, legs = support_triangle(state, FEET, HOLDS)
    assert legs.tolist() == [LF, RF, LH]
    np.testing.assert_allclose(vertices, FEET[[LF, RF, LH], :2])


def test_stand_triangle_is_three_stance_feet():
    state = GaitSchedule(GaitPattern.stand()).state(0.3)
    vertices, legs = support_triangle(state, FEET, HOLDS)
    assert len(set(legs.tolist())) == 3
    np.testing.assert_allclose(vertices, FEET[legs, :2])
