"""Leg odometry: the base's position and velocity from joints, IMU and contacts.

Han et al. 2023, Section 3.4 (after Lin et al. 2005). Inputs per control tick:
joint positions and velocities (12, leg-major, legs.JOINT_NAMES order), the IMU
orientation (quaternion x, y, z, w, base -> world) and gyro (base frame), and
which feet are in stance. No clock is read: the caller passes the time t (s).

- Feet in the world, Eq. 8: p_i_in_world = p_com_in_world + R p_i_in_base.
- Velocity, Eq. 13: each stance foot is assumed not to slip, so
  v_com_in_world = -R (omega_in_base x p_i_in_base + J_i qd_i); the estimate
  is the mean over the stance legs, then a first-order low-pass filter
  (the paper's "first-order low-pass filter", cut-off lowpass_cutoff_hz),
  discretised as v_f += alpha (v - v_f), alpha = dt / (dt + 1 / (2 pi fc)).
- Rolling feet (beyond the paper): Eq. 13 sets the velocity of the point p_i to
  zero, but p_i is the centre of a foot sphere of radius r (foot_radius_m) that
  rolls on the ground: what stands still is its contact point, p_i - r n (n the
  ground normal, taken as world z: on a slope the term turns off by the slope
  angle). The centre then moves at omega_foot x r n, with omega_foot =
  R (omega_in_base + the shank's rate relative to the base), so
  v_com_in_world = -R (omega_in_base x p_i + J_i qd_i) + omega_foot x r n.
  Without this term the estimate read 6 % low in a walk (r / leg length: the
  shank pitches at about v / 0.3 m during stance), and the controller, which
  tracks the estimate, drove the robot 6 % too fast (docs/measured.md).
- Stance edges and the IMU (beyond the paper): the schedule's contacts are not the
  feet's; near a scheduled touch-down or lift-off a foot may still be in the air or
  slide, and Eq. 13 then reads its motion as the body's. The caller passes which
  stance legs to trust (trusted_stance_legs: not within STANCE_EDGE_S of either end)
  and the IMU's specific force f: each tick the velocity is first carried by the
  measured acceleration, v += (R f + g) dT, then the low-pass step pulls it towards
  the trusted legs' mean; with no trusted leg it is the IMU's alone for those ticks
  (the paper lists the IMU's a_com among the measurements, Fig. 2, but Eq. 13-14
  leave it out).
  A trusted leg whose velocity differs from that prediction by more than
  slip_gate_m_s is left out for the tick (a foot still in the air or sliding in
  mid-stance), unless every one does (then the prediction may be the one off).
- Position, Eq. 14: p(t) = p(t - dT) + v(t) dT, with v the filtered velocity
  and dT the difference of successive t. The first call only initialises.

Height (a choice beyond the paper): Eq. 14 alone lets z drift without bound.
With stance feet, z is taken from them instead: z = ground_height_m +
mean over stance legs of -(R p_i_in_base)_z, i.e. the feet are assumed on flat
ground at ground_height_m (0 by default). x and y stay Eq. 14's integral (they
are unobservable from the feet: every new foothold is placed relative to the
estimate itself). Without any stance foot, z is integrated like x and y.

The paper's CoM is the base centre (Sec. 3.5.1: the CoM "coincides with the
geometric center of the body"); p_com_in_world here is the base frame origin.
"""
from dataclasses import dataclass, replace

import numpy as np

from quad_stability.kinematics import feet_positions_and_jacobians_in_base, shank_angular_velocities_in_base
from quad_stability.legs import FOOT_RADIUS, N_JOINTS, N_LEGS
from quad_stability.rotations import quat_to_rotation, rotation_to_rpy


@dataclass
class EstimatorState:
    t: float  # s, time of the last accepted input
    p_com_in_world: np.ndarray  # (3,) m
    v_com_in_world: np.ndarray  # (3,) m/s, low-pass filtered
    quat_xyzw: np.ndarray  # (4,) base -> world, unit
    rpy: np.ndarray  # (3,) rad, ZYX roll, pitch, yaw
    omega_in_base: np.ndarray  # (3,) rad/s, the gyro
    omega_in_world: np.ndarray  # (3,) rad/s
    p_feet_in_world: np.ndarray  # (4, 3) m, Eq. 8, all four feet
    n_stance: int  # stance legs used for the velocity this tick
    healthy: bool
    message: str


def lowpass_alpha(dt_s, cutoff_hz):
    """First-order low-pass gain alpha = dt / (dt + 1/(2 pi fc)); 1 (no filter) when fc is None."""
    if cutoff_hz is None or not np.isfinite(cutoff_hz):
        return 1.0
    return dt_s / (dt_s + 1.0 / (2.0 * np.pi * cutoff_hz))


_GRAVITY_IN_WORLD = np.array([0.0, 0.0, -9.81])  # m/s^2

# s: a stance leg's Eq. 13 velocity is not used this close to its scheduled touch-down or
# lift-off. In the trot the feet land up to 10 ms late and lift up to 8 ms early, sliding or
# in the air at 0.2-0.5 m/s meanwhile; with all stance ticks used the trot ran 27 % fast
# backwards (docs/measured.md); with 8 ms the trot at -0.2 m/s still ran 5 % fast, with
# 12 ms 0.5 %.
STANCE_EDGE_S = 0.012

# m/s: a foot in the air or sliding in mid-stance (the walk's hind feet land up to 150 ms late
# walking backwards at 0.2 m/s, moving at 0.04-0.07 m/s) differs from the legs that stand by
# more than this; 0.03 left the walk at 0.1 m/s 1.1 % slow, 0.01 0.1 % (docs/measured.md).
SLIP_GATE_M_S = 0.02


def trusted_stance_legs(gait, edge_s=STANCE_EDGE_S):
    """(4,) bool: the legs in stance for at least edge_s and with at least edge_s of stance left
    (gait: a GaitState; while standing every leg is trusted)."""
    with np.errstate(invalid="ignore"):  # standing: inf - inf
        since_touch_down_s = gait.stance_duration_s - gait.time_left_s
        mid = (since_touch_down_s >= edge_s - 1e-9) & (gait.time_left_s >= edge_s - 1e-9)
    return np.asarray(gait.contact, bool) & (mid | ~np.isfinite(gait.time_left_s))


_NEXT, _AFTER_NEXT = np.array([1, 2, 0]), np.array([2, 0, 1])  # component c -> c + 1, c + 2 (mod 3)


def _cross_rows(a, rows):
    """a x row for each row of `rows` (n, 3), a (3,): (a x b)_c = a_c+1 b_c+2 - a_c+2 b_c+1, np.cross's order."""
    return a[_NEXT] * rows[:, _AFTER_NEXT] - a[_AFTER_NEXT] * rows[:, _NEXT]


class LegOdometry:
    """Leg-odometry estimator (Sec. 3.4). Call update() once per control tick.

    lowpass_cutoff_hz: cut-off of the velocity filter (None: no filter).
    p_init_in_world: position at the first update (z is replaced by the stance-feet
        height when there are stance feet and height_from_stance_feet is set).
    ground_height_m: height of the (flat) ground the stance feet stand on.
    height_from_stance_feet: take z from the stance feet (see module docstring);
        False integrates z with Eq. 14 like x and y.
    contact_fz_threshold_N: if set, and update() gets fz_N, a leg counts as stance
        only when its contact flag is true and its vertical force is at least this.
    foot_radius_m: radius of the foot spheres whose centres the kinematics gives (0: point
        feet, Eq. 13 as printed); a stance sphere rolls on its contact point.
    slip_gate_m_s: with the IMU's acceleration given, a trusted leg whose Eq. 13 velocity
        differs from the IMU's prediction by more than this (any axis) is left out for the
        tick, unless all of them are (None: no gate).
    """

    def __init__(self, lowpass_cutoff_hz=50.0, p_init_in_world=(0.0, 0.0, 0.315),
                 ground_height_m=0.0, height_from_stance_feet=True,
                 contact_fz_threshold_N=None, foot_radius_m=0.0, slip_gate_m_s=None):
        self.foot_radius_m = float(foot_radius_m)
        self.slip_gate_m_s = None if slip_gate_m_s is None else float(slip_gate_m_s)
        self.lowpass_cutoff_hz = lowpass_cutoff_hz
        self.p_init_in_world = np.array(p_init_in_world, dtype=float)
        self.ground_height_m = float(ground_height_m)
        self.height_from_stance_feet = height_from_stance_feet
        self.contact_fz_threshold_N = contact_fz_threshold_N
        self.reset()

    @classmethod
    def from_params(cls, p: dict) -> "LegOdometry":
        """The estimator of state_estimator's parameters: stance feet (spheres of FOOT_RADIUS,
        positions their centres) rolling on flat ground at z = 0, so FOOT_RADIUS above it."""
        return cls(lowpass_cutoff_hz=p["lowpass_cutoff_hz"], p_init_in_world=(0.0, 0.0, p["initial_height_m"]),
                   ground_height_m=FOOT_RADIUS, foot_radius_m=FOOT_RADIUS, slip_gate_m_s=SLIP_GATE_M_S)

    def reset(self, p_init_in_world=None):
        """Forget the history; the next update() initialises again."""
        if p_init_in_world is not None:
            self.p_init_in_world = np.array(p_init_in_world, dtype=float)
        self.state = None  # the last EstimatorState returned
        self._last_accepted = None  # the last state computed from accepted input

    def _initial_state(self, t):
        return EstimatorState(
            t=float(t), p_com_in_world=self.p_init_in_world.copy(),
            v_com_in_world=np.zeros(3), quat_xyzw=np.array([0.0, 0.0, 0.0, 1.0]),
            rpy=np.zeros(3), omega_in_base=np.zeros(3), omega_in_world=np.zeros(3),
            p_feet_in_world=np.full((N_LEGS, 3), np.nan), n_stance=0, healthy=False,
            message="no valid input yet")

    def _reject(self, t, message):
        """Keep the last state, flagged unhealthy."""
        last = self._last_accepted if self._last_accepted is not None else self._initial_state(t)
        self.state = replace(last, healthy=False, message=message)
        return self.state

    def update(self, t, q12, qd12, quat_xyzw, omega_in_base, contact, fz_N=None, accel_in_base=None,
               trusted=None):
        """One tick at time t (s). Returns the new EstimatorState (also kept in self.state).

        accel_in_base: the IMU's specific force (m/s^2, base frame); with it the velocity is
        carried from the last tick by the measured acceleration before the legs correct it.
        trusted: (4,) bool, the stance legs whose Eq. 13 velocity is used (default all); a
        stance leg not trusted still gives the height.
        """
        q12 = np.asarray(q12, dtype=float)
        qd12 = np.asarray(qd12, dtype=float)
        quat = np.asarray(quat_xyzw, dtype=float)
        omega_in_base = np.asarray(omega_in_base, dtype=float)
        stance = np.asarray(contact, dtype=bool)
        if q12.shape != (N_JOINTS,) or qd12.shape != (N_JOINTS,) or quat.shape != (4,) \
                or omega_in_base.shape != (3,) or stance.shape != (N_LEGS,):
            return self._reject(t, "input of the wrong shape: state held")
        inputs_finite = np.isfinite(np.concatenate((q12, qd12, quat, omega_in_base))).all()
        if not (np.isfinite(t) and inputs_finite):
            return self._reject(t, "non-finite input: state held")
        quat_norm = np.sqrt(quat @ quat)  # np.linalg.norm's own formula for a vector
        if quat_norm < 0.5:
            return self._reject(t, "degenerate IMU quaternion: state held")
        if fz_N is not None and self.contact_fz_threshold_N is not None:
            stance = stance & (np.asarray(fz_N, dtype=float) >= self.contact_fz_threshold_N)

        previous = self._last_accepted
        if previous is not None and t < previous.t:
            return self._reject(t, "time went backwards: state held (call reset())")

        quat = quat / quat_norm
        R_world_from_base = quat_to_rotation(quat)
        p_feet_in_base, J_feet = feet_positions_and_jacobians_in_base(q12)

        # Eq. 13 for the four legs at once: v_com = -R (omega x p_i + J_i qd_i - v_roll_i), kept for
        # the stance legs; v_roll_i = omega_foot_i x r n, the rolling sphere centre's velocity (in base).
        v_feet_in_base = (J_feet @ qd12.reshape(N_LEGS, 3, 1))[:, :, 0]  # Eq. 11
        v_rel_in_base = _cross_rows(omega_in_base, p_feet_in_base) + v_feet_in_base
        if self.foot_radius_m:
            omega_feet_in_base = omega_in_base + shank_angular_velocities_in_base(q12, qd12)
            r_up_in_base = self.foot_radius_m * R_world_from_base[2]  # r n in the base frame (R^T z)
            v_rel_in_base += _cross_rows(r_up_in_base, omega_feet_in_base)  # - omega_foot x r n
        used = stance if trusted is None else stance & np.asarray(trusted, dtype=bool)
        v_per_leg_in_world = ((-R_world_from_base) @ v_rel_in_base[used][:, :, None])[:, :, 0]
        n_stance = len(v_per_leg_in_world)
        n_contact = int(np.count_nonzero(stance))

        if previous is None:  # first accepted input: initialise
            dt = 0.0
            p_com = self.p_init_in_world.copy()
            v_filtered = v_per_leg_in_world.mean(axis=0) if n_stance else np.zeros(3)
        else:
            dt = float(t - previous.t)
            p_com = previous.p_com_in_world.copy()
            v_filtered = previous.v_com_in_world.copy()
            if accel_in_base is not None:  # a = R f + g, f the specific force
                v_filtered += (R_world_from_base @ np.asarray(accel_in_base, dtype=float) + _GRAVITY_IN_WORLD) * dt
            if n_stance:
                alpha = lowpass_alpha(dt, self.lowpass_cutoff_hz) if dt > 0.0 else 0.0
                if accel_in_base is not None and self.slip_gate_m_s is not None:
                    agree = np.abs(v_per_leg_in_world - v_filtered).max(axis=1) <= self.slip_gate_m_s
                    if agree.any():  # else all of them: the prediction itself may be off
                        v_per_leg_in_world = v_per_leg_in_world[agree]
                v_filtered += alpha * (v_per_leg_in_world.mean(axis=0) - v_filtered)
            # else: no stance leg, the last velocity is held
            p_com += v_filtered * dt  # Eq. 14

        p_feet_rel_in_world = p_feet_in_base @ R_world_from_base.T  # R p_i
        if n_contact and self.height_from_stance_feet:
            p_com[2] = self.ground_height_m - np.mean(p_feet_rel_in_world[stance, 2])

        p_feet_in_world = p_com + p_feet_rel_in_world  # Eq. 8
        message = "ok" if n_stance else "no stance leg: velocity held" if not n_contact else "no trusted stance leg"
        self.state = EstimatorState(
            t=float(t), p_com_in_world=p_com, v_com_in_world=v_filtered, quat_xyzw=quat,
            rpy=rotation_to_rpy(R_world_from_base), omega_in_base=omega_in_base.copy(),
            omega_in_world=R_world_from_base @ omega_in_base, p_feet_in_world=p_feet_in_world,
            n_stance=n_stance, healthy=bool(n_contact), message=message)
        self._last_accepted = self.state
        return self.state
