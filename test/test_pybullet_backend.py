"""The pybullet backend: real physics, the torque path, the motor drives, sensors, determinism,
reset, pushes, noise.

The tests of the torque path count physics steps of 1 ms (the rate they were written for:
the mechanics do not depend on it); the drive tests use the default rate."""
import time

import numpy as np
import pytest

from quad_stability.kinematics import nominal_joint_positions
from quad_stability.legs import FOOT_RADIUS, JOINT_NAMES, N_JOINTS
from quad_stability_sim.pybullet_backend import PybulletBackend, SimConfig, pybullet_urdf_text

Q_STAND = nominal_joint_positions(height=0.315)  # rad (12,)
KP, KD = 80.0, 2.0  # N m/rad, N m s/rad
TOTAL_MASS_KG = 10.5  # Table 1; the URDF's link masses sum to it
G = 9.81
DT_1KHZ = 0.001  # s


def pd_torque(reading, kp=KP, kd=KD):
    return kp * (Q_STAND - reading.q) - kd * reading.qd


def hold_stand(sim, steps, kp=KP, kd=KD):
    """Joint PD on the nominal stand, evaluated at every physics step."""
    for _ in range(steps):
        sim.set_torque_command(pd_torque(sim.read_sensors(), kp, kd))
        sim.step()


def test_joints_found_by_name_in_leg_order():
    with PybulletBackend(SimConfig(physics_dt=DT_1KHZ)) as sim:
        names = [sim.client.getJointInfo(sim.robot_id, j)[1].decode() for j in sim.joint_ids]
        assert tuple(names) == JOINT_NAMES
        np.testing.assert_array_equal(sim.torque_limits, [18.0, 18.0, 26.0] * 4)
        np.testing.assert_array_equal(sim.velocity_limits, [30.0, 30.0, 20.0] * 4)
        np.testing.assert_allclose(sim.read_sensors().q, Q_STAND, atol=1e-12)
    assert sim.client is None  # closed by the context manager


def test_pybullet_has_the_urdf_masses_and_a_free_base():
    """The URDF's frame links (massless base_link root, imu_link) are left out: pybullet would make
    each 1 kg and a massless root a fixed base. The trunk is pybullet's base, with its CoM offset."""
    with PybulletBackend(SimConfig(physics_dt=DT_1KHZ)) as sim:
        links = [-1] + list(range(sim.client.getNumJoints(sim.robot_id)))
        masses = [sim.client.getDynamicsInfo(sim.robot_id, link)[0] for link in links]
        assert sum(masses) == pytest.approx(TOTAL_MASS_KG, abs=1e-9)
        assert masses[0] == 8.0  # the trunk (make_urdf.BASE_MASS)
        np.testing.assert_allclose(sim.client.getDynamicsInfo(sim.robot_id, -1)[3], [0.01241, 0.0, 0.02078])
        for _ in range(200):
            sim.set_torque_command(np.zeros(N_JOINTS))
            sim.step()
        assert sim.base_truth()[0][2] < sim.initial_base_z_m - 0.05  # not fixed: it drops


def test_a_massless_root_needs_one_massive_link_fixed_at_its_origin():
    def urdf(trunk_xyz, second_body=False):
        body = '<link name="{}"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/>' \
               '</inertial></link>'
        fixed = '<joint name="{0}_fixed" type="fixed"><parent link="base_link"/><child link="{0}"/>' \
                '<origin xyz="{1}"/></joint>'
        extra = body.format("box") + fixed.format("box", "0 0 0") if second_body else ""
        return (f'<robot name="r"><link name="base_link"/>{body.format("trunk")}{fixed.format("trunk", trunk_xyz)}'
                f'{extra}</robot>')

    assert "base_link" not in pybullet_urdf_text(urdf("0 0 0"))
    with pytest.raises(ValueError, match="fixed at its origin"):
        pybullet_urdf_text(urdf("0.1 0 0"))  # the trunk's frame would not be base_link's
    with pytest.raises(ValueError, match="fixed at its origin"):
        pybullet_urdf_text(urdf("0 0 0", second_body=True))


def test_zero_torque_falls():
    with PybulletBackend(SimConfig(physics_dt=DT_1KHZ)) as sim:
        assert not sim.fell()
        for _ in range(2000):
            sim.step()
        assert sim.ground_truth().p_base_in_world[2] < 0.1  # the base box lies on the ground
        assert sim.fell()


def test_joint_pd_holds_the_stand():
    with PybulletBackend(SimConfig(physics_dt=DT_1KHZ)) as sim:
        worst_height_error_m = 0.0
        for _ in range(2000):
            hold_stand(sim, 1)
            z = sim.ground_truth().p_base_in_world[2]
            worst_height_error_m = max(worst_height_error_m, abs(z - 0.315))
        assert worst_height_error_m < 0.02
        assert not sim.fell()
        truth = sim.ground_truth()
        # the feet carry the weight, about equally
        np.testing.assert_allclose(truth.foot_normal_force.sum(), TOTAL_MASS_KG * G, rtol=0.02)
        np.testing.assert_allclose(truth.foot_normal_force, TOTAL_MASS_KG * G / 4, rtol=0.1)
        np.testing.assert_allclose(np.abs(truth.p_feet_in_world[:, :2]), [[0.19, 0.111]] * 4, atol=0.01)
        np.testing.assert_allclose(truth.p_feet_in_world[:, 2], FOOT_RADIUS, atol=1e-3)  # sphere centres


def test_imu_acceleration_integrates_to_the_velocity_change():
    """The IMU's acceleration is the mean over the steps since the last read: summed over the
    reads it gives the ground truth's velocity change exactly, through the landing after the
    drop and the joint PD's impacts (one physics step's difference did not: it aliased them)."""
    from quad_stability.rotations import quat_to_rotation

    with PybulletBackend(SimConfig(physics_dt=0.00025, drop_clearance=0.01)) as sim:
        sim.read_sensors()
        v_start = sim.ground_truth().v_base_in_world
        dv = np.zeros(3)
        for _ in range(250):  # 0.5 s of 500 Hz reads, 8 steps each
            sim.set_torque_command(pd_torque(sim.read_sensors(), KP, KD))
            sim.step(8)
            reading = sim.read_sensors()
            a_world = quat_to_rotation(reading.imu_quat_xyzw) @ reading.imu_accel_in_base + [0.0, 0.0, -G]
            dv += a_world * 8 * 0.00025
        v_end = sim.ground_truth().v_base_in_world
    assert np.abs(v_end - v_start).max() < 1.0  # it dropped and landed
    np.testing.assert_allclose(dv, v_end - v_start, rtol=0, atol=1e-9)


def test_imu_at_rest():
    with PybulletBackend(SimConfig(physics_dt=DT_1KHZ)) as sim:
        before_any_step = sim.read_sensors()
        np.testing.assert_allclose(before_any_step.imu_accel_in_base, [0.0, 0.0, G], atol=1e-12)
        hold_stand(sim, 2000)  # the 2 mm drop's pitch rocking dies out within about 1.5 s
        reading, truth = sim.read_sensors(), sim.ground_truth()
        np.testing.assert_allclose(reading.imu_accel_in_base, [0.0, 0.0, G], atol=0.02)
        np.testing.assert_allclose(reading.imu_gyro_in_base, 0.0, atol=1e-3)
        np.testing.assert_array_equal(reading.imu_quat_xyzw, truth.quat_base_xyzw)
        np.testing.assert_array_equal(reading.q, truth.q)
        assert reading.t == truth.t == 2.0


def run_scripted(sim, steps=500):
    """PD on the stand, a push at step 100, a command sweep on top: returns the final q."""
    for k in range(steps):
        if k == 100:
            sim.apply_external_force([0.0, 30.0, 0.0], [0.1, 0.0, 0.02], duration_s=0.05)
        tau = pd_torque(sim.read_sensors()) + 0.5 * np.sin(0.01 * k)
        sim.set_torque_command(tau)
        sim.step()
    return sim.read_sensors().q


def test_determinism_two_backends_bit_identical():
    config = SimConfig(physics_dt=DT_1KHZ, motor_delay_s=0.002, motor_viscous_friction=0.05,
                       encoder_position_noise_std=1e-3, gyro_noise_std=1e-3, seed=7)
    with PybulletBackend(config) as sim_a, PybulletBackend(config) as sim_b:
        q_a, q_b = run_scripted(sim_a), run_scripted(sim_b)
        np.testing.assert_array_equal(q_a, q_b)
        np.testing.assert_array_equal(sim_a.ground_truth().p_base_in_world,
                                      sim_b.ground_truth().p_base_in_world)


def assert_same_state(a, b):
    for name, value in vars(a).items():
        np.testing.assert_array_equal(value, getattr(b, name), err_msg=name)


def test_reset_returns_the_exact_initial_state():
    config = SimConfig(physics_dt=DT_1KHZ, encoder_position_noise_std=1e-3, seed=3)
    with PybulletBackend(config) as sim:
        sensors_0, truth_0 = sim.read_sensors(), sim.ground_truth()
        q_first_run = run_scripted(sim, 300)
        assert sim.t > 0.0
        sim.reset()
        assert sim.t == 0.0 and sim.non_finite_command_count == 0
        assert_same_state(sim.read_sensors(), sensors_0)  # the seed is re-applied too
        assert_same_state(sim.ground_truth(), truth_0)
        np.testing.assert_array_equal(run_scripted(sim, 300), q_first_run)


def test_torque_clipping_and_non_finite_commands():
    with PybulletBackend(SimConfig(physics_dt=DT_1KHZ)) as sim:
        limits = np.array([18.0, 18.0, 26.0] * 4)
        sim.set_torque_command(np.full(N_JOINTS, 100.0))
        sim.step()
        np.testing.assert_array_equal(sim.read_sensors().tau_applied, limits)
        sim.reset()
        sim.set_torque_command(np.full(N_JOINTS, -100.0))
        sim.step()
        np.testing.assert_array_equal(sim.read_sensors().tau_applied, -limits)
        sim.reset()
        command = np.full(N_JOINTS, 1.0)
        command[[0, 4]] = np.nan
        command[7] = np.inf
        sim.set_torque_command(command)
        sim.step()
        expected = np.full(N_JOINTS, 1.0)
        expected[[0, 4, 7]] = 0.0
        np.testing.assert_array_equal(sim.read_sensors().tau_applied, expected)
        assert sim.non_finite_command_count == 3


def test_motor_lag_and_viscous_friction():
    # in the air without gravity, so nothing but the motors moves the joints
    config = SimConfig(physics_dt=DT_1KHZ, gravity=0.0, initial_base_height=1.0, motor_delay_s=0.01)
    with PybulletBackend(config) as sim:
        sim.set_torque_command(np.full(N_JOINTS, 1.0))
        for _ in range(10):
            sim.step()
        np.testing.assert_allclose(sim.read_sensors().tau_applied, 1.0 - np.exp(-1.0), rtol=1e-9)
    config = SimConfig(physics_dt=DT_1KHZ, gravity=0.0, initial_base_height=1.0, motor_viscous_friction=0.5)
    with PybulletBackend(config) as sim:
        sim.set_torque_command(np.full(N_JOINTS, 0.3))
        for _ in range(50):
            qd_before = sim.read_sensors().qd
            sim.step()
        assert np.max(np.abs(qd_before)) > 0.1
        np.testing.assert_allclose(sim.read_sensors().tau_applied, 0.3 - 0.5 * qd_before, rtol=1e-12)


def test_velocity_limit_stops_pushing_a_joint_past_it():
    limit_rad_s = 1.0
    config = SimConfig(physics_dt=DT_1KHZ, gravity=0.0, initial_base_height=1.0, velocity_limits=[limit_rad_s] * N_JOINTS)
    with PybulletBackend(config) as sim:
        knee = JOINT_NAMES.index("LF_KFE")
        command = np.zeros(N_JOINTS)
        command[knee] = 0.5
        sim.set_torque_command(command)
        fastest_rad_s, zeroed = 0.0, False
        for _ in range(300):
            sim.step()
            reading = sim.read_sensors()
            fastest_rad_s = max(fastest_rad_s, abs(reading.qd[knee]))
            zeroed |= reading.tau_applied[knee] == 0.0
        assert zeroed
        assert limit_rad_s < fastest_rad_s < 1.3 * limit_rad_s


def test_lateral_push_changes_base_velocity_by_impulse_over_mass():
    # in the air without gravity, joints held stiff: the robot moves as one rigid body
    config = SimConfig(physics_dt=DT_1KHZ, gravity=0.0, initial_base_height=1.0)
    with PybulletBackend(config) as sim:
        force_n, duration_s = 50.0, 0.1
        hold_stand(sim, 50, kp=300.0, kd=5.0)
        v_before = sim.ground_truth().v_base_in_world
        sim.apply_external_force([0.0, force_n, 0.0], [0.0, 0.0, 0.0], duration_s)
        hold_stand(sim, 100, kp=300.0, kd=5.0)  # exactly the push's 100 steps
        hold_stand(sim, 20, kp=300.0, kd=5.0)  # after it: velocity stays
        delta_v = sim.ground_truth().v_base_in_world - v_before
        expected_m_s = force_n * duration_s / TOTAL_MASS_KG
        np.testing.assert_allclose(delta_v[1], expected_m_s, rtol=0.1)
        assert abs(delta_v[0]) < 0.05 * expected_m_s and abs(delta_v[2]) < 0.05 * expected_m_s


def test_sensor_noise_has_the_configured_std_and_is_seeded():
    config = SimConfig(physics_dt=DT_1KHZ, encoder_position_noise_std=0.01, encoder_velocity_noise_std=0.1,
                       gyro_noise_std=0.02, gyro_bias_in_base=(0.01, -0.02, 0.03),
                       accel_noise_std=0.05, accel_bias_in_base=(0.1, 0.0, -0.1),
                       orientation_noise_std=0.01, seed=11)
    n_reads = 400
    with PybulletBackend(config) as sim:
        truth = sim.ground_truth()
        readings = [sim.read_sensors() for _ in range(n_reads)]
    q_error = np.array([r.q for r in readings]) - truth.q
    qd_error = np.array([r.qd for r in readings]) - truth.qd
    for error, std in ((q_error, 0.01), (qd_error, 0.1)):
        assert 0.9 * std < error.std() < 1.1 * std
        assert abs(error.mean()) < 4 * std / np.sqrt(error.size)
    gyro = np.array([r.imu_gyro_in_base for r in readings])
    np.testing.assert_allclose(gyro.mean(axis=0), [0.01, -0.02, 0.03], atol=4 * 0.02 / np.sqrt(n_reads))
    assert 0.85 * 0.02 < gyro.std(axis=0).mean() < 1.15 * 0.02
    accel = np.array([r.imu_accel_in_base for r in readings])
    np.testing.assert_allclose(accel.mean(axis=0), [0.1, 0.0, G - 0.1], atol=4 * 0.05 / np.sqrt(n_reads))
    # orientation error angle: rms of a 3-axis rotation with per-axis std s is s sqrt(3)
    quat_w = np.array([r.imu_quat_xyzw[3] for r in readings])  # truth is identity
    angle_rad = 2.0 * np.arccos(np.clip(np.abs(quat_w), 0.0, 1.0))
    assert 0.85 < np.sqrt(np.mean(angle_rad ** 2)) / (0.01 * np.sqrt(3)) < 1.15

    with PybulletBackend(config) as same_seed:
        np.testing.assert_array_equal(same_seed.read_sensors().q, readings[0].q)
    with PybulletBackend(SimConfig(physics_dt=DT_1KHZ, encoder_position_noise_std=0.01, seed=12)) as other_seed:
        assert not np.array_equal(other_seed.read_sensors().q, readings[0].q)


def test_measure_step_and_read_rate(capsys):
    """Printed, not asserted: the robot standing under the joint PD; only the two calls are timed."""
    steps = 2000
    with PybulletBackend(SimConfig(physics_dt=DT_1KHZ)) as sim:
        reading, elapsed_s = sim.read_sensors(), 0.0
        for _ in range(steps):
            sim.set_torque_command(pd_torque(reading))
            start_s = time.perf_counter()
            sim.step()
            reading = sim.read_sensors()
            elapsed_s += time.perf_counter() - start_s
    with capsys.disabled():
        print(f"\npybullet backend: {steps / elapsed_s:.0f} step()+read_sensors() per second (wall clock)")


def test_drives_close_the_pd_at_every_physics_step_on_the_held_command():
    """tau = tau_ff + kp (q_d - q) + kd (qd_d - qd), clipped, re-evaluated each step from the joint
    state at its start, with the command held; checked against the ground truth's joints."""
    config = SimConfig(gravity=0.0, initial_base_height=1.0)
    rng = np.random.default_rng(4)
    q_d, qd_d = Q_STAND + rng.uniform(-0.3, 0.3, N_JOINTS), rng.uniform(-1.0, 1.0, N_JOINTS)
    tau_ff, kp, kd = rng.uniform(-2.0, 2.0, N_JOINTS), rng.uniform(0.0, 100.0, N_JOINTS), rng.uniform(0.0, 5.0, N_JOINTS)
    tau_ff[0] = 1e3  # one joint past its limit: clipped
    with PybulletBackend(config) as sim:
        sim.set_joint_command(q_d, qd_d, tau_ff, kp, kd)
        limits = sim.torque_limits
        applied = []
        for _ in range(3):  # one command, three steps
            truth = sim.ground_truth()
            expected = np.clip(tau_ff + kp * (q_d - truth.q) + kd * (qd_d - truth.qd), -limits, limits)
            sim.step()
            np.testing.assert_allclose(sim.read_sensors().tau_applied, expected, rtol=1e-12, atol=1e-12)
            applied.append(expected)
        assert applied[0][0] == limits[0]
        assert np.abs(applied[2] - applied[0]).max() > 1e-3  # the PD moved with the joints: not held torque
        sim.step(4)
        reading = sim.read_sensors()
        assert reading.tau_applied_mean.shape == (N_JOINTS,)
        # the mean over the four steps since the last read lies within what the last steps applied
        assert np.all(np.abs(reading.tau_applied_mean) <= limits + 1e-12)


def test_drive_command_with_a_non_finite_value_gives_that_joint_zero_torque():
    with PybulletBackend(SimConfig(gravity=0.0, initial_base_height=1.0)) as sim:
        kp = np.full(N_JOINTS, 50.0)
        q_d = Q_STAND.copy()
        q_d[4] = np.nan
        sim.set_joint_command(q_d, np.zeros(N_JOINTS), np.zeros(N_JOINTS), kp, np.zeros(N_JOINTS))
        sim.step()
        tau = sim.read_sensors().tau_applied
        assert tau[4] == 0.0 and np.all(np.isfinite(tau)) and sim.non_finite_command_count == 1


def swing_step_response(physics_dt, seconds=0.4):
    """All twelve joints in the air (no gravity) on Table 2's swing gains, a 0.2 rad step: the
    joint errors and velocities of the last 0.1 s."""
    kp, kd = np.full(N_JOINTS, 100.0), np.tile([12.0, 10.0, 7.0], 4)
    with PybulletBackend(SimConfig(physics_dt=physics_dt, gravity=0.0, initial_base_height=1.0)) as sim:
        q_d = Q_STAND + 0.2
        sim.set_joint_command(q_d, np.zeros(N_JOINTS), np.zeros(N_JOINTS), kp, kd)
        steps = round(seconds / physics_dt)
        tail = []
        for k in range(steps):
            sim.step()
            if k >= steps - round(0.1 / physics_dt):
                truth = sim.ground_truth()
                tail.append(np.r_[np.abs(q_d - truth.q), np.abs(truth.qd)])
        return np.array(tail)


def test_table2_swing_gains_settle_at_the_default_physics_rate_and_ring_at_1khz():
    """The drives' explicit PD damps only while lambda_max(M_leg^-1 Kd) dt < 2 (about 2350 1/s for
    Table 2's swing kd on these legs): at 1 kHz (2.35) it is unstable, at 4 kHz (0.59) it settles."""
    settled = swing_step_response(SimConfig().physics_dt)
    assert settled[:, :N_JOINTS].max() < 0.02 and settled[:, N_JOINTS:].max() < 0.5, settled.max(axis=0)
    ringing = swing_step_response(DT_1KHZ)
    assert ringing[:, N_JOINTS:].max() > 2.0, ringing.max(axis=0)  # rad/s: a limit cycle (4.5 measured), not a hold


def _rpy_of_quat_xyzw(q):
    """Roll, pitch, yaw (ZYX) of a quaternion, written out (not pybullet's)."""
    x, y, z, w = q
    return np.array([np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
                     np.arcsin(np.clip(2 * (w * y - z * x), -1, 1)),
                     np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))])


def test_each_seed_starts_the_base_at_its_own_small_offset_and_it_stands_from_there():
    offsets = dict(initial_position_offset_m=0.004, initial_attitude_offset_rad=0.003)
    poses = []
    for seed in (0, 1, 2, 0):
        with PybulletBackend(SimConfig(physics_dt=DT_1KHZ, seed=seed, **offsets)) as sim:
            gt = sim.ground_truth()
            xy, rpy = gt.p_base_in_world[:2], _rpy_of_quat_xyzw(gt.quat_base_xyzw)
            assert np.all(np.abs(xy) <= 0.004) and np.all(np.abs(rpy) <= 0.003 + 1e-9), (xy, rpy)
            assert np.max(np.abs(xy)) > 1e-4 and np.max(np.abs(rpy)) > 1e-4  # drawn, not zero
            # every foot sphere clear of the ground, the lowest within the drop clearance (+ AABB margin)
            lowest_m = np.min(gt.p_feet_in_world[:, 2]) - FOOT_RADIUS
            assert 0.0 <= lowest_m < 0.002 + 0.003, lowest_m
            poses.append(np.concatenate([xy, rpy]))
            hold_stand(sim, 500)
            gt = sim.ground_truth()
            assert gt.p_base_in_world[2] > 0.25 and np.all(gt.foot_normal_force > 5.0)
    assert np.array_equal(poses[0], poses[3])  # the same seed, the same start
    assert min(np.max(np.abs(poses[i] - poses[j])) for i, j in ((0, 1), (0, 2), (1, 2))) > 1e-4
    with PybulletBackend(SimConfig(physics_dt=DT_1KHZ, seed=1)) as sim:  # no offset by default
        gt = sim.ground_truth()
        assert np.array_equal(gt.p_base_in_world[:2], [0.0, 0.0])
        assert np.allclose(gt.quat_base_xyzw, [0, 0, 0, 1], atol=1e-12)
