"""GrfController.compute (Eq. 15-25) on hand-checked states, against an oracle that shares none
of the controller's code: rotations written out here, the feet from the URDF through pinocchio,
the wrench of the forces by pinocchio's Force / SE3 algebra, and Eq. 17-23 solved by quadprog."""
import functools
import math

import numpy as np
import pinocchio as pin
import pytest
import quadprog

from quad_stability.controller import BaseState, GrfController, Reference
from quad_stability.grf_qp import EPS_ABS
from quad_stability.kinematics import nominal_joint_positions
from quad_stability.params import resolve
from quad_stability.robot_model import RobotModel
from test_grf_qp import wrench_by_pinocchio  # the oracle of Eq. 16's A f

G = 9.81
HEIGHT_M = 0.315
FORCE_TOL_N = 1e-5  # ProxQP (eps_abs 1e-7, grf_qp.EPS_ABS) against quadprog


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@functools.lru_cache(maxsize=None)
def robot():
    return RobotModel.load()


def paper_params(**overrides):
    """Table 2's controller (params.py defaults): kp 50, kd 10, m 10.5 kg, S, W, delta 10."""
    return resolve("grf_controller", overrides)


def make_controller(**overrides):
    return GrfController(paper_params(**overrides), robot().effort_limit)


Q_STAND = nominal_joint_positions(HEIGHT_M)
P_BASE = np.array([0.0, 0.0, HEIGHT_M])


def feet_from_com(R):
    """CoM (the base origin, as the controller takes it) -> foot centres, world frame, by the URDF."""
    quat_xyzw = pin.Quaternion(R).coeffs()
    return robot().feet_positions_in_world(P_BASE, quat_xyzw, Q_STAND) - P_BASE


def oracle_forces(p, r_feet, b):
    """Eq. 17-23 with every foot in stance, written from the paper: min (A f - b)^T S (A f - b) +
    delta f^T W f over the friction pyramid and fz_min <= fz <= fz_max; A's columns are the
    wrenches of unit forces (pinocchio). Solved by quadprog."""
    A = np.column_stack([wrench_by_pinocchio([r], [e]) for r in r_feet for e in np.eye(3)])
    S = np.diag(p["qp_S"])
    W = np.diag(np.tile(p["qp_W_leg"], 4))
    H = 2.0 * (A.T @ S @ A + p["qp_delta"] * W)
    rows, rhs = [], []
    mu = p["friction_mu"]
    for leg in range(4):
        x, y, z = np.eye(12)[3 * leg:3 * leg + 3]
        rows += [z, -z, mu * z - x, mu * z + x, mu * z - y, mu * z + y]  # each row . f >= rhs
        rhs += [p["fz_min_N"], -p["fz_max_N"], 0.0, 0.0, 0.0, 0.0]
    f = quadprog.solve_qp(H, 2.0 * A.T @ S @ b, np.array(rows).T, np.array(rhs), 0)[0]
    return f.reshape(4, 3)


def standing_reference(yaw, v_com=(0.0, 0.0, 0.0)):
    return Reference(P_BASE.copy(), np.array(v_com, float), yaw, 0.0, feet_from_com(rot_z(yaw)) + P_BASE,
                     np.zeros((4, 3)))


ALL_STANCE = np.ones(4, bool)


def test_standing_level_at_the_reference_shares_the_weight_equally():
    p = paper_params()
    c = make_controller()
    out = c.compute(BaseState(P_BASE.copy(), np.zeros(3), np.eye(3), np.zeros(3)), Q_STAND, np.zeros(12),
                    ALL_STANCE, standing_reference(0.0))
    m = p["mass_kg"]
    np.testing.assert_allclose(out.wrench_d, [0.0, 0.0, m * G, 0.0, 0.0, 0.0], atol=1e-12)
    # four symmetric feet, no moment asked: fz minimises S_z (4 fz - m g)^2 + 4 delta W_z fz^2
    S_z, W_z, delta = p["qp_S"][2], p["qp_W_leg"][2], p["qp_delta"]
    fz = S_z * m * G / (4.0 * S_z + delta * W_z)
    np.testing.assert_allclose(out.f_world, np.tile([0.0, 0.0, fz], (4, 1)), atol=1e-6)
    # Eq. 25 with pinocchio's foot Jacobians: tau = -J^T f, the leg pushes the ground with -f
    J = robot().feet_jacobians_in_base(Q_STAND)
    np.testing.assert_allclose(out.tau_ff, np.concatenate([-J[i].T @ out.f_world[i] for i in range(4)]), atol=1e-9)
    assert not out.inputs_limited and out.qp.ok


def test_known_yaw_with_a_velocity_error_pushes_along_the_world_axis():
    """Heading 90 degrees (base x = world y), 0.1 m/s too slow along world x."""
    p = paper_params()
    c = make_controller()
    R = rot_z(math.pi / 2)
    out = c.compute(BaseState(P_BASE.copy(), np.zeros(3), R, np.zeros(3)), Q_STAND, np.zeros(12), ALL_STANCE,
                    standing_reference(math.pi / 2, v_com=(0.1, 0.0, 0.0)))
    m, kd = p["mass_kg"], p["kd_com"][0]
    b = np.array([m * kd * 0.1, 0.0, m * G, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(out.wrench_d, b, atol=1e-12)
    r_feet = feet_from_com(R)
    np.testing.assert_allclose(out.f_world, oracle_forces(p, r_feet, b), atol=FORCE_TOL_N)
    assert out.f_world[:, 0].sum() > 0.5 * m * kd * 0.1  # along world x, i.e. the base's -y
    assert (out.f_world.sum(axis=0) @ R)[1] < 0.0


def test_known_tilt_and_yaw_ask_for_the_righting_moment():
    """Rolled 0.1 rad about its own x, heading 30 degrees, the reference level at that heading:
    Eq. 15 asks omega_dot = -kp 0.1 about world x, Eq. 16 I_world = R I R^T times it."""
    p = paper_params()
    c = make_controller()
    yaw, roll = math.radians(30.0), 0.1
    R = rot_z(yaw) @ rot_x(roll)
    out = c.compute(BaseState(P_BASE.copy(), np.zeros(3), R, np.zeros(3)), Q_STAND, np.zeros(12), ALL_STANCE,
                    standing_reference(yaw))
    I_world = R @ np.diag(p["inertia_diag"]) @ R.T
    b = np.concatenate([[0.0, 0.0, p["mass_kg"] * G], I_world @ [-p["kp_base"][0] * roll, 0.0, 0.0]])
    np.testing.assert_allclose(out.wrench_d, b, atol=1e-12)
    # (with Table 2's S and delta the optimum gives up the roll moment: +0.86 N m of the -2.5 asked;
    # the next test, with a small delta, checks the moment the forces give)
    np.testing.assert_allclose(out.f_world, oracle_forces(p, feet_from_com(R), b), atol=FORCE_TOL_N)


def test_a_yaw_error_across_the_seam_is_the_short_way_round():
    p = paper_params()
    c = make_controller()
    R = rot_z(-math.pi + 0.05)
    out = c.compute(BaseState(P_BASE.copy(), np.zeros(3), R, np.zeros(3)), Q_STAND, np.zeros(12), ALL_STANCE,
                    standing_reference(math.pi - 0.05))
    # -0.1 rad, not 2 pi - 0.1; the inertia about world z is I_zz at any heading
    np.testing.assert_allclose(out.wrench_d[3:], [0.0, 0.0, p["inertia_diag"][2] * p["kp_base"][2] * -0.1], atol=1e-9)


def test_implausible_errors_are_limited_before_the_qp():
    """2 m off along x and 1e6 m/s along y (params.py: 0.5 m, 3 m/s), a 1.3 rad roll (1 rad)."""
    from quad_stability.params import MAX_COM_POSITION_ERROR_M, MAX_COM_VELOCITY_ERROR_M_S, MAX_ORIENTATION_ERROR_RAD
    p = paper_params()
    c = make_controller()
    roll = 1.3
    base = BaseState(P_BASE - [2.0, 0.0, 0.0], np.array([0.0, -1e6, 0.0]), rot_x(roll), np.zeros(3))
    out = c.compute(base, Q_STAND, np.zeros(12), ALL_STANCE, standing_reference(0.0))
    m = p["mass_kg"]
    I_xx = p["inertia_diag"][0]  # roll only: world x is the base's x
    expected = [m * p["kp_com"][0] * MAX_COM_POSITION_ERROR_M, m * p["kd_com"][1] * MAX_COM_VELOCITY_ERROR_M_S, m * G,
                I_xx * p["kp_base"][0] * -MAX_ORIENTATION_ERROR_RAD, 0.0, 0.0]
    np.testing.assert_allclose(out.wrench_d, expected, atol=1e-9)
    assert out.inputs_limited and out.qp.ok


def test_the_wrench_is_limited_to_what_the_feet_can_give():
    """The largest gains and mass params.py allows, errors at their limits: the wrench asked of the QP
    is cut to 4 fz_max per force component and that times MAX_FOOT_LEVER_ARM_M per moment."""
    from quad_stability.params import MAX_FOOT_LEVER_ARM_M
    c = make_controller(mass_kg=200.0, kp_com=[5000.0] * 3, kd_com=[500.0] * 3, kp_base=[5000.0] * 3,
                        kd_base=[500.0] * 3, inertia_diag=[100.0] * 3)
    fz_max = paper_params()["fz_max_N"]
    base = BaseState(P_BASE - [1.0, -1.0, 1.0], np.array([-5.0, 5.0, -5.0]), rot_x(0.5), np.array([0.0, -20.0, 0.0]))
    out = c.compute(base, Q_STAND, np.zeros(12), ALL_STANCE, standing_reference(0.0))
    limit = 4 * fz_max
    np.testing.assert_allclose(out.wrench_d, [limit, -limit, limit, -limit * MAX_FOOT_LEVER_ARM_M,
                                              limit * MAX_FOOT_LEVER_ARM_M, 0.0], atol=1e-9)
    assert out.inputs_limited and out.qp.ok


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_the_forces_give_the_wrench_they_were_asked_for_when_it_is_reachable(yaw):
    """A small delta (1e-3): the QP then meets a reachable wrench to ~1e-3; pinocchio sums what the
    forces give about the CoM. Tilted, off the reference, too slow and rolling: every row of b used."""
    p = paper_params(qp_delta=1e-3)
    c = make_controller(qp_delta=1e-3)
    R = rot_z(yaw) @ rot_x(0.05)
    ref = standing_reference(yaw, v_com=(0.05, -0.03, 0.0))
    out = c.compute(BaseState(P_BASE - [0.01, 0.0, 0.005], np.zeros(3), R, np.array([0.1, 0.0, 0.0])), Q_STAND,
                    np.zeros(12), ALL_STANCE, ref)
    assert out.qp.ok, out.qp.status
    assert np.all(np.abs(out.wrench_d[[0, 1, 3]]) > 0.3)  # a real force and roll moment asked
    np.testing.assert_allclose(wrench_by_pinocchio(feet_from_com(R), out.f_world), out.wrench_d, atol=0.01)
    # so small a delta leaves H's smallest eigenvalue at 2 delta W_min = 4e-4: the solver's residual
    # (grf_qp.EPS_ABS, 1e-7) allows forces 2.5e-4 N off the optimum (measured up to 8e-5)
    np.testing.assert_allclose(out.f_world, oracle_forces(p, feet_from_com(R), out.wrench_d),
                               atol=EPS_ABS / (2 * 1e-3 * min(p["qp_W_leg"])))
