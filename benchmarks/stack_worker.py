"""One measurement of the in-process stack (InProcessStack: the five nodes and the
monitor on one executor), run in a process of its own so that its peak memory
is the stack's alone and its ROS domain is its own.

    python benchmarks/stack_worker.py KIND --duration S --out RESULT.json [--bag DIR] [--domain-id N]

KIND:
  node_timing  lockstep; every subscription callback of every node is timed
               (wall and thread CPU time), the grf_controller's whole tick
               (GrfControllerNode.compute: conversions, core, publishing) and its
               parts, and the latency from the simulator publishing /joint_states
               of tick k to it receiving /joint_commands stamped k
  rtf          lockstep, nothing wrapped: the real-time factor, and the process's
               CPU time per tick
  ceiling      the same with every node's core computation answered from a cache
               (benchmarks/passthrough.py): the in-process ceiling of rtf
  realtime     --mode realtime (wall timer at the control rate): missed deadlines,
               the simulator's own count, and beside it a check from the order of
               events in the simulator: the /joint_commands stamped k reached its
               callback before it published the /joint_states of k+1
  record       lockstep with the bag recorder on the same executor, into --bag

The command schedule is the demo's: walk with the paper's Eq. 27 command for the
first half, then trot.
"""
import argparse
import os
import sys
import time
from collections import defaultdict

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import arrival_order_check, own_peak_rss_mb, percentiles_us, write_json  # noqa: E402
from quad_stability.nodes.common import header_stamp_ns  # noqa: E402

KINDS = ("node_timing", "rtf", "ceiling", "realtime", "record")
CONTROLLER_NODES = ("pybullet_sim", "gait_scheduler", "state_estimator", "com_planner", "grf_controller")


def demo_schedule(duration_s: float):
    from quad_stability_sim.monitor import CommandStep
    return [CommandStep(0.0, 0.2, 0.1, 0.1, "walk"), CommandStep(duration_s / 2, 0.4, 0.2, 0.2, "trot")]


def message_tick(msg, tick_ns: int):
    """The control tick a message belongs to (from its stamp), or None (e.g. /cmd_vel)."""
    if isinstance(msg, bytes):  # a raw subscription: a stamped message's header (a Clock's time) leads
        ns = header_stamp_ns(msg) if len(msg) >= 12 else -1
        return ns // tick_ns if ns >= 0 and ns % tick_ns == 0 else None
    stamp = getattr(msg, "clock", None)
    if stamp is None:
        header = getattr(msg, "header", None)
        stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    ns = stamp.sec * 1_000_000_000 + stamp.nanosec
    return ns // tick_ns if ns % tick_ns == 0 else None


class CallbackTimer:
    """Wraps callables and keeps (wall, CPU) seconds per label, and per node per tick."""

    def __init__(self, tick_ns: int):
        self.tick_ns = tick_ns
        self.samples = defaultdict(list)  # label -> [(wall_s, cpu_s)]
        self.per_tick = defaultdict(lambda: defaultdict(lambda: [0.0, 0.0]))  # node -> tick -> [wall, cpu]

    def callback(self, node_name: str, label: str, callback):
        """A subscription callback (one message argument)."""
        samples = self.samples[f"{node_name} {label}"]
        per_tick = self.per_tick[node_name]
        tick_ns = self.tick_ns
        perf, cpu = time.perf_counter, time.thread_time

        def timed(msg):
            c0, t0 = cpu(), perf()
            callback(msg)
            wall, used = perf() - t0, cpu() - c0
            samples.append((wall, used))
            tick = message_tick(msg, tick_ns)
            if tick is not None:
                acc = per_tick[tick]
                acc[0] += wall
                acc[1] += used
        return timed

    def function(self, label: str, function):
        """Any other callable, timed per call."""
        samples = self.samples[label]
        perf, cpu = time.perf_counter, time.thread_time

        def timed(*args, **kwargs):
            c0, t0 = cpu(), perf()
            result = function(*args, **kwargs)
            samples.append((perf() - t0, cpu() - c0))
            return result
        return timed

    def figures(self, skip_ticks: int) -> dict:
        out = {"callbacks": {}, "nodes_per_tick": {}}
        for label, samples in sorted(self.samples.items()):
            wall = [s[0] for s in samples]
            cpu = [s[1] for s in samples]
            out["callbacks"][label] = {**percentiles_us(wall, "wall"), **percentiles_us(cpu, "cpu")}
        for node, ticks in sorted(self.per_tick.items()):
            kept = [v for tick, v in ticks.items() if tick >= skip_ticks]
            out["nodes_per_tick"][node] = {**percentiles_us([v[0] for v in kept], "wall"),
                                           **percentiles_us([v[1] for v in kept], "cpu")}
        return out


GRF_TICK = "grf_controller tick (compute: conversions, core, publishing)"
GRF_CORE = "grf_controller core (GrfController.compute)"
GRF_QP = "grf_controller GrfQp.solve (matrices and proxsuite)"


def subscription_label(sub) -> str:
    callback = sub.callback
    owner = getattr(callback, "__self__", None)
    if owner is not None and type(owner).__name__ == "TimeSource":
        return f"{sub.topic_name} (time source)"
    return sub.topic_name


def watch_simulator(stack, latency: dict) -> None:
    """Stamps /joint_states publishing and /joint_commands arrival in the simulator (wall
    time, first of each tick). Only the header stamps are read: any command type works."""
    sim = stack.nodes["pybullet_sim"]
    tick_ns = sim.tick_ns
    published, received = latency["joint_states_published"], latency["joint_commands_received"]
    publish = sim.joint_pub.publish

    def stamped_publish(msg):
        published.setdefault(message_tick(msg, tick_ns), time.perf_counter())
        publish(msg)
    sim.joint_pub.publish = stamped_publish

    for sub in sim.subscriptions:
        if sub.topic_name == "/joint_commands":
            inner = sub.callback

            def stamped_command(msg, inner=inner):
                tick = message_tick(msg, tick_ns)
                if tick is not None:
                    received.setdefault(tick, time.perf_counter())  # the first arrival of a tick
                inner(msg)
            sub.callback = stamped_command


def instrument(stack, timer: CallbackTimer) -> None:
    """Times every node's subscriptions and the grf_controller's tick and its parts."""
    for name in CONTROLLER_NODES:
        node = stack.nodes[name]
        for sub in node.subscriptions:
            sub.callback = timer.callback(name, subscription_label(sub), sub.callback)
    grf = stack.nodes["grf_controller"]
    # the node's tick on its instance (it calls self.compute); the core and the QP on their classes,
    # as a gait with values of its own builds a new controller at its first tick (this process is
    # the benchmark's own). One the code no longer has is left out (its figure is then missing,
    # see instrumented_but_never_called)
    for owner, name, label in ((grf, "compute", GRF_TICK), (type(grf.controller), "compute", GRF_CORE),
                               (type(getattr(grf.controller, "qp", None)), "solve", GRF_QP)):
        if callable(getattr(owner, name, None)):
            setattr(owner, name, timer.function(label, getattr(owner, name)))
        else:
            timer.samples[label] = []


class MessageCounter:
    """Counts, per topic, the messages of a control tick (stamped on a tick) that every node of
    the stack publishes and that its subscriptions take: what one tick costs in messages."""

    def __init__(self, stack, tick_ns: int):
        self.published, self.delivered = defaultdict(int), defaultdict(int)
        for node in stack._all_nodes():
            for sub in node.subscriptions:
                sub.callback = self._counting(self.delivered, sub.topic_name, sub.callback, tick_ns)
            for pub in node.publishers:
                pub.publish = self._counting(self.published, pub.topic_name, pub.publish, tick_ns)

    @staticmethod
    def _counting(counts, topic, function, tick_ns):
        def counted(msg):
            if message_tick(msg, tick_ns) is not None:
                counts[topic] += 1
            return function(msg)
        return counted

    def figures(self, ticks: int) -> dict:
        per_tick = lambda counts: {t: n / ticks for t, n in sorted(counts.items())}  # noqa: E731
        return {"published_per_tick": per_tick(self.published), "delivered_per_tick": per_tick(self.delivered),
                "publishes_per_tick": sum(self.published.values()) / ticks,
                "deliveries_per_tick": sum(self.delivered.values()) / ticks}


def latency_figures(latency: dict, skip_ticks: int) -> dict:
    published, received = latency["joint_states_published"], latency["joint_commands_received"]
    lat = [received[k] - published[k] for k in received if k in published and k >= skip_ticks]
    return percentiles_us(lat, "latency")


def run(kind: str, duration_s: float, bag_dir=None) -> dict:
    from quad_stability_sim.stack import InProcessStack

    mode = "realtime" if kind == "realtime" else "lockstep"
    t_build = time.monotonic()
    stack = InProcessStack(mode=mode, schedule=demo_schedule(duration_s),
                           record_dir=bag_dir if kind == "record" else None)
    try:
        sim = stack.nodes["pybullet_sim"]
        timer = CallbackTimer(sim.tick_ns)
        latency = {"joint_states_published": {}, "joint_commands_received": {}}
        if kind == "ceiling":
            import passthrough
            for name, node in stack.nodes.items():
                passthrough.apply(name, node)
        if kind == "node_timing":
            instrument(stack, timer)
            messages = MessageCounter(stack, sim.tick_ns)
        if kind in ("node_timing", "realtime"):
            watch_simulator(stack, latency)  # after the timers: its own work is not timed
        # start-up (discovery, the first command) is left out of the wall time
        stack.spin_until(lambda: stack.monitor.sim_time_s > 0, 120.0)
        startup_wall_s = time.monotonic() - t_build
        sim_start_s, tick_start = stack.monitor.sim_time_s, sim.tick
        wall_start, cpu_start = time.monotonic(), time.process_time()
        summary = stack.run(duration_s, stop_on_fall=False)
        wall_s, cpu_s = time.monotonic() - wall_start, time.process_time() - cpu_start
        sim_s = stack.monitor.sim_time_s - sim_start_s
        ticks = sim.tick - tick_start
        out = {"kind": kind, "mode": mode, "duration_s": duration_s, "sim_time_s": stack.monitor.sim_time_s,
               "wall_time_s": wall_s, "real_time_factor": sim_s / wall_s if wall_s > 0 else None,
               "cpu_s": cpu_s, "cpu_us_per_tick": cpu_s * 1e6 / ticks if ticks > 0 else None,
               "startup_wall_s": startup_wall_s, "fell": summary["fell"], "fell_at_s": summary["fell_at_s"],
               "ticks": sim.tick, "deadline_misses": sim.deadline_misses,
               "physics_rate_hz": sim.p["physics_rate_hz"], "control_rate_hz": sim.p["control_rate_hz"],
               "commands_received": sim.commands_received}
        # the simulator's own count (realtime: at each tick after the first command came it
        # checks for that tick's command): as a share of the ticks since that first command
        first = min(latency["joint_commands_received"], default=None)
        judged = sim.tick - first if first is not None and first < sim.tick else max(sim.tick - 1, 1)
        out["deadline_miss_fraction_simulator_count"] = sim.deadline_misses / judged
        if kind in ("node_timing", "realtime"):
            # the cross-check from the order of events (in lockstep: all on time)
            published = {k: t for k, t in latency["joint_states_published"].items() if k is not None}
            out["arrival_order_check"] = arrival_order_check(published, latency["joint_commands_received"])
        if kind == "ceiling":
            out["passthrough_calls"] = {f"{name} {path}": stub.calls for name, node in stack.nodes.items()
                                        for path, stub in node.passthrough.items()}
        grf = stack.nodes["grf_controller"]
        out["grf_counts"] = dict(grf.counts)
        if kind == "node_timing":
            skip = 10  # tick 0 is offered again and again until every node is up
            out.update(timer.figures(skip))
            out["messages"] = messages.figures(max(sim.tick, 1))
            out.update(latency_figures(latency, skip))
            # a wrapper that saw no call means the node no longer calls through it (say, a
            # callback bound at construction): that figure is then missing, not zero
            out["instrumented_but_never_called"] = sorted(
                label for label, samples in timer.samples.items()
                if not samples and not label.endswith(("/cmd_vel", "/sim/push")))
    finally:
        stack.close()
    out["peak_rss_mb"] = own_peak_rss_mb()
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("kind", choices=KINDS)
    parser.add_argument("--duration", type=float, required=True, help="sim seconds")
    parser.add_argument("--out", required=True, help="result JSON file")
    parser.add_argument("--bag", help="bag directory (kind record)")
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: the environment's)")
    args = parser.parse_args(argv)
    if args.kind == "record" and not args.bag:
        parser.error("record needs --bag")
    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # read when rclpy starts, below
    result = run(args.kind, args.duration, args.bag)
    write_json(args.out, result)
    print(f"{args.kind}: sim {result['sim_time_s']:.2f} s, RTF {result['real_time_factor']:.3f}, "
          f"peak RSS {result['peak_rss_mb']:.0f} MB -> {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
