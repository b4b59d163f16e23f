"""Tests for quad_stability.grf_qp (paper Eq. 15-23)."""
import numpy as np
import pinocchio as pin
import pytest
import quadprog

from quad_stability.grf_qp import GrfQp, desired_accelerations, desired_wrench, wrench_matrix
from quad_stability.rotations import wrap_angle

# Table 2
S_DIAG = np.array([5.0, 5.0, 10.0, 10.0, 10.0, 10.0])
W_LEG = np.array([0.5, 0.5, 0.2])
DELTA_TABLE2 = 10.0
MU = 0.6
FZ_MIN, FZ_MAX = 0.0, 150.0
MASS_KG = 10.5
INERTIA_IN_BASE = np.diag([0.31, 1.09, 1.12])

# CoM -> foot, nominal stance (m), leg order LF, RF, RH, LH
R_NOMINAL = np.array([[0.19, 0.111, -0.3], [0.19, -0.111, -0.3],
                      [-0.19, -0.111, -0.3], [-0.19, 0.111, -0.3]])
CONTACTS = [
    (True, True, True, True),
    (True, False, True, False), (False, True, False, True),  # trot pairs
    (False, True, True, True), (True, False, True, True),   # static-walk sets
    (True, True, False, True), (True, True, True, False),
]
CONSTRAINT_TOL = 1e-6
QUADPROG_TOL = 1e-5


def make_qp(delta=DELTA_TABLE2, **kw):
    kw.setdefault("fz_min", FZ_MIN)
    return GrfQp(S_DIAG, W_LEG, delta, MU, fz_max=FZ_MAX, **kw)


def random_feasible_force(rng, contact, fz_min=FZ_MIN, fz_max=FZ_MAX):
    """f* inside the friction pyramid and the fz bounds, zero on swing legs."""
    f = np.zeros((4, 3))
    for leg in range(4):
        if contact[leg]:
            fz = rng.uniform(max(fz_min, 5.0), 0.6 * fz_max)
            f[leg] = [rng.uniform(-0.95, 0.95) * MU * fz, rng.uniform(-0.95, 0.95) * MU * fz, fz]
    return f


def solve_with_quadprog(H, g, C, l, u, l_box, u_box):
    """Same QP with quadprog: min 1/2 x^T H x + g^T x s.t. M^T x >= m."""
    rows, rhs, eq_rows, eq_rhs = [], [], [], []
    for M, lo, hi in ((C, l, u), (np.eye(H.shape[0]), l_box, u_box)):
        for i in range(M.shape[0]):
            if lo[i] == hi[i]:
                eq_rows.append(M[i])
                eq_rhs.append(lo[i])
                continue
            if np.isfinite(lo[i]):
                rows.append(M[i])
                rhs.append(lo[i])
            if np.isfinite(hi[i]):
                rows.append(-M[i])
                rhs.append(-hi[i])
    M = np.array(eq_rows + rows).T
    m = np.array(eq_rhs + rhs)
    return quadprog.solve_qp(H, -g, M, m, len(eq_rows))[0]


def assert_constraints(qp, f_world, contact):
    f = f_world.reshape(12)
    for leg in range(4):
        fx, fy, fz = f_world[leg]
        if contact[leg]:
            assert FZ_MIN - CONSTRAINT_TOL <= fz <= FZ_MAX + CONSTRAINT_TOL  # Eq. 21
            assert qp.fz_min - CONSTRAINT_TOL <= fz
            assert abs(fx) <= MU * fz + CONSTRAINT_TOL  # Eq. 22
            assert abs(fy) <= MU * fz + CONSTRAINT_TOL
        else:
            assert np.all(np.abs(f_world[leg]) <= 1e-9)  # Eq. 23
    assert np.all(np.isfinite(f))


def wrench_by_pinocchio(r_feet, f_world):
    """The oracle of Eq. 16's A f, sharing no code with wrench_matrix: each force f_i acts at r_i
    (CoM -> foot, world axes) and is moved to the CoM by pinocchio's SE3 action on a Force;
    returns the sum (force N, moment N m)."""
    total = pin.Force.Zero()
    for r, f in zip(r_feet, f_world):
        total += pin.SE3(np.eye(3), np.asarray(r, float)).act(pin.Force(np.asarray(f, float), np.zeros(3)))
    return np.concatenate([total.linear, total.angular])


def weighted_wrench_error(f_world, r, b):
    e = wrench_matrix(r) @ f_world.reshape(12) - b
    return float(e @ (S_DIAG * e))


def energy_term(f_world):
    f = f_world.reshape(12)
    return float(f @ (np.tile(W_LEG, 4) * f))


# --- Eq. 15, 16 -----------------------------------------------------------

def test_wrap_angle_range():
    x = np.array([np.pi, -np.pi, 3 * np.pi, 0.0, -0.1, 2 * np.pi - 0.1])
    w = wrap_angle(x)
    assert np.allclose(w, [-np.pi, -np.pi, -np.pi, 0.0, -0.1, -0.1])  # rotations.wrap_angle: [-pi, pi)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)


def test_desired_accelerations_pd():
    kp, kd = np.full(3, 50.0), np.full(3, 10.0)
    a, wdot = desired_accelerations(p_com_error=[0.1, 0.0, -0.02], v_com_error=[0.2, 0, 0], rpy_error_rad=[0.0, 0.0, -0.1],
                                    omega_error=[0.0, 0.0, -0.1], kp_lin=kp, kd_lin=kd, kp_ang=kp, kd_ang=kd)
    assert np.allclose(a, [50 * 0.1 + 10 * 0.2, 0, 50 * -0.02])
    assert np.allclose(wdot, [0, 0, 50 * -0.1 + 10 * -0.1])


def test_desired_wrench_standing_and_rotated_inertia():
    b = desired_wrench(MASS_KG, np.zeros(3), np.zeros(3), INERTIA_IN_BASE, np.eye(3))
    assert np.allclose(b, [0, 0, MASS_KG * 9.81, 0, 0, 0])
    yaw90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    b = desired_wrench(MASS_KG, np.zeros(3), [1.0, 0.0, 0.0], INERTIA_IN_BASE, yaw90)
    # world x is the base's -y axis after a 90 deg yaw, so it sees I_yy
    assert np.allclose(b[3:], [1.09, 0.0, 0.0])


def test_wrench_matrix_equals_the_wrench_by_pinocchio():
    rng = np.random.default_rng(16)
    for _ in range(200):
        r = rng.uniform(-0.5, 0.5, size=(4, 3))
        f = rng.uniform(-100.0, 100.0, size=(4, 3))
        np.testing.assert_allclose(wrench_matrix(r) @ f.reshape(12), wrench_by_pinocchio(r, f), rtol=0, atol=1e-10)


def test_a_hand_checked_moment_arm():
    """One foot 0.2 m ahead of the CoM and 0.3 m below, pushing up 100 N and back 10 N: the moment
    about the CoM is r x f = (y fz - z fy, z fx - x fz, x fy - y fx) = (0, 3 - 20, 0)."""
    r = np.zeros((4, 3))
    r[0] = [0.2, 0.0, -0.3]
    f = np.zeros((4, 3))
    f[0] = [-10.0, 0.0, 100.0]
    np.testing.assert_allclose(wrench_matrix(r) @ f.reshape(12), [-10.0, 0.0, 100.0, 0.0, -17.0, 0.0], atol=1e-12)


def test_the_qp_meets_a_reachable_wrench_summed_by_pinocchio():
    """b = the wrench of feasible forces f*, summed by pinocchio; with a small delta the QP's forces
    give it back (summed by pinocchio again), whatever A the QP builds itself."""
    rng = np.random.default_rng(17)
    qp = make_qp(delta=1e-4, eps_abs=1e-10)
    for k in range(200):
        contact = CONTACTS[k % len(CONTACTS)]
        r = R_NOMINAL + rng.normal(0.0, [0.03, 0.02, 0.02], size=(4, 3))
        b = wrench_by_pinocchio(r, random_feasible_force(rng, contact))
        res = qp.solve(r, contact, b)
        assert res.ok, res.status
        np.testing.assert_allclose(wrench_by_pinocchio(r, res.f_world), b, rtol=0, atol=0.01)


# --- Eq. 17-23 ------------------------------------------------------------

def test_random_states_constraints_quadprog_and_wrench():
    rng = np.random.default_rng(20230415)
    qp_table2 = make_qp()
    # With Table 2's delta = 10 the energy term trades wrench error for smaller
    # forces (a standing robot gets about 5 % less than m g), so "A f = b" is
    # only expected for a small delta; 1e-4 keeps H strictly convex. Its smallest
    # eigenvalue is then 2 delta W_z = 4e-5, and ProxQP's error in f is about
    # eps_abs / 4e-5, so this instance needs eps_abs = 1e-10 to meet 1e-5.
    delta_small = 1e-4
    qp_small = make_qp(delta=delta_small, eps_abs=1e-10)
    n_reachable = 0
    worst_wrench_err = 0.0
    for k in range(600):
        contact = CONTACTS[rng.integers(len(CONTACTS))]
        r = R_NOMINAL + rng.normal(0.0, [0.03, 0.02, 0.02], size=(4, 3))
        reachable = k % 5 != 4
        if reachable:
            f_star = random_feasible_force(rng, contact)
            b = wrench_matrix(r) @ f_star.reshape(12)
        else:
            b = np.concatenate([rng.normal(0, 150.0, 3), rng.normal(0, 40.0, 3)])
        for qp in (qp_table2, qp_small):
            res = qp.solve(r, contact, b)
            assert res.ok and not res.fallback, res.status
            assert_constraints(qp, res.f_world, contact)
            f_ref = solve_with_quadprog(*qp.qp_matrices(r, contact, b))
            assert np.max(np.abs(res.f_world.reshape(12) - f_ref)) < QUADPROG_TOL
        if reachable:
            n_reachable += 1
            # Optimality against the feasible f*: err_S + delta P(f) <= delta P(f*),
            # so the S-weighted squared wrench error is at most delta P(f*)
            # (a few N^2 * 1e-4); also ask for an absolute 0.01 N / N m.
            err_s = weighted_wrench_error(res.f_world, r, b)
            assert err_s <= delta_small * energy_term(f_star) + 1e-8
            abs_err = np.max(np.abs(wrench_matrix(r) @ res.f_world.reshape(12) - b))
            worst_wrench_err = max(worst_wrench_err, abs_err)
            assert abs_err < 0.01
    assert n_reachable >= 450
    print(f"worst wrench error, delta={delta_small}: {worst_wrench_err:.2e}")


def test_eco_lowers_energy_and_raises_wrench_error():
    rng = np.random.default_rng(7)
    reg = 1e-6  # tiny, for tight optimality bounds below; ProxQP then needs up to ~200 outer
    qp_eco = make_qp(eco=True)  # iterations, so this test lifts the controller's bound (grf_qp.MAX_ITER)
    qp_off = make_qp(eco=False, regularization=reg, max_iter=1000, max_iter_in=1500)
    strictly_lower = 0
    for k in range(100):
        contact = CONTACTS[k % len(CONTACTS)]
        r = R_NOMINAL + rng.normal(0.0, 0.02, size=(4, 3))
        b = wrench_matrix(r) @ random_feasible_force(rng, contact).reshape(12)
        on, off = qp_eco.solve(r, contact, b), qp_off.solve(r, contact, b)
        assert on.ok and off.ok
        assert_constraints(qp_off, off.f_world, contact)
        p_on, p_off = energy_term(on.f_world), energy_term(off.f_world)
        e_on, e_off = weighted_wrench_error(on.f_world, r, b), weighted_wrench_error(off.f_world, r, b)
        # From both optimality conditions: delta (P_on - P_off) <= reg (|f_on|^2 - |f_off|^2)
        # and E_on - E_off >= -reg (|f_on|^2 - |f_off|^2); slack = that reg term.
        slack = reg * abs(np.sum(on.f_world ** 2) - np.sum(off.f_world ** 2)) + 1e-6
        assert p_on <= p_off + slack / DELTA_TABLE2
        assert e_on >= e_off - slack
        strictly_lower += p_on < p_off - 1e-3
    assert strictly_lower >= 95


def test_warm_start_matches_cold_solves():
    rng = np.random.default_rng(3)
    warm = make_qp()
    r = R_NOMINAL.copy()
    b = np.array([0.0, 0.0, MASS_KG * 9.81, 0.0, 0.0, 0.0])
    iters_warm, iters_cold = 0, 0
    for k in range(300):
        contact = CONTACTS[(k // 60) % 3]  # all four, then the two trot pairs
        r = r + rng.normal(0.0, 1e-4, size=(4, 3))
        b = b + rng.normal(0.0, 0.2, size=6)
        res_warm = warm.solve(r, contact, b)
        res_cold = make_qp().solve(r, contact, b)  # a fresh QP: no previous result
        assert res_warm.ok and res_cold.ok
        assert np.max(np.abs(res_warm.f_world - res_cold.f_world)) < 1e-6
        iters_warm += res_warm.iterations
        iters_cold += res_cold.iterations
    assert iters_warm <= iters_cold


def test_result_metrics_populated():
    res = make_qp().solve(R_NOMINAL, CONTACTS[0], [0, 0, MASS_KG * 9.81, 0, 0, 0])
    assert res.ok and not res.fallback
    assert res.status == "PROXQP_SOLVED"
    assert res.iterations >= 1
    assert res.solve_time_us > 0.0
    assert res.f_world.shape == (4, 3)


def test_standing_delta_table2_undershoots_weight():
    # Documents the ECO trade-off: per leg fz = m g 8 S_z / (4 (8 S_z + 2 delta W_z)) for
    # four symmetric legs (r symmetric so the moment rows vanish): 80/84 of m g / 4.
    res = make_qp().solve(R_NOMINAL, CONTACTS[0], [0, 0, MASS_KG * 9.81, 0, 0, 0])
    assert np.allclose(res.f_world[:, 2], MASS_KG * 9.81 / 4 * 80 / 84, atol=1e-6)
    assert np.allclose(res.f_world[:, :2], 0.0, atol=1e-6)


# --- failures and degenerate inputs ----------------------------------------

def assert_fallback(res, qp, contact, weight_n):
    assert not res.ok and res.fallback
    assert np.all(np.isfinite(res.f_world))
    n = sum(contact)
    expected = np.clip(max(weight_n, 0.0) / n, qp.fz_min, qp.fz_max) if n else 0.0
    for leg in range(4):
        if contact[leg]:
            assert np.allclose(res.f_world[leg], [0.0, 0.0, expected])
        else:
            assert np.all(res.f_world[leg] == 0.0)


def test_nan_in_stance_foot_position_falls_back():
    qp = make_qp()
    r = R_NOMINAL.copy()
    r[0, 1] = np.nan
    b = np.array([0, 0, 100.0, 0, 0, 0])
    res = qp.solve(r, CONTACTS[0], b)
    assert_fallback(res, qp, CONTACTS[0], 100.0)
    assert res.status == "NON_FINITE_INPUT"


def test_nan_in_swing_foot_position_is_ignored():
    qp = make_qp()
    r = R_NOMINAL.copy()
    r[1] = np.nan  # RF swings in this trot pair
    res = qp.solve(r, CONTACTS[1], [0, 0, 100.0, 0, 0, 0])
    assert res.ok and not res.fallback
    assert_constraints(qp, res.f_world, CONTACTS[1])


def test_nan_in_wrench_falls_back_to_last_weight():
    qp = make_qp()
    qp.solve(R_NOMINAL, CONTACTS[0], [0, 0, 100.0, 0, 0, 0])
    res = qp.solve(R_NOMINAL, CONTACTS[0], [0, 0, np.nan, 0, 0, 0])
    assert_fallback(res, qp, CONTACTS[0], 100.0)
    res = make_qp().solve(R_NOMINAL, CONTACTS[1], [np.inf, 0, 80.0, 0, 0, 0])
    assert_fallback(res, qp, CONTACTS[1], 80.0)


def test_no_stance_leg_gives_zero_forces():
    res = make_qp().solve(R_NOMINAL, (False,) * 4, [0, 0, 100.0, 0, 0, 0])
    assert_fallback(res, make_qp(), (False,) * 4, 100.0)
    assert np.all(res.f_world == 0.0)
    assert res.status == "NO_STANCE_LEG"


def test_wrench_pulling_down_with_positive_fz_min():
    # Feasible QP: the best it can do is push as little as allowed.
    qp = make_qp(fz_min=5.0)
    res = qp.solve(R_NOMINAL, CONTACTS[0], [0, 0, -50.0, 0, 0, 0])
    assert res.ok and not res.fallback
    assert_constraints(qp, res.f_world, CONTACTS[0])
    assert np.allclose(res.f_world[:, 2], 5.0, atol=1e-6)
    f_ref = solve_with_quadprog(*qp.qp_matrices(R_NOMINAL, CONTACTS[0], [0, 0, -50.0, 0, 0, 0]))
    assert np.max(np.abs(res.f_world.reshape(12) - f_ref)) < QUADPROG_TOL


def test_solver_failure_falls_back_and_resets_warm_start():
    qp = make_qp(max_iter=1)
    b = np.array([30.0, -20.0, 150.0, 5.0, 3.0, 2.0])
    res = qp.solve(R_NOMINAL, CONTACTS[0], b)
    assert res.status == "PROXQP_MAX_ITER_REACHED"
    assert_fallback(res, qp, CONTACTS[0], 150.0)
    assert res.iterations >= 1
    # same instance, enough iterations again: the next solve is a cold start
    qp.solver_settings.max_iter = 1000
    res = qp.solve(R_NOMINAL, CONTACTS[0], b)
    assert res.ok and not res.fallback
    ref = make_qp().solve(R_NOMINAL, CONTACTS[0], b)
    assert np.max(np.abs(res.f_world - ref.f_world)) < 1e-6


def test_bad_bounds_rejected():
    with pytest.raises(ValueError):
        make_qp(fz_min=-1.0)



# --- the matrices built in place -------------------------------------------

def reference_qp_matrices(qp, r_feet_in_world, contact, b):
    """GrfQp.qp_matrices as it was before the preallocated buffers (commit 6eb34e5)."""
    from quad_stability.rotations import skew
    contact = np.asarray(contact, bool)
    stance_var = np.repeat(contact, 3)
    r = np.where(contact[:, None], np.asarray(r_feet_in_world, float), 0.0)
    A = np.zeros((6, 12))
    for leg in range(4):
        A[0:3, 3 * leg:3 * leg + 3] = np.eye(3)
        A[3:6, 3 * leg:3 * leg + 3] = skew(r[leg])
    A = A * stance_var[None, :]
    ATS = A.T * qp.S_diag[None, :]
    H = 2.0 * ATS @ A
    H += 2.0 * qp.delta * np.diag(qp.W_diag) if qp.eco else qp.regularization * np.eye(12)
    H = 0.5 * (H + H.T)
    g = -2.0 * ATS @ b
    fxy_max = qp.mu * qp.fz_max
    l_box = np.tile([-fxy_max, -fxy_max, qp.fz_min], 4) * stance_var
    u_box = np.tile([fxy_max, fxy_max, qp.fz_max], 4) * stance_var
    return H, g, l_box, u_box


@pytest.mark.parametrize("eco", [True, False])
def test_qp_matrices_in_place_equal_the_per_leg_construction(eco):
    """A sequence of ticks with random contact sets: nothing of an earlier tick stays in the buffers."""
    rng = np.random.default_rng(31)
    qp = make_qp(eco=eco, fz_min=2.0)
    for _ in range(300):
        contact = rng.random(4) < 0.6
        r = R_NOMINAL + rng.normal(scale=0.05, size=(4, 3))
        b = rng.normal(scale=[20, 20, 100, 5, 5, 5])
        H, g, C, l, u, l_box, u_box = qp.qp_matrices(r, contact, b)
        H_ref, g_ref, l_box_ref, u_box_ref = reference_qp_matrices(qp, r, contact, b)
        np.testing.assert_array_equal(H, H_ref)
        np.testing.assert_array_equal(g, g_ref)
        np.testing.assert_array_equal(l_box, l_box_ref)
        np.testing.assert_array_equal(u_box, u_box_ref)
        np.testing.assert_array_equal(H, H.T)
    A = wrench_matrix(r)
    for leg in range(4):
        np.testing.assert_array_equal(A[0:3, 3 * leg:3 * leg + 3], np.eye(3))
        np.testing.assert_allclose(A[3:6, 3 * leg:3 * leg + 3] @ [1.0, 2.0, 3.0], np.cross(r[leg], [1.0, 2.0, 3.0]))


def test_two_solvers_give_bit_identical_forces_wherever_their_buffers_lie():
    # lockstep's determinism across processes: proxsuite's AVX2 / AVX-512 builds gave forces that
    # differed in their last bits between two instances on 35-79 of 100 such problems (the
    # solver's buffers at other addresses); grf_qp loads the scalar build
    from quad_stability import grf_qp
    assert grf_qp.proxqp.__name__.startswith(grf_qp.SCALAR_BUILD + ".")
    rng = np.random.default_rng(7)
    differing = []
    heap_shifts = []
    for trial in range(60):
        r = R_NOMINAL + rng.uniform(-0.1, 0.1, (4, 3))
        contact = np.array(CONTACTS[trial % len(CONTACTS)], bool)
        b = np.concatenate([MASS_KG * (rng.uniform(-20, 20, 3) + [0, 0, 9.81]), rng.uniform(-30, 30, 3)])
        forces = []
        for _ in range(4):
            heap_shifts.append(np.empty(int(rng.integers(1, 40))))  # the next solver's buffers elsewhere
            forces.append(make_qp(delta=1.0, fz_min=1.0, eco=trial % 2 == 0).solve(r, contact, b).f_world)
        if any(not np.array_equal(forces[0], f) for f in forces[1:]):
            differing.append(trial)
    assert differing == [], f"{len(differing)} of 60 problems solved differently by identical solvers"


# ---------------------------------------------------------------- the baseline without ECO (delta = 0)

# Table 2's S and m, a wrench with a roll and a pitch moment, the feet of a 0.28 m stance
SINGULAR_B = np.array([0.0, 0.0, MASS_KG * 9.81, 0.3, -0.2, 0.0])
SINGULAR_R = np.array([[0.19, 0.15, -0.28], [0.19, -0.15, -0.28], [-0.19, -0.15, -0.28], [-0.19, 0.15, -0.28]])
INTERNAL_FORCE_BOUND_N = 0.5  # the wrench needs no horizontal force: what is left is the regulariser's


def solve_with_osqp(H, g, C, l, u, l_box, u_box):
    """The same QP with OSQP (ADMM; takes a singular H), to 1e-10."""
    import osqp
    from scipy import sparse
    n = H.shape[0]
    m = osqp.OSQP()
    m.setup(P=sparse.csc_matrix(np.triu(H)), q=g, A=sparse.csc_matrix(np.vstack([C, np.eye(n)])),
            l=np.concatenate([l, l_box]), u=np.concatenate([u, u_box]), eps_abs=1e-10, eps_rel=1e-10,
            polishing=True, max_iter=200000, verbose=False)
    result = m.solve(raise_error=False)
    assert result.info.status == "solved", result.info.status
    return result.x


@pytest.mark.parametrize("contact", [(True,) * 4, (True, True, False, True), (True, False, True, False)],
                         ids=["four", "walk", "trot"])
def test_eco_off_at_the_smallest_regularisation_solves_the_singular_case_as_osqp_does(contact):
    """delta = 0: H = 2 A^T S A has rank 6 (at most) of 12, singular; the baseline adds the smallest
    regularisation params.py allows. ProxQP solves it within the controller's iteration bound, as
    OSQP does on the same problem, and the feet push against each other with less than
    INTERNAL_FORCE_BOUND_N. Also against OSQP without any regularisation (a minimiser among many):
    ours loses nothing of its objective."""
    from quad_stability.metrics import internal_force_N
    from quad_stability.params import GRF_CONTROLLER
    reg = next(p for p in GRF_CONTROLLER if p.name == "qp_regularization").low
    qp = make_qp(eco=False, regularization=reg)
    res = qp.solve(SINGULAR_R, contact, SINGULAR_B)
    assert res.status == "PROXQP_SOLVED" and res.ok and res.iterations <= qp.iteration_bound
    H, g, C, l, u, l_box, u_box = (np.array(a) for a in qp.qp_matrices(SINGULAR_R, contact, SINGULAR_B))
    stance = np.repeat(contact, 3)
    assert np.linalg.matrix_rank(H[np.ix_(stance, stance)] - reg * np.eye(stance.sum()), tol=1e-6) <= 6
    f_osqp = solve_with_osqp(H, g, C, l, u, l_box, u_box).reshape(4, 3)
    assert np.max(np.abs(res.f_world - f_osqp)) < 1e-3
    assert internal_force_N(res.f_world) < INTERNAL_FORCE_BOUND_N
    assert internal_force_N(f_osqp) < INTERNAL_FORCE_BOUND_N
    # without the regulariser: the wrench error of ours is within reg |f|^2 of OSQP's optimum
    f_free = solve_with_osqp(H - reg * np.eye(12), g, C, l, u, l_box, u_box).reshape(4, 3)
    assert weighted_wrench_error(res.f_world, SINGULAR_R, SINGULAR_B) <= \
        weighted_wrench_error(f_free, SINGULAR_R, SINGULAR_B) + reg * np.sum(res.f_world ** 2) + 1e-6


def test_eco_at_delta_zero_is_the_regularised_qp_without_eco():
    """delta = 0 leaves no energy term either (a sweep over delta starts there): the same
    regulariser as eco off keeps H strictly convex, and the forces are eco off's, bit for bit."""
    on = make_qp(delta=0.0, eco=True).solve(SINGULAR_R, (True, True, False, True), SINGULAR_B)
    off = make_qp(delta=0.0, eco=False).solve(SINGULAR_R, (True, True, False, True), SINGULAR_B)
    assert on.status == "PROXQP_SOLVED"
    np.testing.assert_array_equal(on.f_world, off.f_world)
