"""quad-stability-cmd-vel: publishes geometry_msgs/Twist on /cmd_vel (there is no `ros2 topic pub` here).

    quad-stability-cmd-vel VX VY WZ [--rate HZ] [--duration S]
    quad-stability-cmd-vel --sequence "T:VX,VY,WZ;T:VX,VY,WZ;..." [--rate HZ] [--hold S]
    common options: [--domain-id N] [--allow-remote] [--wait S] [--namespace NS]

VX, VY in m/s and WZ in rad/s. The twist is repeated at --rate (default 20 Hz,
wall clock) until Ctrl-C or --duration seconds; --duration 0 publishes once.
--sequence holds each step from its start time T (wall seconds after the first
message) until the next, and ends --hold seconds (default 2) after the last
step's start. Nothing is sent at the end: the nodes' cmd_timeout_s brings the
robot to a stand. Before the first message the tool waits (at most --wait s,
default 5) for a subscriber. --namespace NS publishes on /NS/cmd_vel (a robot
launched with --namespace NS). Discovery stays on this host unless --allow-remote.
A non-finite number is an error (exit 2).
"""
import argparse
import math
import os
import sys
import time

from quad_stability.nodes.namespace import normalize as normalize_namespace

QOS_DEPTH = 10


class UsageError(Exception):
    pass


def finite(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{what} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise UsageError(f"{what} must be a finite number, got {text!r}")
    return value


def parse_sequence(text: str) -> list:
    """'T:VX,VY,WZ;T:...' -> [(t, vx, vy, wz)] sorted by t."""
    steps = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        try:
            t, rest = part.split(":")
            vx, vy, wz = rest.split(",")
        except ValueError:
            raise UsageError(f"bad sequence step {part!r}: expected T:VX,VY,WZ") from None
        t = finite(t, f"T of step {part!r}")
        if t < 0:
            raise UsageError(f"T of step {part!r} must be >= 0")
        steps.append((t, finite(vx, f"VX of step {part!r}"), finite(vy, f"VY of step {part!r}"),
                      finite(wz, f"WZ of step {part!r}")))
    if not steps:
        raise UsageError("--sequence has no steps")
    return sorted(steps)


def parse_args(argv):
    p = argparse.ArgumentParser(prog="quad-stability-cmd-vel", description=__doc__.split("\n\n")[0],
                                usage="%(prog)s VX VY WZ [options] | %(prog)s --sequence 'T:VX,VY,WZ;...' [options]")
    p.add_argument("twist", nargs="*", metavar="VX VY WZ", help="linear x, linear y (m/s), angular z (rad/s)")
    p.add_argument("--sequence", help="timed steps 'T:VX,VY,WZ;T:VX,VY,WZ' (T: wall seconds from start)")
    p.add_argument("--rate", default="20", help="repeat rate (Hz, default 20)")
    p.add_argument("--duration", help="seconds to publish (default: until Ctrl-C; 0 = once)")
    p.add_argument("--hold", default="2", help="with --sequence: seconds after the last step starts (default 2)")
    p.add_argument("--wait", default="5", help="max seconds to wait for a subscriber (default 5)")
    p.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: the environment's)")
    p.add_argument("--allow-remote", action="store_true", help="do not keep discovery on this host")
    p.add_argument("--namespace", default="/", metavar="NS", help="the robot's namespace (default: the root)")
    args = p.parse_args(argv)
    if (args.sequence is None) == (len(args.twist) == 0):
        raise UsageError("give either VX VY WZ or --sequence")
    if args.sequence is None:
        if len(args.twist) != 3:
            raise UsageError(f"expected 3 numbers VX VY WZ, got {len(args.twist)}")
        args.steps = [(0.0,) + tuple(finite(v, n) for v, n in zip(args.twist, ("VX", "VY", "WZ")))]
    else:
        args.steps = parse_sequence(args.sequence)
    args.rate = finite(args.rate, "--rate")
    if args.rate <= 0:
        raise UsageError("--rate must be > 0")
    args.duration = None if args.duration is None else finite(args.duration, "--duration")
    if args.duration is not None and args.duration < 0:
        raise UsageError("--duration must be >= 0")
    args.hold = finite(args.hold, "--hold")
    args.wait = finite(args.wait, "--wait")
    if args.hold < 0 or args.wait < 0:
        raise UsageError("--hold and --wait must be >= 0")
    try:
        args.namespace = normalize_namespace(args.namespace)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise UsageError(f"--domain-id must be in [0, 232], got {args.domain_id}")
    return args


def end_time(args) -> float:
    """Seconds after the first message when publishing stops (inf: until Ctrl-C)."""
    if args.sequence is not None:
        return args.steps[-1][0] + args.hold
    return math.inf if args.duration is None else args.duration


def step_at(steps, t: float):
    current = steps[0]
    for step in steps:
        if step[0] <= t:
            current = step
    return current


def publish(args) -> int:
    from geometry_msgs.msg import Twist
    from rclpy.context import Context
    from rclpy.duration import Duration
    from rclpy.node import Node

    from quad_stability.nodes.common import QOS_COMMAND

    context = Context()
    context.init()
    node = Node("cmd_vel_cli", namespace=args.namespace, context=context)
    try:
        pub = node.create_publisher(Twist, "cmd_vel", QOS_COMMAND)
        deadline = time.monotonic() + args.wait
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        if pub.get_subscription_count() == 0:
            print(f"quad-stability-cmd-vel: warning: no subscriber on {pub.topic_name} after {args.wait:g} s "
                  f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}); publishing anyway", file=sys.stderr)
        period = 1.0 / args.rate
        stop_at = end_time(args)
        t0 = time.monotonic()
        k = 0
        last = None
        while True:
            t = time.monotonic() - t0
            step = step_at(args.steps, t)
            msg = Twist()
            msg.linear.x, msg.linear.y, msg.angular.z = step[1], step[2], step[3]
            pub.publish(msg)
            if step is not last:
                print(f"t = {t:5.2f} s: {pub.topic_name} vx {step[1]:+.3f} vy {step[2]:+.3f} wz {step[3]:+.3f}", flush=True)
                last = step
            k += 1
            next_t = k * period
            if next_t >= stop_at:
                break
            time.sleep(max(0.0, next_t - (time.monotonic() - t0)))
        # reliable QoS: give the last message a (bounded) chance to be acknowledged
        pub.wait_for_all_acked(Duration(seconds=1.0))
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        if context.ok():
            context.shutdown()


def main(argv=None) -> int:
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
    except UsageError as e:
        print(f"quad-stability-cmd-vel: error: {e}", file=sys.stderr)
        return 2
    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    if not args.allow_remote:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return publish(args)


if __name__ == "__main__":
    sys.exit(main())
