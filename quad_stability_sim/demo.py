"""The main job: the whole stack, one process per node, headless, in lockstep
(deterministic; --realtime: the simulator steps on a wall timer, which this stack
does not keep up with on two cores yet: docs/speed.md), with the
paper's omnidirectional commands (Eq. 27): walk [0.2, 0.1, 0.1] for 10 s, then
trot [0.4, 0.2, 0.2] for 10 s (vx m/s, vy m/s, wz rad/s). Records every topic
into an MCAP bag and writes the report of that bag (metrics.json, plots,
snapshots, a GIF); prints a progress line every few seconds, then the summary
with the share of control ticks whose command missed its deadline, and leaves it, the bag, the report and every node's
log in out/demo/ (or --out DIR; an earlier run there is replaced).

Ctrl-C or SIGTERM stop it at any moment with exit code 0: during the run the
nodes stop and the bag is closed complete (no report then); during the report
it stops there.
"""
import argparse
import json
import os
import shutil
import sys

from quad_stability.nodes import stopping
from quad_stability_sim import launcher

SEGMENT_S = 10.0


def control_rate_hz(params_file: str) -> float:
    """The simulator's control rate in that params file (or the default)."""
    from quad_stability.params import NODE_PARAMS, load_yaml
    default = next(p.default for p in NODE_PARAMS["pybullet_sim"] if p.name == "control_rate_hz")
    return float(load_yaml(params_file, "pybullet_sim").get("control_rate_hz", default))


def format_deadline_misses(summary: dict, rate_hz: float) -> str:
    """'deadline misses: M of N control ticks (x %)': the simulator's count over sim time x rate."""
    ticks = round(summary["sim_time_s"] * rate_hz)
    misses = summary["deadline_misses"]
    share = f"{100.0 * misses / ticks:.1f} %" if ticks else "n/a"
    return f"deadline misses: {misses} of {ticks} control ticks ({share})"


def parse_args(argv):
    parser = argparse.ArgumentParser(prog="quad-stability-demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=os.path.join("out", "demo"), help="output directory (default out/demo)")
    parser.add_argument("--segment", type=float, default=SEGMENT_S, help="sim seconds per gait (default 10)")
    parser.add_argument("--realtime", action="store_true",
                        help="real time instead of lockstep (on two cores the stack misses most deadlines "
                             "and the robot falls within seconds: docs/speed.md)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the launcher's)")
    parser.add_argument("--in-process", action="store_true", help="all nodes in one process")
    parser.add_argument("--no-record", action="store_true", help="do not record a bag")
    parser.add_argument("--progress", type=float, default=launcher.PROGRESS_S, metavar="S",
                        help=f"a progress line every S s of wall time (default {launcher.PROGRESS_S:g}; 0: none)")
    return parser.parse_args(argv)


def launch_args(args) -> list:
    bag_dir = os.path.join(args.out, "bag")
    out = ["--mode", "realtime" if args.realtime else "lockstep", "--duration", str(2 * args.segment),
           "--out", args.out, "--cmd", "0:0.2,0.1,0.1,walk", "--cmd", f"{args.segment:g}:0.4,0.2,0.2,trot",
           "--progress", f"{args.progress:g}"]
    if args.domain_id is not None:
        out += ["--domain-id", str(args.domain_id)]
    if args.in_process:
        out.append("--in-process")
    if not args.no_record:
        out += ["--record", bag_dir]
    return out


def main(argv=None):
    stop = stopping.install()  # SIGINT / SIGTERM: a flag (the launcher's too)
    args = parse_args(argv)
    bag_dir = os.path.join(args.out, "bag")
    if os.path.isdir(bag_dir):
        shutil.rmtree(bag_dir)  # the recorder wants a new directory
    mode = "real time" if args.realtime else "lockstep"
    print("quad_stability demo: Eq. 27 omnidirectional walk, then trot "
          f"({args.segment:g} s each, {mode}, headless)", flush=True)
    code = launcher.main(launch_args(args))
    summary_path = os.path.join(args.out, "summary.json")
    if os.path.isfile(summary_path):
        with open(summary_path) as f:
            summary = json.load(f)
        print(format_deadline_misses(summary, control_rate_hz(summary["params_file"])))
    print(f"summary: {summary_path}")
    if stop:
        print(f"stopped by {stop.name}: no report" + ("" if args.no_record else f" (the bag {bag_dir} is complete)"))
        return 0
    if args.no_record or code != 0:
        return code
    print(f"bag: {bag_dir} (quad-stability-bag info {bag_dir})")
    report_dir = os.path.join(args.out, "report")
    print("writing the report of the bag ...", flush=True)
    try:
        with stopping.raising():  # no callbacks here: a stop ends the report where it is
            from quad_stability_sim import report
            code = report.main([bag_dir, "--out", report_dir])
    except stopping.StopRequested:
        print(f"stopped by {stop.name}: the report in {report_dir} is incomplete")
        return 0
    print(f"report: {report_dir} (metrics.json, fig*.png, snapshots.png, robot.gif)")
    return code


if __name__ == "__main__":
    sys.exit(main())
