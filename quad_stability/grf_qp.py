"""Ground reaction force (GRF) distribution, paper Section 3.5 (Eq. 15-23).

All vectors are in the world frame unless a name says otherwise. f_i is the
force the ground exerts on foot i (N); leg order LF, RF, RH, LH (legs.py).
The decision vector is f = [f_LF, f_RF, f_RH, f_LH] (12,).
"""
import sys
import time
import types
import warnings
from dataclasses import dataclass

import numpy as np

from quad_stability.legs import N_LEGS


def _import_proxqp_scalar_build():
    """proxsuite's proxqp from its build without AVX2 / AVX-512, which `import proxsuite`
    would otherwise pick on this CPU. The vectorised builds' results depend on where the
    solver's own buffers happen to lie in memory: measured here, the same 12-variable
    problem solved by two GrfQp instances gave forces differing by 1e-16 to 1e-12 in 35-79
    of 100 random problems (AVX-512 and AVX2 alike), 0 of 100 with this build, at the same
    speed (a solve took 57-60 us p50 in all three). Lockstep runs are then the same
    wherever they run: one process or several, one machine or another."""
    if "proxsuite" not in sys.modules:
        # the package picks its build from proxsuite.instructionset's CPU probes
        probe = types.ModuleType("proxsuite.instructionset")
        probe.has_AVX512F = probe.has_AVX2 = lambda: False
        sys.modules["proxsuite.instructionset"] = probe
        try:
            import proxsuite
        finally:
            del sys.modules["proxsuite.instructionset"]
    import proxsuite
    if not proxsuite.proxqp.__name__.startswith(SCALAR_BUILD + "."):
        warnings.warn(f"proxsuite was imported before quad_stability.grf_qp and uses {proxsuite.proxqp.__name__}: "
                      "GRF solutions may differ in their last bits from run to run", RuntimeWarning, stacklevel=2)
    return proxsuite.proxqp


SCALAR_BUILD = "proxsuite.proxsuite_pywrap"
proxqp = _import_proxqp_scalar_build()


def desired_accelerations(p_com_error, v_com_error, rpy_error_rad, omega_error,
                          kp_lin, kd_lin, kp_ang, kd_ang):
    """Eq. 15: PD law for the CoM acceleration (m/s^2) and base angular acceleration
    (rad/s^2), world frame, from the errors desired - estimated (m, m/s, rad, rad/s).
    Gains are the diagonals (3,).

    As in the paper, the roll-pitch-yaw error is used directly as an angular error (a
    small-angle reading); the caller wraps it to [-pi, pi) (GrfController.compute).
    """
    a_com_d = (np.asarray(kp_lin, float) * np.asarray(p_com_error, float)
               + np.asarray(kd_lin, float) * np.asarray(v_com_error, float))
    omega_dot_d = (np.asarray(kp_ang, float) * np.asarray(rpy_error_rad, float)
                   + np.asarray(kd_ang, float) * np.asarray(omega_error, float))
    return a_com_d, omega_dot_d


def desired_wrench(mass, a_com_d, omega_dot_d, inertia_in_base, R_world_from_base, gravity=9.81):
    """Eq. 16 right-hand side b = [m (a + g_up); I_world omega_dot] (6,), world frame.

    g_up = (0, 0, g), so a robot standing still needs sum f_z = m g.
    I_world = R I_base R^T.
    """
    R = np.asarray(R_world_from_base, float)
    inertia_in_world = R @ np.asarray(inertia_in_base, float) @ R.T
    force_n = mass * (np.asarray(a_com_d, float) + np.array([0.0, 0.0, gravity]))
    torque_nm = inertia_in_world @ np.asarray(omega_dot_d, float)
    return np.concatenate([force_n, torque_nm])


def _set_moment_rows(A, r_feet_in_world):
    """A[3:6] = [r1x r2x r3x r4x] of Eq. 16 in place, skew(r) = [[0, -z, y], [z, 0, -x], [-y, x, 0]]
    in each leg's three columns (column 3 i + k, k = 0, 1, 2); the zero diagonal is not written."""
    x, y, z = np.asarray(r_feet_in_world, float).reshape(N_LEGS, 3).T
    A[3, 1::3], A[3, 2::3] = -z, y
    A[4, 0::3], A[4, 2::3] = z, -x
    A[5, 0::3], A[5, 1::3] = -y, x


def wrench_matrix(r_feet_in_world):
    """Eq. 16: A = [[I I I I], [r1x r2x r3x r4x]] (6, 12), r_i = CoM -> foot i."""
    A = np.zeros((6, 3 * N_LEGS))
    A[0:3] = np.tile(np.eye(3), N_LEGS)
    _set_moment_rows(A, r_feet_in_world)
    return A


# ProxQP's iteration limits. max_iter counts only the outer (proximal / augmented-Lagrangian)
# iterations; each runs up to max_iter_in inner semi-smooth Newton iterations, and
# results.info.iter counts those inner ones (max_iter_in + 1 for an inner loop that hit its
# limit). With proxsuite's default max_iter_in = 1500, max_iter = 1000 allowed 1.5 million
# inner iterations: a wrench of 1e8 N (a velocity error of 1e6 m/s) ran 960,000 of them (3.8 s)
# and ended MAX_ITER_REACHED. There the cost gradient (~1e9) outweighs the largest penalty on
# the friction rows (1 / mu_min_in = 1e8), so the cone stays violated by ~0.3 N whatever eps_abs
# (no NaN; the same without the Ruiz preconditioner). ProxQP 0.8 has no time limit, so a solve
# is bounded by both limits: at most MAX_ITER * (MAX_ITER_IN + 1) = 330 inner iterations, 2.9 ms
# of CPU at most on wrenches up to 1e14 N (this machine; about 10 ms at 1e50-1e100 N, which the
# controller's limits, params.py, never let through). The closed-loop runs that did not fall
# took at most 10 outer and 13 inner iterations, and wrenches within the controller's limits
# (params.py) at most 12 and 31.
MAX_ITER = 30
MAX_ITER_IN = 10
# The solver's absolute tolerance (N). At 1e-9 the QP without ECO (singular but for its 1e-4
# regulariser), warm-started tick after tick in the walk, missed it within the bound once a
# cycle, at the same phase (10-11 of 5000 ticks with the experiments' sensor noise, still 2 with
# a regulariser of 1e-3): so small a residual is below what its ill-conditioned steps reach. At
# 1e-7 every tick solved, in at most 13 inner iterations (docs/paper-notes.md).
EPS_ABS = 1e-7


@dataclass
class QpResult:
    f_world: np.ndarray  # (4, 3) ground-on-foot forces, N
    ok: bool
    status: str  # proxsuite status name, or a reason for skipping the solver
    iterations: int  # ProxQP's inner iterations, at most GrfQp.iteration_bound
    solve_time_us: float  # wall time around the solver call (a metric only)
    fallback: bool  # f_world is fallback_forces(): the solver failed, hit its limit or was not run


class GrfQp:
    """Eq. 17-23 solved with ProxQP (dense), built once and updated each tick.

    Constraints, per leg i:
      friction pyramid (Eq. 22, linearised cone): |fx| <= mu fz, |fy| <= mu fz
        -> 4 rows of C per leg: fx - mu fz <= 0, fx + mu fz >= 0, same for y;
      force bounds (Eq. 21) as box bounds: fz_min <= fz <= fz_max (stance);
      swing legs (Eq. 23): box l = u = 0 on all three components.
    Problem dimensions never change: 12 variables, 0 equalities, 16 rows, box.
    """

    N_VAR = 3 * N_LEGS
    N_IN = 4 * N_LEGS

    def __init__(self, S_diag, W_leg_diag, delta, mu, fz_min, fz_max, eco=True,
                 regularization=1e-4, eps_abs=EPS_ABS, max_iter=MAX_ITER, max_iter_in=MAX_ITER_IN, warm_start=True):
        if fz_min < 0.0 or fz_max < fz_min:
            raise ValueError("need 0 <= fz_min <= fz_max")
        self.S_diag = np.asarray(S_diag, float).reshape(6)
        self.W_diag = np.tile(np.asarray(W_leg_diag, float).reshape(3), N_LEGS)  # Table 2 pattern per leg
        self.delta = float(delta)
        self.mu = float(mu)
        self.fz_min = float(fz_min)
        self.fz_max = float(fz_max)
        self.eco = bool(eco)
        self.regularization = float(regularization)
        self.warm_start = bool(warm_start)

        self._qp = proxqp.dense.QP(self.N_VAR, 0, self.N_IN, True)
        self._qp.settings.eps_abs = eps_abs
        self._qp.settings.eps_rel = 0.0
        self._qp.settings.max_iter = max_iter
        self._qp.settings.max_iter_in = max_iter_in
        self._qp.settings.verbose = False
        # The QP is feasible by construction (f_z = fz_min on stance legs, 0 else)
        # and H is positive definite, so an infeasibility report is spurious: with
        # the default thresholds (1e-4) ProxQP now and then flagged
        # PRIMAL_INFEASIBLE after 2-3 warm-started iterations (mostly eco=False).
        # Make the certificates strict.
        self._qp.settings.eps_primal_inf = 1e-12
        self._qp.settings.eps_dual_inf = 1e-12
        self._initialized = False
        self._reset_warm_start = False
        self._last_contact = None
        self._last_weight_n = 0.0  # last finite b[2], used by the fallback if b is not finite

        # Friction rows are constant: only the bounds differ between stance and swing.
        self._C = np.zeros((self.N_IN, self.N_VAR))
        for leg in range(N_LEGS):
            ix, iy, iz = 3 * leg, 3 * leg + 1, 3 * leg + 2
            rows = 4 * leg
            self._C[rows + 0, [ix, iz]] = [1.0, -self.mu]  # fx - mu fz <= 0
            self._C[rows + 1, [ix, iz]] = [1.0, self.mu]   # fx + mu fz >= 0
            self._C[rows + 2, [iy, iz]] = [1.0, -self.mu]  # fy - mu fz <= 0
            self._C[rows + 3, [iy, iz]] = [1.0, self.mu]   # fy + mu fz >= 0
        self._C_lower = np.tile([-np.inf, 0.0, -np.inf, 0.0], N_LEGS)
        self._C_upper = np.tile([0.0, np.inf, 0.0, np.inf], N_LEGS)

        # The constant parts of Eq. 19-23, and the buffers qp_matrices() fills in place each tick.
        fxy_max = self.mu * self.fz_max
        self._l_box_stance = np.tile([-fxy_max, -fxy_max, self.fz_min], N_LEGS)  # Eq. 21 (stance)
        self._u_box_stance = np.tile([fxy_max, fxy_max, self.fz_max], N_LEGS)
        self._I_blocks = np.tile(np.eye(3), N_LEGS)  # A's force rows, all legs in stance
        if self.eco and self.delta > 0.0:
            self._H_constant = 2.0 * self.delta * np.diag(self.W_diag)  # Eq. 20, energy (ECO) term
        else:  # no energy term (eco off, or delta = 0, as a sweep over delta has it): H is singular
            self._H_constant = self.regularization * np.eye(self.N_VAR)  # keeps H strictly convex
        self._A = np.zeros((6, self.N_VAR))
        self._ATS2 = np.empty((6, self.N_VAR)).T  # 2 A^T S, laid out as A.T * S is (the same BLAS path)
        self._H_raw = np.empty((self.N_VAR, self.N_VAR))
        self._H = np.empty((self.N_VAR, self.N_VAR))
        self._g = np.empty(self.N_VAR)
        self._l_box = np.empty(self.N_VAR)
        self._u_box = np.empty(self.N_VAR)
        self._buffers_contact = None  # the contact set A's force rows and the box bounds are for

    @property
    def solver_settings(self):
        """ProxQP settings object (eps_abs, max_iter, ...), live."""
        return self._qp.settings

    @property
    def iteration_bound(self) -> int:
        """The most inner iterations one solve can take (QpResult.iterations), from the live settings."""
        return self._qp.settings.max_iter * (self._qp.settings.max_iter_in + 1)

    def qp_matrices(self, r_feet_in_world, contact, b):
        """(H, g, C, l, u, l_box, u_box) of Eq. 19-23 for this tick.

        Swing legs' columns of A are zeroed (they cannot act on the body), and
        their box bounds are l = u = 0. The arrays are this object's own buffers,
        overwritten by the next call: copy them to keep them.
        """
        contact = np.asarray(contact, bool).reshape(N_LEGS)
        A = self._A
        if self._buffers_contact != contact.tolist():  # the parts that change with the contact set only
            self._buffers_contact = contact.tolist()
            stance_var = np.repeat(contact, 3)
            np.multiply(self._I_blocks, stance_var, out=A[0:3])
            np.multiply(self._l_box_stance, stance_var, out=self._l_box)  # Eq. 21, 23
            np.multiply(self._u_box_stance, stance_var, out=self._u_box)
        _set_moment_rows(A, np.where(contact[:, None], np.asarray(r_feet_in_world, float).reshape(N_LEGS, 3), 0.0))
        b = np.asarray(b, float).reshape(6)
        ATS2 = np.multiply(A.T, self.S_diag, out=self._ATS2)
        ATS2 *= 2.0
        H_raw = np.matmul(ATS2, A, out=self._H_raw)  # Eq. 20
        H_raw += self._H_constant
        H = np.add(H_raw, H_raw.T, out=self._H)
        H *= 0.5
        g = np.matmul(ATS2, b, out=self._g)
        g *= -1.0  # g = -2 A^T S b, Eq. 20
        return H, g, self._C, self._C_lower, self._C_upper, self._l_box, self._u_box

    def fallback_forces(self, contact, b):
        """Pure vertical forces sharing max(b_z, 0) equally over the stance legs."""
        contact = np.asarray(contact, bool).reshape(N_LEGS)
        f_world = np.zeros((N_LEGS, 3))
        n_stance = int(np.count_nonzero(contact))
        if n_stance == 0:
            return f_world
        weight_n = b[2] if np.isfinite(b[2]) else self._last_weight_n
        fz_n = np.clip(max(weight_n, 0.0) / n_stance, self.fz_min, self.fz_max)
        f_world[contact, 2] = fz_n
        return f_world

    def _fail(self, contact, b, status, iterations=0, solve_time_us=0.0):
        self._reset_warm_start = True
        return QpResult(self.fallback_forces(contact, b), False, status, iterations,
                        solve_time_us, True)

    def solve(self, r_feet_in_world, contact, b):
        contact = np.asarray(contact, bool).reshape(N_LEGS)
        b = np.asarray(b, float).reshape(6)
        r = np.asarray(r_feet_in_world, float).reshape(N_LEGS, 3)
        if np.isfinite(b[2]):
            self._last_weight_n = float(b[2])
        if not contact.any():
            return self._fail(contact, b, "NO_STANCE_LEG")
        if not (np.isfinite(b).all() and np.isfinite(r[contact]).all()):
            return self._fail(contact, b, "NON_FINITE_INPUT")

        H, g, C, l, u, l_box, u_box = self.qp_matrices(r, contact, b)
        qp = self._qp
        if not self._initialized:
            qp.settings.initial_guess = proxqp.InitialGuess.NO_INITIAL_GUESS
            qp.init(H, g, None, None, C, l, u, l_box, u_box)
            self._initialized = True
        else:
            # Warm start only while the contact set is unchanged: after a switch the
            # old box multipliers of the l = u = 0 legs mislead ProxQP (it reported
            # PRIMAL_INFEASIBLE on feasible problems in tests).
            cold = (self._reset_warm_start or not self.warm_start
                    or not np.array_equal(contact, self._last_contact))
            qp.settings.initial_guess = (proxqp.InitialGuess.NO_INITIAL_GUESS if cold else
                                         proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT)
            qp.update(H, g, None, None, None, l, u, l_box, u_box)  # C is constant
        t0 = time.perf_counter()
        qp.solve()
        solve_time_us = (time.perf_counter() - t0) * 1e6
        self._last_contact = contact.copy()

        info = qp.results.info
        status = info.status.name
        iterations = int(info.iter)
        x = np.asarray(qp.results.x, dtype=float)  # the solver's own vector: f_world below is a new array
        if info.status != proxqp.QPSolverOutput.PROXQP_SOLVED or not np.isfinite(x).all():
            return self._fail(contact, b, status, iterations, solve_time_us)
        self._reset_warm_start = False
        # Eq. 23 exactly (the solver meets l = u = 0 to eps_abs)
        f_world = np.where(contact[:, None], x.reshape(N_LEGS, 3), 0.0)
        return QpResult(f_world, True, status, iterations, solve_time_us, False)
