"""The gait scheduler: which pattern runs now, and safe switches between patterns.

A switch (walk <-> trot, or to a stand when commands stop) never cuts a swing
short: a stepping gait is left at the first tick with a touch-down, when every
foot is down, and the new gait starts after `switch_stand_s` of four-leg stand
(`settle_s` for the stand the robot starts in).
New timing at run time (`set_patterns`): a new period of the running gait
starts at its next cycle boundary, where every leg's phase is the same in the
old and the new schedule (so no contact changes and no phase jumps); a new duty
of the running gait would move its touch-downs, so it takes the way of a switch:
a stand, then the gait again with the new duty.

The schedule travels between nodes as three numbers per leg (phase, period,
duty; see conversions.gait_msg); `gait_state_from_phases` rebuilds the full
GaitState from them, so every node derives contacts the same way, and `gait_name`
the running gait's name (which per-gait parameter values apply: params.for_gait).
"""
import math

import numpy as np

from quad_stability.gait import GaitPattern, GaitSchedule, GaitState
from quad_stability.legs import N_LEGS


def patterns_from_params(p: dict) -> dict:
    return {
        "walk": GaitPattern.walk(p["walk_period_s"], p["walk_duty"]),
        "trot": GaitPattern.trot(p["trot_period_s"], p["trot_duty"]),
        "stand": GaitPattern.stand(),
    }


class GaitScheduler:
    def __init__(self, patterns: dict, gait: str, t0: float = 0.0, settle_s: float = 0.3,
                 switch_stand_s: float = 0.6):
        self.patterns = patterns
        self.settle_s = settle_s
        self.switch_stand_s = switch_stand_s
        self.stand_s = settle_s  # how long the stand under way lasts at least
        self.requested = gait
        self.schedule = GaitSchedule(patterns["stand"], t0)  # start from the initial stand
        self.t_prev = None
        self.restart = False  # the running gait's duty changed: through a stand to the new pattern

    def set_patterns(self, patterns: dict) -> None:
        """New timing of the gaits, taken at the next update(): see the module docstring."""
        running = self.schedule.pattern
        self.patterns = patterns
        if not running.is_stand and patterns[running.name].duty != running.duty:
            self.restart = True

    @property
    def current(self) -> str:
        return self.schedule.pattern.name

    def request(self, gait: str) -> None:
        if gait not in self.patterns:
            raise ValueError(f"unknown gait {gait!r}: expected one of {sorted(self.patterns)}")
        self.requested = gait

    def update(self, t: float) -> GaitState:
        """The schedule at t, after any switch or new timing that is due."""
        running = self.schedule.pattern
        self.restart = self.restart and self.patterns[running.name].duty != running.duty  # (changed back)
        if self.requested != self.current or self.restart:
            if self.current == "stand":
                if t - self.schedule.t0 >= self.stand_s - 1e-9:
                    self.schedule = GaitSchedule(self.patterns[self.requested], t)
                    self.restart = False
            elif self.t_prev is not None and self.schedule.legs_touching_down(self.t_prev, t):
                self.schedule = GaitSchedule(self.patterns["stand"], t)
                self.stand_s = self.switch_stand_s
        elif self.patterns[running.name] != running and self.t_prev is not None:  # a new period
            boundary = self.schedule.cycle_start(t)
            if boundary > self.t_prev:  # a cycle began in (t_prev, t]: the new schedule starts there
                self.schedule = GaitSchedule(self.patterns[running.name], boundary)
        self.t_prev = t
        return self.schedule.state(t)

    def wire(self, state: GaitState):
        """(phase, period_s, duty) per leg as sent on /gait/state."""
        p = self.schedule.pattern
        if p.is_stand:
            return np.zeros(N_LEGS), np.zeros(N_LEGS), np.ones(N_LEGS)
        return state.phase.copy(), np.full(N_LEGS, p.period_s), np.full(N_LEGS, p.duty)


def gait_state_from_phases(t: float, phase, period_s, duty) -> GaitState:
    """The GaitState that (phase, period, duty) per leg describe (period 0 or duty 1: stand)."""
    phase = np.asarray(phase, float)
    period = float(np.max(period_s))
    d = float(np.min(duty))
    if period <= 0.0 or d >= 1.0:
        return GaitState(t=t, phase=np.zeros(N_LEGS), contact=np.ones(N_LEGS, bool),
                         swing_progress=np.zeros(N_LEGS), time_left_s=np.full(N_LEGS, math.inf),
                         next_swing_leg=-1, swing_duration_s=0.0, stance_duration_s=math.inf)
    sw = 1.0 - d
    contact = phase >= sw
    progress = np.where(contact, 0.0, np.minimum(phase / sw, 1.0))
    time_left = np.where(contact, 1.0 - phase, sw - phase) * period
    to_lift_off = np.where(contact, time_left, time_left + d * period)
    candidates = np.flatnonzero(contact) if contact.any() else np.arange(N_LEGS)
    best = to_lift_off[candidates].min()
    next_leg = int(min(i for i in candidates if to_lift_off[i] <= best + 1e-9 * period))
    return GaitState(t=t, phase=phase, contact=contact, swing_progress=progress, time_left_s=time_left,
                     next_swing_leg=next_leg, swing_duration_s=sw * period, stance_duration_s=d * period)


# Each stepping gait's lift-off offsets: leg i's phase plus swing_start[i] is the same for every leg
_SWING_STARTS = {p.name: p.swing_start for p in (GaitPattern.walk(), GaitPattern.trot())}


def gait_name(phase, period_s, duty) -> str:
    """The gait that (phase, period, duty) per leg describe, from the phases alone: 'stand' (period 0
    or duty 1, as gait_state_from_phases), 'walk' or 'trot' when the legs are that pattern's
    lift-off offsets apart (the walk's legs a quarter cycle apart, the trot's diagonal pairs in
    phase), else '' (a pattern neither: the plain parameter values). Independent of the period,
    the duty and the time since the gait started, so every node names it the same. (Plain floats:
    numpy's per-call overhead on four numbers is ten times the work, twice a tick.)"""
    if max(np.asarray(period_s, float).tolist()) <= 0.0 or min(np.asarray(duty, float).tolist()) >= 1.0:
        return "stand"
    phase = np.asarray(phase, float).tolist()
    for name, starts in _SWING_STARTS.items():
        c0 = phase[0] + starts[0]
        # each leg's offset from LF's, in [-0.5, 0.5)
        if all(abs((p + s - c0 + 0.5) % 1.0 - 0.5) < 1e-6 for p, s in zip(phase, starts)):
            return name
    return ""
