"""The main job: the whole stack, one process per node, headless, in lockstep, with
the paper's omnidirectional commands (Eq. 27): walk [0.2, 0.1, 0.1] for 10 s, then
trot [0.4, 0.2, 0.2] for 10 s (vx m/s, vy m/s, wz rad/s). Prints the summary and
leaves it, with every node's log, in out/demo/ (or --out DIR).
"""
import argparse
import os
import sys

from quad_stability_sim import launcher

SEGMENT_S = 10.0


def main(argv=None):
    parser = argparse.ArgumentParser(prog="quad-stability-demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=os.path.join("out", "demo"), help="output directory (default out/demo)")
    parser.add_argument("--segment", type=float, default=SEGMENT_S, help="sim seconds per gait (default 10)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the launcher's)")
    parser.add_argument("--in-process", action="store_true", help="all nodes in one process")
    args = parser.parse_args(argv)
    launch_args = ["--duration", str(2 * args.segment), "--out", args.out,
                   "--cmd", "0:0.2,0.1,0.1,walk", "--cmd", f"{args.segment:g}:0.4,0.2,0.2,trot"]
    if args.domain_id is not None:
        launch_args += ["--domain-id", str(args.domain_id)]
    if args.in_process:
        launch_args.append("--in-process")
    print("quad_stability demo: Eq. 27 omnidirectional walk, then trot "
          f"({args.segment:g} s each, lockstep, headless)", flush=True)
    code = launcher.main(launch_args)
    print(f"summary: {os.path.join(args.out, 'summary.json')}")
    return code


if __name__ == "__main__":
    sys.exit(main())
