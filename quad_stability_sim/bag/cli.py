"""quad-stability-bag: record, play, inspect and recover rosbag2-compatible MCAP bags.

    quad-stability-bag record [-o DIR] [--topics T ...] [--compression zstd|lz4|none]
                              [--flush-period S] [--use-sim-time] [--namespace NS]
    quad-stability-bag play BAG [--rate R] [--start-offset S] [--topics T ...] [--remap A:=B ...]
                              [--loop] [--clock] [--wait-for-subscribers S]
    quad-stability-bag info BAG
    quad-stability-bag recover IN [-o OUT] [--compression zstd|lz4|none]

record and play keep DDS on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) unless that
variable is set or --allow-remote is given; ROS_DOMAIN_ID is taken from the environment.
Bad input (a missing, empty, truncated, corrupt or non-ROS 2 bag, a bad option) prints one line
`error: ...` on stderr and exits with 2.
"""
import argparse
import os
import sys
import time

from quad_stability.nodes import namespace as ros_namespace, stopping
from quad_stability_sim.bag.reader import BagError, BagReader, UnknownTypeError, get_message_class


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise BagError(f"{self.prog}: {message}")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="quad-stability-bag", description="Record, play, inspect and recover MCAP bags "
                                                       "(rosbag2 layout, readable by ros2 bag, Foxglove, rosbags).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("record", help="record topics into a bag directory")
    r.add_argument("-o", "--output", help="bag directory to create (default rosbag2_YYYY_MM_DD-HH_MM_SS)")
    r.add_argument("--topics", nargs="+", metavar="T", help="record only these topics (default: all)")
    r.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd",
                   help="chunk compression (default zstd)")
    r.add_argument("--flush-period", type=float, default=1.0, metavar="S",
                   help="write a chunk at least every S seconds (default 1.0): what a crash can lose")
    r.add_argument("--use-sim-time", action="store_true", help="log times from /clock instead of the wall clock")
    r.add_argument("--allow-remote", action="store_true", help="do not restrict DDS discovery to this host")
    r.add_argument("--namespace", default="/", metavar="NS",
                   help="the recorder in namespace NS: relative --topics, and by default only NS's topics and "
                        "NS/clock (default: the root, every topic)")

    pl = sub.add_parser("play", help="publish a bag's messages on their recorded schedule")
    pl.add_argument("bag", help="bag directory or .mcap file")
    pl.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    pl.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                    help="skip the first S seconds of the bag")
    pl.add_argument("--topics", nargs="+", metavar="T", help="play only these topics")
    pl.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO", help="publish topic FROM as TO")
    pl.add_argument("--loop", action="store_true", help="play again and again until interrupted")
    pl.add_argument("--clock", action="store_true", help="publish /clock with each message's log time")
    pl.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                    help="wait up to S seconds until every topic has a subscriber before starting")
    pl.add_argument("--allow-remote", action="store_true", help="do not restrict DDS discovery to this host")

    i = sub.add_parser("info", help="topics, types, counts, duration, start, end and size")
    i.add_argument("bag", help="bag directory or .mcap file")

    rc = sub.add_parser("recover", help="rewrite a truncated bag's readable part into a complete bag")
    rc.add_argument("input", help="bag directory or .mcap file")
    rc.add_argument("-o", "--output", help="bag directory to create (default: INPUT_recovered beside it)")
    rc.add_argument("--compression", choices=("zstd", "lz4", "none"), help="default: the input's")
    return p


# -- formatting --
def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0


def _stamp(ns) -> str:
    if ns is None:
        return "-"
    sec, frac = divmod(int(ns), 1_000_000_000)
    return time.strftime("%b %e %Y %H:%M:%S", time.localtime(sec)) + f".{frac:09d} ({sec}.{frac:09d})"


def format_info(bag: BagReader) -> str:
    names = [os.path.basename(f.path) for f in bag.files]
    lines = [f"Files:             {names[0]}"] + [f"                   {n}" for n in names[1:]]
    lines += [f"Bag size:          {_size(bag.size_bytes)}",
              "Storage id:        mcap",
              f"ROS Distro:        {bag.ros_distro or 'unknown'}",
              f"Duration:          {bag.duration_ns / 1e9:.9f}s",
              f"Start:             {_stamp(bag.start_ns)}",
              f"End:               {_stamp(bag.end_ns)}",
              f"Messages:          {bag.message_count}",
              f"Compression:       {bag.compression}"]
    topics = [bag.topics[t] for t in sorted(bag.topics)]
    if not topics:
        lines.append("Topic information: (none)")
    width = max((len(t.name) for t in topics), default=0)
    for k, t in enumerate(topics):
        note = ""
        try:
            get_message_class(t.type)
        except UnknownTypeError:
            note = " | (unknown type here: not decoded or played)"
        prefix = "Topic information: " if k == 0 else " " * 19
        lines.append(f"{prefix}Topic: {t.name:<{width}} | Type: {t.type} | Count: {t.count} | "
                     f"Serialization Format: {t.message_encoding}{note}")
    lines += ["Service:           0", "Service information: "]
    return "\n".join(lines)


# -- commands --
def _ros_environment(allow_remote: bool):
    if not allow_remote:
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from quad_stability_sim.bag.schema import ensure_ament_prefix_path
    ensure_ament_prefix_path()


class _Stop:
    """SIGINT / SIGTERM set a flag (and call `on_stop`); the main loop then closes cleanly.

    The process's one flag (nodes/stopping.py): a stop that came before, while this
    process was starting (the launcher's recorder child installs it first), counts."""

    def __init__(self, on_stop=None):
        self._flag = stopping.install()
        if on_stop:
            self._flag.listeners.append(lambda signum: on_stop())
            if self._flag:
                on_stop()

    @property
    def requested(self):
        return self._flag.signum


def _context():
    from rclpy.context import Context
    ctx = Context()
    try:
        ctx.init()
    except Exception as e:
        raise BagError(f"cannot start ROS: {e}") from None
    return ctx


DRAIN_QUIET_S = 0.1
DRAIN_MAX_S = 1.0  # a recorder stopped while the stack runs records this much longer at most


def drain(executor, node) -> None:
    """After the stop: records what has arrived but not yet been taken (a loaded recorder lags
    the stack), until nothing came for DRAIN_QUIET_S, at most DRAIN_MAX_S."""
    end = time.monotonic() + DRAIN_MAX_S
    quiet_since, count = time.monotonic(), node.message_count
    while time.monotonic() < end and time.monotonic() - quiet_since < DRAIN_QUIET_S:
        executor.spin_once(timeout_sec=0.02)
        if node.message_count != count:
            quiet_since, count = time.monotonic(), node.message_count


def cmd_record(args) -> int:
    _ros_environment(args.allow_remote)
    if args.flush_period <= 0:
        raise BagError(f"--flush-period must be > 0, got {args.flush_period}")
    try:
        ns_args = ros_namespace.ros_arguments(args.namespace)
    except ValueError as e:
        raise BagError(f"--namespace: {e}") from None
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from quad_stability_sim.bag.recorder import BagRecorderNode, default_bag_name
    stop = _Stop()
    out = args.output or default_bag_name()
    ctx = _context()
    node = None
    try:
        node = BagRecorderNode(out, topics=args.topics, compression=args.compression, flush_period_s=args.flush_period,
                               context=ctx, parameter_overrides=[Parameter("use_sim_time", value=args.use_sim_time)],
                               cli_args=["--ros-args"] + ns_args)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        print(f"recording into {node.bag_dir} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        while stop.requested is None:
            executor.spin_once(timeout_sec=0.1)
        drain(executor, node)
        node.close()
        print(f"recorded {node.message_count} messages on {len(node.writer.topics)} topics into {node.bag_dir}",
              file=sys.stderr)
        executor.shutdown()
    finally:
        if node is not None:
            node.destroy_node()
        if ctx.ok():
            ctx.shutdown()
    return 0


def cmd_play(args) -> int:
    _ros_environment(args.allow_remote)
    from quad_stability_sim.bag.player import BagPlayer, parse_remap
    remap = parse_remap(args.remap)
    bag = BagReader(args.bag)
    ctx = _context()
    player = None
    try:
        player = BagPlayer(bag, rate=args.rate, start_offset_s=args.start_offset, topics=args.topics, remap=remap,
                           loop=args.loop, clock=args.clock, wait_for_subscribers_s=args.wait_for_subscribers,
                           context=ctx)
        for topic, reason in player.skipped.items():
            print(f"warning: not playing {topic}: {reason}", file=sys.stderr)
        stop = _Stop(on_stop=player._stop.set)
        print(f"playing {len(player.messages)} messages on {len(player.publishers_by_topic)} topic(s) "
              f"({player.duration_s:.3f} s at rate {args.rate:g}{', looping' if args.loop else ''})",
              file=sys.stderr, flush=True)
        player.start()
        while not player.done.wait(0.1):
            pass
        late = [sent - due for _, due, sent in player.sent]
        if late:
            print(f"sent {len(late)} messages; lateness median {sorted(late)[len(late) // 2] * 1e3:.2f} ms, "
                  f"max {max(late) * 1e3:.2f} ms", file=sys.stderr)
        del stop
    finally:
        if player is not None:
            player.destroy_node()
        if ctx.ok():
            ctx.shutdown()
    return 0


def cmd_info(args) -> int:
    bag = BagReader(args.bag)
    bag.check()  # every chunk decompressed and its CRC checked
    print(format_info(bag))
    return 0


def recover(input_path: str, output: str = None, compression: str = None) -> dict:
    """Rewrites the readable part of a (truncated) bag into a complete bag directory; returns
    {"output", "messages", "topics", "readable_bytes", "size_bytes", "truncated"}."""
    from quad_stability_sim.bag.recorder import BagWriter
    from quad_stability_sim.bag.schema import SchemaError
    bag = BagReader(input_path, allow_truncated=True)
    if output is None:
        base = bag.path if os.path.isdir(bag.path) else os.path.splitext(bag.path)[0]
        output = base.rstrip(os.sep) + "_recovered"
    if compression is None:
        kinds = [k for f in bag.files for k in f.compression]
        compression = next((k for k in kinds if k), "none" if kinds else "zstd")
    writer = BagWriter(output, compression=compression)
    try:
        for name in sorted(bag.topics):
            t = bag.topics[name]
            try:
                writer.add_topic(name, t.type, type_hash=t.type_hash, schema_text=t.schema_text,
                                 schema_encoding=t.schema_encoding or "ros2msg", qos_yaml=t.offered_qos_yaml or "[]")
            except SchemaError as e:
                raise BagError(f"{name}: {e}") from None
        for m in bag.messages(decode=False):
            writer.write(m.topic, m.log_time_ns, m.data, publish_time_ns=m.publish_time_ns)
    finally:
        writer.close()
    readable = sum(f.readable_end for f in bag.files)
    return {"output": writer.dir, "messages": writer.message_count, "topics": len(writer.topics),
            "readable_bytes": readable, "size_bytes": bag.size_bytes, "truncated": bag.truncated}


def cmd_recover(args) -> int:
    r = recover(args.input, args.output, args.compression)
    source = (f"the truncated input ({r['readable_bytes']} of {r['size_bytes']} bytes readable)" if r["truncated"]
              else "the complete input")
    print(f"recovered {r['messages']} messages on {r['topics']} topics from {source} into {r['output']}")
    return 0


COMMANDS = {"record": cmd_record, "play": cmd_play, "info": cmd_info, "recover": cmd_recover}


def main(argv=None) -> int:
    try:
        args = _parser().parse_args(sys.argv[1:] if argv is None else argv)
        return COMMANDS[args.command](args)
    except BagError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as e:  # never a traceback; QUAD_STABILITY_DEBUG=1 shows it
        if os.environ.get("QUAD_STABILITY_DEBUG"):
            raise
        print(f"error: unexpected {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
