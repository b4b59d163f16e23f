"""Closed-form kinematics (Eq. 8-12) against pinocchio on the URDF."""
import os

import numpy as np
import pinocchio as pin
import pytest

from quad_stability import kinematics as kin
from quad_stability.legs import FOOT_RADIUS, N_LEGS, SIGN_X, SIGN_Y, LegGeometry, leg_slice
from quad_stability.robot_model import RobotModel

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
URDF_PATH = os.path.join(REPO_ROOT, "urdf", "quad_stability.urdf")
N_SAMPLES = 200
G = LegGeometry()


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load(URDF_PATH)


def random_q12(robot, rng, n=N_SAMPLES):
    return rng.uniform(robot.joint_lower, robot.joint_upper, size=(n, 12))


def quat_xyzw_to_matrix(quat_xyzw):
    x, y, z, w = quat_xyzw
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def test_foot_position_matches_pinocchio(robot):
    rng = np.random.default_rng(1)
    errors = [np.abs(kin.feet_positions_in_base(q) - robot.feet_positions_in_base(q)).max()
              for q in random_q12(robot, rng)]
    assert max(errors) < 1e-9


def test_foot_jacobian_matches_pinocchio(robot):
    rng = np.random.default_rng(2)
    errors = [np.abs(kin.feet_jacobians_in_base(q) - robot.feet_jacobians_in_base(q)).max()
              for q in random_q12(robot, rng)]
    assert max(errors) < 1e-9


def test_foot_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(3)
    step_rad = 1e-6
    for q12 in random_q12(robot, rng):
        for leg in range(N_LEGS):
            q_leg = q12[leg_slice(leg)]
            J_fd = np.zeros((3, 3))
            for k in range(3):
                dq = np.zeros(3)
                dq[k] = step_rad
                J_fd[:, k] = (kin.foot_position_in_base(q_leg + dq, leg)
                              - kin.foot_position_in_base(q_leg - dq, leg)) / (2 * step_rad)
            assert np.abs(J_fd - kin.foot_jacobian_in_base(q_leg, leg)).max() < 1e-6


def test_nominal_stance_quadrants_and_height(robot):
    q12 = kin.nominal_joint_positions(0.315)
    p_feet_in_base = kin.feet_positions_in_base(q12)
    np.testing.assert_allclose(p_feet_in_base, robot.feet_positions_in_base(q12), atol=1e-12)
    expected_signs = {0: (1, 1), 1: (1, -1), 2: (-1, -1), 3: (-1, 1)}  # LF, RF, RH, LH
    for leg, (sign_x, sign_y) in expected_signs.items():
        x, y, z = p_feet_in_base[leg]
        assert np.sign(x) == sign_x and np.sign(y) == sign_y
        assert z == pytest.approx(-(0.315 - FOOT_RADIUS), abs=1e-12)  # sphere centre over the ground
        # straight under the HFE axis
        assert x == pytest.approx(SIGN_X[leg] * G.l2, abs=1e-12)
        assert y == pytest.approx(SIGN_Y[leg] * (G.l1 + G.l3), abs=1e-12)
    assert np.all(q12 >= robot.joint_lower) and np.all(q12 <= robot.joint_upper)
    assert np.all(q12[2::3] > 0.0)  # knee behind


def test_inverse_of_forward_kinematics(robot):
    """IK(FK(q)) = q on the IK's branch: the foot below the HAA axis (down > 2 cm)."""
    rng = np.random.default_rng(4)
    n_checked, max_error = 0, 0.0
    for q12 in random_q12(robot, rng, n=5 * N_SAMPLES):
        q2, q3 = q12[1::3], q12[2::3]
        down = G.l4 * np.cos(q2) + G.l5 * np.cos(q2 + q3)  # Eq. 9's c1 factor
        if np.any(down < 0.02):
            continue
        q12_ik, reachable = kin.inverse_kinematics(kin.feet_positions_in_base(q12))
        assert reachable.all()
        max_error = max(max_error, np.abs(q12_ik - q12).max())
        n_checked += 1
    assert n_checked >= N_SAMPLES
    assert max_error < 1e-9


def test_forward_of_inverse_kinematics(robot):
    """FK(IK(p)) = p for every foot position the joint ranges reach, on either branch."""
    rng = np.random.default_rng(7)
    for q12 in random_q12(robot, rng):
        p_feet_in_base = kin.feet_positions_in_base(q12)
        q12_ik, reachable = kin.inverse_kinematics(p_feet_in_base)
        assert reachable.all()
        assert np.abs(kin.feet_positions_in_base(q12_ik) - p_feet_in_base).max() < 1e-12


@pytest.mark.parametrize("leg", range(N_LEGS))
def test_unreachable_targets_are_flagged_and_finite(leg):
    hip = G.hip_in_base(leg)
    hfe_in_base = hip + np.array([0.0, SIGN_Y[leg] * G.l3, 0.0])
    targets = {
        "too far below": G.nominal_foot_in_base(leg, 0.8),
        "too far forward": hfe_in_base + np.array([1.0, 0.0, -0.2]),
        "too close to the hip": G.nominal_foot_in_base(leg, 0.005),
        "inside the HAA cylinder": hip,
    }
    for name, p_target_in_base in targets.items():
        q_leg, reachable = kin.leg_inverse_kinematics(p_target_in_base, leg)
        assert not reachable, name
        assert np.all(np.isfinite(q_leg)), name
        assert np.all(np.abs(q_leg) <= np.pi), name
        assert 0.0 <= q_leg[2] <= np.pi, name  # knee branch kept
    # too far: the leg is straight and points at the target (the nearest reachable point)
    for name in ("too far below", "too far forward"):
        q_leg, _ = kin.leg_inverse_kinematics(targets[name], leg)
        p_foot_in_base = kin.foot_position_in_base(q_leg, leg)
        direction = (targets[name] - hfe_in_base) / np.linalg.norm(targets[name] - hfe_in_base)
        np.testing.assert_allclose(p_foot_in_base, hfe_in_base + (G.l4 + G.l5) * direction, atol=1e-9)


def test_feet_in_world_eq8_matches_pinocchio(robot):
    rng = np.random.default_rng(5)
    max_error = 0.0
    for q12 in random_q12(robot, rng):
        p_base_in_world = rng.uniform(-2.0, 2.0, size=3)
        quat_xyzw = rng.normal(size=4)
        quat_xyzw /= np.linalg.norm(quat_xyzw)
        R_world_from_base = quat_xyzw_to_matrix(quat_xyzw)
        q = robot.to_pinocchio_q(p_base_in_world, quat_xyzw, q12)
        pin.framesForwardKinematics(robot.model, robot.data, q)
        p_feet_pin = np.array([robot.data.oMf[f].translation for f in robot.foot_frame_ids])
        p_feet_eq8 = kin.feet_positions_in_world(p_base_in_world, R_world_from_base, q12)
        max_error = max(max_error, np.abs(p_feet_eq8 - p_feet_pin).max())
    assert max_error < 1e-9


def test_com_and_composite_inertia(robot):
    """CCRBA's inertia equals the parallel-axis sum over the bodies, about the CoM."""
    rng = np.random.default_rng(6)
    for q12 in random_q12(robot, rng, n=20):
        com_in_base = robot.com_in_base(q12)
        inertia = robot.composite_inertia_in_base(q12)
        pin.forwardKinematics(robot.model, robot.data, robot.to_pinocchio_q(np.zeros(3), (0, 0, 0, 1), q12))
        mass_sum, first_moment, inertia_sum = 0.0, np.zeros(3), np.zeros((3, 3))
        for j in range(1, robot.model.njoints):
            body, placement = robot.model.inertias[j], robot.data.oMi[j]
            c = placement.act(body.lever) - com_in_base
            R = placement.rotation
            inertia_sum += R @ body.inertia @ R.T + body.mass * (c @ c * np.eye(3) - np.outer(c, c))
            mass_sum += body.mass
            first_moment += body.mass * placement.act(body.lever)
        np.testing.assert_allclose(first_moment / mass_sum, com_in_base, atol=1e-12)
        np.testing.assert_allclose(inertia, inertia_sum, atol=1e-12)
        np.testing.assert_allclose(inertia, inertia.T, atol=1e-15)
        assert np.all(np.linalg.eigvalsh(inertia) > 0.0)


def test_world_frame_jacobian_and_inverse_kinematics(robot):
    import pinocchio as pin
    rng = np.random.default_rng(7)
    for _ in range(50):
        p_base = rng.uniform(-1.0, 1.0, 3)
        R = pin.rpy.rpyToMatrix(*rng.uniform(-0.4, 0.4, 3))
        q12 = kin.nominal_joint_positions() + rng.uniform(-0.2, 0.2, 12)
        p_world = kin.feet_positions_in_world(p_base, R, q12)
        q_back, reachable = kin.inverse_kinematics_in_world(p_world, p_base, R)
        assert reachable.all()
        np.testing.assert_allclose(q_back, q12, atol=1e-9)
        J_world = kin.feet_jacobians_in_world(R, q12)
        for leg in range(4):  # central differences of the world-frame foot position
            J_fd = np.zeros((3, 3))
            for k in range(3):
                dq = np.zeros(12)
                dq[3 * leg + k] = 1e-6
                J_fd[:, k] = (kin.feet_positions_in_world(p_base, R, q12 + dq)[leg]
                              - kin.feet_positions_in_world(p_base, R, q12 - dq)[leg]) / 2e-6
            np.testing.assert_allclose(J_world[leg], J_fd, atol=1e-6)


# -- the four-leg (batched) forms against the per-leg functions and pinocchio --

def per_leg_positions_and_jacobians(q12):
    p = np.array([kin.foot_position_in_base(q12[leg_slice(i)], i) for i in range(N_LEGS)])
    J = np.array([kin.foot_jacobian_in_base(q12[leg_slice(i)], i) for i in range(N_LEGS)])
    return p, J


def test_batched_positions_and_jacobians_equal_per_leg_and_pinocchio(robot):
    """Within the joint limits and far outside them (any angle): the same numbers bit for bit."""
    rng = np.random.default_rng(11)
    q_samples = np.vstack([random_q12(robot, rng), rng.uniform(-7.0, 7.0, size=(N_SAMPLES, 12))])
    for q12 in q_samples:
        p_leg, J_leg = per_leg_positions_and_jacobians(q12)
        p, J = kin.feet_positions_and_jacobians_in_base(q12)
        assert p.shape == (N_LEGS, 3) and J.shape == (N_LEGS, 3, 3)
        np.testing.assert_array_equal(p, p_leg)
        np.testing.assert_array_equal(J, J_leg)
        np.testing.assert_array_equal(kin.feet_positions_in_base(q12), p_leg)
        np.testing.assert_array_equal(kin.feet_jacobians_in_base(q12), J_leg)
        np.testing.assert_allclose(p, robot.feet_positions_in_base(q12), rtol=0, atol=1e-9)
        np.testing.assert_allclose(J, robot.feet_jacobians_in_base(q12), rtol=0, atol=1e-9)


def per_leg_inverse_kinematics(p_feet_in_base):
    out = [kin.leg_inverse_kinematics(p_feet_in_base[i], i) for i in range(N_LEGS)]
    return np.concatenate([q for q, _ in out]), np.array([r for _, r in out])


def assert_batched_ik_equals_per_leg(p_feet_in_base):
    q_leg, reachable_leg = per_leg_inverse_kinematics(p_feet_in_base)
    q12, reachable = kin.inverse_kinematics(p_feet_in_base)
    assert q12.shape == (12,) and reachable.dtype == bool
    np.testing.assert_array_equal(reachable, reachable_leg)
    # q3 may differ in the last bit: numpy squares an array exactly, a scalar through pow()
    np.testing.assert_allclose(q12, q_leg, rtol=0, atol=1e-14)  # NaN where the per-leg IK has NaN
    return q12, reachable


def test_batched_ik_equals_per_leg_and_inverts_pinocchio(robot):
    rng = np.random.default_rng(12)
    for q12 in random_q12(robot, rng):
        p_feet_in_base = robot.feet_positions_in_base(q12)
        q12_ik, reachable = assert_batched_ik_equals_per_leg(p_feet_in_base)
        assert reachable.all()
        np.testing.assert_allclose(robot.feet_positions_in_base(q12_ik), p_feet_in_base, rtol=0, atol=1e-9)


def test_batched_ik_of_unreachable_and_non_finite_targets_is_as_per_leg():
    """Each leg on its own case, mixed in one call: the clamping, the flags and the NaNs of
    leg_inverse_kinematics (a NaN target gives NaN joints and, as per leg, reachable True;
    the controller catches those)."""
    rng = np.random.default_rng(13)
    with np.errstate(all="ignore"):  # overflowing squares warn, per leg as batched
        for _ in range(300):
            p = rng.normal(scale=rng.choice([0.01, 0.1, 0.3, 1.0, 1e3]), size=(N_LEGS, 3))
            for leg in rng.choice(N_LEGS, size=rng.integers(0, 3), replace=False):
                hip = G.hip_in_base(leg)
                p[leg] = rng.choice([
                    hip,                                      # on the HAA axis: leg length 0
                    hip + [0.0, 0.0, -1e-9],                  # inside the HAA cylinder
                    G.nominal_foot_in_base(leg, 0.8),         # too far below
                    G.nominal_foot_in_base(leg, 0.005),       # too close to the hip
                    [np.nan, 0.0, -0.3], [0.0, np.inf, -0.3], [1e200, 0.0, -0.3], [0.0, 0.0, -np.inf],
                ])
            assert_batched_ik_equals_per_leg(p)
