"""quad-stability-experiment: the paper's comparisons (Sec. 4.1-4.4), headless, in lockstep.

    quad-stability-experiment {omni,speeds,com-planning,eco} [--seeds N] [--duration S]
                              [--out DIR] [--jobs J] [--gaits walk,trot] [--conditions A,B]
                              [--no-render] [--domain-base ID] [--address RAY] [--ground G]
    quad-stability-experiment sweep --grid KEY=V1,V2,... [--grid ...] [the same options]
    quad-stability-experiment push --gait walk|trot --direction lateral|longitudinal [--out DIR]
                              [--step NS] [--max-impulse NS] [--refine N] [--domain-base ID]

Experiments (base parameters config/tuned.yaml; the command starts at t = 0):
  omni          Eq. 27: walk (0.2, 0.1, 0.1), trot (0.4, 0.2, 0.2)  (vx m/s, vy m/s, wz rad/s)
  speeds        Sec. 4.3: walk 0.1 and 0.2 m/s, trot 0.2 and 0.4 m/s along x
  com-planning  Sec. 4.4, Fig. 13: vx 0.2 m/s, walk and trot, CoM scheme synchronous against
                none; and, for the walk at duty 0.85 (the asynchronous scheme needs four-leg
                support windows), asynchronous against synchronous (Fig. 4c-d)
  eco           Fig. 14: vx 0.2 m/s, walk and trot, the QP's energy term (ECO) on against off
  sweep         a grid of parameters given with --grid (see quad_stability_sim/experiment/sweep.py):
                --grid com_planner.walk.d=0,0.01,0.02,0.04 --grid T=0.8,1.0

Every condition x seed is one run: a Ray task (a local Ray of --jobs CPUs, or the cluster at
--address) that starts a child process with its own ROS_DOMAIN_ID (--domain-base + the job
slot, so parallel runs never hear each other) and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST:
the in-process stack and a bag recorder on one executor, lockstep. Seed k sets the sensor
noise (NOISE), the base's start pose offset (INITIAL_POSE_SPREAD: a few mm and mrad) and,
with --ground heightfield, the terrain, each drawn from k: seed k of two conditions starts
alike, and comparisons test the change on the seeds paired. It writes

  DIR/<condition>/seed<k>/bag/          the MCAP bag of every topic but /clock
  DIR/<condition>/seed<k>/run.json      the condition, parameters, monitor summary, wall time
  DIR/<condition>/seed<k>/metrics.json  quad-stability-report's metrics of that bag, its plots
                                        (and, for seed 0, snapshots and a GIF of the robot)
  DIR/log.txt per run: DIR/<condition>/seed<k>/log.txt

then, in DIR (a sweep: below): summary.json and summary.md (every condition's metrics,
mean and std over seeds), the experiment's comparison plots, and for com-planning and eco
comparison.json and comparison.md (our change from the baseline next to the paper's, with
its 95 % CI and a paired t-test's p over the seeds); for sweep, sweep.json, sweep.md and
one figure per numeric axis, sweep_<KEY>.png (default DIR out/experiments/<experiment>).

push: push recovery. Walk (vx 0.1 m/s) or trot (0.2 m/s); after 2 s one push along world
+y (lateral) or +x (longitudinal) of push_duration_s (0.1 s), centred on mid-stance (trot:
the LF+RH stance; walk: the RF, RH, LH support while LF swings), then 4 s more. Impulses
rise by --step up to --max-impulse and stop at the first fall (the monitor's: base below
0.20 m or tilted over 0.6 rad); --refine bisects between the last survived and that one.
Each trial is a fresh in-process stack (lockstep, waiting up to 30 s wall for each command;
no sensor noise: repeatable), one after another in this process on domain --domain-base. It
writes DIR/push.json (gait, direction, max_survived_impulse_Ns and every trial) and
DIR/push.png (impulse against max tilt), default DIR out/experiments/push/<gait>-<direction>.
"""
import argparse
import math
import os
import sys
import time

from quad_stability_sim.experiment import push, runner, sweep
from quad_stability_sim.experiment.catalog import EXPERIMENTS, compares, conditions
from quad_stability_sim.experiment.comparison import finish

DEFAULT_OUT = os.path.join("out", "experiments")
DEFAULT_DOMAIN_BASE = 171


def _parser():
    p = argparse.ArgumentParser(prog="quad-stability-experiment", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", nargs="?", choices=tuple(EXPERIMENTS) + ("sweep", "push"))
    p.add_argument("--seeds", type=int, default=10, help="seeds per condition (default 10)")
    p.add_argument("--duration", type=float, default=10.0, help="sim seconds per run (default 10)")
    p.add_argument("--out", help=f"output directory (default {DEFAULT_OUT}/<experiment>)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel runs (default: the cores)")
    p.add_argument("--gaits", default="walk,trot", help="only these gaits (default walk,trot)")
    p.add_argument("--conditions", default=None, help="only these condition names (comma-separated)")
    p.add_argument("--params", default=None, help="base parameters (default config/tuned.yaml)")
    p.add_argument("--no-render", action="store_true", help="no robot snapshots or GIF (else seed 0 of each)")
    p.add_argument("--domain-base", type=int, default=DEFAULT_DOMAIN_BASE,
                   help=f"ROS_DOMAIN_ID of job slot 0; slot j uses base + j (default {DEFAULT_DOMAIN_BASE})")
    p.add_argument("--address", default=None,
                   help="Ray cluster to run on (ray.init's address; 'auto': the one `ray start` runs here); "
                        "default: a local Ray of --jobs CPUs, stopped at the end")
    p.add_argument("--ground", choices=("plane", "heightfield"), default="plane",
                   help="the simulator's ground; heightfield: a terrain of its own per seed (default plane)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="sweep: one axis of the grid (repeat for more); see sweep.py for the keys")
    p.add_argument("--report-only", action="store_true",
                   help="no new runs: the reports and comparisons again from the bags already in --out")
    p.add_argument("--run-one", metavar="RUN_DIR", help=argparse.SUPPRESS)  # the child process
    g = p.add_argument_group("push")
    g.add_argument("--gait", choices=("walk", "trot"), help="push: the gait")
    g.add_argument("--direction", choices=tuple(push.PUSH_DIRECTION_IN_WORLD), help="push: along world +y or +x")
    g.add_argument("--step", type=float, default=push.PUSH_STEP_NS,
                   help=f"push: impulse step and first impulse, N s (default {push.PUSH_STEP_NS:g})")
    g.add_argument("--max-impulse", type=float, default=push.PUSH_MAX_IMPULSE_NS,
                   help=f"push: the largest impulse tried, N s (default {push.PUSH_MAX_IMPULSE_NS:g})")
    g.add_argument("--refine", type=int, default=0,
                   help="push: bisections between the last survived and the first failed impulse (default 0)")
    return p


def _check(p, args):
    """p.error() (exit 2) for arguments that do not go together."""
    if args.run_one is None and args.experiment is None:
        p.error("the experiment is required")
    if args.experiment == "push":
        if args.gait is None or args.direction is None:
            p.error("push needs --gait walk|trot and --direction lateral|longitudinal")
        if not (math.isfinite(args.step) and math.isfinite(args.max_impulse) and 0 < args.step <= args.max_impulse):
            p.error("push: --step must be > 0 and at most --max-impulse")
        if args.refine < 0:
            p.error("push: --refine must be >= 0")
    elif args.gait is not None or args.direction is not None:
        p.error("--gait and --direction are the push experiment's (the others take --gaits)")
    if args.experiment == "sweep":
        try:
            sweep.conditions(args.grid)
        except sweep.GridError as e:
            p.error(str(e))
    elif args.grid:
        p.error("--grid is the sweep's")
    if args.seeds < 1 or args.jobs < 1 or args.duration <= 0:
        p.error("--seeds and --jobs must be >= 1 and --duration > 0")
    if not 0 <= args.domain_base or args.domain_base + args.jobs - 1 > 232:
        p.error("--domain-base + --jobs - 1 must be a ROS domain id in [0, 232]")


def parse_args(argv):
    p = _parser()
    args = p.parse_args(argv)
    _check(p, args)
    return args


def run_experiment(args, out_dir, params_file, command_line) -> int:
    """The conditions x seeds of args.experiment (less those --gaits/--conditions leave out), then
    the summary, comparison and plots in out_dir."""
    gaits = set(args.gaits.split(","))
    names = set(args.conditions.split(",")) if args.conditions else None
    every = sweep.conditions(args.grid) if args.experiment == "sweep" else conditions(args.experiment)
    conds = [c for c in every if c.gait in gaits and (names is None or c.name in names)]
    problems = sweep.shadowed(conds, params_file) if args.experiment == "sweep" else []
    if problems:  # before any run: such a grid would run the same point again and again
        raise SystemExit("quad-stability-experiment sweep: " + "; ".join(problems))
    if args.ground != "plane":
        for c in conds:
            c.params.setdefault("pybullet_sim", {})["ground"] = args.ground
    if not conds:
        print("error: no condition left after --gaits/--conditions", file=sys.stderr)
        return 2
    runs = runner.plan_runs(args.experiment, conds, args.seeds, out_dir, args.duration, params_file,
                            render=not args.no_render, report_only=args.report_only)
    jobs = min(args.jobs, len(runs))
    runner.progress(f"{args.experiment}: {len(conds)} conditions x {args.seeds} seeds = {len(runs)} runs of "
                    f"{args.duration:g} s, {jobs} at a time, into {out_dir}")
    t0 = time.monotonic()
    if not runs:
        print(f"error: no recorded run in {out_dir}", file=sys.stderr)
        return 2
    failed = runner.execute(runs, jobs, args.domain_base, args.experiment, args.report_only, args.address)
    if args.experiment == "sweep":
        sweep.finish(out_dir, conds, args.seeds, command_line)
        summary = os.path.join(out_dir, "sweep.md")
    else:
        finish(out_dir, args.experiment, conds, args.seeds, command_line)
        summary = os.path.join(out_dir, "summary.md")
    runner.progress(f"{args.experiment}: {len(runs) - len(failed)}/{len(runs)} runs done in "
                    f"{time.monotonic() - t0:.0f} s; see {summary}")
    if args.experiment == "sweep" or compares(args.experiment):
        with open(summary if args.experiment == "sweep" else os.path.join(out_dir, "comparison.md")) as f:
            print(f.read())
    return 1 if failed else 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    if args.run_one:
        return runner.report_one(args.run_one) if args.report_only else runner.run_one(args.run_one)
    from quad_stability_sim.stack import default_params_file
    command_line = "quad-stability-experiment " + " ".join(argv)
    params_file = os.path.abspath(args.params or default_params_file())
    if args.experiment == "push":
        out_dir = os.path.abspath(args.out or os.path.join(DEFAULT_OUT, "push", f"{args.gait}-{args.direction}"))
        return push.main(args, out_dir, params_file, command_line)
    out_dir = os.path.abspath(args.out or os.path.join(DEFAULT_OUT, args.experiment))
    try:
        return run_experiment(args, out_dir, params_file, command_line)
    except KeyboardInterrupt:  # Ctrl-C or kill: the runs were stopped (runner.execute)
        runner.progress(f"{args.experiment}: interrupted; the runs were stopped")
        return 130
