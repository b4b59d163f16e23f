"""CoM planning (paper Sec. 3.3): support triangle, Eq. 3-7 target, quintic, margin."""
import math

import numpy as np
import pytest

from quad_stability.com_plan import (
    QuinticTrajectory, com_target, longest_edge_midpoint, nearest_target, signed_distance_to_polygon, support_edge,
    support_triangle)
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


def test_target_on_a_given_edge():
    # P0 is the midpoint of `edge` (here P1 P2 = vertices 1, 2), not of the longest edge.
    target = com_target(TRI, [-0.3, 0.0], D, edge=(1, 2))
    np.testing.assert_allclose(target.p0, [0.3, 0.15])
    check_inside_at_distance_d(target, TRI, np.array([-1.0, 0.0]))
    np.testing.assert_allclose(target.p_xy, [0.25, 0.15])
    p3 = TRI[0]  # opposite the given edge
    assert np.linalg.norm(p3 - target.p_xy) <= np.linalg.norm(p3 - target.p0)  # Eq. 5
    # Same command on the longest edge: P0 + d (-x) lies on the edge, so it is pulled in.
    assert com_target(TRI, [-0.3, 0.0], D).pulled_in
    assert com_target(TRI, [-0.3, 0.0], D, edge=(2, 1)).p0 == pytest.approx([0.3, 0.15])


def inset_distance(points, vertices):
    """Distance inside a triangle (negative outside) of each point of (n, 2) `points`,
    the smallest signed distance to the three edge lines, written here from scratch."""
    v = np.asarray(vertices, dtype=float)
    if (v[1, 0] - v[0, 0]) * (v[2, 1] - v[0, 1]) - (v[1, 1] - v[0, 1]) * (v[2, 0] - v[0, 0]) < 0:
        v = v[::-1]  # counter-clockwise
    out = np.full(len(points), np.inf)
    for a, b in zip(v, np.roll(v, -1, axis=0)):
        e = b - a
        out = np.minimum(out, (e[0] * (points[:, 1] - a[1]) - e[1] * (points[:, 0] - a[0])) / np.linalg.norm(e))
    return out


def brute_nearest_inside(point, vertices, inset, step=5e-4):
    """Grid search over the triangle's bounding box: the grid point at least `inset`
    inside that is nearest to `point`, and its distance."""
    v = np.asarray(vertices, dtype=float)
    xs = np.arange(v[:, 0].min(), v[:, 0].max() + step, step)
    ys = np.arange(v[:, 1].min(), v[:, 1].max() + step, step)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    grid = grid[inset_distance(grid, v) >= inset]
    assert len(grid) > 0
    dist = np.linalg.norm(grid - point, axis=1)
    return grid[np.argmin(dist)], dist.min()


def check_nearest_inside(result_xy, raw_xy, vertices, inset, step=5e-4):
    """result is inside by `inset`, no grid point inside by `inset` is nearer to raw, and
    it is where the grid search puts the nearest point (to the grid's resolution)."""
    assert signed_distance_to_polygon(result_xy, vertices) >= inset - 1e-9
    best, best_dist = brute_nearest_inside(raw_xy, vertices, inset, step)
    dist = np.linalg.norm(np.asarray(result_xy) - raw_xy)
    assert best_dist - 2 * step <= dist <= best_dist + 1e-9
    # Points of a convex set within 2 steps of the least distance R lie within
    # sqrt(2 R (2 step)) of the nearest point.
    np.testing.assert_allclose(result_xy, best, atol=2 * step + math.sqrt(4 * best_dist * step))


@pytest.mark.parametrize("v_cmd, expected", [
    ([0.0, -0.2], [0.2, 0.025]),  # travel away from the triangle: raw target outside
    ([0.2, 0.0], [0.25, 0.025]),  # along the edge: raw target on the boundary
])
def test_violating_target_is_pulled_to_nearest_point_inside(v_cmd, expected):
    target = com_target(TRI, v_cmd, D)
    assert target.pulled_in
    raw = target.p0 + D * np.asarray(v_cmd) / np.linalg.norm(v_cmd)
    np.testing.assert_allclose(target.p_xy, expected, atol=1e-12)  # on the inset edge y = d/2
    assert signed_distance_to_polygon(target.p_xy, TRI) == pytest.approx(D / 2)  # min_inside_m = d/2
    check_nearest_inside(target.p_xy, raw, TRI, D / 2)
    offset = target.p_xy - target.p0
    np.testing.assert_allclose(target.direction, offset / np.linalg.norm(offset))


def test_min_inside_is_a_parameter():
    assert not com_target(TRI, [0.0, 1.0], D, min_inside_m=0.04).pulled_in  # (0.2, 0.05) is 5 cm inside
    target = com_target(TRI, [0.0, 1.0], D, min_inside_m=0.06)
    assert target.pulled_in
    np.testing.assert_allclose(target.p_xy, [0.2, 0.06], atol=1e-12)
    check_nearest_inside(target.p_xy, [0.2, 0.05], TRI, 0.06)


def test_no_travel_direction():
    # The raw target is P0 itself, on the edge: pulled to the nearest point d/2 inside.
    target = com_target(TRI, [0.0, 0.0], D)
    assert target.pulled_in
    np.testing.assert_allclose(target.p_xy, [0.2, 0.025], atol=1e-12)
    check_nearest_inside(target.p_xy, target.p0, TRI, D / 2)
    # still_at_p0 (the trot's two-foot support): the CoM stays at P0.
    target = com_target(TRI, [0.0, 0.0], D, still_at_p0=True)
    assert not target.pulled_in
    np.testing.assert_allclose(target.p_xy, [0.2, 0.0])
    np.testing.assert_allclose(target.direction, [0.0, 0.0])
    # still_at_p0 only matters without a travel direction.
    np.testing.assert_allclose(com_target(TRI, [0.0, 0.2], D, still_at_p0=True).p_xy, [0.2, 0.05])


def test_thin_triangle_pulled_to_nearest_point_inside():
    flat = np.array([[0.0, 0.0], [0.4, 0.0], [0.2, 0.06]])  # inradius 29 mm
    target = com_target(flat, [0.0, 1.0], D)  # P0 + d y is 9.6 mm inside: too close to an edge
    assert target.pulled_in
    assert target.p_xy[0] == pytest.approx(0.2)  # symmetric triangle
    check_nearest_inside(target.p_xy, [0.2, 0.05], flat, D / 2, step=2e-4)


def test_too_thin_triangle_gives_the_incentre():
    flat = np.array([[0.0, 0.0], [0.4, 0.0], [0.2, 0.03]])
    side = math.hypot(0.2, 0.03)
    inradius = (0.4 * 0.03) / (0.4 + 2 * side)  # area / semi-perimeter, < d/2
    assert inradius < D / 2
    target = com_target(flat, [0.0, 1.0], D)
    assert target.pulled_in
    np.testing.assert_allclose(target.p_xy, [0.2, inradius], atol=1e-12)


def test_eq5_violation_is_flagged_and_kept_at_nearest_point():
    # Obtuse triangle; moving back-left from P0 keeps the target 35 mm inside but
    # farther from P3 than P0 is: Eq. 5 is broken. The nearest point d/2 inside is
    # the raw target itself, so it is flagged and stays.
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.9, 0.2]])
    p0, p3 = np.array([0.5, 0.0]), tri[2]
    raw = p0 + D * np.array([-1.0, 1.0]) / math.sqrt(2)
    assert signed_distance_to_polygon(raw, tri) > D / 2
    assert np.linalg.norm(p3 - raw) > np.linalg.norm(p3 - p0)
    target = com_target(tri, [-1.0, 1.0], D)
    assert target.pulled_in
    np.testing.assert_allclose(target.p_xy, raw, atol=1e-12)
    # Less steep: the raw target is also only 22 mm inside, so it moves to d/2 inside.
    raw = p0 + D * np.array([-1.0, 0.5]) / np.linalg.norm([-1.0, 0.5])
    assert signed_distance_to_polygon(raw, tri) < D / 2
    target = com_target(tri, [-1.0, 0.5], D)
    assert target.pulled_in
    check_nearest_inside(target.p_xy, raw, tri, D / 2)


def test_random_triangles_target_rule():
    """Either Eq. 4-7 hold (d from P0, along v, Eq. 5, d/2 inside) or the target is
    pulled to the nearest point d/2 inside (brute force)."""
    rng = np.random.default_rng(3)
    n_pulled = n_kept = 0
    for _ in range(6):
        tri = rng.uniform(-0.3, 0.3, size=(3, 2))
        e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
        if abs(e1[0] * e2[1] - e1[1] * e2[0]) < 0.02:  # skip slivers
            continue
        for angle in np.linspace(0.0, 2 * math.pi, 8, endpoint=False):
            v = 0.3 * np.array([math.cos(angle), math.sin(angle)])
            target = com_target(tri, v, D)
            p0, i, j, k = longest_edge_midpoint(tri)
            np.testing.assert_allclose(target.p0, p0)
            raw = p0 + D * v / 0.3
            if target.pulled_in:
                n_pulled += 1
                check_nearest_inside(target.p_xy, raw, tri, D / 2, step=1e-3)
            else:
                n_kept += 1
                np.testing.assert_allclose(target.p_xy, raw)
                assert signed_distance_to_polygon(target.p_xy, tri) >= D / 2
                assert np.linalg.norm(tri[k] - target.p_xy) <= np.linalg.norm(tri[k] - p0) + 1e-12
    assert n_pulled > 0 and n_kept > 0


# --- Nearest target ----------------------------------------------------------

@pytest.mark.parametrize("nominal", [(0.2, 0.1), (0.2, -0.05), (0.5, 0.2), (0.05, 0.03), (0.19, 0.02)])
def test_nearest_target_against_brute_force(nominal):
    nominal = np.array(nominal)
    target = nearest_target(TRI, nominal, D)
    np.testing.assert_allclose(target.p0, nominal)
    check_nearest_inside(target.p_xy, nominal, TRI, D)
    inside_enough = signed_distance_to_polygon(nominal, TRI) >= D
    assert target.pulled_in == (not inside_enough)
    if inside_enough:
        np.testing.assert_allclose(target.p_xy, nominal)
        np.testing.assert_allclose(target.direction, [0.0, 0.0])
    else:
        offset = target.p_xy - nominal
        np.testing.assert_allclose(target.direction, offset / np.linalg.norm(offset))


def test_nearest_target_too_thin_triangle_gives_the_incentre():
    flat = np.array([[0.0, 0.0], [0.4, 0.0], [0.2, 0.06]])  # inradius 29 mm < d
    target = nearest_target(flat, [1.0, 1.0], D)
    side = math.hypot(0.2, 0.06)
    np.testing.assert_allclose(target.p_xy, [0.2, 0.4 * 0.06 / (0.4 + 2 * side)], atol=1e-12)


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


def test_quintic_zero_velocities_is_minimum_jerk():
    q = QuinticTrajectory([0.1, -0.2], [0.4, 0.3], 2.0, 0.8)
    h = np.array([0.3, 0.5])
    for s in np.linspace(0.0, 1.0, 11):
        p, v, a = q.evaluate(2.0 + 0.8 * s)
        np.testing.assert_allclose(p, [0.1, -0.2] + h * (10 * s**3 - 15 * s**4 + 6 * s**5), atol=1e-12)
        np.testing.assert_allclose(v, h * (30 * s**2 - 60 * s**3 + 30 * s**4) / 0.8, atol=1e-12)
        np.testing.assert_allclose(a, h * (60 * s - 180 * s**2 + 120 * s**3) / 0.8**2, atol=1e-9)


def test_quintic_boundary_velocities():
    p0, p1, v0, v1 = np.array([0.0, 1.0]), np.array([0.3, 0.8]), np.array([0.2, -0.1]), np.array([0.4, 0.3])
    q = QuinticTrajectory(p0, p1, 1.0, 0.5, v_start=v0, v_end=v1)
    p, v, a = q.evaluate(1.0)
    np.testing.assert_allclose(p, p0, atol=1e-12)
    np.testing.assert_allclose(v, v0, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-9)
    p, v, a = q.evaluate(q.t_end)
    assert q.t_end == 1.5
    np.testing.assert_allclose(p, p1, atol=1e-12)
    np.testing.assert_allclose(v, v1, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-9)
    # Past the end it holds p_end at rest.
    p, v, a = q.evaluate(1.6)
    np.testing.assert_allclose(p, p1)
    assert np.all(v == 0.0) and np.all(a == 0.0)
    # Continuity inside: v and a are the derivatives of p and v (central differences).
    h = 1e-6
    for t in np.linspace(1.0 + 2 * h, 1.5 - 2 * h, 31):
        p, v, a = q.evaluate(t)
        pp, vp, _ = q.evaluate(t + h)
        pm, vm, _ = q.evaluate(t - h)
        np.testing.assert_allclose((pp - pm) / (2 * h), v, atol=1e-6)
        np.testing.assert_allclose((vp - vm) / (2 * h), a, atol=1e-4)
    # Not the minimum-jerk curve: the start velocity shows in the first steps.
    p, _, _ = q.evaluate(1.0 + 1e-3)
    np.testing.assert_allclose(p, p0 + v0 * 1e-3, atol=1e-7)  # the cubic term adds ~1e-8


def test_quintic_end_velocity_at_a_rounded_end_time():
    # (0.4 - 0.25) / 0.15 rounds to 1 + 2e-16: a tick at the end is still the end,
    # so the state machine starts the next segment at v_end.
    q = QuinticTrajectory(0.0, 0.05, 0.25, 0.15, v_start=0.2, v_end=0.2)
    assert (0.4 - q.t_start) / q.duration_s > 1.0
    p, v, _ = q.evaluate(0.4)
    assert p == pytest.approx(0.05, abs=1e-12)
    assert v == pytest.approx(0.2, abs=1e-12)
    assert q.evaluate(0.4 + 1e-6)[1] == 0.0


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


# --- Support edge (the diagonal) -------------------------------------------

DIAGONALS = ({LF, RH}, {RF, LH})


@pytest.mark.parametrize("pattern, times", [
    (GaitPattern.walk(), (0.1, 0.35, 0.6, 0.85)),   # LF, RH, RF, LH swinging
    (GaitPattern.trot(period_s=1.0), (0.1, 0.6)),   # LF+RH, RF+LH swinging
])
def test_support_edge_is_the_diagonal(pattern, times):
    schedule = GaitSchedule(pattern)
    seen = set()
    for t in times:
        state = schedule.state(t)
        vertices, legs = support_triangle(state, FEET, HOLDS)
        i, j = support_edge(legs)
        pair = {int(legs[i]), int(legs[j])}
        assert pair in DIAGONALS
        seen.add(frozenset(pair))
        # The other two edges are sides, not diagonals.
        k = 3 - i - j
        assert {int(legs[i]), int(legs[k])} not in DIAGONALS and {int(legs[j]), int(legs[k])} not in DIAGONALS
        if pattern.name == "trot":
            assert pair == set(np.flatnonzero(state.contact).tolist())  # the two stance feet
    assert len(seen) == 2  # both diagonals come up


def test_support_edge_known_legs():
    assert support_edge([LF, RF, LH]) == (1, 2)  # RF-LH
    assert support_edge([LF, RF, RH]) == (0, 2)  # LF-RH
    assert support_edge([LF, RH, LH]) == (0, 1)  # LF-RH
    assert support_edge([RF, RH, LH]) == (0, 2)  # RF-LH
    assert support_edge([LF, RF]) is None


def test_walk_target_on_the_diagonal_when_a_side_edge_is_longest():
    # LF swinging, its foothold a step ahead: the LF-LH side (0.48 m) is longer than
    # the RF-LH diagonal (0.44 m).
    vertices, legs = support_triangle(GaitSchedule(GaitPattern.walk()).state(0.1), FEET, HOLDS)
    p0_longest, i, j, _ = longest_edge_midpoint(vertices)
    assert {int(legs[i]), int(legs[j])} == {LF, LH}
    target = com_target(vertices, [0.2, 0.0], D, edge=support_edge(legs))
    np.testing.assert_allclose(target.p0, 0.5 * (FEET[RF, :2] + FEET[LH, :2]))  # (0, 0)
    np.testing.assert_allclose(target.p_xy, [D, 0.0])
    assert not target.pulled_in
    np.testing.assert_allclose(com_target(vertices, [0.2, 0.0], D).p0, p0_longest)


def test_quintic_retarget_moves_the_curve_by_the_change_times_the_minimum_jerk_blend():
    """A new end point (same end velocity): the curve moves by the change times
    10 s^3 - 15 s^4 + 6 s^5 (written out here); start point and velocity stay, the new
    end and end velocity are reached at rest in acceleration."""
    p0, p1, p2 = np.array([0.0, 1.0]), np.array([0.3, 0.8]), np.array([0.1, 0.9])
    v0, v1, v2 = np.array([0.2, -0.1]), np.array([0.4, 0.3]), np.array([-0.1, 0.2])
    before = QuinticTrajectory(p0, p1, 1.0, 0.5, v_start=v0, v_end=v1)
    after = QuinticTrajectory(p0, p1, 1.0, 0.5, v_start=v0, v_end=v1)
    after.retarget(p2, v1)
    for s in np.linspace(0.0, 1.0, 11):
        t = 1.0 + 0.5 * s
        np.testing.assert_allclose(after.evaluate(t)[0] - before.evaluate(t)[0],
                                   (p2 - p1) * (10 * s**3 - 15 * s**4 + 6 * s**5), atol=1e-12)
    after.retarget(p2, v2)
    p, v, a = after.evaluate(1.0)
    np.testing.assert_allclose(p, p0, atol=1e-12)
    np.testing.assert_allclose(v, v0, atol=1e-12)
    p, v, a = after.evaluate(after.t_end)
    np.testing.assert_allclose(p, p2, atol=1e-12)
    np.testing.assert_allclose(v, v2, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-9)
