"""Property-based tests of the ROS-free core (hypothesis).

The requirement: random states, commands and contact patterns never give NaN
or torques past the limits. Every strategy is built from the real parameter
files (config/tuned.yaml and config/paper.yaml, as the nodes read them) and
the URDF's joint and effort limits. Runs are derandomized, so they repeat.
"""
import functools
import itertools
import math
import os

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from quad_stability.com_plan import QuinticTrajectory, com_target, nearest_target, signed_distance_to_polygon
from quad_stability.command import CommandFilter
from quad_stability.controller import BaseState, GrfController, Reference
from quad_stability.estimator import LegOdometry
from quad_stability.gait_scheduler import GaitScheduler, patterns_from_params
from quad_stability import grf_qp as grf_qp_module
from quad_stability.grf_qp import GrfQp
from quad_stability.legs import FOOT_RADIUS, N_LEGS, LegGeometry
from quad_stability.robot_model import RobotModel
from quad_stability.rotations import rpy_to_rotation
from quad_stability.state_machine import LocomotionPlanner
from quad_stability_sim.closed_loop import node_params

CONFIG_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "config")
PARAM_FILES = ("tuned", "paper")
ALL_CONTACTS = list(itertools.product((False, True), repeat=N_LEGS))  # the 16 patterns
MAX_TILT_RAD = 0.5
FORCE_TOL_N = 1e-5  # constraint slack of the QP (ProxQP eps_abs is 1e-7; forces are ~100 N)


def deterministic(n):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None)


@functools.lru_cache(maxsize=None)
def params(name):
    return node_params(os.path.join(CONFIG_DIR, f"{name}.yaml"))


@functools.lru_cache(maxsize=None)
def robot():
    return RobotModel.load()


@functools.lru_cache(maxsize=None)
def controller(name, qp_max_iter=None):
    """One controller per parameter file, kept across examples (the QP warm-starts as in a run)."""
    c = GrfController(params(name)["grf_controller"], robot().effort_limit)
    if qp_max_iter is not None:
        c.qp.solver_settings.max_iter = qp_max_iter
    return c


# --- strategies -------------------------------------------------------------------------------

def floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def vec(lo, hi, n=3):
    return st.lists(floats(lo, hi), min_size=n, max_size=n).map(np.array)


def tilted_rotation():
    """R_world_from_base with roll and pitch up to MAX_TILT_RAD, any yaw."""
    tilt = floats(-MAX_TILT_RAD, MAX_TILT_RAD)
    return st.tuples(tilt, tilt, floats(-math.pi, math.pi)).map(rpy_to_rotation)


def joint_positions():
    """q (12,) rad within the URDF limits."""
    m = robot()
    return st.tuples(*(floats(lo, hi) for lo, hi in zip(m.joint_lower, m.joint_upper))).map(np.array)


def joint_velocities():
    """qd (12,) rad/s up to twice the URDF velocity limits (a measurement may overshoot)."""
    return st.tuples(*(floats(-2 * v, 2 * v) for v in robot().velocity_limit)).map(np.array)


def base_states():
    return st.builds(BaseState, p_com_in_world=st.tuples(floats(-5, 5), floats(-5, 5), floats(0.1, 0.5)).map(np.array),
                     v_com_in_world=vec(-2, 2), R_world_from_base=tilted_rotation(), omega_in_world=vec(-5, 5))


# Foot centres of the nominal stance under a base at Table 2's H_d = 0.315 m.
NOMINAL_FEET_IN_BASE = np.array([LegGeometry().nominal_foot_in_base(i, 0.315 - FOOT_RADIUS) for i in range(N_LEGS)])


@st.composite
def references(draw, base):
    """A planner-like reference near the measured base: CoM within 0.2 m, feet within 0.3 m of
    the nominal stance under the desired base (far enough to be unreachable at times)."""
    p_com_d = np.array(base.p_com_in_world[:2].tolist() + [0.0]) + draw(vec(-0.2, 0.2))
    p_com_d[2] = draw(floats(0.15, 0.40))
    yaw_d = draw(floats(-math.pi, math.pi))
    feet_offsets = draw(st.lists(vec(-0.3, 0.3), min_size=N_LEGS, max_size=N_LEGS))
    p_feet = p_com_d + NOMINAL_FEET_IN_BASE @ rpy_to_rotation((0.0, 0.0, yaw_d)).T + np.array(feet_offsets)
    v_feet = np.array(draw(st.lists(vec(-2, 2), min_size=N_LEGS, max_size=N_LEGS)))
    return Reference(p_com_d, draw(vec(-1, 1)), yaw_d, draw(floats(-1, 1)), p_feet, v_feet)


@st.composite
def control_inputs(draw):
    base = draw(base_states())
    return base, draw(joint_positions()), draw(joint_velocities()), draw(references(base))


# --- GrfController.compute --------------------------------------------------------------------

def assert_torque_safe(tau, limit):
    assert tau.shape == (12,)
    assert np.all(np.isfinite(tau)), tau
    assert np.all(np.abs(tau) <= limit), (tau, limit)


def assert_forces_admissible(f_world, contact, p):
    """Ground-on-foot forces: finite, zero on swing legs, fz bounds, friction pyramid."""
    assert np.all(np.isfinite(f_world)), f_world
    assert np.all(f_world[~contact] == 0.0), f_world
    fz = f_world[contact, 2]
    assert np.all(fz >= p["fz_min_N"] - FORCE_TOL_N) and np.all(fz <= p["fz_max_N"] + FORCE_TOL_N), fz
    cone = p["friction_mu"] * fz + FORCE_TOL_N
    assert np.all(np.abs(f_world[contact, :2]) <= cone[:, None]), f_world


@pytest.mark.parametrize("contact", ALL_CONTACTS, ids=lambda c: "".join("S" if s else "-" for s in c))
@pytest.mark.parametrize("param_file", PARAM_FILES)
@deterministic(12)
@given(inputs=control_inputs())
def test_controller_torques_are_finite_and_within_the_effort_limits(param_file, contact, inputs):
    base, q, qd, ref = inputs
    contact = np.array(contact)
    c = controller(param_file)
    out = c.compute(base, q, qd, contact, ref)
    assert_torque_safe(out.tau, c.effort_limit)
    for name in ("tau_ff", "tau_fb", "q_d", "qd_d"):
        assert np.all(np.isfinite(getattr(out, name))), name
    assert_forces_admissible(out.f_world, contact, params(param_file)["grf_controller"])
    # Eq. 24: unsaturated joints get exactly tau_ff + tau_fb; swing legs get no feedforward.
    unsaturated = ~out.saturated
    np.testing.assert_array_equal(out.tau[unsaturated], (out.tau_ff + out.tau_fb)[unsaturated])
    assert np.all(out.tau_ff[np.repeat(~contact, 3)] == 0.0)


@pytest.mark.parametrize("param_file", PARAM_FILES)
@deterministic(60)
@given(inputs=control_inputs(), contact=st.sampled_from(ALL_CONTACTS))
def test_controller_with_a_failing_qp_falls_back_to_finite_bounded_torques(param_file, inputs, contact):
    """One ProxQP iteration never reaches eps_abs: every tick takes the fallback forces."""
    base, q, qd, ref = inputs
    contact = np.array(contact)
    c = controller(param_file, qp_max_iter=1)
    out = c.compute(base, q, qd, contact, ref)
    assert not out.qp.ok and out.qp.fallback, out.qp.status
    assert_torque_safe(out.tau, c.effort_limit)
    assert_forces_admissible(out.f_world, contact, params(param_file)["grf_controller"])


BASE_FIELDS = ["p_com_in_world", "v_com_in_world", "R_world_from_base", "omega_in_world"]
NOMINAL_Q = np.tile([0.0, 0.0, 1.0], N_LEGS)

# The shrunk counterexample of the bug fixed in GrfController._joint_targets: a NaN in the
# estimate made the swing legs' IK NaN and np.linalg.lstsq raised LinAlgError.
NAN_ESTIMATE_EXAMPLE = dict(
    inputs=(BaseState(np.array([0.0, 0.0, 0.5]), np.zeros(3), np.eye(3), np.zeros(3)), NOMINAL_Q, np.zeros(12),
            Reference(np.array([0.0, 0.0, 0.25]), np.zeros(3), 0.0, 0.0,
                      np.array([[0.19, 0.111, -0.045], [0.19, -0.111, -0.045],
                                [-0.19, -0.111, -0.045], [-0.19, 0.111, -0.045]]), np.zeros((N_LEGS, 3)))),
    contact=(False, False, False, False), field="p_com_in_world", index=0, bad_value=math.nan)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # NaN and overflow on the way are expected
@pytest.mark.parametrize("param_file", PARAM_FILES)
@deterministic(60)
@given(inputs=control_inputs(), contact=st.sampled_from(ALL_CONTACTS), field=st.sampled_from(BASE_FIELDS),
       index=st.integers(0, 8), bad_value=st.sampled_from([math.nan, math.inf, -math.inf]))
@example(**NAN_ESTIMATE_EXAMPLE)
# Huge but finite, so the node's isfinite check lets it in: R^T p overflows in the swing legs' IK
# (the same LinAlgError). Huge p, v and omega: test_controller_tick_is_bounded_... below.
@example(**dict(NAN_ESTIMATE_EXAMPLE, field="R_world_from_base", index=4, bad_value=1e300))
def test_controller_with_a_corrupted_base_state_still_gives_finite_bounded_torques(
        param_file, inputs, contact, field, index, bad_value):
    """A corrupted estimate (the QP refuses it: NON_FINITE_INPUT) must not reach the motors as
    NaN, nor stop the tick."""
    base, q, qd, ref = inputs
    corrupted = np.array(getattr(base, field), float)
    corrupted.flat[index % corrupted.size] = bad_value
    base = BaseState(**dict(vars(base), **{field: corrupted}))
    c = controller(param_file)
    out = c.compute(base, q, qd, np.array(contact), ref)
    assert_torque_safe(out.tau, c.effort_limit)
    for name in ("f_world", "q_d", "qd_d"):  # all three are published
        assert np.all(np.isfinite(getattr(out, name))), name


# The tick's budget: ProxQP's inner iterations (QpResult.iterations) at most this many; at
# about 9 us of CPU each (3 ms when every one is spent), a tick stays within a few ms.
QP_ITERATION_BUDGET = 400


def huge():
    """Finite floats up to the largest double, either sign, often far beyond anything physical."""
    return st.one_of(floats(-1e300, 1e300), st.sampled_from([1e6, -1e6, 1e12, 1e300, -1.7e308, 1.7e308]),
                     floats(-10, 10))


def huge_vec(n=3):
    return st.lists(huge(), min_size=n, max_size=n).map(np.array)


@st.composite
def extreme_control_inputs(draw):
    """A proper rotation and joints within their limits; every other estimate and reference huge at will."""
    base = BaseState(draw(huge_vec()), draw(huge_vec()), draw(tilted_rotation()), draw(huge_vec()))
    ref = Reference(draw(huge_vec()), draw(huge_vec()), draw(huge()), draw(huge()),
                    np.array(draw(st.lists(huge_vec(), min_size=N_LEGS, max_size=N_LEGS))),
                    np.array(draw(st.lists(huge_vec(), min_size=N_LEGS, max_size=N_LEGS))))
    return base, draw(joint_positions()), draw(joint_velocities()), ref


def velocity_error_example(v_error_m_s):
    """Standing at the reference, the estimate's velocity off by v_error_m_s along x (the issue's 1e6 m/s)."""
    base, q, qd, ref = NAN_ESTIMATE_EXAMPLE["inputs"]
    return dict(inputs=(BaseState(ref.p_com_in_world, np.array([v_error_m_s, 0.0, 0.0]), np.eye(3), np.zeros(3)),
                        q, qd, ref), contact=(True,) * N_LEGS)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow in the IK of absurd foot targets is expected
@pytest.mark.parametrize("param_file", PARAM_FILES)
@deterministic(80)
@given(inputs=extreme_control_inputs(), contact=st.sampled_from(ALL_CONTACTS[1:]))
@example(**velocity_error_example(1e6))
@example(**velocity_error_example(-1e300))
def test_controller_tick_is_bounded_for_extreme_but_finite_inputs(param_file, inputs, contact):
    """Huge but finite estimates and references: the errors and the wrench are limited before the
    QP, so ProxQP solves it within its iteration bound, and the bound is the tick's budget."""
    base, q, qd, ref = inputs
    contact = np.array(contact)
    c = controller(param_file)
    assert c.qp.iteration_bound <= QP_ITERATION_BUDGET
    out = c.compute(base, q, qd, contact, ref)
    assert out.qp.iterations <= c.qp.iteration_bound, out.qp
    assert out.qp.ok, out.qp.status  # the limited wrench is one it can solve
    assert np.all(np.abs(out.wrench_d) <= c.max_wrench)
    assert_torque_safe(out.tau, c.effort_limit)
    assert_forces_admissible(out.f_world, contact, params(param_file)["grf_controller"])


@pytest.mark.parametrize("param_file", PARAM_FILES)
@deterministic(60)
@given(data=st.data(), exponent=floats(0, 300), sign=vec(-1, 1, 6))
def test_grf_qp_on_any_finite_wrench_stops_within_its_iteration_bound(param_file, data, exponent, sign):
    """The QP alone, on wrenches up to 1e300 (the controller never passes these): a solve ends
    within MAX_ITER * (MAX_ITER_IN + 1) inner iterations, solved or flagged, with admissible forces."""
    p = params(param_file)["grf_controller"]
    r_feet, contact, _ = data.draw(qp_inputs(p["mass_kg"]))
    b = sign * 10.0 ** exponent
    qp = grf_qp(param_file, True)
    assert qp.iteration_bound == grf_qp_module.MAX_ITER * (grf_qp_module.MAX_ITER_IN + 1) <= QP_ITERATION_BUDGET
    result = qp.solve(r_feet, contact, b)
    assert result.iterations <= qp.iteration_bound, result
    assert result.ok or (result.fallback and result.status == "PROXQP_MAX_ITER_REACHED"), result.status
    assert_forces_admissible(result.f_world, contact, p)


@pytest.mark.parametrize("param_file", PARAM_FILES)
@deterministic(100)
@given(qd=st.lists(st.floats(), min_size=12, max_size=12).map(np.array))
@example(qd=np.array([math.nan, math.inf, -math.inf, 1e308] + [0.0] * 8))
def test_safe_torque_is_finite_bounded_and_damping(param_file, qd):
    c = controller(param_file)
    tau = c.safe_torque(qd)
    assert_torque_safe(tau, c.effort_limit)
    finite = np.isfinite(qd)
    assert np.all(np.sign(tau[finite]) * np.sign(qd[finite]) <= 0.0)  # damping never pushes the joint along
    assert np.all(tau[np.isnan(qd)] == 0.0)


# --- the GRF QP alone -------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def grf_qp(name, eco):
    p = params(name)["grf_controller"]
    return GrfQp(S_diag=p["qp_S"], W_leg_diag=p["qp_W_leg"], delta=p["qp_delta"], mu=p["friction_mu"],
                 fz_min=p["fz_min_N"], fz_max=p["fz_max_N"], eco=eco, regularization=p["qp_regularization"])


@st.composite
def qp_inputs(draw, mass_kg):
    """CoM -> foot vectors of a (tilted) stance, a stance set with >= 1 leg, and a wrench b of
    Eq. 16 such as Eq. 15's PD asks for (|a| <= 20 m/s^2 around gravity, |tau| <= 30 N m)."""
    R = draw(tilted_rotation())
    offsets = np.array(draw(st.lists(vec(-0.1, 0.1), min_size=N_LEGS, max_size=N_LEGS)))
    r_feet_in_world = (NOMINAL_FEET_IN_BASE + offsets) @ R.T
    contact = np.array(draw(st.sampled_from(ALL_CONTACTS[1:])))
    a = draw(vec(-20, 20))
    b = np.concatenate([mass_kg * (a + [0.0, 0.0, 9.81]), draw(vec(-30, 30))])
    return r_feet_in_world, contact, b


@pytest.mark.parametrize("eco", [True, False], ids=["eco", "no_eco"])
@pytest.mark.parametrize("param_file", PARAM_FILES)
@deterministic(150)
@given(data=st.data())
def test_grf_qp_forces_respect_the_cone_the_bounds_and_the_swing_legs(param_file, eco, data):
    p = params(param_file)["grf_controller"]
    r_feet, contact, b = data.draw(qp_inputs(p["mass_kg"]))
    result = grf_qp(param_file, eco).solve(r_feet, contact, b)
    # The problem is feasible by construction (fz = fz_min, fxy = 0), so the solver must solve it.
    assert result.ok, result.status
    assert result.f_world.shape == (N_LEGS, 3)
    assert_forces_admissible(result.f_world, contact, p)


# --- CommandFilter ----------------------------------------------------------------------------

any_float = st.one_of(floats(-3, 3), st.floats(), st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308]))


@st.composite
def command_params(draw):
    """The two files' limits, or any values in params.py's allowed ranges."""
    from_file = draw(st.sampled_from(PARAM_FILES + ("random",)))
    if from_file != "random":
        return params(from_file)["com_planner"]
    return {"max_vx": draw(floats(0, 2)), "max_vy": draw(floats(0, 2)), "max_wz": draw(floats(0, 4)),
            "max_linear_accel": draw(floats(0.01, 20)), "max_yaw_accel": draw(floats(0.01, 50)),
            "cmd_timeout_s": draw(floats(0.05, 60))}


# One event: (time step s, may go back a little; a new command or None; standing).
command_events = st.lists(st.tuples(floats(-0.05, 2.0), st.none() | st.tuples(any_float, any_float, any_float),
                                    st.booleans()), min_size=1, max_size=40)


@deterministic(300)
@given(p=command_params(), events=command_events, t0=floats(-1e6, 1e6))
def test_command_filter_output_is_finite_clamped_and_ramped(p, events, t0):
    f = CommandFilter.from_params(p)
    limits = np.array([p["max_vx"], p["max_vy"], p["max_wz"]])
    accel = np.array([p["max_linear_accel"], p["max_linear_accel"], p["max_yaw_accel"]])
    t, t_prev, previous = t0, None, np.zeros(3)
    for dt, cmd, standing in events:
        t += dt
        if cmd is not None:
            f.set(t, *cmd)
        out = f.update(t, standing=standing)
        assert np.all(np.isfinite(out)), out
        assert np.all(np.abs(out) <= limits), (out, limits)
        step_s = 0.0 if t_prev is None else max(t - t_prev, 0.0)
        # Ramp: no faster than the acceleration limits (a rounding error of slack).
        assert np.all(np.abs(out - previous) <= accel * step_s + 1e-12), (out, previous, step_s)
        t_prev, previous = t, out


# --- LocomotionPlanner.update -----------------------------------------------------------------

def planner_params(name, scheme, rule):
    p = dict(params(name)["com_planner"], scheme=scheme, com_target_rule=rule)
    if scheme == "asynchronous":
        p["walk_duty"] = 0.85  # the asynchronous scheme needs a four-leg support window
    return p


# A segment of the run: (duration s, requested gait, (vx, vy, wz) as a fraction of the limits).
segments = st.lists(st.tuples(floats(0.1, 1.5), st.sampled_from(["walk", "trot", "stand"]), vec(-1, 1)),
                    min_size=1, max_size=3)


def assert_plan_finite(plan):
    for name in ("p_com_d", "v_com_d", "a_com_d", "p_feet_d", "v_feet_d", "a_feet_d", "triangle", "footholds"):
        assert np.all(np.isfinite(getattr(plan, name))), (name, getattr(plan, name))
    assert math.isfinite(plan.yaw_d) and math.isfinite(plan.yaw_rate_d)
    assert np.all(np.isfinite(plan.com_target.p_xy)) and np.all(np.isfinite(plan.com_target.direction))


@pytest.mark.parametrize("scheme,rule", [("synchronous", "paper"), ("synchronous", "nearest"),
                                         ("asynchronous", "paper"), ("none", "nearest")])
@pytest.mark.parametrize("param_file", PARAM_FILES)
@deterministic(6)
@given(run=segments, dt=st.sampled_from([0.002, 0.01, 0.037]), seed=st.integers(0, 2**32 - 1),
       t0=floats(0, 100), yaw0=floats(-math.pi, math.pi))
def test_planner_gives_a_finite_plan_for_random_states_and_commands(param_file, scheme, rule, run, dt, seed, t0,
                                                                     yaw0):
    """Ticks through gait switches with commands within the limits; the measured CoM, its
    velocity and the feet scatter around the plan (seeded noise, per tick)."""
    p = planner_params(param_file, scheme, rule)
    planner = LocomotionPlanner.from_params(p)
    scheduler = GaitScheduler(patterns_from_params(p), "walk", t0=t0)
    limits = np.array([p["max_vx"], p["max_vy"], p["max_wz"]])
    rng = np.random.default_rng(seed)
    p_com = np.array([0.0, 0.0, p["body_height_m"]])
    yaw = yaw0
    t = t0
    for duration_s, gait_name, cmd_fraction in run:
        scheduler.request(gait_name)
        v_cmd = cmd_fraction * limits
        for _ in range(int(duration_s / dt)):
            gait = scheduler.update(t)
            R = rpy_to_rotation((0.0, 0.0, yaw))
            p_feet = p_com + NOMINAL_FEET_IN_BASE @ R.T + rng.uniform(-0.1, 0.1, (N_LEGS, 3))
            v_com = rng.uniform(-1.0, 1.0, 3)
            plan = planner.update(t, p_com, v_com, yaw, p_feet, v_cmd, gait=gait)
            assert_plan_finite(plan)
            assert plan.p_com_d[2] == p["body_height_m"]
            assert abs(plan.yaw_rate_d) <= p["max_wz"]
            assert len(set(plan.triangle_legs.tolist())) == 3
            np.testing.assert_array_equal(plan.contact, gait.contact)
            # The measured state follows the plan, with errors.
            p_com = plan.p_com_d + np.append(rng.uniform(-0.05, 0.05, 2), rng.uniform(-0.03, 0.03))
            yaw = plan.yaw_d + rng.uniform(-0.1, 0.1)
            t += dt


# --- com_plan: com_target and QuinticTrajectory -----------------------------------------------

triangles = st.lists(vec(-0.4, 0.4, 2), min_size=3, max_size=3).map(np.array)


def inradius(v):
    a, b, c = (np.linalg.norm(v[1] - v[2]), np.linalg.norm(v[2] - v[0]), np.linalg.norm(v[0] - v[1]))
    area2 = abs((v[1, 0] - v[0, 0]) * (v[2, 1] - v[0, 1]) - (v[2, 0] - v[0, 0]) * (v[1, 1] - v[0, 1]))
    return area2 / (a + b + c) if a + b + c > 0 else 0.0


@deterministic(400)
@given(vertices=triangles, v_cmd=vec(-0.6, 0.6, 2), margin_d=st.sampled_from([0.01, 0.05]) | floats(0, 0.2),
       edge=st.sampled_from([None, (0, 1), (1, 2), (0, 2)]), still_at_p0=st.booleans())
def test_com_target_is_finite_and_inside_the_support_triangle(vertices, v_cmd, margin_d, edge, still_at_p0):
    target = com_target(vertices, v_cmd, margin_d, edge=edge, still_at_p0=still_at_p0)
    assert np.all(np.isfinite(target.p_xy)) and np.all(np.isfinite(target.p0))
    norm = np.linalg.norm(target.direction)
    assert norm == 0.0 or abs(norm - 1.0) < 1e-9
    if still_at_p0 and np.linalg.norm(v_cmd) < 1e-6:
        return  # a trot at rest keeps the CoM at P0, on the support line
    r = inradius(vertices)
    if r > 1e-6:  # min_inside_m is d / 2; a thinner triangle gets its incentre
        inset = min(margin_d / 2.0, r)
        assert signed_distance_to_polygon(target.p_xy, vertices) >= inset - 1e-9


@deterministic(300)
@given(vertices=triangles, nominal=vec(-1, 1, 2), margin_d=floats(0, 0.2))
def test_nearest_target_is_finite_and_inside_the_support_triangle(vertices, nominal, margin_d):
    target = nearest_target(vertices, nominal, margin_d)
    assert np.all(np.isfinite(target.p_xy))
    r = inradius(vertices)
    if r > 1e-6:
        assert signed_distance_to_polygon(target.p_xy, vertices) >= min(margin_d, r) - 1e-9


@deterministic(400)
@given(p_start=vec(-10, 10, 2), p_end=vec(-10, 10, 2), v_start=vec(-2, 2, 2), v_end=vec(-2, 2, 2),
       t_start=floats(-1e3, 1e3), duration_s=floats(1e-6, 5), s=st.floats(-1.0, 3.0), zero_velocities=st.booleans())
def test_quintic_is_finite_meets_its_ends_and_stays_between_them(p_start, p_end, v_start, v_end, t_start, duration_s,
                                                                 s, zero_velocities):
    if zero_velocities:
        v_start, v_end = np.zeros(2), np.zeros(2)
    traj = QuinticTrajectory(p_start, p_end, t_start, duration_s, v_start, v_end)
    p, v, a = traj.evaluate(t_start + s * duration_s)
    assert all(np.all(np.isfinite(x)) for x in (p, v, a))
    tol = 1e-9 * (1.0 + np.abs(p_start) + np.abs(p_end))
    p0, v0, _ = traj.evaluate(t_start)
    np.testing.assert_allclose(p0, p_start, atol=1e-9)
    np.testing.assert_allclose(v0, v_start, atol=1e-9)
    # At the end: p_end and v_end up to the rounding of the polynomial's terms.
    h, T = np.abs(p_end - p_start), duration_s
    p1, v1, _ = traj.evaluate(traj.t_end)
    v_scale = np.abs(v_start) + np.abs(v_end)
    assert np.all(np.abs(p1 - p_end) <= 1e-12 * (1 + 50 * (np.abs(p_start) + h + T * v_scale))), (p1, p_end)
    assert np.all(np.abs(v1 - v_end) <= 1e-12 * (1 + 100 * (h / T + v_scale))), (v1, v_end)
    if zero_velocities:  # minimum jerk is monotone: no overshoot
        assert np.all(p >= np.minimum(p_start, p_end) - tol) and np.all(p <= np.maximum(p_start, p_end) + tol)


# --- LegOdometry.update -----------------------------------------------------------------------

unit_quaternions = vec(-1, 1, 4).filter(lambda q: np.linalg.norm(q) > 0.1).map(lambda q: q / np.linalg.norm(q))


@st.composite
def estimator_ticks(draw):
    """(time step s, q, qd, quat, gyro rad/s, contact, corruption or None)."""
    return (draw(st.sampled_from([0.002, 0.0, 0.02]) | floats(0, 0.1)), draw(joint_positions()),
            draw(joint_velocities()), draw(unit_quaternions), draw(vec(-10, 10)),
            np.array(draw(st.sampled_from(ALL_CONTACTS))),
            draw(st.none() | st.sampled_from(["nan_q", "inf_qd", "zero_quat", "nan_gyro", "backwards"])))


def assert_estimate_finite(state, accepted_once):
    for name in ("p_com_in_world", "v_com_in_world", "quat_xyzw", "rpy", "omega_in_base", "omega_in_world"):
        assert np.all(np.isfinite(getattr(state, name))), (name, getattr(state, name))
    assert abs(np.linalg.norm(state.quat_xyzw) - 1.0) < 1e-9
    if accepted_once:  # before any valid input the feet are unknown (NaN by design)
        assert np.all(np.isfinite(state.p_feet_in_world)), state.p_feet_in_world
    if state.healthy:
        assert state.n_stance > 0 and state.message == "ok"


@pytest.mark.parametrize("param_file", PARAM_FILES)
@deterministic(40)
@given(ticks=st.lists(estimator_ticks(), min_size=1, max_size=25), t0=floats(0, 1e4))
def test_leg_odometry_stays_finite_for_random_joints_imu_and_contacts(param_file, ticks, t0):
    odometry = LegOdometry.from_params(params(param_file)["state_estimator"])
    t, accepted_once, t_accepted = t0, False, None
    for dt, q, qd, quat, gyro, contact, corruption in ticks:
        t += dt
        if corruption == "backwards" and not accepted_once:
            corruption = None  # nothing accepted yet to go back from
        t_in = t_accepted - 1e-3 if corruption == "backwards" else t
        q = np.where(np.arange(12) == 0, math.nan, q) if corruption == "nan_q" else q
        qd = np.where(np.arange(12) == 5, math.inf, qd) if corruption == "inf_qd" else qd
        quat = np.zeros(4) if corruption == "zero_quat" else quat
        gyro = np.array([0.0, math.nan, 0.0]) if corruption == "nan_gyro" else gyro
        held = odometry.state
        state = odometry.update(t_in, q, qd, quat, gyro, contact)
        if corruption is not None:
            assert not state.healthy
            if accepted_once:  # the last good estimate is kept
                np.testing.assert_array_equal(state.p_com_in_world, held.p_com_in_world)
        else:
            accepted_once, t_accepted = True, t_in
            assert state.healthy == bool(contact.any())
            assert state.n_stance == int(contact.sum())
        assert_estimate_finite(state, accepted_once)
