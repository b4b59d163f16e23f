"""The GRF QP (Eq. 17-23) with proxsuite, quadprog and OSQP on the same problems.

The problems come from the ROS-free closed loop (quad_stability_sim.closed_loop)
walking and trotting with the paper's Eq. 27 commands: the controller's
GrfQp.solve is wrapped, and each tick's matrices are taken from GrfQp's own
qp_matrices(), so the captured problems are exactly what the controller solved.
grf_qp.py itself is not changed.

Each solver then solves every problem of a run in the run's order (so a
warm start sees the same slowly changing sequence as in the controller), the
three solvers taking turns per problem so that load from other processes falls
on all three alike. Timed: the solver's own Python call per problem
(proxsuite update + solve, OSQP update + solve, quadprog solve_qp); the
matrices are built before the timer starts. The one-off setup of the first
problem of a run (proxsuite init, OSQP setup) is reported apart.

    python benchmarks/qp_compare.py [--seconds-per-gait 10] [--out qp.json]
"""
import argparse
import contextlib
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import percentiles_us, progress, write_json  # noqa: E402

# The paper's Eq. 27 commands (vx, vy m/s, wz rad/s), as in the demo.
GAIT_COMMANDS = {"walk": (0.2, 0.1, 0.1), "trot": (0.4, 0.2, 0.2)}
OSQP_EPS = 1e-6  # OSQP (ADMM) is first order: tight tolerances cost it many iterations; polishing refines


@dataclass
class Problem:
    """One tick's QP: min 1/2 f^T H f + g^T f, l <= C f <= u, l_box <= f <= u_box."""

    H: np.ndarray
    g: np.ndarray
    l_box: np.ndarray
    u_box: np.ndarray
    contact: tuple
    in_run_f: np.ndarray  # (12,) the controller's proxsuite solution in the run
    in_run_solve_us: float  # GrfQp's own timing of qp.solve() in the run
    in_run_iterations: int


@dataclass
class CapturedRun:
    gait: str
    C: np.ndarray
    l: np.ndarray
    u: np.ndarray
    settings: dict  # the controller's proxsuite settings, all of them
    problems: list
    fell_at_s: float | None


def settings_of(settings) -> dict:
    """Every value of a proxsuite Settings object, so that a replay is set up exactly alike."""
    out = {}
    for name in dir(settings):
        value = getattr(settings, name)
        if not name.startswith("_") and not callable(value):
            out[name] = value
    return out


def settings_changed(settings: dict) -> dict:
    """The settings that differ from proxsuite's defaults, as JSON values (for the record)."""
    from proxsuite import proxqp
    defaults = settings_of(proxqp.dense.QP(1, 0, 0, True).settings)
    return {k: (v if isinstance(v, (bool, int, float, str)) else str(v)) for k, v in settings.items()
            if k != "initial_guess" and defaults.get(k) != v}


def capture(gait: str, seconds: float, params_file=None) -> CapturedRun:
    """Runs the closed loop for `seconds` of sim time and records every QP the controller solved."""
    from quad_stability.paths import share_path
    from quad_stability_sim.closed_loop import ClosedLoop

    from quad_stability.grf_qp import GrfQp

    loop = ClosedLoop(params_file or share_path("config", "tuned.yaml"), overrides={"gait_scheduler": {"gait": gait}})
    loop.gait = gait
    solve = GrfQp.solve
    problems = []
    solvers = [loop.controller.qp]  # the GrfQp of each problem's controller, the newest last

    def recording_solve(grf_qp, r_feet_in_world, contact, b):
        result = solve(grf_qp, r_feet_in_world, contact, b)
        if result.status not in ("NO_STANCE_LEG", "NON_FINITE_INPUT"):  # the solver ran
            H, g, _, _, _, l_box, u_box = grf_qp.qp_matrices(r_feet_in_world, contact, b)
            problems.append(Problem(H.copy(), g.copy(), l_box.copy(), u_box.copy(),
                                    tuple(bool(c) for c in np.asarray(contact).reshape(-1)),
                                    result.f_world.reshape(-1).copy(), result.solve_time_us, result.iterations))
            if grf_qp is not solvers[-1]:
                solvers.append(grf_qp)
        return result

    # on the class: a gait with values of its own (tuned.yaml's walk) gets a new controller and QP
    # at its first tick, and an instance's wrapper would be left behind with the stand's
    GrfQp.solve = recording_solve
    vx, vy, wz = GAIT_COMMANDS[gait]
    fell_at_s = None
    try:
        while loop.t < seconds - 1e-9:
            loop.command.set(loop.t, vx, vy, wz)
            loop.tick()
            if loop.sim.fell():
                fell_at_s = loop.t
                break
    finally:
        GrfQp.solve = solve
        loop.close()
    # one run is replayed with one set of solver settings and friction rows: those of every QP it had
    # (the gaits' own values in tuned.yaml differ in weights, which each problem's H and g carry)
    settings = settings_of(solvers[-1].solver_settings)
    rows = [qp.qp_matrices(np.zeros((4, 3)), np.ones(4, bool), np.zeros(6))[2:5] for qp in solvers]
    C, l, u = rows[-1]
    if any(settings_of(qp.solver_settings) != settings for qp in solvers) or \
            any(not all(np.array_equal(a, b) for a, b in zip(r, rows[-1])) for r in rows):
        raise RuntimeError(f"the {gait}'s controllers had different QP settings or friction rows: "
                           "the replay needs one of each per run")
    return CapturedRun(gait, C.copy(), l.copy(), u.copy(), settings, problems, fell_at_s)


# -- the three solvers, each solving a run's problems in order --

class ProxsuiteSolver:
    """proxqp dense, set up like GrfQp: same settings, warm start while the contact set stays."""

    name = "proxsuite"

    def __init__(self, run: CapturedRun):
        from proxsuite import proxqp
        self.proxqp = proxqp
        self.qp = proxqp.dense.QP(12, 0, run.C.shape[0], True)
        for key, value in run.settings.items():
            setattr(self.qp.settings, key, value)
        self.run = run
        self.last_contact = None
        self.last_ok = False
        self.iterations = []

    def setup(self, p: Problem):
        r = self.run
        self.qp.settings.initial_guess = self.proxqp.InitialGuess.NO_INITIAL_GUESS
        self.qp.init(p.H, p.g, None, None, r.C, r.l, r.u, p.l_box, p.u_box)
        self.qp.solve()

    def update_and_solve(self, p: Problem):
        cold = not self.last_ok or p.contact != self.last_contact
        self.qp.settings.initial_guess = (self.proxqp.InitialGuess.NO_INITIAL_GUESS if cold
                                          else self.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT)
        self.qp.update(p.H, p.g, None, None, None, self.run.l, self.run.u, p.l_box, p.u_box)
        t0 = time.perf_counter()
        self.qp.solve()
        self.solve_only_s = time.perf_counter() - t0  # what GrfQp reports as solve_time_us

    def result(self, p: Problem):
        info = self.qp.results.info
        self.last_contact = p.contact
        self.last_ok = info.status == self.proxqp.QPSolverOutput.PROXQP_SOLVED
        self.iterations.append(int(info.iter))
        return np.array(self.qp.results.x), self.last_ok


class QuadprogSolver:
    """quadprog (Goldfarb-Idnani, dense, no warm start): min 1/2 x^T G x - a^T x, C^T x >= b,
    the first meq columns equalities (a swing leg's l = u = 0)."""

    name = "quadprog"

    def __init__(self, run: CapturedRun):
        import quadprog
        self.solve_qp = quadprog.solve_qp
        self.run = run
        self.constraints = {}  # contact set -> (C^T, b, meq); built before the timer
        self.x = None
        self.ok = False

    def constraints_for(self, p: Problem):
        if p.contact not in self.constraints:
            eq_rows, eq_rhs, rows, rhs = [], [], [], []
            for M, lo, hi in ((self.run.C, self.run.l, self.run.u), (np.eye(12), p.l_box, p.u_box)):
                for row, a, b in zip(M, lo, hi):
                    if a == b:
                        eq_rows.append(row)
                        eq_rhs.append(a)
                        continue
                    if np.isfinite(a):
                        rows.append(row)
                        rhs.append(a)
                    if np.isfinite(b):
                        rows.append(-row)
                        rhs.append(-b)
            Ct = np.array(eq_rows + rows).T.copy()
            self.constraints[p.contact] = (Ct, np.array(eq_rhs + rhs, float), len(eq_rows))
        return self.constraints[p.contact]

    def prepare(self, p: Problem):
        self.prepared = (p.H, -p.g) + self.constraints_for(p)

    def setup(self, p: Problem):
        self.update_and_solve(p)

    def update_and_solve(self, p: Problem):
        G, a, Ct, b, meq = self.prepared
        try:
            self.x = self.solve_qp(G, a, Ct, b, meq)[0]
            self.ok = True
        except ValueError:  # "constraints are inconsistent" or "matrix G is not positive definite"
            self.x, self.ok = np.full(12, np.nan), False

    def result(self, p: Problem):
        return self.x, self.ok


class OsqpSolver:
    """OSQP (ADMM, sparse), warm-started, polished; P's pattern is the full upper triangle
    so that every tick's H is an update of the values only."""

    name = "osqp"

    def __init__(self, run: CapturedRun, eps=OSQP_EPS):
        import osqp
        from scipy import sparse
        self.osqp = osqp
        self.run = run
        self.eps = eps
        n = 12
        # CSC of the upper triangle, column by column, explicit zeros kept
        self.P_rows = np.concatenate([np.arange(j + 1) for j in range(n)])
        self.P_cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
        self.P_indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        self.A = sparse.csc_matrix(np.vstack([run.C, np.eye(n)]))
        self.sparse = sparse
        self.solver = None
        self.res = None

    def _Px(self, H):
        return H[self.P_rows, self.P_cols]

    def prepare(self, p: Problem):
        self.prepared = (self._Px(p.H), p.g, np.concatenate([self.run.l, p.l_box]),
                         np.concatenate([self.run.u, p.u_box]))

    def setup(self, p: Problem):
        Px, q, l, u = self.prepared
        P = self.sparse.csc_matrix((Px, self.P_rows, self.P_indptr), shape=(12, 12))
        self.solver = self.osqp.OSQP()
        self.solver.setup(P, q, self.A, l, u, verbose=False, eps_abs=self.eps, eps_rel=self.eps, polishing=True,
                          warm_starting=True)
        self.res = self.solver.solve(raise_error=False)

    def update_and_solve(self, p: Problem):
        Px, q, l, u = self.prepared
        self.solver.update(Px=Px, q=q, l=l, u=u)
        self.res = self.solver.solve(raise_error=False)

    def result(self, p: Problem):
        ok = self.res.info.status_val == self.osqp.SolverStatus.OSQP_SOLVED
        return np.array(self.res.x), ok


def objective(p: Problem, x):
    return 0.5 * x @ p.H @ x + p.g @ x


def violation(run: CapturedRun, p: Problem, x):
    """Largest constraint violation (N) of x."""
    Cx = run.C @ x
    return float(max(np.max(run.l - Cx), np.max(Cx - run.u), np.max(p.l_box - x), np.max(x - p.u_box), 0.0))


@contextlib.contextmanager
def stdout_silenced():
    """OSQP's C code prints 'Polishing not needed ...' to fd 1 even with verbose off."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def compare(runs, solver_classes=(ProxsuiteSolver, QuadprogSolver, OsqpSolver)) -> dict:
    """Solves every captured problem with every solver; returns the figures (see the README)."""
    with stdout_silenced():
        return _compare(runs, solver_classes)


def _compare(runs, solver_classes):
    names = [cls.name for cls in solver_classes]
    times = {n: [] for n in names}
    cpu_times = {n: [] for n in names}  # thread CPU time: what preemption by other processes does not inflate
    setup_times = {n: [] for n in names}
    proxsuite_solve_only = []
    failures = {n: 0 for n in names}
    diffs = {pair: [] for pair in (("proxsuite", "quadprog"), ("osqp", "quadprog"), ("proxsuite", "osqp"))}
    objective_gap = {n: [] for n in names}  # relative to quadprog's (an exact active-set solution)
    violations = {n: [] for n in names}
    iterations = []
    in_run_solve, in_run_diff = [], []
    for run in runs:
        solvers = [cls(run) for cls in solver_classes]
        for k, p in enumerate(run.problems):
            x = {}
            for solver in solvers:
                if hasattr(solver, "prepare"):
                    solver.prepare(p)
                step = solver.setup if k == 0 else solver.update_and_solve
                c0, t0 = time.thread_time(), time.perf_counter()
                step(p)
                dt, dc = time.perf_counter() - t0, time.thread_time() - c0
                if k == 0:
                    setup_times[solver.name].append(dt)
                else:
                    times[solver.name].append(dt)
                    cpu_times[solver.name].append(dc)
                xs, ok = solver.result(p)
                if isinstance(solver, ProxsuiteSolver) and k > 0:
                    proxsuite_solve_only.append(solver.solve_only_s)
                    iterations.append(solver.iterations[-1])
                if not ok:
                    failures[solver.name] += 1
                x[solver.name] = xs
            for a, b in diffs:
                if a in x and b in x:
                    diffs[(a, b)].append(float(np.max(np.abs(x[a] - x[b]))))
            if "quadprog" in x:
                ref = objective(p, x["quadprog"])
                for n in names:
                    objective_gap[n].append(abs(objective(p, x[n]) - ref) / max(abs(ref), 1e-9))
            for n in names:
                violations[n].append(violation(run, p, x[n]))
            if "proxsuite" in x:
                in_run_solve.append(p.in_run_solve_us * 1e-6)
                swing = np.repeat(~np.array(p.contact), 3)
                replay = np.where(swing, 0.0, x["proxsuite"])  # GrfQp zeroes swing legs exactly
                in_run_diff.append(float(np.max(np.abs(replay - p.in_run_f))))
    out = {"problems": sum(len(r.problems) for r in runs),
           "runs": [{"gait": r.gait, "problems": len(r.problems), "command": GAIT_COMMANDS[r.gait],
                     "fell_at_s": r.fell_at_s} for r in runs],
           "proxsuite_settings_changed_from_defaults": settings_changed(runs[0].settings) if runs else None,
           "osqp_settings": {"eps_abs": OSQP_EPS, "eps_rel": OSQP_EPS, "polishing": True, "warm_starting": True}}
    for n in names:
        out.update(percentiles_us(times[n], n))
        out.update(percentiles_us(cpu_times[n], f"{n}_cpu"))
        out[f"{n}_setup_us_max"] = float(np.max(setup_times[n]) * 1e6) if setup_times[n] else None
        out[f"{n}_failures"] = failures[n]
        out[f"{n}_objective_rel_gap_max"] = float(np.max(objective_gap[n])) if objective_gap[n] else None
        out[f"{n}_constraint_violation_max_N"] = float(np.max(violations[n])) if violations[n] else None
    if "proxsuite" in names:
        out["proxsuite_iterations_p50"] = float(np.percentile(iterations, 50)) if iterations else None
        out["proxsuite_iterations_max"] = int(np.max(iterations)) if iterations else None
        out.update(percentiles_us(proxsuite_solve_only, "proxsuite_solve_only"))
        out.update(percentiles_us(in_run_solve, "proxsuite_in_run_solve_only"))
        out["proxsuite_replay_vs_in_run_max_diff_N"] = float(np.max(in_run_diff)) if in_run_diff else None
    for other in ("quadprog", "osqp"):
        if other in names and "proxsuite" in names and out["proxsuite_us_p50"]:
            out[f"{other}_over_proxsuite_p50"] = out[f"{other}_us_p50"] / out["proxsuite_us_p50"]
            out[f"{other}_over_proxsuite_p99"] = out[f"{other}_us_p99"] / out["proxsuite_us_p99"]
            out[f"{other}_over_proxsuite_cpu_p50"] = out[f"{other}_cpu_us_p50"] / out["proxsuite_cpu_us_p50"]
    for (a, b), d in diffs.items():
        if d:
            out[f"max_diff_{a}_vs_{b}_N"] = float(np.max(d))
    pair_maxima = [v for k, v in out.items() if k.startswith("max_diff_")]
    out["max_solution_diff"] = max(pair_maxima) if pair_maxima else None  # N, over all pairs and problems
    return out


def capture_runs(seconds_per_gait: float, params_file=None):
    runs = []
    for gait in GAIT_COMMANDS:
        progress(f"QP: running the ROS-free closed loop, {gait} {GAIT_COMMANDS[gait]} for {seconds_per_gait:g} s "
                 "of sim time, recording every tick's QP")
        t0 = time.monotonic()
        run = capture(gait, seconds_per_gait, params_file)
        note = f", FELL at {run.fell_at_s:.2f} s" if run.fell_at_s is not None else ""
        progress(f"QP: {len(run.problems)} problems from the {gait} in {time.monotonic() - t0:.1f} s wall{note}")
        runs.append(run)
    return runs


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds-per-gait", type=float, default=10.0,
                        help="sim seconds of walk and of trot; 500 problems per second (default 10: 10,000 problems)")
    parser.add_argument("--params", help="params file (default config/tuned.yaml)")
    parser.add_argument("--out", help="write the figures to this JSON file")
    args = parser.parse_args(argv)
    runs = capture_runs(args.seconds_per_gait, args.params)
    progress(f"QP: solving {sum(len(r.problems) for r in runs)} problems with proxsuite, quadprog and OSQP")
    figures = compare(runs)
    for key, value in figures.items():
        if key not in ("runs",):
            print(f"  {key}: {value}")
    if args.out:
        write_json(args.out, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
