"""Motion state machine (paper Sec. 3.3.3) driven by a synthetic robot that
follows the plan exactly: each tick's measured CoM, yaw and feet are the
previous tick's references."""
import math

import numpy as np
import pytest

from quad_stability.com_plan import signed_distance_to_polygon
from quad_stability.gait import GaitPattern, GaitSchedule
from quad_stability.legs import FOOT_RADIUS, LEG_NAMES, LegGeometry
from quad_stability.state_machine import LocomotionPlanner

DT = 0.002
D = 0.05
BODY_HEIGHT = 0.315
K_RAIBERT = 0.1
HIPS_XY = np.array([LegGeometry().nominal_foot_in_base(i, 0.0)[:2] for i in range(4)])


def raibert_xy(p_body_xy, leg, v_body_xy, v_cmd_xy, gait):
    """Eq. 2 for a body at p_body_xy with yaw 0 and no turning, written out here."""
    t_ahead = gait.time_left_s[leg] + gait.stance_duration_s / 2
    return (np.asarray(p_body_xy) + HIPS_XY[leg] + np.asarray(v_cmd_xy) * t_ahead
            + K_RAIBERT * (np.asarray(v_body_xy) - v_cmd_xy))


def lift_offs(plan):
    return [i for i, name in enumerate(LEG_NAMES) if f"{name} lift-off" in plan.events]


def diagonal_midpoint(plan):
    """Midpoint of the triangle's LF-RH or RF-LH edge."""
    legs = plan.triangle_legs.tolist()
    ((a, b),) = [pair for pair in ((0, 2), (1, 3)) if set(pair) <= set(legs)]
    return 0.5 * (plan.triangle[legs.index(a)] + plan.triangle[legs.index(b)])


def simulate(planner, v_cmd, t_end, p_com0=(0.0, 0.0), yaw0=0.0, offset_xy=(0.0, 0.0), gait_fn=None):
    """offset_xy: from the second tick on, the measured CoM is the reference plus this
    (a robot displaced from its reference). gait_fn(t): an external GaitState."""
    geometry = LegGeometry()
    offset = np.array([offset_xy[0], offset_xy[1], 0.0])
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
        gait = None if gait_fn is None else gait_fn(k * DT)
        plan = planner.update(k * DT, p_com, v_com, yaw, feet, v_cmd, gait=gait)
        p_com, v_com, yaw, feet = plan.p_com_d + offset, plan.v_com_d, plan.yaw_d, plan.p_feet_d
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


RULES = ("paper", "nearest")
BOUNDARY = ("zero", "command")


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("boundary", BOUNDARY)
@pytest.mark.parametrize("pattern, v_cmd", [
    (GaitPattern.walk(), (0.2, 0.1, 0.0)),
    (GaitPattern.trot(), (0.4, 0.2, 0.0)),
])
def test_com_reference_continuous(pattern, v_cmd, rule, boundary):
    plans = simulate(LocomotionPlanner(pattern, "synchronous", com_target_rule=rule, com_boundary_velocity=boundary),
                     v_cmd, 3.0)
    p = com_xy(plans)
    v = np.array([pl.v_com_d[:2] for pl in plans])
    assert np.abs(np.diff(p, axis=0)).max() < 0.01  # no position jumps (< 1 cm per 2 ms tick)
    assert np.abs(np.diff(v, axis=0)).max() < 0.05  # no velocity jumps either
    # The reported velocity is the derivative of the reported position.
    np.testing.assert_allclose(np.diff(p, axis=0) / DT, 0.5 * (v[1:] + v[:-1]), atol=2e-3)


@pytest.mark.parametrize("pattern, v_cmd", [
    (GaitPattern.walk(), (0.2, 0.0, 0.0)),
    (GaitPattern.walk(), (0.2, 0.1, 0.0)),
    (GaitPattern.trot(), (0.4, 0.2, 0.0)),
])
@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("boundary", BOUNDARY)
def test_synchronous_mean_velocity_matches_command(pattern, v_cmd, rule, boundary):
    planner = LocomotionPlanner(pattern, "synchronous", com_target_rule=rule, com_boundary_velocity=boundary)
    plans = simulate(planner, v_cmd, 5.0)
    # Same gait phase at both ends: whole cycles from t = 1 s to t = 5 s.
    v_mean = (at(plans, 5.0).p_com_d[:2] - at(plans, 1.0).p_com_d[:2]) / 4.0
    v_xy = np.array(v_cmd[:2])
    assert np.linalg.norm(v_mean - v_xy) < 0.05 * np.linalg.norm(v_xy)


def test_lift_offs_follow_walk_order_and_rebuild_swing_and_triangle(walk_sync):
    v_cmd = np.array([0.2, 0.0])
    order = []
    for k, plan in enumerate(walk_sync):
        for leg in lift_offs(plan):
            order.append(LEG_NAMES[leg])
            assert "triangle recomputed" in plan.events
            assert not plan.contact[leg]
            # Measured state this tick: the previous tick's references (the initial state at k = 0).
            p_meas, v_meas = (walk_sync[k - 1].p_com_d[:2], walk_sync[k - 1].v_com_d[:2]) if k else (np.zeros(2),) * 2
            if k > 0:
                before = walk_sync[k - 1]
                # The swing starts at the current foot, at rest, and heads for a new foothold.
                np.testing.assert_allclose(plan.p_feet_d[leg], before.p_feet_d[leg], atol=1e-12)
                np.testing.assert_allclose(plan.v_feet_d[leg], 0.0, atol=1e-12)
                assert plan.footholds[leg][0] > before.footholds[leg][0] + 0.1
            # The foothold: Eq. 2 under the hip of the commanded path (0.2 t) plus the tracking
            # error, the measured CoM less the reference at this tick (the last quintic's end,
            # the target of the tick before): the CoM's planned sway does not move the feet.
            body = np.array([0.2 * plan.t, 0.0]) + p_meas - (walk_sync[k - 1].com_target.p_xy if k else 0.0)
            np.testing.assert_allclose(plan.footholds[leg][:2], raibert_xy(body, leg, v_meas, v_cmd, plan.gait),
                                       atol=1e-9)
            assert plan.footholds[leg][2] == pytest.approx(FOOT_RADIUS)
            # Synchronous walk: the swing leg's planned foothold on the commanded path
            # (body at 0.2 t, no tracking-error term) is a triangle vertex.
            assert leg in plan.triangle_legs
            vertex = plan.triangle[list(plan.triangle_legs).index(leg)]
            np.testing.assert_allclose(vertex, raibert_xy([0.2 * plan.t, 0.0], leg, v_cmd, v_cmd, plan.gait), atol=1e-9)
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
    n_pulled = 0
    for n, k in enumerate(planned):
        plan = walk_sync[k]
        target = plan.com_target
        # P0: the midpoint of the triangle's diagonal (support_edge), not of its longest edge.
        np.testing.assert_allclose(target.p0, diagonal_midpoint(plan), atol=1e-12)
        margin = signed_distance_to_polygon(target.p_xy, plan.triangle)
        assert 0.5 * D - 1e-9 <= margin <= D + 1e-9
        assert ("target pulled in" in plan.events) == target.pulled_in
        on_circle = np.linalg.norm(target.p_xy - target.p0) == pytest.approx(D)  # Eq. 4
        if target.pulled_in:
            n_pulled += 1
            assert margin == pytest.approx(0.5 * D, abs=1e-9) or on_circle  # moved to d/2 inside, or Eq. 5 only
        else:
            assert on_circle
            np.testing.assert_allclose(target.direction, [1.0, 0.0])  # Eq. 7
        if n + 1 < len(planned):
            # The CoM reaches the target when the support next changes.
            np.testing.assert_allclose(walk_sync[planned[n + 1]].p_com_d[:2], target.p_xy, atol=1e-12)
    assert 0 < n_pulled < len(planned)  # both cases occur in this walk


def test_nearest_rule_target_d_inside_nearest_to_commanded_path():
    plans = simulate(LocomotionPlanner(GaitPattern.walk(), "synchronous", com_target_rule="nearest"),
                     (0.2, 0.0, 0.0), 3.0)
    planned = [p for p in plans if "CoM trajectory planned" in p.events]
    assert len(planned) == 13
    for plan in planned:
        target = plan.com_target
        # The nominal point: the commanded path at the next support change.
        t_next = plan.t + float(np.min(plan.gait.time_left_s))
        np.testing.assert_allclose(target.p0, [0.2 * t_next, 0.0], atol=1e-9)
        assert signed_distance_to_polygon(target.p_xy, plan.triangle) >= D - 1e-9


def test_trot_synchronous_target_in_travel_direction():
    # At 0.2 m/s the stance diagonal is the longest edge; P0 + d x lies inside.
    plans = simulate(LocomotionPlanner(GaitPattern.trot(), "synchronous"), (0.2, 0.0, 0.0), 3.0)
    planned = [p for p in plans if "CoM trajectory planned" in p.events]
    assert len(planned) == 13  # every 0.25 s
    for plan in planned[1:]:
        assert plan.com_target.pulled_in is False
        np.testing.assert_allclose(plan.com_target.direction, [1.0, 0.0])
        # P0 is the midpoint of the two stance feet (the diagonal), the target d ahead of it.
        stance_vertices = plan.triangle[np.isin(plan.triangle_legs, np.flatnonzero(plan.contact))]
        np.testing.assert_allclose(plan.com_target.p0, stance_vertices.mean(axis=0), atol=1e-12)
        np.testing.assert_allclose(plan.com_target.p_xy, plan.com_target.p0 + [D, 0.0], atol=1e-12)
        assert signed_distance_to_polygon(plan.com_target.p_xy, plan.triangle) > 0
        # Vertices: the two stance feet and the front swing leg's planned foothold.
        stance = set(np.flatnonzero(plan.contact).tolist())
        (swing_vertex,) = set(plan.triangle_legs.tolist()) - stance
        assert swing_vertex in (0, 1) and not plan.contact[swing_vertex]
        assert len(stance) == 2 and stance <= set(plan.triangle_legs.tolist())


@pytest.mark.parametrize("rule, inside", [("paper", 0.5 * D), ("nearest", D)])
def test_asynchronous_com_still_while_a_leg_swings(rule, inside):
    pattern = GaitPattern.walk(duty=0.85)
    plans = simulate(LocomotionPlanner(pattern, "asynchronous", com_target_rule=rule), (0.2, 0.0, 0.0), 5.0)
    moving = 0
    for plan in plans:
        speed = np.linalg.norm(plan.v_com_d[:2])
        if not plan.contact.all():
            assert speed < 1e-9, plan.t
            assert np.all(plan.a_com_d == 0.0)
        elif speed > 1e-3:
            moving += 1
    assert moving > 0
    v_mean = (at(plans, 5.0).p_com_d[0] - at(plans, 1.0).p_com_d[0]) / 4.0
    assert v_mean == pytest.approx(0.2, rel=0.05)
    # While a leg swings the triangle is the three stance legs (their positions on the
    # commanded path) and the CoM stands inside it by the rule's margin.
    for plan in plans[int(1.0 / DT):]:
        if not plan.contact.all():
            assert plan.triangle_legs.tolist() == np.flatnonzero(plan.contact).tolist()
            assert signed_distance_to_polygon(plan.p_com_d, plan.triangle) >= inside - 1e-9


def test_asynchronous_needs_a_four_support_window():
    with pytest.raises(ValueError, match="four-leg support"):
        LocomotionPlanner(GaitPattern.walk(duty=0.75), "asynchronous")
    with pytest.raises(ValueError, match="four-leg support"):
        LocomotionPlanner(GaitPattern.trot(duty=0.5), "asynchronous")
    LocomotionPlanner(GaitPattern.trot(duty=0.6), "asynchronous")
    with pytest.raises(ValueError, match="scheme"):
        LocomotionPlanner(GaitPattern.walk(), "sync")
    with pytest.raises(ValueError, match="com_boundary_velocity"):
        LocomotionPlanner(GaitPattern.walk(), com_boundary_velocity="rest")
    with pytest.raises(ValueError, match="com_target_rule"):
        LocomotionPlanner(GaitPattern.walk(), com_target_rule="eq4")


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


@pytest.mark.parametrize("pattern, v_cmd", [
    (GaitPattern.walk(), (0.2, 0.0, 0.0)),
    (GaitPattern.trot(), (0.3, 0.0, 0.0)),
])
def test_displaced_robot_steps_under_its_hips_triangle_stays_on_commanded_path(pattern, v_cmd):
    offset = np.array([0.0, 0.03])  # the robot stands 3 cm left of its reference from the second tick on
    base = simulate(LocomotionPlanner(pattern, "synchronous"), v_cmd, 3.0)
    moved = simulate(LocomotionPlanner(pattern, "synchronous"), v_cmd, 3.0, offset_xy=offset)
    v_cmd_xy = np.array(v_cmd[:2])
    n_checked = 0
    for k, (b, m) in enumerate(zip(base, moved)):
        # The CoM reference and the support triangle do not follow the robot.
        np.testing.assert_allclose(m.p_com_d, b.p_com_d, atol=1e-12)
        np.testing.assert_allclose(m.triangle, b.triangle, atol=1e-12)
        np.testing.assert_allclose(np.abs(m.triangle[:, 1]), HIPS_XY[0, 1], atol=1e-9)  # y = +-0.111: on the path
        for leg in lift_offs(m) if k > 0 else []:
            # Raibert: the foothold is under the measured hip (reference + offset); in the walk, less
            # the reference's planned departure from the commanded path (the sway; see
            # test_lift_offs_follow_walk_order_and_rebuild_swing_and_triangle) ...
            p_meas = moved[k - 1].p_com_d[:2] + offset
            if pattern.name == "walk":
                p_meas = v_cmd_xy * m.t + p_meas - moved[k - 1].com_target.p_xy
            np.testing.assert_allclose(m.footholds[leg][:2],
                                       raibert_xy(p_meas, leg, moved[k - 1].v_com_d[:2], v_cmd_xy, m.gait), atol=1e-9)
            np.testing.assert_allclose(m.footholds[leg][:2], b.footholds[leg][:2] + offset, atol=1e-9)
            # ... while its triangle vertex is the foothold of the commanded path.
            if leg in m.triangle_legs:
                vertex = m.triangle[m.triangle_legs.tolist().index(leg)]
                np.testing.assert_allclose(vertex, raibert_xy(v_cmd_xy * m.t, leg, v_cmd_xy, v_cmd_xy, m.gait),
                                           atol=1e-9)
                n_checked += 1
    assert n_checked >= 8
    # After a cycle every stance foot stands displaced with the robot.
    for b, m in zip(base[int(2.0 / DT):], moved[int(2.0 / DT):]):
        np.testing.assert_allclose(m.p_feet_d[m.contact, :2], b.p_feet_d[b.contact, :2] + offset, atol=1e-9)


def test_trot_at_rest_keeps_com_over_the_support_line():
    plans = simulate(LocomotionPlanner(GaitPattern.trot(), "synchronous"), (0.0, 0.0, 0.0), 2.0)
    planned = [p for p in plans if "CoM trajectory planned" in p.events]
    assert len(planned) == 9
    for plan in planned:
        assert not plan.com_target.pulled_in
        stance_vertices = plan.triangle[np.isin(plan.triangle_legs, np.flatnonzero(plan.contact))]
        np.testing.assert_allclose(plan.com_target.p_xy, stance_vertices.mean(axis=0), atol=1e-12)
    assert np.abs(com_xy(plans)).max() < 1e-9  # the stance diagonals cross under the body


def test_external_gait_state_drives_the_planner():
    walk = GaitPattern.walk()
    # The planner's own schedule passed in gives the same plans as gait=None.
    own = simulate(LocomotionPlanner(walk), (0.2, 0.0, 0.0), 2.0, gait_fn=GaitSchedule(walk).state)
    none = simulate(LocomotionPlanner(walk), (0.2, 0.0, 0.0), 2.0)
    for a, b in zip(own, none):
        np.testing.assert_allclose(a.p_com_d, b.p_com_d)
        np.testing.assert_allclose(a.p_feet_d, b.p_feet_d)
    # A trot schedule sent to a planner built for the walk: the plan follows the trot.
    trot = GaitSchedule(GaitPattern.trot())
    plans = simulate(LocomotionPlanner(walk), (0.2, 0.0, 0.0), 2.0, gait_fn=trot.state)
    for plan in plans:
        assert plan.contact.tolist() == trot.state(plan.t).contact.tolist()
    first = [lift_offs(p) for p in plans if lift_offs(p)][:2]
    assert first == [[0, 2], [1, 3]]  # LF + RH, then RF + LH
    v_mean = (at(plans, 2.0).p_com_d[0] - at(plans, 1.0).p_com_d[0]) / 1.0
    assert v_mean == pytest.approx(0.2, rel=0.05)


@pytest.mark.parametrize("update", ["every_tick", "lift_off"])
def test_footholds_follow_a_reversal_within_the_swing(update):
    """A command reversed while a foot is in the air: with 'every_tick' the foothold is Eq. 2
    of each tick's state and command (written out here), so the foot lands where the new
    command needs it; with 'lift_off' it keeps the lift-off's foothold, 0.1 m off."""
    planner = LocomotionPlanner(GaitPattern.walk(), "synchronous", margin_d=D, foothold_update=update)
    geometry = LegGeometry()
    feet = np.array([geometry.nominal_foot_in_base(i, 0.0) for i in range(4)])
    feet[:, 2] = FOOT_RADIUS
    p_com, v_com, yaw = np.array([0.0, 0.0, BODY_HEIGHT]), np.zeros(3), 0.0
    p_path = np.zeros(2)  # the commanded path, integrated here
    t_reverse, lf = 0.1, 0  # LF swings over [0, 0.25) s
    for k in range(int(round(0.25 / DT))):
        v_cmd = np.array([0.2, 0.0] if k * DT < t_reverse else [-0.2, 0.0])
        p_path = p_path + (v_cmd * DT if k else 0.0)
        plan = planner.update(k * DT, p_com, v_com, yaw, feet, (*v_cmd, 0.0))
        assert not plan.contact[lf]
        # Eq. 2 of this tick's state and command; in the walk under the commanded path's hip plus
        # the tracking error (here the reference's one-tick lag, < 0.5 mm).
        eq2 = raibert_xy(p_path, lf, v_com[:2], v_cmd, plan.gait)
        if update == "every_tick" or k == 0:
            np.testing.assert_allclose(plan.footholds[lf][:2], eq2, atol=1e-3)
        p_com, v_com, yaw, feet = plan.p_com_d, plan.v_com_d, plan.yaw_d, plan.p_feet_d
    miss = np.linalg.norm(plan.footholds[lf][:2] - eq2)  # the last tick before touch-down
    assert miss < 1e-3 if update == "every_tick" else miss > 0.1


@pytest.mark.parametrize("t_reverse", [2.0, 2.25, 2.35, 2.5])
def test_sideways_reversal_keeps_the_planned_com_slow(t_reverse):
    """Walking sideways at 0.12 m/s, the command reversed (ramped at 1 m/s^2, as the command
    filter does) at four phases of the cycle. With 'every_tick' the CoM quintic under way
    ends at the target of each tick's footholds and command, so the planned CoM turns within
    the swing: its lateral speed stays below 0.45 m/s (measured 0.35-0.37). With the target
    of the last support change kept (the old planner) it swung at 0.53-0.71 m/s, and the
    closed-loop walk fell."""
    from quad_stability.command import CommandFilter
    planner = LocomotionPlanner(GaitPattern.walk(), "synchronous", margin_d=0.01, raibert_k=0.18,
                                com_target_rule="nearest", com_boundary_velocity="command",
                                foothold_update="every_tick")
    command = CommandFilter(0.6, 0.4, 0.8, 1.0, 2.0, math.inf)
    geometry = LegGeometry()
    feet = np.array([geometry.nominal_foot_in_base(i, 0.0) for i in range(4)])
    feet[:, 2] = FOOT_RADIUS
    p_com, v_com, yaw = np.array([0.0, 0.0, BODY_HEIGHT]), np.zeros(3), 0.0
    speeds, refs = [], []
    for k in range(int(round((t_reverse + 2.0) / DT))):
        t = k * DT
        command.set(t, 0.0, 0.12 if t < t_reverse else -0.12, 0.0)
        plan = planner.update(t, p_com, v_com, yaw, feet, command.update(t))
        p_com, v_com, yaw, feet = plan.p_com_d, plan.v_com_d, plan.yaw_d, plan.p_feet_d
        refs.append(plan.p_com_d[:2])
        if t >= t_reverse:
            speeds.append(abs(plan.v_com_d[1]))
    assert max(speeds) < 0.45
    assert np.abs(np.diff(refs, axis=0)).max() < 0.002  # m per 2 ms tick: bent, not jumped


def test_a_stand_brings_the_com_to_rest_inside_the_walks_first_support():
    """In a stand the CoM reference comes to rest at the point margin_d inside the triangle
    RF-RH-LH (the walk lifts LF first) nearest to where it was: from the centre of the nominal
    stance, d along the normal of the RF-LH diagonal towards RH (hand-computed); at a peak speed
    of 0.15 m/s, so the 5 cm take 1.875 * 0.05 / 0.15 = 0.625 s (a 0.25 s shift, 0.375 m/s)."""
    planner = LocomotionPlanner(GaitPattern.walk(), "synchronous", margin_d=D)
    stand = GaitSchedule(GaitPattern.stand())
    plans = simulate(planner, (0.0, 0.0, 0.0), 0.8, gait_fn=stand.state)
    assert max(np.linalg.norm(p.v_com_d) for p in plans) == pytest.approx(0.15, abs=1e-3)
    assert np.linalg.norm(at(plans, 0.6).v_com_d) > 1e-4  # still moving
    rf, lh = HIPS_XY[1], HIPS_XY[3]
    normal = np.array([rf[1] - lh[1], lh[0] - rf[0]])  # the diagonal's direction turned by -90 deg
    normal /= np.linalg.norm(normal)
    assert np.dot(normal, HIPS_XY[2]) > 0  # towards RH
    np.testing.assert_allclose(at(plans, 0.63).p_com_d[:2], D * normal, atol=1e-9)
    np.testing.assert_allclose(at(plans, 0.8).p_com_d[:2], D * normal, atol=1e-9)
    assert np.abs(at(plans, 0.63).v_com_d).max() < 1e-9
    triangle = HIPS_XY[[1, 2, 3]]
    assert signed_distance_to_polygon(D * normal, triangle) == pytest.approx(D)


def test_a_stand_after_a_lagging_trot_plans_over_the_real_feet():
    """A trot whose body lags its reference by 4 cm (towards RH's side of the RF-LH
    diagonal) places its feet under the measured hips, 4 cm from the commanded-path twin
    the triangles live on. In the stand that follows, the CoM must come to rest d inside
    the walk's first triangle of the feet where they stand (RF-RH-LH): planned over the
    twin's feet it rests only d - 4 cm inside them (the trot -> walk switch that fell)."""
    from quad_stability.gait_scheduler import GaitScheduler, patterns_from_params
    rf, lh = HIPS_XY[1], HIPS_XY[3]
    normal = np.array([rf[1] - lh[1], lh[0] - rf[0]])
    normal /= np.linalg.norm(normal)
    scheduler = GaitScheduler(patterns_from_params({"walk_period_s": 1.0, "walk_duty": 0.75,
                                                    "trot_period_s": 0.25, "trot_duty": 0.5}), "trot")

    def gait_at(t):
        if t >= 1.0:
            scheduler.request("stand")
        return scheduler.update(t)

    planner = LocomotionPlanner(GaitPattern.walk(), "synchronous", margin_d=D, raibert_k=K_RAIBERT)
    plans = simulate(planner, (0.0, 0.0, 0.0), 3.0, offset_xy=0.04 * normal, gait_fn=gait_at)
    rest = plans[-1]
    assert rest.gait.next_swing_leg < 0 and np.abs(rest.v_com_d).max() < 1e-9
    feet_triangle = rest.p_feet_d[[1, 2, 3], :2]
    assert signed_distance_to_polygon(rest.p_com_d[:2], feet_triangle) >= D - 1e-6
