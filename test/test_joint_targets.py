"""GrfController._joint_targets with the batched IK and joint-rate solve, against the
per-leg code it replaced (kept here as the reference: per-leg IK, np.linalg.lstsq with
rcond 1e-6 per leg), on random, unreachable, near-singular and non-finite cases."""
import numpy as np
import pytest

from quad_stability import kinematics
from quad_stability.controller import BaseState, GrfController, Reference, _least_squares_joint_rates
from quad_stability.legs import N_LEGS, leg_slice
from quad_stability.paths import share_path
from quad_stability.rotations import rpy_to_rotation, yaw_rotation
from quad_stability_sim.closed_loop import node_params

RCOND = 1e-6


def per_leg_lstsq(J_feet, v_feet):
    qd = np.zeros(12)
    for i in range(N_LEGS):
        if np.all(np.isfinite(J_feet[i])) and np.all(np.isfinite(v_feet[i])):
            qd[leg_slice(i)] = np.linalg.lstsq(J_feet[i], v_feet[i], rcond=RCOND)[0]
    return qd


def per_leg_joint_targets(base, ref, contact, q):
    """GrfController._joint_targets as it was before the batched version (commit 6eb34e5)."""
    R = base.R_world_from_base
    R_d = yaw_rotation(ref.yaw)
    p_targets = np.empty((N_LEGS, 3))
    v_targets = np.empty((N_LEGS, 3))
    for i in range(N_LEGS):
        if contact[i]:
            p_targets[i] = R_d.T @ (ref.p_feet_in_world[i] - ref.p_com_in_world)
            v_targets[i] = R_d.T @ (-ref.v_com_in_world)
        else:
            p_targets[i] = R.T @ (ref.p_feet_in_world[i] - base.p_com_in_world)
            v_targets[i] = R.T @ (ref.v_feet_in_world[i] - base.v_com_in_world)
    q_d = np.zeros(12)
    reachable = np.zeros(N_LEGS, dtype=bool)
    for i in range(N_LEGS):
        q_d[leg_slice(i)], reachable[i] = kinematics.leg_inverse_kinematics(p_targets[i], i)
    for i in range(N_LEGS):
        if not np.all(np.isfinite(q_d[leg_slice(i)])):
            q_d[leg_slice(i)] = q[leg_slice(i)]
            reachable[i] = False
    J_d = np.array([kinematics.foot_jacobian_in_base(q_d[leg_slice(i)], i) for i in range(N_LEGS)])
    return q_d, per_leg_lstsq(J_d, v_targets), reachable


def assert_rates_agree(qd, qd_ref):
    np.testing.assert_allclose(qd, qd_ref, rtol=1e-10, atol=1e-12)


def leg_jacobians_near_singular(rng, knee_rad):
    """Jacobians of random legs with the knee bent by knee_rad: singular (rank 2) at 0."""
    q12 = kinematics.nominal_joint_positions() + rng.uniform(-0.5, 0.5, 12)
    q12[2::3] = knee_rad
    return kinematics.feet_jacobians_in_base(q12)


def test_joint_rates_equal_per_leg_lstsq_random_and_near_singular():
    rng = np.random.default_rng(21)
    cases = []
    for _ in range(200):  # leg Jacobians in random configurations, and random 3 x 3 matrices
        cases.append(kinematics.feet_jacobians_in_base(rng.uniform(-3.0, 3.0, 12)))
        cases.append(rng.normal(size=(N_LEGS, 3, 3)))
    for knee_rad in (0.0, 1e-12, 1e-9, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2):  # round the rcond cut-off
        for _ in range(20):
            cases.append(leg_jacobians_near_singular(rng, knee_rad))
    rank_deficient = rng.normal(size=(N_LEGS, 3, 2)) @ rng.normal(size=(N_LEGS, 2, 3))
    cases += [rank_deficient, np.zeros((N_LEGS, 3, 3)), rank_deficient * (1.0 + 1e-7 * rng.normal(size=(N_LEGS, 3, 3)))]
    for J in cases:
        v = rng.normal(scale=rng.choice([1e-3, 1.0, 1e3]), size=(N_LEGS, 3))
        assert_rates_agree(_least_squares_joint_rates(J, v), per_leg_lstsq(J, v))


def test_joint_rates_of_non_finite_legs_are_zero_the_others_solved():
    rng = np.random.default_rng(22)
    J = kinematics.feet_jacobians_in_base(kinematics.nominal_joint_positions())
    v = rng.normal(size=(N_LEGS, 3))
    J[1, 2, 0], v[2, 1], J[3, 0, 0] = np.nan, np.inf, -np.inf
    qd = _least_squares_joint_rates(J, v)
    np.testing.assert_array_equal(qd[3:], 0.0)
    assert_rates_agree(qd, per_leg_lstsq(J, v))
    assert np.all(qd[:3] != 0.0)


@pytest.fixture(scope="module")
def controller():
    return GrfController(node_params(share_path("config", "tuned.yaml"))["grf_controller"], np.full(12, 30.0))


def random_inputs(rng, scale_m):
    """Base state and reference around the nominal stand; scale_m > 0.3 makes targets unreachable."""
    q = kinematics.nominal_joint_positions() + rng.uniform(-0.3, 0.3, 12)
    p_com = np.array([0.0, 0.0, 0.315]) + rng.normal(scale=0.02, size=3)
    base = BaseState(p_com, rng.normal(scale=0.3, size=3), rpy_to_rotation(rng.uniform(-0.3, 0.3, 3)),
                     rng.normal(scale=0.5, size=3))
    p_feet = kinematics.feet_positions_in_world(p_com, np.eye(3), kinematics.nominal_joint_positions())
    ref = Reference(p_com + rng.normal(scale=0.02, size=3), rng.normal(scale=0.3, size=3), rng.uniform(-3, 3),
                    rng.normal(), p_feet + rng.normal(scale=scale_m, size=(N_LEGS, 3)),
                    rng.normal(scale=0.5, size=(N_LEGS, 3)))
    return base, ref, rng.random(N_LEGS) < 0.6, q


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow and NaN on the way are expected
def test_joint_targets_equal_the_per_leg_code(controller):
    rng = np.random.default_rng(23)
    n_unreachable = n_unresolved = 0
    for trial in range(600):
        base, ref, contact, q = random_inputs(rng, scale_m=[0.01, 0.05, 0.3, 1.0][trial % 4])
        if trial % 5 == 0:  # a corrupted estimate or reference (non-finite, or finite and absurd)
            target = rng.choice(["base.p_com_in_world", "base.v_com_in_world", "ref.p_feet_in_world",
                                 "ref.v_feet_in_world", "ref.v_com_in_world", "base.R_world_from_base"])
            obj, name = (base if target.startswith("base") else ref), target.split(".")[1]
            value = np.array(getattr(obj, name), float)
            value.flat[rng.integers(value.size)] = rng.choice([np.nan, np.inf, -np.inf, 1e200])
            setattr(obj, name, value)
        q_d, qd_d, reachable = controller._joint_targets(base, ref, contact, q)
        q_d_ref, qd_d_ref, reachable_ref = per_leg_joint_targets(base, ref, contact, q)
        np.testing.assert_array_equal(reachable, reachable_ref)
        np.testing.assert_allclose(q_d, q_d_ref, rtol=0, atol=1e-14)
        assert_rates_agree(qd_d, qd_d_ref)
        n_unreachable += int(np.count_nonzero(~reachable))
        n_unresolved += int(np.count_nonzero(q_d == q))
    assert n_unreachable > 100 and n_unresolved > 10  # the cases were met
