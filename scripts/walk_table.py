#!/usr/bin/env python3
"""Runs the closed-loop cases of test/test_closed_loop.py (10 s each, in-process,
lockstep, config/tuned.yaml unless --params) and prints the table of
commanded against measured velocity that docs/measured.md shows."""
import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
from quad_stability_sim.monitor import CommandStep  # noqa: E402
from quad_stability_sim.stack import InProcessStack  # noqa: E402

CASES = [("walk", (0.1, 0, 0)), ("walk", (0.2, 0, 0)), ("trot", (0.2, 0, 0)), ("trot", (0.4, 0, 0)),
         ("walk", (0.2, 0.1, 0.1)), ("trot", (0.4, 0.2, 0.2)), ("trot", (0, 0.1, 0)), ("walk", (0, 0.05, 0)),
         ("walk", (0, 0.1, 0)), ("trot", (0, 0, 0.4)), ("walk", (0, 0, 0.2))]


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default=None)
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()
    print("| gait | commanded vx, vy, wz | measured vx, vy, wz | max tilt (rad) | min height (m) | fell | RTF |")
    print("|---|---|---|---|---|---|---|")
    for gait, cmd in CASES:
        with InProcessStack(params_file=args.params, schedule=[CommandStep(0.0, *cmd, gait)]) as stack:
            s = stack.run(args.duration)
        m = s.get("mean_velocity", {"vx": float("nan"), "vy": float("nan"), "wz": float("nan")})
        fell = f"at {s['fell_at_s']:.1f} s" if s["fell"] else "no"
        print(f"| {gait} | {cmd[0]:.2f}, {cmd[1]:.2f}, {cmd[2]:.2f} | {m['vx']:.3f}, {m['vy']:.3f}, {m['wz']:.3f} "
              f"| {s['max_tilt_rad']:.3f} | {s['min_height_m']:.3f} | {fell} | {s['real_time_factor']:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
