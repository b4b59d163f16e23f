"""Gait patterns and schedule (paper Sec. 3.1)."""
import math

import numpy as np
import pytest

from quad_stability.gait import GaitPattern, GaitSchedule, has_four_leg_support
from quad_stability.legs import LEG_NAMES

LF, RF, RH, LH = range(4)
DT = 0.002  # a 500 Hz control tick


def lift_off_order(schedule, t_end, dt=DT):
    """Leg names in the order the schedule lifts them off, ticking at dt."""
    order = []
    t_prev = -dt
    for k in range(int(round(t_end / dt)) + 1):
        t = k * dt
        order += [LEG_NAMES[i] for i in schedule.legs_lifting_off(t_prev, t)]
        t_prev = t
    return order


def test_walk_swing_order_from_schedule():
    order = lift_off_order(GaitSchedule(GaitPattern.walk()), 2.9)
    assert order[:8] == ["LF", "RH", "RF", "LH"] * 2
    assert len(order) == 12


def test_walk_swing_order_from_contact_states():
    schedule = GaitSchedule(GaitPattern.walk())
    order = []
    for k in range(500):
        swinging = np.flatnonzero(~schedule.state(k * DT).contact)
        name = LEG_NAMES[swinging[0]]
        if not order or order[-1] != name:
            order.append(name)
    assert order == ["LF", "RH", "RF", "LH"]


def test_walk_exactly_one_leg_swinging_with_duty_075():
    schedule = GaitSchedule(GaitPattern.walk(duty=0.75))
    for t in np.arange(0.0, 3.0, 0.001):
        assert (~schedule.state(t).contact).sum() == 1, t


def test_walk_durations():
    state = GaitSchedule(GaitPattern.walk(period_s=1.0, duty=0.75)).state(0.1)
    assert state.stance_duration_s == pytest.approx(0.75)
    assert state.swing_duration_s == pytest.approx(0.25)


def test_walk_state_at_known_time():
    state = GaitSchedule(GaitPattern.walk()).state(0.1)
    assert state.contact.tolist() == [False, True, True, True]
    np.testing.assert_allclose(state.phase, [0.1, 0.6, 0.85, 0.35])
    np.testing.assert_allclose(state.swing_progress, [0.4, 0, 0, 0])
    # LF swings until 0.25; RF lifts at 0.5, RH at 0.25, LH at 0.75 (+1 s cycle).
    np.testing.assert_allclose(state.time_left_s, [0.15, 0.4, 0.15, 0.65])
    assert state.next_swing_leg == RH


def test_walk_next_swing_leg_follows_sequence():
    schedule = GaitSchedule(GaitPattern.walk())
    expected = {0.1: RH, 0.3: RF, 0.6: LH, 0.8: LF}
    for t, leg in expected.items():
        assert schedule.state(t).next_swing_leg == leg, t


def test_trot_diagonal_pairs_alternate():
    schedule = GaitSchedule(GaitPattern.trot(period_s=1.0))
    for t in np.arange(0.0, 2.0, 0.01):
        state = schedule.state(t)
        swinging = set(np.flatnonzero(~state.contact).tolist())
        first_half = (t % 1.0) < 0.5 - 1e-9
        assert swinging == ({LF, RH} if first_half else {RF, LH}), t
    assert state.stance_duration_s == pytest.approx(0.5)


def test_trot_default_period_and_duty():
    pattern = GaitPattern.trot()
    assert pattern.duty == 0.5
    assert pattern.period_s == 0.5


def test_trot_lift_off_events_in_pairs():
    order = []
    schedule = GaitSchedule(GaitPattern.trot(period_s=1.0))
    t_prev = -DT
    for k in range(int(round(1.9 / DT)) + 1):
        t = k * DT
        legs = schedule.legs_lifting_off(t_prev, t)
        if legs:
            order.append(legs)
        t_prev = t
    assert order == [[LF, RH], [RF, LH], [LF, RH], [RF, LH]]


def test_trot_next_swing_leg_is_lowest_index_of_next_pair():
    schedule = GaitSchedule(GaitPattern.trot(period_s=1.0))
    assert schedule.state(0.1).next_swing_leg == RF
    assert schedule.state(0.6).next_swing_leg == LF
    np.testing.assert_allclose(schedule.state(0.1).time_left_s, [0.4, 0.4, 0.4, 0.4])


def test_stand_always_in_contact():
    schedule = GaitSchedule(GaitPattern.stand())
    for t in [0.0, 0.3, 1.7]:
        state = schedule.state(t)
        assert state.contact.all()
        assert state.next_swing_leg == -1
        assert np.all(np.isinf(state.time_left_s))
    assert schedule.legs_lifting_off(0.0, 5.0) == []
    assert schedule.legs_touching_down(0.0, 5.0) == []


def test_events_at_period_boundaries():
    schedule = GaitSchedule(GaitPattern.walk())
    # LF lifts off at exactly t = 1.0 and touches down at 1.25 (half-open (t_prev, t]).
    assert schedule.legs_lifting_off(0.99, 1.0) == [LF]
    assert schedule.legs_lifting_off(1.0, 1.01) == []
    assert schedule.legs_lifting_off(0.999, 1.001) == [LF]
    assert schedule.legs_touching_down(1.24, 1.25) == [LF]
    assert schedule.legs_touching_down(1.25, 1.26) == []
    # At 0.25 LF touches down and RH lifts off at the same instant.
    assert schedule.legs_touching_down(0.248, 0.25) == [LF]
    assert schedule.legs_lifting_off(0.248, 0.25) == [RH]
    # Rounding error on the boundary counts as on it: 0.1 + 0.15 = 0.25000000000000006.
    assert schedule.legs_lifting_off(0.24, 0.1 + 0.15) == [RH]
    assert schedule.legs_lifting_off(0.1 + 0.15, 0.26) == []
    state = schedule.state(1.0)
    assert not state.contact[LF] and state.phase[LF] == 0.0
    assert schedule.state(1.25).contact[LF]


def test_events_consistent_with_contact_states():
    """Every tick's events are exactly the contact transitions, over many periods."""
    schedule = GaitSchedule(GaitPattern.walk(period_s=0.8, duty=0.8), t0=0.123)
    t_prev = 0.0
    contact_prev = schedule.state(t_prev).contact
    for k in range(1, 5000):
        t = k * DT
        contact = schedule.state(t).contact
        lifted = sorted(np.flatnonzero(contact_prev & ~contact).tolist())
        landed = sorted(np.flatnonzero(~contact_prev & contact).tolist())
        assert sorted(schedule.legs_lifting_off(t_prev, t)) == lifted, t
        assert sorted(schedule.legs_touching_down(t_prev, t)) == landed, t
        t_prev, contact_prev = t, contact


def test_events_over_long_interval_are_ordered_by_time():
    schedule = GaitSchedule(GaitPattern.walk())
    assert schedule.legs_lifting_off(0.1, 0.8) == [RH, RF, LH]
    assert schedule.legs_lifting_off(0.8, 0.1) == []


def test_t0_shifts_the_schedule():
    schedule = GaitSchedule(GaitPattern.walk(), t0=10.0)
    assert schedule.legs_lifting_off(9.99, 10.0) == [LF]
    assert schedule.state(10.1).contact.tolist() == [False, True, True, True]


def test_four_leg_support_windows():
    assert not has_four_leg_support(GaitPattern.walk(duty=0.75))
    assert has_four_leg_support(GaitPattern.walk(duty=0.8))
    assert not has_four_leg_support(GaitPattern.trot(duty=0.5))
    assert has_four_leg_support(GaitPattern.trot(duty=0.6))
    assert has_four_leg_support(GaitPattern.stand())


@pytest.mark.parametrize("kwargs, field", [
    (dict(duty=0.0), "duty"),
    (dict(duty=1.2), "duty"),
    (dict(duty=-0.1), "duty"),
    (dict(duty=math.nan), "duty"),
    (dict(period_s=0.0), "period_s"),
    (dict(period_s=-1.0), "period_s"),
    (dict(period_s=math.inf), "period_s"),
])
def test_invalid_parameters_rejected(kwargs, field):
    with pytest.raises(ValueError, match=field):
        GaitPattern.walk(**kwargs)


def test_invalid_swing_start_rejected():
    with pytest.raises(ValueError, match="swing_start"):
        GaitPattern("x", 1.0, 0.75, (0.0, 0.5, 0.25))
    with pytest.raises(ValueError, match="swing_start"):
        GaitPattern("x", 1.0, 0.75, (0.0, 0.5, 1.0, 0.75))
    with pytest.raises(ValueError, match="swing_start"):
        GaitPattern("x", 1.0, 0.75, (0.0, -0.1, 0.25, 0.75))
