"""The main job: the whole stack, one process per node, headless, in lockstep, with
the paper's omnidirectional commands (Eq. 27): walk [0.2, 0.1, 0.1] for 10 s, then
trot [0.4, 0.2, 0.2] for 10 s (vx m/s, vy m/s, wz rad/s). Records every topic into
an MCAP bag and writes the report of that bag (metrics.json, plots, snapshots, a
GIF); prints the summary and leaves it, the bag, the report and every node's log
in out/demo/ (or --out DIR; an earlier run there is replaced).
"""
import argparse
import os
import shutil
import sys

from quad_stability_sim import launcher, report

SEGMENT_S = 10.0


def main(argv=None):
    parser = argparse.ArgumentParser(prog="quad-stability-demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=os.path.join("out", "demo"), help="output directory (default out/demo)")
    parser.add_argument("--segment", type=float, default=SEGMENT_S, help="sim seconds per gait (default 10)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the launcher's)")
    parser.add_argument("--in-process", action="store_true", help="all nodes in one process")
    parser.add_argument("--no-record", action="store_true", help="do not record a bag")
    args = parser.parse_args(argv)
    bag_dir = os.path.join(args.out, "bag")
    if os.path.isdir(bag_dir):
        shutil.rmtree(bag_dir)  # the recorder wants a new directory
    launch_args = ["--duration", str(2 * args.segment), "--out", args.out,
                   "--cmd", "0:0.2,0.1,0.1,walk", "--cmd", f"{args.segment:g}:0.4,0.2,0.2,trot"]
    if args.domain_id is not None:
        launch_args += ["--domain-id", str(args.domain_id)]
    if args.in_process:
        launch_args.append("--in-process")
    if not args.no_record:
        launch_args += ["--record", bag_dir]
    print("quad_stability demo: Eq. 27 omnidirectional walk, then trot "
          f"({args.segment:g} s each, lockstep, headless)", flush=True)
    code = launcher.main(launch_args)
    print(f"summary: {os.path.join(args.out, 'summary.json')}")
    if args.no_record or code != 0:
        return code
    print(f"bag: {bag_dir} (quad-stability-bag info {bag_dir})")
    report_dir = os.path.join(args.out, "report")
    print("writing the report of the bag ...", flush=True)
    code = report.main([bag_dir, "--out", report_dir])
    print(f"report: {report_dir} (metrics.json, fig*.png, snapshots.png, robot.gif)")
    return code


if __name__ == "__main__":
    sys.exit(main())
