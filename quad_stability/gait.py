"""Gait patterns and the periodic gait schedule (paper Sec. 3.1, Fig. 3).

Leg order is LF, RF, RH, LH (indices 0..3, see legs.py). A pattern gives each
leg the fraction of the cycle at which it lifts off (`swing_start`); the leg then
swings for (1 - duty) * period and stands for duty * period. A leg's phase runs
over [0, 1) with 0 at lift-off, so the leg swings while phase < 1 - duty.
S_i of the paper is `contact[i]`: True (S_i = 1) in stance, False (S_i = 0) in
swing.

Time is always passed in explicitly (seconds); nothing here reads a clock.
Event times are computed with a small tolerance (_EPS cycles) so that a tick
that lands on a period boundary up to rounding error counts as on it: a leg
lifts off exactly at its lift-off time, and `state(t)` and the event queries
agree on that.
"""
from dataclasses import dataclass
import math

import numpy as np

from quad_stability.legs import N_LEGS

_EPS = 1e-9  # cycles; snaps t / period values that are a rounding error off an integer


@dataclass(frozen=True)
class GaitPattern:
    """A periodic gait: `swing_start[i]` in [0, 1) is where leg i lifts off.

    duty == 1 is allowed and means the legs never swing (the stand pattern).
    """

    name: str
    period_s: float
    duty: float
    swing_start: tuple

    def __post_init__(self):
        if not (self.period_s > 0.0 and math.isfinite(self.period_s)):
            raise ValueError(f"period_s must be a finite number > 0 s, got {self.period_s}")
        if not (0.0 < self.duty <= 1.0):
            raise ValueError(
                f"duty must be in (0, 1) for a stepping gait (or exactly 1 for stand), got {self.duty}")
        starts = tuple(float(s) for s in self.swing_start)
        if len(starts) != N_LEGS:
            raise ValueError(f"swing_start must have {N_LEGS} entries (LF, RF, RH, LH), got {len(starts)}")
        for leg, s in enumerate(starts):
            if not (0.0 <= s < 1.0):
                raise ValueError(f"swing_start[{leg}] must be in [0, 1), got {s}")
        object.__setattr__(self, "swing_start", starts)

    @property
    def swing_fraction(self) -> float:
        """Fraction of the cycle each leg spends in swing, 1 - duty."""
        return 1.0 - self.duty

    @property
    def is_stand(self) -> bool:
        return self.duty >= 1.0

    @classmethod
    def walk(cls, period_s: float = 1.0, duty: float = 0.75) -> "GaitPattern":
        """Static walk, swing order LF-RH-RF-LH, 0.25 of a cycle apart (Sec. 3.1, T = 1 s)."""
        # index:          LF    RF    RH    LH
        return cls("walk", period_s, duty, (0.0, 0.5, 0.25, 0.75))

    @classmethod
    def trot(cls, period_s: float = 0.5, duty: float = 0.5) -> "GaitPattern":
        """Trot: LF+RH lift off at 0, RF+LH at 0.5.

        The paper gives T = 1 s for the walk only; the trot default here is
        0.5 s (0.25 s swings), a usual trot rate. Pass period_s=1.0 for T = 1 s.
        """
        return cls("trot", period_s, duty, (0.0, 0.5, 0.0, 0.5))

    @classmethod
    def stand(cls, period_s: float = 1.0) -> "GaitPattern":
        """All four legs in contact at all times."""
        return cls("stand", period_s, 1.0, (0.0, 0.0, 0.0, 0.0))


@dataclass
class GaitState:
    """The schedule at time t. Arrays are per leg, in leg order LF, RF, RH, LH."""

    t: float
    phase: np.ndarray           # (4,) in [0, 1), 0 = lift-off
    contact: np.ndarray         # (4,) bool, S_i: True stance, False swing
    swing_progress: np.ndarray  # (4,) 0..1 during swing, 0 in stance
    time_left_s: np.ndarray     # (4,) time left in the current swing or stance (inf for stand)
    next_swing_leg: int         # stance leg lifting off soonest (lowest index on ties); -1 for stand
    swing_duration_s: float     # (1 - duty) * period (0 for stand)
    stance_duration_s: float    # duty * period (inf for stand)


def _floor_snap(x: float) -> int:
    """floor(x), except that x within _EPS of an integer counts as that integer."""
    r = round(x)
    if abs(x - r) < _EPS:
        return int(r)
    return math.floor(x)


class GaitSchedule:
    """The pattern started at time t0: leg i lifts off at t0 + (k + swing_start[i]) * period."""

    def __init__(self, pattern: GaitPattern, t0: float = 0.0):
        self.pattern = pattern
        self.t0 = float(t0)

    def _cycles(self, t: float, leg: int) -> float:
        """Cycles elapsed since leg's first lift-off at or after t0 (may be negative)."""
        return (t - self.t0) / self.pattern.period_s - self.pattern.swing_start[leg]

    def cycle_start(self, t: float) -> float:
        """Start time of the cycle running at t (t0 + n period, n whole; a rounding error before a
        boundary counts as on it)."""
        return self.t0 + _floor_snap((t - self.t0) / self.pattern.period_s) * self.pattern.period_s

    def _event_count(self, t: float, leg: int, offset: float) -> int:
        """Number of events of `leg` at times <= t (up to a constant), for events at
        t0 + (k + swing_start + offset) * period: offset 0 = lift-off, 1 - duty = touch-down."""
        return _floor_snap(self._cycles(t, leg) - offset)

    def state(self, t: float) -> GaitState:
        p = self.pattern
        T = p.period_s
        sw = p.swing_fraction
        phase = np.zeros(N_LEGS)
        contact = np.ones(N_LEGS, dtype=bool)
        progress = np.zeros(N_LEGS)
        time_left = np.full(N_LEGS, math.inf)
        for leg in range(N_LEGS):
            u = self._cycles(t, leg)
            n_lift = self._event_count(t, leg, 0.0)
            phase[leg] = min(max(u - n_lift, 0.0), math.nextafter(1.0, 0.0))
            if p.is_stand:
                continue
            # In swing between a lift-off and the following touch-down.
            swinging = n_lift > self._event_count(t, leg, sw)
            contact[leg] = not swinging
            if swinging:
                progress[leg] = min(phase[leg] / sw, 1.0)
                time_left[leg] = max(sw - phase[leg], 0.0) * T
            else:
                time_left[leg] = max(1.0 - phase[leg], 0.0) * T
        return GaitState(
            t=float(t),
            phase=phase,
            contact=contact,
            swing_progress=progress,
            time_left_s=time_left,
            next_swing_leg=self._next_swing_leg(contact, time_left),
            swing_duration_s=0.0 if p.is_stand else sw * T,
            stance_duration_s=math.inf if p.is_stand else p.duty * T,
        )

    def _next_swing_leg(self, contact: np.ndarray, time_left: np.ndarray) -> int:
        """The stance leg that lifts off soonest, lowest index on ties; -1 for stand.

        If no leg is in stance (a flight phase), the leg whose next lift-off is soonest.
        """
        if self.pattern.is_stand:
            return -1
        stance_s = self.pattern.duty * self.pattern.period_s
        to_lift_off = np.where(contact, time_left, time_left + stance_s)
        candidates = [i for i in range(N_LEGS) if contact[i]] or list(range(N_LEGS))
        best = min(to_lift_off[i] for i in candidates)
        tol = _EPS * self.pattern.period_s
        return min(i for i in candidates if to_lift_off[i] <= best + tol)

    def _events(self, t_prev: float, t: float, offset: float) -> list:
        """Legs with an event (see _event_count) in (t_prev, t], ordered by first event time."""
        if self.pattern.is_stand or t <= t_prev:
            return []
        p = self.pattern
        first_time = {}
        for leg in range(N_LEGS):
            n_prev = self._event_count(t_prev, leg, offset)
            if self._event_count(t, leg, offset) > n_prev:
                first_time[leg] = self.t0 + (n_prev + 1 + p.swing_start[leg] + offset) * p.period_s
        return sorted(first_time, key=lambda leg: (first_time[leg], leg))

    def legs_lifting_off(self, t_prev: float, t: float) -> list:
        """Legs that lift off at some time in (t_prev, t], earliest first."""
        return self._events(t_prev, t, 0.0)

    def legs_touching_down(self, t_prev: float, t: float) -> list:
        """Legs that touch down at some time in (t_prev, t], earliest first."""
        return self._events(t_prev, t, self.pattern.swing_fraction)


def has_four_leg_support(pattern: GaitPattern) -> bool:
    """True if there is a time window in each cycle with all four legs in stance."""
    if pattern.is_stand:
        return True
    schedule = GaitSchedule(pattern)
    # A four-support window, if any, opens at some leg's touch-down.
    for leg in range(N_LEGS):
        t_touch_down = (pattern.swing_start[leg] + pattern.swing_fraction) * pattern.period_s
        if schedule.state(t_touch_down + 1e-6 * pattern.period_s).contact.all():
            return True
    return False
