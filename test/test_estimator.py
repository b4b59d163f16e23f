"""Leg odometry (Sec. 3.4, Eq. 8, 13, 14) on synthetic trot data, and the rotation helpers.

The data come from a known base trajectory (smooth sinusoids, known velocity)
and world footholds held fixed during stance: joint angles by the analytic IK
of R^T (p_foot_in_world - p_base), joint velocities by J^-1 of the base-frame
foot velocity, orientation and gyro from the trajectory (pinocchio's rpy).
"""
import numpy as np
import pinocchio as pin
import pytest

from quad_stability import kinematics as kin
from quad_stability.estimator import LegOdometry, lowpass_alpha
from quad_stability.legs import N_LEGS, LegGeometry, leg_slice
from quad_stability.robot_model import RobotModel
from quad_stability.rotations import (quat_to_rotation, rotation_to_quat, rotation_to_rpy,
                                      rpy_to_rotation, skew, wrap_angle, yaw_rotation)

DT = 0.002  # s, 500 Hz
SEGMENT_S = 0.25  # s, trot half period: one diagonal pair swings per segment
PAIR_A = (0, 2)  # LF, RH swing in even segments; RF, LH in odd ones
STEP_HEIGHT = 0.06  # m
G = LegGeometry()
NOMINAL_XY = np.array([G.nominal_foot_in_base(i, 0.3)[:2] for i in range(N_LEGS)])


def signal(t, c0=0.0, c1=0.0, c2=0.0, amp=0.0, freq_hz=0.0, phase=0.0):
    """c0 + c1 t + c2 t^2 / 2 + amp sin(2 pi f t + phase), and its time derivative."""
    w = 2.0 * np.pi * freq_hz
    value = c0 + c1 * t + 0.5 * c2 * t * t + amp * np.sin(w * t + phase)
    rate = c1 + c2 * t + amp * w * np.cos(w * t + phase)
    return value, rate


WAVY = {  # the accuracy test's base trajectory (m, rad)
    "x": dict(c1=0.2, amp=0.02, freq_hz=1.0), "y": dict(amp=0.03, freq_hz=0.5),
    "z": dict(c0=0.30, amp=0.01, freq_hz=1.5), "roll": dict(amp=0.05, freq_hz=1.0),
    "pitch": dict(amp=0.04, freq_hz=0.8, phase=0.3), "yaw": dict(c1=0.15, amp=0.05, freq_hz=0.5),
}


def base_pose(traj, t):
    """p_base_in_world, v_base_in_world, rpy, rpy rate at t."""
    values = {k: signal(t, **traj.get(k, {})) for k in ("x", "y", "z", "roll", "pitch", "yaw")}
    p = np.array([values[k][0] for k in "xyz"])
    v = np.array([values[k][1] for k in "xyz"])
    rpy = np.array([values[k][0] for k in ("roll", "pitch", "yaw")])
    rpy_rate = np.array([values[k][1] for k in ("roll", "pitch", "yaw")])
    return p, v, rpy, rpy_rate


def omega_in_world(rpy, rpy_rate):
    """Angular velocity of R = Rz(yaw) Ry(pitch) Rx(roll) from the Euler rates."""
    _, pitch, yaw = rpy
    Rz = pin.rpy.rpyToMatrix(0.0, 0.0, yaw)
    Rzy = pin.rpy.rpyToMatrix(0.0, pitch, yaw)
    return rpy_rate[2] * np.array([0, 0, 1.0]) + rpy_rate[1] * Rz[:, 1] + rpy_rate[0] * Rzy[:, 0]


def foothold(traj, leg, segment):
    """World foothold for the stance in `segment`: under the hip at mid-stance, z = 0."""
    p, _, rpy, _ = base_pose(traj, (segment + 0.5) * SEGMENT_S)
    xy = p[:2] + pin.rpy.rpyToMatrix(0.0, 0.0, rpy[2])[:2, :2] @ NOMINAL_XY[leg]
    return np.array([xy[0], xy[1], 0.0])


def foot_in_world(traj, leg, t):
    """(p_foot_in_world, v_foot_in_world, in_stance) of a trot with fixed stance footholds."""
    segment = int(np.floor(t / SEGMENT_S + 1e-9))
    swinging = (segment % 2 == 0) == (leg in PAIR_A)
    if not swinging:
        return foothold(traj, leg, segment), np.zeros(3), True
    start, end = foothold(traj, leg, segment - 1), foothold(traj, leg, segment + 1)
    tau = t / SEGMENT_S - segment
    s, s_rate = 0.5 * (1 - np.cos(np.pi * tau)), 0.5 * np.pi * np.sin(np.pi * tau) / SEGMENT_S
    lift = np.array([0, 0, STEP_HEIGHT * np.sin(np.pi * tau) ** 2])
    lift_rate = np.array([0, 0, STEP_HEIGHT * np.pi * np.sin(2 * np.pi * tau) / SEGMENT_S])
    return start + s * (end - start) + lift, s_rate * (end - start) + lift_rate, False


def synthesize(traj, duration_s=2.0):
    """Sensor data and truth at 500 Hz."""
    n = int(round(duration_s / DT)) + 1
    data = {k: [] for k in ("t", "q", "qd", "quat", "omega_b", "contact", "p", "v", "rpy", "feet")}
    for k in range(n):
        t = k * DT
        p, v, rpy, rpy_rate = base_pose(traj, t)
        R = pin.rpy.rpyToMatrix(*rpy)
        omega_b = R.T @ omega_in_world(rpy, rpy_rate)
        feet = [foot_in_world(traj, leg, t) for leg in range(N_LEGS)]
        p_feet_in_base = np.array([R.T @ (pf - p) for pf, _, _ in feet])
        q12, reachable = kin.inverse_kinematics(p_feet_in_base)
        assert reachable.all()
        assert np.allclose(kin.feet_positions_in_base(q12), p_feet_in_base, atol=1e-9)
        J = kin.feet_jacobians_in_base(q12)
        qd12 = np.zeros(12)
        for leg, (_, vf, _) in enumerate(feet):
            # d/dt [R^T (p_f - p)] = -omega_b x p_f_in_base + R^T (v_f - v)
            v_foot_in_base = -np.cross(omega_b, p_feet_in_base[leg]) + R.T @ (vf - v)
            qd12[leg_slice(leg)] = np.linalg.solve(J[leg], v_foot_in_base)
        data["t"].append(t)
        data["q"].append(q12)
        data["qd"].append(qd12)
        data["quat"].append(pin.Quaternion(R).coeffs().copy())  # x, y, z, w
        data["omega_b"].append(omega_b)
        data["contact"].append([c for _, _, c in feet])
        data["p"].append(p)
        data["v"].append(v)
        data["rpy"].append(rpy)
        data["feet"].append([pf for pf, _, _ in feet])
    return {k: np.array(v) for k, v in data.items()}


def run(estimator, data, qd_noise=None, gyro_noise=None):
    states = []
    for k in range(len(data["t"])):
        qd = data["qd"][k] + (0 if qd_noise is None else qd_noise[k])
        omega = data["omega_b"][k] + (0 if gyro_noise is None else gyro_noise[k])
        states.append(estimator.update(data["t"][k], data["q"][k], qd, data["quat"][k],
                                       omega, data["contact"][k]))
    return states


@pytest.fixture(scope="module")
def wavy():
    return synthesize(WAVY)


def test_recovers_position_and_velocity(wavy):
    est = LegOdometry(lowpass_cutoff_hz=250.0, p_init_in_world=wavy["p"][0])
    states = run(est, wavy)
    p_est = np.array([s.p_com_in_world for s in states])
    v_est = np.array([s.v_com_in_world for s in states])
    assert all(s.healthy and s.n_stance == 2 for s in states)
    assert np.abs(p_est - wavy["p"]).max() < 0.01  # m, over 2 s and 0.4 m of travel
    assert np.abs(p_est[:, 2] - wavy["p"][:, 2]).max() < 1e-9  # z from the stance feet
    v_rmse = np.sqrt(np.mean((v_est - wavy["v"]) ** 2, axis=0))
    assert (v_rmse < 0.002).all(), v_rmse  # m/s (the filter at 250 Hz lags ~0.6 ms)
    for s, rpy, quat, omega_b in zip(states, wavy["rpy"], wavy["quat"], wavy["omega_b"]):
        assert np.allclose(s.rpy, rpy, atol=1e-9)
        assert np.allclose(s.omega_in_world, pin.Quaternion(quat).matrix() @ omega_b, atol=1e-12)


def test_feet_in_world_eq8(wavy):
    est = LegOdometry(lowpass_cutoff_hz=250.0, p_init_in_world=wavy["p"][0])
    states = run(est, wavy)
    robot = RobotModel.load()
    for k in range(0, len(states), 50):
        s = states[k]
        # Eq. 8 against pinocchio on the URDF at the estimated base pose
        pin_feet = robot.feet_positions_in_world(s.p_com_in_world, s.quat_xyzw, wavy["q"][k])
        assert np.allclose(s.p_feet_in_world, pin_feet, atol=1e-9)
        stance = wavy["contact"][k]
        assert np.abs(s.p_feet_in_world[stance] - wavy["feet"][k][stance]).max() < 0.01


def test_lowpass_lag_is_first_order():
    """Constant acceleration a: the filter's steady lag is a / (2 pi fc) exactly."""
    accel = 0.4  # m/s^2
    data = synthesize({"x": dict(c2=accel), "z": dict(c0=0.30)}, duration_s=1.0)
    cutoff_hz = 5.0
    states = run(LegOdometry(lowpass_cutoff_hz=cutoff_hz, p_init_in_world=data["p"][0]), data)
    lag = data["v"][:, 0] - np.array([s.v_com_in_world[0] for s in states])
    settled = data["t"] > 0.3
    assert np.allclose(lag[settled], accel / (2 * np.pi * cutoff_hz), rtol=0.01)
    # and the unfiltered estimate has no lag
    states = run(LegOdometry(lowpass_cutoff_hz=None, p_init_in_world=data["p"][0]), data)
    assert np.allclose([s.v_com_in_world[0] for s in states], data["v"][:, 0], atol=1e-9)


def test_lowpass_alpha():
    assert lowpass_alpha(0.002, None) == 1.0
    assert lowpass_alpha(0.002, 1.0 / (2 * np.pi * 0.002)) == pytest.approx(0.5)


def test_lowpass_reduces_velocity_noise():
    data = synthesize({"x": dict(c1=0.1, amp=0.01, freq_hz=0.5), "z": dict(c0=0.30)}, 1.0)
    rng = np.random.default_rng(7)
    qd_noise = rng.normal(0.0, 0.3, data["qd"].shape)  # rad/s
    gyro_noise = rng.normal(0.0, 0.02, data["omega_b"].shape)  # rad/s

    def rmse(cutoff_hz):
        est = LegOdometry(lowpass_cutoff_hz=cutoff_hz, p_init_in_world=data["p"][0])
        v = np.array([s.v_com_in_world for s in run(est, data, qd_noise, gyro_noise)])
        return np.sqrt(np.mean((v - data["v"]) ** 2))

    raw, filtered = rmse(None), rmse(20.0)
    assert raw > 0.02  # the noise is visible
    assert filtered < 0.5 * raw


def test_nan_input_keeps_last_state(wavy):
    est = LegOdometry(lowpass_cutoff_hz=250.0, p_init_in_world=wavy["p"][0])
    k_bad = 100
    for k in range(k_bad):
        last = est.update(wavy["t"][k], wavy["q"][k], wavy["qd"][k], wavy["quat"][k],
                          wavy["omega_b"][k], wavy["contact"][k])
    qd_bad = wavy["qd"][k_bad].copy()
    qd_bad[4] = np.nan
    bad = est.update(wavy["t"][k_bad], wavy["q"][k_bad], qd_bad, wavy["quat"][k_bad],
                     wavy["omega_b"][k_bad], wavy["contact"][k_bad])
    assert not bad.healthy and "non-finite" in bad.message
    assert bad.t == last.t
    assert np.array_equal(bad.p_com_in_world, last.p_com_in_world)
    assert np.array_equal(bad.v_com_in_world, last.v_com_in_world)
    quat_inf = np.array([0, 0, np.inf, 1.0])
    assert not est.update(wavy["t"][k_bad], wavy["q"][k_bad], wavy["qd"][k_bad], quat_inf,
                          wavy["omega_b"][k_bad], wavy["contact"][k_bad]).healthy
    # recovers on the next good sample, integrating over the gap
    for k in range(k_bad + 1, len(wavy["t"])):
        s = est.update(wavy["t"][k], wavy["q"][k], wavy["qd"][k], wavy["quat"][k],
                       wavy["omega_b"][k], wavy["contact"][k])
        assert s.healthy
    assert np.abs(s.p_com_in_world - wavy["p"][-1]).max() < 0.01


def test_nan_on_first_call():
    est = LegOdometry(p_init_in_world=(1.0, 2.0, 0.3))
    s = est.update(0.0, np.full(12, np.nan), np.zeros(12), (0, 0, 0, 1), np.zeros(3), [True] * 4)
    assert not s.healthy
    assert np.array_equal(s.p_com_in_world, [1.0, 2.0, 0.3])


def test_no_stance_holds_velocity(wavy):
    est = LegOdometry(lowpass_cutoff_hz=250.0, p_init_in_world=wavy["p"][0])
    for k in range(60):
        last = est.update(wavy["t"][k], wavy["q"][k], wavy["qd"][k], wavy["quat"][k],
                          wavy["omega_b"][k], wavy["contact"][k])
    for k in range(60, 65):
        s = est.update(wavy["t"][k], wavy["q"][k], wavy["qd"][k], wavy["quat"][k],
                       wavy["omega_b"][k], [False] * 4)
        assert not s.healthy and s.n_stance == 0 and "no stance" in s.message
        assert np.array_equal(s.v_com_in_world, last.v_com_in_world)
    # position: integrated with the held velocity (Eq. 14)
    assert np.allclose(s.p_com_in_world, last.p_com_in_world + 5 * DT * last.v_com_in_world)
    s = est.update(wavy["t"][65], wavy["q"][65], wavy["qd"][65], wavy["quat"][65],
                   wavy["omega_b"][65], wavy["contact"][65])
    assert s.healthy and s.n_stance == 2


def test_contact_force_threshold(wavy):
    est = LegOdometry(p_init_in_world=wavy["p"][0], contact_fz_threshold_N=10.0)
    s = est.update(0.0, wavy["q"][0], wavy["qd"][0], wavy["quat"][0], wavy["omega_b"][0],
                   [True] * 4, fz_N=[0.0, 40.0, 0.0, 40.0])
    assert s.n_stance == 2  # the swing pair is all-True in the flags but carries no force


def test_first_call_initialises(wavy):
    est = LegOdometry(p_init_in_world=(0.5, -0.2, 99.0))
    s = est.update(wavy["t"][0], wavy["q"][0], wavy["qd"][0], wavy["quat"][0],
                   wavy["omega_b"][0], wavy["contact"][0])
    assert s.healthy
    assert np.allclose(s.p_com_in_world[:2], [0.5, -0.2])
    assert s.p_com_in_world[2] == pytest.approx(wavy["p"][0][2], abs=1e-9)  # from the feet
    assert np.allclose(s.v_com_in_world, wavy["v"][0], atol=1e-9)


def test_time_going_backwards_is_rejected(wavy):
    est = LegOdometry(p_init_in_world=wavy["p"][0])
    args = (wavy["q"][0], wavy["qd"][0], wavy["quat"][0], wavy["omega_b"][0], wavy["contact"][0])
    est.update(1.0, *args)
    assert not est.update(0.5, *args).healthy
    est.reset()
    assert est.update(0.5, *args).healthy


# ---------------------------------------------------------------- rotation helpers

def random_rpy(rng, n=200):
    return np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.5, 1.5, n),
                            rng.uniform(-np.pi, np.pi, n)])


def test_rpy_matches_pinocchio():
    for rpy in random_rpy(np.random.default_rng(3)):
        R_pin = pin.rpy.rpyToMatrix(*rpy)
        assert np.allclose(rpy_to_rotation(rpy), R_pin, atol=1e-12)
        assert np.allclose(rotation_to_rpy(R_pin), pin.rpy.matrixToRpy(R_pin), atol=1e-9)
        assert np.allclose(rotation_to_rpy(rpy_to_rotation(rpy)), rpy, atol=1e-9)


def test_quaternions_match_pinocchio():
    for rpy in random_rpy(np.random.default_rng(4)):
        R = pin.rpy.rpyToMatrix(*rpy)
        coeffs = pin.Quaternion(R).coeffs()  # x, y, z, w
        assert np.allclose(quat_to_rotation(coeffs), R, atol=1e-12)
        assert np.allclose(quat_to_rotation(-2.0 * coeffs), R, atol=1e-12)  # normalised, sign-free
        q = rotation_to_quat(R)
        assert q[3] >= 0.0
        assert np.allclose(q, coeffs if coeffs[3] >= 0 else -coeffs, atol=1e-9)


def test_rotation_to_quat_near_half_turns():
    for R in (np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])):
        assert np.allclose(quat_to_rotation(rotation_to_quat(R)), R, atol=1e-12)


def test_yaw_skew_wrap():
    assert np.allclose(yaw_rotation(0.7), pin.rpy.rpyToMatrix(0.0, 0.0, 0.7))
    a, b = np.array([0.1, -2.0, 0.5]), np.array([1.0, 0.3, -0.4])
    assert np.allclose(skew(a) @ b, np.cross(a, b))
    assert np.allclose(wrap_angle([np.pi + 0.1, -np.pi - 0.1, 0.2]), [-np.pi + 0.1, np.pi - 0.1, 0.2])


def per_leg_eq13(q12, qd12, quat_xyzw, omega_in_base, stance):
    """The estimator's Eq. 13 and Eq. 8 per leg, as before the batched form (commit 6eb34e5)."""
    R = quat_to_rotation(np.asarray(quat_xyzw) / np.linalg.norm(quat_xyzw))
    p_feet = np.array([kin.foot_position_in_base(q12[leg_slice(i)], i) for i in range(N_LEGS)])
    v = [-R @ (np.cross(omega_in_base, p_feet[i])
               + kin.foot_jacobian_in_base(q12[leg_slice(i)], i) @ qd12[leg_slice(i)])
         for i in np.flatnonzero(stance)]
    return (np.mean(v, axis=0) if v else np.zeros(3)), p_feet @ R.T


def test_batched_eq13_equals_the_per_leg_form():
    """Random joints, rates, attitudes and contact sets: the first update's velocity is the plain
    Eq. 13 mean; the second one's the Eq. 14 / low-pass step from it; the feet Eq. 8."""
    rng = np.random.default_rng(41)
    for _ in range(300):
        est = LegOdometry(lowpass_cutoff_hz=50.0, p_init_in_world=(0.1, -0.2, 0.3), ground_height_m=0.02)
        stance = rng.random(N_LEGS) < 0.7
        args = [kin.nominal_joint_positions() + rng.uniform(-0.5, 0.5, 12), rng.normal(size=12),
                rng.normal(size=4), rng.normal(size=3)]
        first = est.update(1.0, *args, stance)
        v_ref, p_rel_ref = per_leg_eq13(*args, stance)
        np.testing.assert_array_equal(first.v_com_in_world, v_ref)
        assert first.n_stance == np.count_nonzero(stance) and first.healthy == stance.any()
        if stance.any():
            assert first.p_com_in_world[2] == 0.02 - np.mean(p_rel_ref[stance, 2])
        np.testing.assert_allclose(first.p_feet_in_world, first.p_com_in_world + p_rel_ref, rtol=0, atol=1e-15)

        args[1] = rng.normal(size=12)
        second = est.update(1.0 + DT, *args, stance)
        v_now, _ = per_leg_eq13(*args, stance)
        v_expected = v_ref + lowpass_alpha(DT, 50.0) * (v_now - v_ref) if stance.any() else v_ref
        np.testing.assert_allclose(second.v_com_in_world, v_expected, rtol=0, atol=1e-15)
        np.testing.assert_allclose(second.p_com_in_world[:2], first.p_com_in_world[:2] + v_expected[:2] * DT,
                                   rtol=0, atol=1e-15)


# -- rolling feet: the oracle is the no-slip condition itself, by finite differences of pinocchio's
# placements of the URDF's foot frames (no angular-velocity formula, not the project's kinematics).

def rolling_trajectory(seed):
    """A smooth base attitude and joint motion: (R(t), q12(t), qd12(t)) as functions of t (s)."""
    rng = np.random.default_rng(seed)
    rpy_amp, rpy_freq, rpy_phase = rng.uniform(0, 0.2, 3), rng.uniform(0.3, 2.0, 3), rng.uniform(0, 6, 3)
    q_amp, q_freq, q_phase = rng.uniform(0, 0.4, 12), rng.uniform(0.5, 3.0, 12), rng.uniform(0, 6, 12)
    q0 = kin.nominal_joint_positions()
    w_rpy, w_q = 2 * np.pi * rpy_freq, 2 * np.pi * q_freq

    def R(t):
        return pin.rpy.rpyToMatrix(*(rpy_amp * np.sin(w_rpy * t + rpy_phase)))

    def q(t):
        return q0 + q_amp * np.sin(w_q * t + q_phase)

    def qd(t):
        return q_amp * w_q * np.cos(w_q * t + q_phase)

    return R, q, qd


def rolling_base_velocity(robot, leg, radius_m, R, q, t, h=1e-5):
    """The base velocity (world) at t for which the material point of `leg`'s foot sphere that
    touches the ground (radius_m below the centre, world z) is at rest: minus the central
    difference of that point's position relative to the base origin, R (p_foot + R_foot m)."""
    model, data = robot.model, robot.data
    frame = robot.foot_frame_ids[leg]

    def foot_placement(tt):  # in the base frame
        pin.framesForwardKinematics(model, data, robot.to_pinocchio_q(np.zeros(3), (0, 0, 0, 1.0), q(tt)))
        return data.oMf[frame].translation.copy(), data.oMf[frame].rotation.copy()

    p_foot, R_foot = foot_placement(t)
    material_point_in_foot = R_foot.T @ R(t).T @ np.array([0.0, 0.0, -radius_m])

    def point_rel_in_world(tt):
        p, Rf = foot_placement(tt)
        return R(tt) @ (p + Rf @ material_point_in_foot)

    return -(point_rel_in_world(t + h) - point_rel_in_world(t - h)) / (2 * h)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rolling_foot_velocity_matches_the_no_slip_oracle(seed):
    """Each leg standing alone on a rolling foot sphere, random attitude and joint rates: Eq. 13
    with the rolling term gives the base velocity that keeps the contact point still."""
    from quad_stability.legs import FOOT_RADIUS

    robot = RobotModel.load()
    R, q, qd = rolling_trajectory(seed)
    for t in (0.1, 0.37, 0.8):
        h = 1e-5
        omega_in_base = pin.log3(R(t - h).T @ R(t + h)) / (2 * h)
        quat = pin.Quaternion(R(t)).coeffs().copy()
        for leg in range(N_LEGS):
            contact = np.arange(N_LEGS) == leg
            expected = rolling_base_velocity(robot, leg, FOOT_RADIUS, R, q, t)
            rolling = LegOdometry(lowpass_cutoff_hz=None, foot_radius_m=FOOT_RADIUS)
            v = rolling.update(t, q(t), qd(t), quat, omega_in_base, contact).v_com_in_world
            np.testing.assert_allclose(v, expected, rtol=0, atol=1e-7)
            # the term matters: point feet miss it by the sphere centre's speed (mm/s here)
            point = LegOdometry(lowpass_cutoff_hz=None).update(t, q(t), qd(t), quat, omega_in_base, contact)
            assert np.linalg.norm(point.v_com_in_world - expected) > 1e-4


def test_from_params_estimator_rolls_its_feet():
    """The robot's estimator takes its feet as FOOT_RADIUS spheres (the URDF's), not points."""
    from quad_stability.legs import FOOT_RADIUS
    from quad_stability.params import resolve

    est = LegOdometry.from_params(resolve("state_estimator", {}))
    assert est.foot_radius_m == FOOT_RADIUS


def test_untrusted_legs_leave_the_velocity_to_the_imu():
    """No trusted stance leg: the velocity follows the specific force alone, v += (R f + g) dt,
    checked against a constant acceleration (oracle: v0 + a t); the stance legs still give z."""
    R = pin.rpy.rpyToMatrix(0.1, -0.05, 0.7)
    quat = pin.Quaternion(R).coeffs().copy()
    a_world = np.array([0.8, -0.3, 0.2])
    f_in_base = R.T @ (a_world - np.array([0.0, 0.0, -9.81]))  # what an IMU reads
    q12 = kin.nominal_joint_positions()
    rng = np.random.default_rng(5)
    est = LegOdometry(lowpass_cutoff_hz=30.0, foot_radius_m=0.02, ground_height_m=0.02)
    stance = np.ones(N_LEGS, bool)
    first = est.update(0.0, q12, np.zeros(12), quat, np.zeros(3), stance)
    v0 = first.v_com_in_world.copy()
    for k in range(1, 11):  # joint rates that, if used, would read as a wild velocity
        state = est.update(k * DT, q12, rng.normal(size=12), quat, np.zeros(3), stance,
                           accel_in_base=f_in_base, trusted=np.zeros(N_LEGS, bool))
    np.testing.assert_allclose(state.v_com_in_world, v0 + a_world * 10 * DT, rtol=0, atol=1e-12)
    assert state.healthy and state.n_stance == 0
    assert state.p_com_in_world[2] == pytest.approx(first.p_com_in_world[2], abs=1e-12)


def test_trusted_legs_are_the_mid_stance_ones():
    """Oracle: the schedule's own contacts STANCE_EDGE_S (less a hair) before and after: a leg is
    trusted when it is in stance at all three instants, and every leg while standing."""
    from quad_stability.estimator import STANCE_EDGE_S, trusted_stance_legs
    from quad_stability.gait import GaitPattern, GaitSchedule

    for pattern in (GaitPattern.trot(0.25, 0.5), GaitPattern.walk(1.0, 0.75)):
        schedule = GaitSchedule(pattern)
        edge = STANCE_EDGE_S - 1e-6
        n_trusted = 0
        for t in np.arange(0.1, 2.1, DT):
            expected = schedule.state(t).contact & schedule.state(t - edge).contact & schedule.state(t + edge).contact
            trusted = trusted_stance_legs(schedule.state(t))
            np.testing.assert_array_equal(trusted, expected, err_msg=f"{pattern.name} t = {t}")
            n_trusted += trusted.sum()
        assert 0 < n_trusted < np.sum([schedule.state(t).contact.sum() for t in np.arange(0.1, 2.1, DT)])
    assert trusted_stance_legs(GaitSchedule(GaitPattern.stand()).state(0.3)).all()


def test_slip_gate_leaves_out_the_leg_that_slides():
    """A robot at rest (IMU: gravity only), three feet standing and one foot moving 5 cm/s in
    the base frame (a slide, or a foot still in the air): with the gate the estimate stays at
    rest; without it, it moves a quarter of the slide the other way. If every leg disagrees with
    the prediction, they are all taken."""
    q12 = kin.nominal_joint_positions()
    J = kin.feet_jacobians_in_base(q12)
    qd_slide = np.zeros(12)
    qd_slide[leg_slice(2)] = np.linalg.solve(J[2], [0.05, 0.0, 0.0])
    quat, gravity_read = np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, 9.81])
    stance = np.ones(N_LEGS, bool)

    def run_with(gate, qd12, ticks=200):
        est = LegOdometry(lowpass_cutoff_hz=30.0, slip_gate_m_s=gate)  # point feet: no rolling term
        est.update(0.0, q12, np.zeros(12), quat, np.zeros(3), stance, accel_in_base=gravity_read, trusted=stance)
        for k in range(1, ticks + 1):
            state = est.update(k * DT, q12, qd12, quat, np.zeros(3), stance, accel_in_base=gravity_read,
                               trusted=stance)
        return state.v_com_in_world

    np.testing.assert_allclose(run_with(0.02, qd_slide), 0.0, atol=1e-12)
    np.testing.assert_allclose(run_with(None, qd_slide), [-0.05 / 4, 0.0, 0.0], atol=1e-6)
    qd_all = np.concatenate([np.linalg.solve(J[i], [0.05, 0.0, 0.0]) for i in range(N_LEGS)])
    np.testing.assert_allclose(run_with(0.02, qd_all), [-0.05, 0.0, 0.0], atol=1e-6)
