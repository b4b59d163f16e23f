"""What one message costs on this machine, with nothing computed around it.

    python benchmarks/message_cost.py --out R.json [--seconds S] [--subscribers K] [--domain-id N]

One publisher process sends a JointState shaped like /joint_states (12 joints,
position, velocity, effort) at the control rate, 500 Hz, from a wall timer; K
subscriber processes (default 2) take it with a callback that does nothing. Each
is a process of its own with rclpy's EventsExecutor, as the nodes are. After a
warm-up, every process reads its own CPU time (all its threads: the executor,
rclpy and Fast DDS's) over a steady window and divides it by the messages it
sent or took: the CPU of one publish (the timer's wake-up included, as a node's
callback wakes for its input) and of one delivery to one subscriber process.

The variants, one after the other:
  stack        the stack's QoS for its 500 Hz streams (reliable, keep-last 10), typed
  raw          the same QoS, taken as bytes (no Python message is built)
  raw_rosbags  taken as bytes and decoded with rosbags' CDR deserializer
  best_effort  best-effort QoS, typed
  filled       the stack's QoS; the publisher fills its message with new numbers and a new
               stamp before each publish, as a node's tick does
  wire         the same numbers and stamps written into CDR bytes (wire.FixedLayout), which are
               published: what the nodes' 500 Hz publishers now do

run.py multiplies these by the messages a control tick publishes and delivers
(counted in the in-process node-timing run) to give the CPU per tick the messages
alone need, beside the CPU two cores have per tick.
"""
import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import REPO_ROOT, ros_env, write_json  # noqa: E402

VARIANTS = ("stack", "raw", "raw_rosbags", "best_effort", "filled", "wire")
TOPIC = "message_cost/joint_states"
RATE_HZ = 500.0
WARMUP_S = 3.0  # discovery and matching, then the first messages


def child(role: str, variant: str, seconds: float) -> dict:
    """One publisher or subscriber process: its CPU per message over the window after WARMUP_S."""
    import numpy as np
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from quad_stability.nodes import common, wire
    from quad_stability.nodes.conversions import joint_state_msg

    qos = common.QOS_STREAM
    if variant == "best_effort":
        qos = type(qos)(depth=qos.depth, history=qos.history, durability=qos.durability,
                        reliability=ReliabilityPolicy.BEST_EFFORT)
    rclpy.init(args=[])
    node = rclpy.create_node(f"message_cost_{role}_{os.getpid()}")
    executor = EventsExecutor()
    executor.add_node(node)
    count = [0]
    if role == "pub":
        pub = node.create_publisher(JointState, TOPIC, qos)
        names = [f"joint_{i}" for i in range(12)]
        msg = JointState(name=names, position=[0.1] * 12, velocity=[0.2] * 12, effort=[0.3] * 12)
        layout = wire.FixedLayout(lambda stamp, *a: joint_state_msg(stamp, *a, names=names), [12] * 3)
        numbers = np.arange(36.0).reshape(3, 12)

        def send():
            ns = count[0] * 2_000_000
            if variant == "filled":
                pub.publish(joint_state_msg(common.time_msg(ns), *(numbers + ns * 1e-9), names=names, out=msg))
            elif variant == "wire":
                pub.publish(layout.encode(ns, *(numbers + ns * 1e-9)))
            else:
                pub.publish(msg)
            count[0] += 1
        node.create_timer(1.0 / RATE_HZ, send)
    else:
        decode = common.cdr_decoder(JointState) if variant == "raw_rosbags" else None  # the nodes' own decoding

        def take(msg):
            if decode is not None:
                decode(msg)
            count[0] += 1
        node.create_subscription(JointState, TOPIC, take, qos, raw=variant.startswith("raw"))
    t0 = time.monotonic()
    window = None
    while time.monotonic() - t0 < seconds:
        executor.spin_once(timeout_sec=0.05)
        if window is None and time.monotonic() - t0 >= WARMUP_S:
            window = (time.monotonic(), time.process_time(), count[0])
    wall, cpu, messages = (time.monotonic() - window[0], time.process_time() - window[1], count[0] - window[2])
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    return {"role": role, "variant": variant, "messages": messages, "window_wall_s": wall, "cpu_s": cpu,
            "cpu_us_per_message": cpu * 1e6 / messages if messages else None, "cores_used": cpu / wall}


def measure(variant: str, seconds: float, subscribers: int, domain_id: int) -> dict:
    """The publisher and the subscribers of one variant, run together; their figures."""
    env = ros_env(domain_id)
    argv = [sys.executable, os.path.abspath(__file__), "--child"]
    # the subscribers first and for longer: the publisher's window lies inside theirs
    subs = [subprocess.Popen(argv + ["sub", variant, f"{seconds + 2.0:g}"], env=env, cwd=REPO_ROOT,
                             stdout=subprocess.PIPE, text=True) for _ in range(subscribers)]
    time.sleep(1.0)
    pub = subprocess.run(argv + ["pub", variant, f"{seconds:g}"], env=env, cwd=REPO_ROOT, stdout=subprocess.PIPE,
                         text=True, timeout=seconds + 120)
    results = [json.loads(pub.stdout.strip().splitlines()[-1])]
    for sub in subs:
        out, _ = sub.communicate(timeout=seconds + 120)
        results.append(json.loads(out.strip().splitlines()[-1]))
    sent = results[0]
    taken = [r for r in results[1:] if r["cpu_us_per_message"] is not None]
    return {"publish_cpu_us": sent["cpu_us_per_message"],
            "delivery_cpu_us": sum(r["cpu_us_per_message"] for r in taken) / len(taken) if taken else None,
            "processes": results}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child":
        role, variant, seconds = argv[1], argv[2], float(argv[3])
        print(json.dumps(child(role, variant, seconds)), flush=True)
        return 0
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="result JSON file")
    parser.add_argument("--seconds", type=float, default=10.0, help="wall seconds per variant (warm-up included)")
    parser.add_argument("--subscribers", type=int, default=2)
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "100")))
    args = parser.parse_args(argv)
    if args.seconds <= WARMUP_S + 1.0:
        parser.error(f"--seconds must exceed the warm-up, {WARMUP_S:g} s, by more than 1 s")
    if args.subscribers < 1:
        parser.error("--subscribers must be at least 1")
    result = {"rate_hz": RATE_HZ, "subscribers": args.subscribers, "seconds": args.seconds, "variants": {}}
    for variant in VARIANTS:
        figures = measure(variant, args.seconds, args.subscribers, args.domain_id)
        result["variants"][variant] = figures
        print(f"{variant:12s} publish {figures['publish_cpu_us']:.0f} us CPU, delivery {figures['delivery_cpu_us']:.0f} "
              f"us CPU (mean of {args.subscribers} subscriber processes)", flush=True)
    write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
