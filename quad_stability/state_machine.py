"""The motion state machine of Sec. 3.3.3 (Fig. 6): gait schedule, footholds,
swing trajectories, support triangle and CoM trajectory, in one planner.

Each control tick, `LocomotionPlanner.update(t, ...)` returns a `Plan`:

- Per leg it keeps the stance/swing state S_i. On lift-off (stance -> swing)
  it computes the foothold (Eq. 2, `raibert_foothold`) and a `CubicSwing`
  from the current foot position; on touch-down the foot's reference stays
  at the foothold. With foothold_update 'every_tick' Eq. 2 is evaluated again
  at every tick of the swing (newest measured body, velocity, command and time
  left) and the spline's end moves with it, so a foot that is in the air when
  the command changes lands where the new command needs it; the CoM quintic
  under way likewise ends at the target of each tick's triangle and command.
- When the support set changes (any lift-off or touch-down, and on the first
  call) it recomputes the support triangle and the CoM target (Eq. 3-7) and
  plans a `QuinticTrajectory` from the current CoM reference to the target:
  * 'synchronous' (Fig. 4b, 5): over the time until the next support change
    (the swing duration in a walk with duty 0.75), so the CoM moves while
    the leg swings;
  * 'asynchronous' (Fig. 4a): only over the four-support windows, towards the
    triangle of the next three stance legs; the CoM stands still while a leg
    swings (its triangle is then the three stance feet);
  * 'none' (the baseline without CoM planning): the CoM reference integrates
    the commanded velocity; the triangle and target are still computed for
    the metrics.
  In a stand (no stepping gait) the CoM comes to rest margin_d inside the
  walk's first support triangle, so that the next gait starts over its support.
- The desired yaw integrates the commanded yaw rate; commanded velocities are
  rotated into the world with the desired yaw.

Two sets of footholds. The feet go under the *measured* hips (Eq. 2 with the
measured CoM and yaw): placing the foot relative to the body is what keeps a
trot upright (with the commanded-path hips the trot fell within 3 s, measured).
The support triangle and the CoM targets use a twin set on the *commanded
path* (a nominal body integrating the command, Eq. 2 without the tracking-error
term): the CoM target is placed relative to the feet, so if those feet followed
the measured body the target's offset d would be added again every step and the
robot would run ahead of the command (measured: 0.67 m/s in a trot commanded at
0.4 m/s). On the commanded path the targets advance with the command, and the
CoM reference's mean velocity is the commanded one; when the robot tracks the
command, the two sets coincide. p_com_in_world and yaw are read every tick for
the footholds; v_com_in_world feeds Eq. 2's tracking-error term;
p_feet_in_world gives the swing start points. Each quintic starts at the
previous reference, so the reference is continuous. With a zero command the
robot steps in place.

Foot positions are foot-sphere centres (legs.FOOT_RADIUS). A foothold's height
is read off the plane (swing.ground_plane_through_feet) through the measured
points where the four feet last stood, so that on a slope a foot lands on the
ground ahead instead of aiming at a level floor (on flat ground the plane is
ground_z + FOOT_RADIUS). A foot's point is refreshed while it stands; one that
touches down this tick counts from the next, once it has stood (the schedule,
not a sensor, says it is down). Frames: world x-y-z (z up), base frame for the
command. Units m, s, rad.
"""
from dataclasses import dataclass, field
import math

import numpy as np

from quad_stability.com_plan import (ComTarget, QuinticTrajectory, com_target, nearest_target, support_edge,
                                     support_triangle)
from quad_stability.gait import GaitPattern, GaitSchedule, GaitState, has_four_leg_support
from quad_stability.legs import FOOT_RADIUS, LEG_NAMES, N_LEGS, LegGeometry
from quad_stability.swing import CubicSwing, ground_plane_through_feet, height_on_plane, raibert_foothold

SCHEMES = ("synchronous", "asynchronous", "none")
FOOTHOLD_UPDATES = ("lift_off", "every_tick")
_MIN_DURATION_S = 1e-6  # shorter CoM segments are not planned (the reference holds)
_MIN_SWING_S = 1e-3     # a swing detected this close to its touch-down still gets a spline
# A stand's CoM shift peaks at about this speed (a minimum-jerk shift over a distance L peaks
# at 1.875 L / T): after turning in place at 0.6 rad/s the walk's feet stood twisted and the shift
# into its first triangle was 8.5 cm, which in one swing time (0.25 s) peaked at 0.64 m/s,
# overshot the four feet, and the robot fell standing (measured).
_STAND_SHIFT_SPEED_M_S = 0.15


@dataclass
class Plan:
    """References for one control tick, in the world frame."""

    t: float
    contact: np.ndarray      # (4,) bool, True = stance (S_i = 1)
    p_com_d: np.ndarray      # (3,) z = ground_z + body_height
    v_com_d: np.ndarray      # (3,) z velocity 0
    a_com_d: np.ndarray      # (3,)
    yaw_d: float             # rad
    yaw_rate_d: float        # rad/s
    p_feet_d: np.ndarray     # (4, 3) swing legs from the spline; stance legs at touch-down
    v_feet_d: np.ndarray     # (4, 3)
    a_feet_d: np.ndarray     # (4, 3)
    triangle: np.ndarray     # (3, 2) support triangle vertices (x, y)
    triangle_legs: np.ndarray  # (3,) leg index of each vertex
    com_target: ComTarget
    footholds: np.ndarray    # (4, 3) last planned foothold of each leg
    gait: GaitState
    events: list = field(default_factory=list)


def _check_scheme_fits(scheme, pattern):
    if scheme == "asynchronous" and not has_four_leg_support(pattern):
        raise ValueError(
            f"the asynchronous scheme needs a four-leg support window, but the {pattern.name} pattern "
            f"with duty {pattern.duty} has none (walk needs duty > 0.75, trot duty > 0.5)")


def _rot2(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


class LocomotionPlanner:
    """Motion state machine (Sec. 3.3.3); see the module docstring.

    hip_offsets_in_base: (4, 2) or (4, 3), the x-y position of each leg's
    hip/shoulder in the base frame, the p_i,r of Eq. 2 (default: the feet of
    legs.LegGeometry's nominal stance, under the HFE axes).
    """

    def __init__(self, pattern: GaitPattern, scheme: str = "synchronous", margin_d: float = 0.05,
                 raibert_k: float = 0.1, step_height: float = 0.06, body_height: float = 0.315,
                 hip_offsets_in_base=None, ground_z: float = 0.0, t0: float = 0.0,
                 com_boundary_velocity: str = "zero", com_target_rule: str = "paper",
                 foothold_update: str = "lift_off"):
        if scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
        _check_scheme_fits(scheme, pattern)
        if hip_offsets_in_base is None:
            geometry = LegGeometry()
            hip_offsets_in_base = [geometry.nominal_foot_in_base(i, 0.0) for i in range(N_LEGS)]
        hips = np.asarray(hip_offsets_in_base, dtype=float)
        if hips.shape not in ((N_LEGS, 2), (N_LEGS, 3)):
            raise ValueError(f"hip_offsets_in_base must be (4, 2) or (4, 3), got {hips.shape}")
        if com_boundary_velocity not in ("zero", "command"):
            raise ValueError(f"com_boundary_velocity must be 'zero' or 'command', got {com_boundary_velocity!r}")
        self.pattern = pattern
        self.scheme = scheme
        # 'zero': each CoM quintic starts and ends at rest (Sec. 3.3.2); 'command': it
        # starts at the reference's velocity and ends at the commanded one.
        self.com_boundary_velocity = com_boundary_velocity
        if com_target_rule not in ("paper", "nearest"):
            raise ValueError(f"com_target_rule must be 'paper' or 'nearest', got {com_target_rule!r}")
        # 'paper': Eq. 3-7 (P0 + d along the travel direction); 'nearest': the point d
        # inside the triangle nearest to the commanded path (com_plan.nearest_target).
        self.com_target_rule = com_target_rule
        if foothold_update not in FOOTHOLD_UPDATES:
            raise ValueError(f"foothold_update must be one of {FOOTHOLD_UPDATES}, got {foothold_update!r}")
        # 'lift_off': Eq. 2 once, at lift-off (Sec. 3.3.3); 'every_tick': Eq. 2 again at every
        # tick of the swing (module docstring).
        self.foothold_update = foothold_update
        self.margin_d = float(margin_d)
        self.raibert_k = float(raibert_k)
        self.step_height = float(step_height)
        self.body_height = float(body_height)
        self.ground_z = float(ground_z)
        self.hip_xy_in_base = hips[:, :2].copy()
        self.schedule = GaitSchedule(pattern, t0)
        self.reset()

    @classmethod
    def from_params(cls, p: dict) -> "LocomotionPlanner":
        """The planner of com_planner's parameters (params.COM_PLANNER). The pattern is the
        walk's: the asynchronous scheme's four-leg windows are checked on it."""
        walk = GaitPattern.walk(p["walk_period_s"], p["walk_duty"])
        return cls(walk, scheme=p["scheme"], margin_d=p["stability_margin_m"], raibert_k=p["raibert_k"],
                   step_height=p["step_height_m"], body_height=p["body_height_m"],
                   com_boundary_velocity=p["com_boundary_velocity"], com_target_rule=p["com_target_rule"],
                   foothold_update=p["foothold_update"])

    def configure(self, p: dict) -> None:
        """New values of com_planner's live parameters (params.COM_PLANNER; the scheme is read-only),
        used from the next update() on: d and the target rule at the next support change, k and the
        step height at the next lift-off, the body height and the foothold update at once. The state (the CoM quintic under
        way, the swings) is kept, so the reference does not jump."""
        walk = GaitPattern.walk(p["walk_period_s"], p["walk_duty"])
        _check_scheme_fits(self.scheme, walk)
        self.pattern, self.schedule = walk, GaitSchedule(walk, self.schedule.t0)
        self.margin_d = float(p["stability_margin_m"])
        self.raibert_k = float(p["raibert_k"])
        self.step_height = float(p["step_height_m"])
        self.body_height = float(p["body_height_m"])
        self.com_boundary_velocity = p["com_boundary_velocity"]
        self.com_target_rule = p["com_target_rule"]
        self.foothold_update = p["foothold_update"]  # from the next tick of a swing

    def reset(self):
        """Forget the state: the next update() starts again from the measured state."""
        self._t_prev = None

    def _start(self, t, p_com_in_world, yaw, p_feet_in_world):
        p_com = np.asarray(p_com_in_world, dtype=float)
        self._t_prev = float(t)
        self._yaw_d = float(yaw)
        self._p_nominal_xy = p_com[:2].copy()  # the commanded path (integrated command)
        self._com_traj = QuinticTrajectory(p_com[:2], p_com[:2], t, 1.0)  # hold
        self._contact = np.ones(N_LEGS, dtype=bool)  # legs swinging at start lift off now
        self._p_stance = np.array(p_feet_in_world, dtype=float)  # stance foot references
        self._footholds = self._p_stance.copy()
        # The same on the commanded path: where the feet would be if the robot tracked
        # the command exactly. The support triangle and the CoM targets live here.
        self._p_stance_nominal = self._p_stance.copy()
        self._footholds_nominal = self._p_stance.copy()
        self._p_com_measured_xy = p_com[:2].copy()
        self._yaw_measured = float(yaw)
        self._swings = [None] * N_LEGS
        self._ground_points = self._p_stance.copy()  # (4, 3) where each foot last stood, measured
        self._ground_plane = np.array([self.ground_z + FOOT_RADIUS, 0.0, 0.0])  # of foot centres
        self._triangle = None
        self._triangle_legs = None
        self._target = None

    def _hip_xy_in_world(self, leg, measured: bool):
        """Hip of the measured body, or of the nominal body on the commanded path, in the
        world, and its offset from that body's centre."""
        if measured:
            r_xy = _rot2(self._yaw_measured) @ self.hip_xy_in_base[leg]
            return self._p_com_measured_xy + r_xy, r_xy
        r_xy = _rot2(self._yaw_d) @ self.hip_xy_in_base[leg]
        return self._p_nominal_xy + r_xy, r_xy

    def update(self, t, p_com_in_world, v_com_in_world, yaw, p_feet_in_world, v_cmd, gait: GaitState = None) -> Plan:
        """One control tick at time t (s). v_cmd = (vx, vy, wz) in the base frame.

        `gait`: the schedule at t as the gait scheduler sent it; None uses this
        planner's own schedule of `pattern`.
        """
        events = []
        p_feet = np.asarray(p_feet_in_world, dtype=float)
        if gait is None:
            gait = self.schedule.state(t)
        # Standing (no stepping gait), the commanded path waits: the robot cannot follow
        # a command without steps, and the next gait starts from where it stands.
        vx, vy, wz = (0.0, 0.0, 0.0) if gait.next_swing_leg < 0 else (float(c) for c in v_cmd)
        first = self._t_prev is None
        if first:
            self._start(t, p_com_in_world, yaw, p_feet)
            events.append("start")
        else:
            dt = float(t) - self._t_prev
            if dt < 0.0:
                raise ValueError(f"time went backwards: t = {t} < previous t = {self._t_prev}")
            # Integrate the commanded twist (midpoint yaw, exact for a constant turn rate's heading).
            self._p_nominal_xy = self._p_nominal_xy + _rot2(self._yaw_d + wz * dt / 2) @ np.array([vx, vy]) * dt
            self._yaw_d += wz * dt
            self._t_prev = float(t)
            self._p_com_measured_xy = np.asarray(p_com_in_world, dtype=float)[:2].copy()
            self._yaw_measured = float(yaw)
        v_cmd_xy_world = _rot2(self._yaw_d) @ np.array([vx, vy])

        support_changed = first
        self._ground_points[self._contact] = p_feet[self._contact]  # feet that stood through the last tick
        lift_off = self._contact & ~gait.contact
        touch_down = gait.contact & ~self._contact
        if lift_off.any():  # the plane the footholds go on
            self._ground_plane = ground_plane_through_feet(self._ground_points)
        for leg in np.flatnonzero(lift_off | touch_down).tolist():  # legs whose state changes, in order
            if lift_off[leg]:
                self._lift_off(leg, t, gait, p_feet[leg], v_com_in_world, v_cmd_xy_world, wz)
                events.append(f"{LEG_NAMES[leg]} lift-off")
            else:
                self._p_stance[leg] = self._footholds[leg]
                self._p_stance_nominal[leg] = self._footholds_nominal[leg]
                self._swings[leg] = None
                events.append(f"{LEG_NAMES[leg]} touch-down")
            support_changed = True
        self._contact = gait.contact.copy()
        if self.foothold_update == "every_tick":
            for leg in np.flatnonzero(~gait.contact & ~lift_off).tolist():  # swinging since an earlier tick
                if self._swings[leg] is not None:
                    self._plan_footholds(leg, gait, v_com_in_world, v_cmd_xy_world, wz)
                    self._swings[leg].retarget(self._footholds[leg])

        if support_changed:
            self._replan_com(t, gait, p_feet, v_cmd_xy_world, events)
        elif self.foothold_update == "every_tick":
            self._retarget_com(t, gait, v_cmd_xy_world)

        return self._plan(t, gait, v_cmd_xy_world, wz, events)

    def _lift_off(self, leg, t, gait, p_foot, v_com_in_world, v_cmd_xy_world, wz):
        """Stance -> swing: the footholds (Eq. 2) and the cubic swing from the current foot."""
        self._plan_footholds(leg, gait, v_com_in_world, v_cmd_xy_world, wz)
        duration = max(float(gait.time_left_s[leg]), _MIN_SWING_S)
        self._swings[leg] = CubicSwing(p_foot, self._footholds[leg], t, duration, self.step_height)

    def _plan_footholds(self, leg, gait, v_com_in_world, v_cmd_xy_world, wz):
        """Eq. 2 for a swing leg, touch-down in gait.time_left_s[leg] from now.

        The foot goes under the measured hip (Raibert: placing it relative to the body
        is what keeps a trot upright); its twin on the commanded path, without the
        tracking-error term, is the vertex the support triangle uses.

        In the walk (one leg swinging) the measured body is taken less the planned CoM's own
        departure from the commanded path (the sway the CoM targets ask for, up to 5 cm
        sideways), i.e. the commanded path plus the tracking error: a foot placed under the
        swaying hip moved the real support away from the triangle the targets were planned
        in (after a sideways reversal the hind feet landed side by side, 6 cm off their
        triangle vertices; measured), while a tracking error (a push, a lag) still moves it.
        """
        v_cmd = np.append(v_cmd_xy_world, 0.0)
        walk = int(np.sum(~gait.contact)) == 1
        for measured in (True, False):
            p_hip_xy, r_hip_xy = self._hip_xy_in_world(leg, measured)
            if measured and walk and self.scheme != "none":  # ('none': the reference is the commanded path)
                p_hip_xy = p_hip_xy + self._p_nominal_xy - self._com_traj.evaluate(self._t_prev)[0]
            foothold = raibert_foothold(  # Eq. 2
                np.append(p_hip_xy, 0.0), v_com_in_world if measured else v_cmd, v_cmd, wz,
                np.append(r_hip_xy, 0.0), gait.stance_duration_s, gait.time_left_s[leg],
                k=self.raibert_k)
            foothold[2] = height_on_plane(self._ground_plane, foothold[:2])  # the ground ahead, not z = 0
            if measured:
                self._footholds[leg] = foothold
            else:
                self._footholds_nominal[leg] = foothold

    def _com_target(self, triangle, legs, gait, v_cmd_xy_world):
        """Eq. 3-7 on the triangle's diagonal (com_plan.support_edge), a trot at rest keeping
        the CoM over its two-foot support line; or the 'nearest' rule."""
        trot = int(np.sum(~gait.contact)) == 2
        if self.com_target_rule == "nearest":
            t_left = float(np.min(gait.time_left_s))
            t_left = t_left if math.isfinite(t_left) else 0.0
            return nearest_target(triangle, self._p_nominal_xy + v_cmd_xy_world * t_left, self.margin_d)
        return com_target(triangle, v_cmd_xy_world, self.margin_d, edge=support_edge(legs), still_at_p0=trot)

    def _retarget_com(self, t, gait, v_cmd_xy_world):
        """foothold_update 'every_tick', between support changes: the triangle of the footholds
        as re-planned this tick, its target for the command of this tick, and the CoM quintic
        under way bent to end there (QuinticTrajectory.retarget), start and timing kept.

        Without it the target stays where the command of the last support change put it:
        a sideways command reversed during a swing left the target 4-5 cm on the old side
        of the new path, and the next phase had to swing the CoM 8 cm in 0.25 s (0.57 m/s,
        measured), faster than the walk can stop it.
        """
        if self.scheme != "synchronous" or gait.next_swing_leg < 0 or t >= self._com_traj.t_end:
            return
        self._triangle, self._triangle_legs = support_triangle(gait, self._p_stance_nominal, self._footholds_nominal)
        self._target = self._com_target(self._triangle, self._triangle_legs, gait, v_cmd_xy_world)
        v_end = 0.0 if self.com_boundary_velocity == "zero" else v_cmd_xy_world
        self._com_traj.retarget(self._target.p_xy, v_end)

    def _replan_com(self, t, gait, p_feet, v_cmd_xy_world, events):
        """Support set changed: new triangle and target, and a new CoM quintic (per scheme)."""
        p_ref_xy, v_ref_xy, _ = self._com_traj.evaluate(t)
        if gait.next_swing_leg < 0:
            self._commanded_path_to_the_feet(p_feet)
        if self.com_boundary_velocity == "zero":
            v_start, v_end = 0.0, 0.0
        else:
            v_start, v_end = v_ref_xy, v_cmd_xy_world
        async_swing = self.scheme == "asynchronous" and not gait.contact.all()
        if async_swing and gait.contact.sum() == 3:
            # Asynchronous, a leg swinging: the three stance feet support; the CoM holds.
            legs = np.flatnonzero(gait.contact)
            triangle = self._p_stance_nominal[legs, :2].copy()
        else:
            triangle, legs = support_triangle(gait, self._p_stance_nominal, self._footholds_nominal)
        self._triangle, self._triangle_legs = triangle, legs
        events.append("triangle recomputed")

        if async_swing:
            self._com_traj = QuinticTrajectory(p_ref_xy, p_ref_xy, t, 1.0)  # hold (Fig. 4c)
            if self._target is None:
                self._target = self._com_target(triangle, legs, gait, v_cmd_xy_world)
            return
        self._target = self._com_target(triangle, legs, gait, v_cmd_xy_world)
        if self._target.pulled_in:
            events.append("target pulled in")
        if self.scheme == "none":
            return
        # Time until the next support change (synchronous: the swing; asynchronous:
        # the four-support window, which ends at the next lift-off).
        duration = float(np.min(gait.time_left_s))
        if math.isfinite(duration) and duration > _MIN_DURATION_S:
            self._com_traj = QuinticTrajectory(p_ref_xy, self._target.p_xy, t, duration, v_start, v_end)
            events.append("CoM trajectory planned")
        elif gait.next_swing_leg < 0:
            self._com_traj = self._stand_trajectory(t, p_ref_xy, v_ref_xy)
        else:
            self._com_traj = QuinticTrajectory(p_ref_xy, p_ref_xy, t, 1.0)  # hold

    def _commanded_path_to_the_feet(self, p_feet):
        """A stand begins: the commanded path starts again from the feet where they stand.

        Stepping, the commanded-path twin runs ahead of or behind the real feet by the
        tracking error; standing, no step can close that gap, so the next gait's triangles
        and targets are planned over the real feet (the estimated ones), and its commanded
        path from the body that stands over them (the mean of the feet less the hip
        offsets, at the desired yaw). Without it, a stand after a trot at 0.33 m/s sideways
        put the CoM target over nominal feet 3-5 cm from the real ones, and the walk's
        first lift-off found the CoM 2.4 cm outside its three feet (measured)."""
        self._p_stance_nominal = np.array(p_feet, dtype=float)
        self._footholds_nominal = self._p_stance_nominal.copy()
        hips_xy = np.array([_rot2(self._yaw_d) @ r for r in self.hip_xy_in_base])
        self._p_nominal_xy = np.mean(self._p_stance_nominal[:, :2] - hips_xy, axis=0)

    def _stand_trajectory(self, t, p_ref_xy, v_ref_xy):
        """A stand: the CoM comes to rest at the point nearest to where it is that lies margin_d
        inside the triangle of the three legs other than the walk's first swing leg, so that
        the next gait's first lift-off finds the CoM over its support; within one walk swing
        time, or longer for a shift that would be faster than _STAND_SHIFT_SPEED_M_S. (Holding
        the reference where it was: a stand after a sideways trot left the CoM 4 cm outside
        the walk's first triangle, and the walk fell; measured.)"""
        first = min(range(N_LEGS), key=lambda i: self.pattern.swing_start[i])
        legs = [i for i in range(N_LEGS) if i != first]
        target = nearest_target(self._p_stance_nominal[legs, :2], p_ref_xy, self.margin_d).p_xy
        distance = float(np.linalg.norm(target - p_ref_xy))
        duration = max(self.pattern.swing_fraction * self.pattern.period_s, 1.875 * distance / _STAND_SHIFT_SPEED_M_S)
        return QuinticTrajectory(p_ref_xy, target, t, duration, v_ref_xy, 0.0)

    def _plan(self, t, gait, v_cmd_xy_world, wz, events) -> Plan:
        if self.scheme == "none":
            p_xy = self._p_nominal_xy.copy()
            v_xy = v_cmd_xy_world
            a_xy = wz * np.array([-v_cmd_xy_world[1], v_cmd_xy_world[0]])  # the command rotates with yaw
        else:
            p_xy, v_xy, a_xy = self._com_traj.evaluate(t)
        p_feet_d = self._p_stance.copy()
        v_feet_d = np.zeros((N_LEGS, 3))
        a_feet_d = np.zeros((N_LEGS, 3))
        for leg, swing in enumerate(self._swings):
            if swing is not None:
                p_feet_d[leg], v_feet_d[leg], a_feet_d[leg] = swing.evaluate(t)
        return Plan(
            t=float(t),
            contact=gait.contact.copy(),
            p_com_d=np.array([p_xy[0], p_xy[1], self.ground_z + self.body_height]),
            v_com_d=np.array([v_xy[0], v_xy[1], 0.0]),
            a_com_d=np.array([a_xy[0], a_xy[1], 0.0]),
            yaw_d=self._yaw_d,
            yaw_rate_d=wz,
            p_feet_d=p_feet_d,
            v_feet_d=v_feet_d,
            a_feet_d=a_feet_d,
            triangle=self._triangle.copy(),
            triangle_legs=np.asarray(self._triangle_legs).copy(),
            com_target=self._target,
            footholds=self._footholds.copy(),
            gait=gait,
            events=events,
        )
