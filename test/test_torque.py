"""Tests for quad_stability.torque (paper Eq. 24-26)."""
import numpy as np

from quad_stability.torque import (joint_pd_torque, stance_feedforward_torque,
                                   stance_swing_gains, total_torque)

L_THIGH_M, L_SHANK_M = 0.209, 0.195
ALL_STANCE = np.array([True, True, True, True])
TROT_LF_RH = np.array([True, False, True, False])

# Table 2 joint gains (HAA, HFE, KFE)
KP_SWING, KD_SWING = np.array([100.0, 100.0, 100.0]), np.array([12.0, 10.0, 7.0])
KP_STANCE, KD_STANCE = np.array([10.0, 10.0, 10.0]), np.array([5.0, 4.5, 3.0])


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def toy_foot_in_hip(q_leg):
    """A simple leg: HAA about x, then HFE and KFE about y; q = 0 points the
    leg straight down; positive HFE swings the foot backwards (-x)."""
    haa, hfe, kfe = q_leg
    in_sagittal = np.array([-L_THIGH_M * np.sin(hfe) - L_SHANK_M * np.sin(hfe + kfe), 0.0,
                            -L_THIGH_M * np.cos(hfe) - L_SHANK_M * np.cos(hfe + kfe)])
    return rot_x(haa) @ in_sagittal


def toy_jacobian(q_leg, h=1e-6):
    q_leg = np.asarray(q_leg, float)
    J = np.zeros((3, 3))
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = h
        J[:, j] = (toy_foot_in_hip(q_leg + dq) - toy_foot_in_hip(q_leg - dq)) / (2 * h)
    return J


# Knee bent, foot almost straight under the hip: a "vertical" leg.
Q_STAND = np.array([0.0, 0.8, -1.6])
J_STAND = toy_jacobian(Q_STAND)


def test_toy_leg_is_vertical():
    foot = toy_foot_in_hip(Q_STAND)
    assert abs(foot[0]) < 0.015 and abs(foot[1]) < 1e-12 and foot[2] < -0.25


def test_eq25_sign_vertical_leg_pushing_down():
    weight_per_leg_n = 10.5 * 9.81 / 4
    f_world = np.tile([0.0, 0.0, weight_per_leg_n], (4, 1))  # ground pushes the feet up
    J = np.tile(J_STAND, (4, 1, 1))
    tau = stance_feedforward_torque(J, f_world, np.eye(3), ALL_STANCE)
    tau_lf = tau[0:3]
    assert np.allclose(tau_lf, -J_STAND.T @ f_world[0])
    # Virtual work: for any joint motion dq, the actuators' work tau.dq equals the
    # work of the leg's push on the ground, (-f).(J dq).
    rng = np.random.default_rng(5)
    for _ in range(20):
        dq = rng.normal(size=3)
        assert np.isclose(tau_lf @ dq, -f_world[0] @ (J_STAND @ dq))
    # Physically: the knee torque extends the knee (KFE < 0 is bent, so > 0),
    # and a compliant leg (dq proportional to tau) moves its foot down, into the ground.
    assert tau_lf[2] > 0.0
    assert (J_STAND @ tau_lf)[2] < 0.0
    # The foot is in the HAA axis' plane (y = 0, z below): no HAA moment arm.
    assert abs(tau_lf[0]) < 1e-9


def test_eq25_rotates_world_force_into_base():
    f_world = np.array([10.0, 0.0, 50.0])
    for R in (rot_z(np.pi / 2), rot_y(0.2) @ rot_x(-0.1)):
        tau = stance_feedforward_torque(np.tile(J_STAND, (4, 1, 1)), np.tile(f_world, (4, 1)),
                                        R, ALL_STANCE)
        f_base = R.T @ f_world
        for leg in range(4):
            assert np.allclose(tau[3 * leg:3 * leg + 3], -J_STAND.T @ f_base)
    # after a 90 deg yaw, world +x is the base's -y
    assert np.allclose(rot_z(np.pi / 2).T @ f_world, [0.0, -10.0, 50.0])


def test_selection_zeroes_swing_legs():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(4, 3, 3))
    f_world = rng.normal(size=(4, 3)) + [0.0, 0.0, 30.0]  # even nonzero swing forces
    tau = stance_feedforward_torque(J, f_world, np.eye(3), TROT_LF_RH)
    assert np.all(tau[3:6] == 0.0) and np.all(tau[9:12] == 0.0)
    assert np.allclose(tau[0:3], -J[0].T @ f_world[0])
    assert np.allclose(tau[6:9], -J[2].T @ f_world[2])
    assert np.all(stance_feedforward_torque(J, f_world, np.eye(3), [False] * 4) == 0.0)


def test_pd_law_eq26():
    q_d = np.linspace(-1.0, 1.0, 12)
    q = q_d - 0.1
    qd_d = np.zeros(12)
    qd = np.full(12, 0.5)
    kp, kd = np.full(12, 100.0), np.full(12, 10.0)
    assert np.allclose(joint_pd_torque(q_d, q, qd_d, qd, kp, kd), 100.0 * 0.1 - 10.0 * 0.5)
    kp = np.arange(12.0)
    assert np.allclose(joint_pd_torque(q_d, q, qd_d, qd, kp, np.zeros(12)), 0.1 * kp)


def test_stance_swing_gain_pattern():
    kp, kd = stance_swing_gains(TROT_LF_RH, KP_STANCE, KD_STANCE, KP_SWING, KD_SWING)
    assert np.allclose(kp, [10, 10, 10, 100, 100, 100, 10, 10, 10, 100, 100, 100])
    assert np.allclose(kd, [5, 4.5, 3, 12, 10, 7, 5, 4.5, 3, 12, 10, 7])
    kp, kd = stance_swing_gains(ALL_STANCE, KP_STANCE, KD_STANCE, KP_SWING, KD_SWING)
    assert np.allclose(kp, 10.0) and np.allclose(kd, np.tile(KD_STANCE, 4))


def test_total_torque_sum_and_clipping():
    limit = np.full(12, 18.0)
    tau_ff = np.zeros(12)
    tau_ff[0], tau_ff[1], tau_ff[2] = 20.0, -25.0, 18.0
    tau_fb = np.full(12, 1.0)
    tau, sat = total_torque(tau_ff, tau_fb, limit)
    assert np.allclose(tau[:3], [18.0, -18.0, 18.0])
    assert list(sat[:3]) == [True, True, True]
    assert np.allclose(tau[3:], 1.0) and not sat[3:].any()
    tau, sat = total_torque(np.full(12, 17.0), np.full(12, 1.0), limit)  # exactly at the limit
    assert np.allclose(tau, 18.0) and not sat.any()


def test_total_torque_non_finite():
    limit = np.full(12, 18.0)
    tau_ff = np.ones(12)
    tau_ff[4], tau_ff[7] = np.nan, np.inf
    tau_fb = np.zeros(12)
    tau_fb[9] = -np.inf
    tau, sat = total_torque(tau_ff, tau_fb, limit)
    assert np.all(np.isfinite(tau))
    assert tau[4] == 0.0 and tau[7] == 0.0 and tau[9] == 0.0
    assert sat[4] and sat[7] and sat[9]
    assert sat.sum() == 3


def test_batched_feedforward_and_gains_equal_the_per_leg_forms():
    rng = np.random.default_rng(3)
    for _ in range(200):
        J, f_world = rng.normal(size=(4, 3, 3)), rng.normal(scale=50.0, size=(4, 3))
        R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        contact = rng.random(4) < 0.5
        f_in_base = f_world @ R
        expected = np.concatenate([-J[i].T @ f_in_base[i] if contact[i] else np.zeros(3) for i in range(4)])
        np.testing.assert_array_equal(stance_feedforward_torque(J, f_world, R, contact), expected)
        kp, kd = stance_swing_gains(contact, KP_STANCE, KD_STANCE, KP_SWING, KD_SWING)
        np.testing.assert_array_equal(kp, np.concatenate([KP_STANCE if c else KP_SWING for c in contact]))
        np.testing.assert_array_equal(kd, np.concatenate([KD_STANCE if c else KD_SWING for c in contact]))
