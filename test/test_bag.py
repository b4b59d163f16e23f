"""MCAP bags (quad_stability_sim.bag): record, read (also with mcap_ros2 and rosbags), crash and
recover, replay timing, bad input, and the two replay uses of the issue:
1. /cmd_vel from a recorded run into a live stack; 2. /joint_states, /imu/data, /gait/state into
the state estimator alone, its /odom against the recorded /ground_truth/odom.

Every ROS participant here (this process and the subprocesses) stays on loopback
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) in a domain of its own (conftest.py, domains.py).
"""
import array
import os
import signal
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist, Vector3, WrenchStamped
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

import domains
from quad_stability.nodes import common
from quad_stability.nodes.conversions import (gait_msg, joint_state_msg, odometry_arrays, odometry_msg, plan_msg,
                                              to_quaternion, to_vector3, triangle_markers)
from quad_stability.nodes.state_estimator import StateEstimatorNode
from quad_stability_sim.bag.player import BagPlayer
from quad_stability_sim.bag.reader import BagReader, TruncatedBagError
from quad_stability_sim.bag.recorder import BagRecorderNode, BagWriter
from quad_stability_sim.bag.schema import ros2msg_schema, type_hash
from quad_stability_sim.monitor import CommandStep
from quad_stability_sim.stack import InProcessStack, default_params_file

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TIMING_TOLERANCE_S = 0.010  # replay: each message within 10 ms of its schedule (measured: see the print)


# -- helpers ---------------------------------------------------------------------------------------

def use_domain(monkeypatch, name) -> int:
    domain = domains.domain(f"bag_{name}")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    return domain


def subprocess_env(domain: int) -> dict:
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain),
                PYTHONPATH=os.pathsep.join([ROOT] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))


def bag_cli(*args, domain=None, timeout=60):
    domain = domains.domain("bag_tools") if domain is None else domain
    return subprocess.run([sys.executable, "-m", "quad_stability_sim.bag.cli", *map(str, args)], cwd=ROOT,
                          env=subprocess_env(domain), capture_output=True, text=True, timeout=timeout)


def start_cli(*args, domain):
    return subprocess.Popen([sys.executable, "-m", "quad_stability_sim.bag.cli", *map(str, args)], cwd=ROOT,
                            env=subprocess_env(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def spin_until(executor, condition, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.01)
    return condition()


def wait_for_subscribers(publisher, n=1, timeout_s=15.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and publisher.get_subscription_count() < n:
        time.sleep(0.02)
    return publisher.get_subscription_count() >= n


def ros_context(domain):
    ctx = Context()
    ctx.init(domain_id=domain)
    return ctx


def stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def same_values(ref, other, path="msg"):
    """Field by field (names from the rclpy message), exact: an rclpy message against a message
    decoded by another library (mcap_ros2's dynamic classes, rosbags' dataclasses)."""
    if hasattr(ref, "get_fields_and_field_types"):
        for name in ref.get_fields_and_field_types():
            same_values(getattr(ref, name), getattr(other, name), f"{path}.{name}")
        return
    if isinstance(ref, bytes) and len(ref) == 1 and not isinstance(other, (bytes, bytearray, list, np.ndarray)):
        ref = ref[0]  # a 'byte' field: rclpy gives b'\x01', the others an int
    if isinstance(ref, (list, tuple, array.array, np.ndarray, bytes, bytearray)):
        ref_items, other_items = list(ref), list(other)
        assert len(ref_items) == len(other_items), path
        for k, (a, b) in enumerate(zip(ref_items, other_items)):
            same_values(a, b, f"{path}[{k}]")
        return
    if isinstance(other, np.generic):
        other = other.item()
    assert ref == other, f"{path}: {ref!r} != {other!r}"


# -- the project's message types ---------------------------------------------------------------------

def project_messages():
    """(topic, type, QoS, message) for every topic the project publishes, with realistic content
    (odd-length strings and sequences, where serialize_message pads)."""
    t = stamp(12_345_678_901)
    q = np.linspace(-1.1, 1.3, 12)
    quat = np.array([0.01, -0.02, 0.3, 0.95])
    quat /= np.linalg.norm(quat)
    imu = Imu()
    imu.header.stamp, imu.header.frame_id = t, "imu_link"
    imu.orientation = to_quaternion(quat)
    imu.angular_velocity, imu.linear_acceleration = to_vector3((0.1, -0.2, 0.3)), to_vector3((0.05, 0.1, 9.81))
    imu.orientation_covariance = [1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6]
    imu.angular_velocity_covariance = [2e-6] * 9
    imu.linear_acceleration_covariance = [3e-4] * 9
    feet = np.array([[0.2, 0.15, 0.02], [0.2, -0.15, 0.02], [-0.2, -0.15, 0.02], [-0.2, 0.15, 0.02]])
    diag = DiagnosticArray()
    diag.header.stamp = t
    diag.status = [common.diagnostic_status("pybullet_sim", "quad_stability", DiagnosticStatus.WARN, "ok",
                                            {"mode": "lockstep", "sim_time_s": 12.345, "deadline_misses": 3}),
                   common.diagnostic_status("gait", "q", DiagnosticStatus.OK, "", {})]
    push = WrenchStamped()
    push.header.stamp, push.header.frame_id = t, "base_link"
    push.wrench.force, push.wrench.torque = Vector3(x=30.0, y=-5.5), Vector3(z=0.25)
    S, C = common.QOS_STREAM, common.QOS_COMMAND
    return [
        ("/clock", Clock, S, Clock(clock=t)),
        ("/joint_states", JointState, S, joint_state_msg(t, q, 2 * q, 3 * q)),
        ("/joint_commands", JointState, S, joint_state_msg(t, None, None, 4 * q)),
        ("/gait/state", JointState, S, gait_msg(t, [0.1, 0.35, 0.6, 0.85], [1.0] * 4, [0.75] * 4)),
        ("/imu/data", Imu, S, imu),
        ("/odom", Odometry, S, odometry_msg(t, (0.1, 0.2, 0.31), quat, (0.2, 0.01, 0.0), (0.0, 0.0, 0.1))),
        ("/ground_truth/odom", Odometry, S, odometry_msg(t, (0.11, 0.19, 0.3), quat, (0.21, 0.0, 0.01), (0.01, 0, 0))),
        ("/cmd_vel", Twist, C, Twist(linear=Vector3(x=0.2, y=0.1), angular=Vector3(z=0.1))),
        ("/plan/reference", JointTrajectory, S,
         plan_msg(t, (0.1, 0.0, 0.315), (0.2, 0, 0), (0, 0, 0), 0.05, 0.1, feet, feet * 0, feet * 0)),
        ("/plan/support_triangle", MarkerArray, S, triangle_markers(t, feet[:3, :2], (0.01, 0.02))),
        ("/diagnostics", DiagnosticArray, C, diag),
        ("/sim/push", WrenchStamped, C, push),
    ]


def test_schema_text_is_rosbag2s_layout_and_hashes_match_the_definition():
    text = ros2msg_schema("nav_msgs/msg/Odometry")
    sections = [line for line in text.splitlines() if line.startswith("MSG: ")]
    # depth first, each file's dependencies sorted, each type once
    assert sections == ["MSG: geometry_msgs/PoseWithCovariance", "MSG: geometry_msgs/Pose", "MSG: geometry_msgs/Point",
                        "MSG: geometry_msgs/Quaternion", "MSG: geometry_msgs/TwistWithCovariance",
                        "MSG: geometry_msgs/Twist", "MSG: geometry_msgs/Vector3", "MSG: std_msgs/Header",
                        "MSG: builtin_interfaces/Time"]
    assert text.count("=" * 80 + "\nMSG: ") == len(sections)
    with open(os.path.join(sys.prefix, "share", "nav_msgs", "msg", "Odometry.msg")) as f:
        assert text.startswith(f.read())
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    for _, cls, _, _ in project_messages():
        name = cls.__module__.split(".")[0] + "/msg/" + cls.__name__
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(ros2msg_schema(name), name))
        assert store.hash_rihs01(name) == type_hash(name), name  # rosbags' hash of our text == the .json's


# -- round trip --------------------------------------------------------------------------------------

def test_the_recorder_gets_a_latched_topic_published_before_it_started(tmp_path, monkeypatch):
    """/robot_description is sent once, transient local: the recorder's up-front subscription
    (STACK_TOPICS) asks for transient local too, so it gets what was sent before it existed."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    domain = use_domain(monkeypatch, "roundtrip")
    ctx = ros_context(domain)
    urdf = "<robot name='quad_stability'/>"
    try:
        node = Node("bag_test_latched", context=ctx)
        pub = node.create_publisher(String, "robot_description", QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        pub.publish(String(data=urdf))
        recorder = BagRecorderNode(tmp_path / "latched", context=ctx, discovery_period_s=3600.0)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(recorder)
        assert spin_until(executor, lambda: "/robot_description" in recorder.writer.topics, timeout_s=10.0), \
            "/robot_description not recorded"
        recorder.close()
        executor.shutdown()
        recorder.destroy_node()
        node.destroy_node()
    finally:
        ctx.shutdown()
    bag = BagReader(tmp_path / "latched")
    assert [m.msg.data for m in bag.messages(topics=["/robot_description"])] == [urdf]
    assert bag.topics["/robot_description"].offered_qos_profiles[0]["durability"] == "transient_local"


def test_round_trip_of_every_project_type_is_byte_exact_and_two_other_readers_agree(tmp_path, monkeypatch):
    domain = use_domain(monkeypatch, "roundtrip")
    messages = project_messages()
    ctx = ros_context(domain)
    try:
        node = Node("bag_test_publisher", context=ctx)
        tapped = {topic: [] for topic, *_ in messages}
        pubs = {}
        for topic, cls, qos, _ in messages:
            pubs[topic] = node.create_publisher(cls, topic, qos)
            node.create_subscription(cls, topic, tapped[topic].append, qos, raw=True)  # the wire bytes
        recorder = BagRecorderNode(tmp_path / "rt", topics=list(tapped), context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        executor.add_node(recorder)
        assert spin_until(executor, lambda: all(p.get_subscription_count() >= 2 for p in pubs.values())), \
            {t: p.get_subscription_count() for t, p in pubs.items()}
        for round_ in range(2):
            for topic, _, _, msg in messages:
                pubs[topic].publish(msg)
        n = 2 * len(messages)
        assert spin_until(executor, lambda: recorder.message_count == n and all(len(v) == 2 for v in tapped.values()))
        recorder.close()
        executor.shutdown()
        recorder.destroy_node()
        node.destroy_node()
    finally:
        ctx.shutdown()

    bag = BagReader(tmp_path / "rt")
    assert bag.has_summary and not bag.truncated and bag.message_count == n
    assert bag.topic_counts() == {t: 2 for t in sorted(tapped)}
    by_topic = {}
    times = []
    for m in bag.messages():
        by_topic.setdefault(m.topic, []).append(m)
        times.append(m.log_time_ns)
    assert times == sorted(times)
    from rclpy.serialization import serialize_message
    padded = 0
    for topic, cls, _, original in messages:
        got = by_topic[topic]
        assert [m.data for m in got] == tapped[topic], topic  # byte-exact: what arrived is what is stored
        assert all(m.msg == original for m in got), topic
        assert got[0].type == f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"
        padded += len(serialize_message(original)) != len(tapped[topic][0])
        info = bag.topics[topic]
        assert info.type_hash == type_hash(info.type) and info.type_hash.startswith("RIHS01_")
        assert info.offered_qos_profiles and info.offered_qos_profiles[0]["reliability"] == "reliable"
    print(f"\nround trip: {n} messages on {len(messages)} topics byte-exact; serialize_message padded {padded} "
          f"of {len(messages)} types (the raw subscription's bytes are the reference)")

    # reader 2: mcap + mcap_ros2's decoder (parses our ros2msg schema text)
    mcap_file = bag.files[0].path
    originals = {topic: msg for topic, _, _, msg in messages}
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == n
        assert {ch.topic: ch.metadata["topic_type_hash"] for ch in summary.channels.values()} == \
            {t: bag.topics[t].type_hash for t in bag.topics}
        decoded = 0
        for schema, channel, message, ros_msg in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            same_values(originals[channel.topic], ros_msg, channel.topic)
            decoded += 1
        assert decoded == n
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "version: 9" in metadata["rosbag2"]["serialized_metadata"]

    # reader 3: rosbags on the bag directory (metadata.yaml; checks each type hash against our schema)
    with AnyReader([Path(tmp_path / "rt")]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {t: 2 for t in tapped}
        count = 0
        for connection, timestamp, raw in reader.messages():
            same_values(originals[connection.topic], reader.deserialize(raw, connection.msgtype), connection.topic)
            count += 1
        assert count == n


# -- crash, stop, recover ----------------------------------------------------------------------------

def _counter_publisher(ctx):
    node = Node("bag_test_counter", context=ctx)
    return node, node.create_publisher(Twist, "/bag_test/counter", common.QOS_COMMAND)


def _indices(bag):
    return [int(m.msg.linear.x) for m in bag.messages(topics=["/bag_test/counter"])]


def test_sigkill_leaves_a_readable_prefix_and_recover_completes_it(tmp_path, monkeypatch):
    domain = use_domain(monkeypatch, "sigkill")
    flush_s = 0.5
    out = tmp_path / "killed"
    proc = start_cli("record", "-o", out, "--topics", "/bag_test/counter", "--flush-period", flush_s, domain=domain)
    ctx = ros_context(domain)
    try:
        node, pub = _counter_publisher(ctx)
        assert wait_for_subscribers(pub), "the recorder did not subscribe"
        sent_at = []
        t0 = time.monotonic()
        i = 0
        while time.monotonic() - t0 < 4.5 * flush_s:  # > 2 flush periods
            pub.publish(Twist(linear=Vector3(x=float(i))))
            sent_at.append(time.monotonic())
            i += 1
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        proc.communicate(timeout=10)
        node.destroy_node()
    finally:
        ctx.shutdown()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "metadata.yaml").exists()  # written at close only
    with pytest.raises(TruncatedBagError, match="truncated"):
        BagReader(out)
    prefix = BagReader(out, allow_truncated=True)
    got = _indices(prefix)
    flushed_before = sum(t < t_kill - 2 * flush_s for t in sent_at)
    print(f"\nSIGKILL after {len(sent_at)} messages: {len(got)} readable; "
          f"{flushed_before} were sent more than 2 flush periods before the kill")
    assert got == list(range(len(got)))  # a prefix, nothing missing inside it
    assert flushed_before <= len(got) <= len(sent_at)

    r = bag_cli("recover", out, "-o", tmp_path / "recovered", domain=domain)
    assert r.returncode == 0, r.stderr
    assert f"recovered {len(got)} messages" in r.stdout
    recovered = BagReader(tmp_path / "recovered")
    assert recovered.has_summary and not recovered.truncated and (tmp_path / "recovered" / "metadata.yaml").exists()
    assert _indices(recovered) == got
    assert recovered.topics["/bag_test/counter"].type_hash == prefix.topics["/bag_test/counter"].type_hash
    with AnyReader([tmp_path / "recovered"]) as reader:
        assert sum(1 for _ in reader.messages()) == len(got)
    assert bag_cli("info", tmp_path / "recovered", domain=domain).returncode == 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=lambda s: s.name)
def test_sigint_and_sigterm_leave_a_complete_bag(tmp_path, monkeypatch, sig):
    domain = use_domain(monkeypatch, sig.name)
    out = tmp_path / "stopped"
    proc = start_cli("record", "-o", out, "--topics", "/bag_test/counter", "--compression", "lz4", domain=domain)
    ctx = ros_context(domain)
    try:
        node, pub = _counter_publisher(ctx)
        assert wait_for_subscribers(pub), "the recorder did not subscribe"
        for i in range(30):
            pub.publish(Twist(linear=Vector3(x=float(i))))
            time.sleep(0.005)
        # acknowledged by the recorder's reader: in its queue, taken or not; the stop drains the queue
        assert pub.wait_for_all_acked(Duration(seconds=10))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=15)
        node.destroy_node()
    finally:
        ctx.shutdown()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    bag = BagReader(out)  # strict: a footer and a summary
    assert bag.has_summary and bag.files[0].statistics.message_count == 30
    assert bag.compression == "lz4"
    assert _indices(bag) == list(range(30))
    assert (out / "metadata.yaml").exists() and "version: 9" in bag.rosbag2_metadata()


# -- replay timing -------------------------------------------------------------------------------------

def _play_and_time(bag_dir, n, domain):
    """Plays bag_dir with the CLI (its own process) to a subscriber here; returns the receive
    times (monotonic) in order, and the player's last stderr line."""
    ctx = ros_context(domain)
    received = []
    try:
        node = Node("bag_test_timing", context=ctx)
        node.create_subscription(Twist, "/bag_test/remapped",
                                 lambda m: received.append((int(m.linear.x), time.monotonic())), common.QOS_COMMAND)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        proc = start_cli("play", bag_dir, "--remap", "/bag_test/timing:=/bag_test/remapped",
                         "--wait-for-subscribers", 10, domain=domain)
        try:
            spin_until(executor, lambda: len(received) == n or proc.poll() is not None, timeout_s=30)
            spin_until(executor, lambda: len(received) == n, timeout_s=1.0)
            _, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
        node.destroy_node()
    finally:
        ctx.shutdown()
    assert proc.returncode == 0, err
    assert [i for i, _ in received] == list(range(n))
    return np.array([t for _, t in received]), err.strip().splitlines()[-1]


def test_replay_sends_each_message_on_its_schedule(tmp_path, monkeypatch):
    domain = use_domain(monkeypatch, "timing")
    n, spacing_ns = 50, 20_000_000
    from rclpy.serialization import serialize_message
    with BagWriter(tmp_path / "timing") as w:
        w.add_topic("/bag_test/timing", "geometry_msgs/msg/Twist", [common.QOS_COMMAND])
        for i in range(n):
            w.write("/bag_test/timing", 5_000_000_000 + i * spacing_ns, serialize_message(Twist(linear=Vector3(x=float(i)))))
    schedule = np.arange(n) * spacing_ns * 1e-9
    worst = []
    for attempt in range(3):  # more tries if another process took the CPU (2 shared cores; CI once had two spikes)
        received, player_says = _play_and_time(tmp_path / "timing", n, domain)
        offset = received - schedule
        errors = offset - np.median(offset)  # a constant transport latency is not a schedule error
        worst.append(np.abs(errors).max())
        print(f"\nreplay timing, try {attempt + 1} ({n} messages 20 ms apart, player in its own process): "
              f"|receive time - schedule| median {np.median(np.abs(errors)) * 1e3:.2f} ms, "
              f"max {worst[-1] * 1e3:.2f} ms (tolerance {TIMING_TOLERANCE_S * 1e3:.0f} ms); "
              f"player says: {player_says}")
        if worst[-1] < TIMING_TOLERANCE_S:
            break
    assert min(worst) < TIMING_TOLERANCE_S, worst


# -- bad input -----------------------------------------------------------------------------------------

def _write_small_bag(path, compression):
    from rclpy.serialization import serialize_message
    with BagWriter(path, compression=compression, chunk_size=2048) as w:
        w.add_topic("/cmd_vel", "geometry_msgs/msg/Twist", [common.QOS_COMMAND])
        for i in range(200):
            w.write("/cmd_vel", 1_000_000_000 + i * 10_000_000, serialize_message(Twist(linear=Vector3(x=float(i)))))
    return Path(path) / f"{Path(path).name}_0.mcap"


def _flip_byte_in_a_chunk(mcap_path):
    with open(mcap_path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(mcap_path.read_bytes())
    # chunk record: opcode, length, start, end, uncompressed size, crc, compression (len + text), records
    records_start = chunk.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + len(chunk.compression) + 8
    k = records_start + (chunk.chunk_start_offset + chunk.chunk_length - records_start) // 2
    data[k] ^= 0x5A
    mcap_path.write_bytes(bytes(data))


def test_bad_input_gives_one_line_errors_and_exit_2(tmp_path, monkeypatch):
    use_domain(monkeypatch, "tools")
    cases = {}
    cases["missing path"] = (tmp_path / "nope", "no such file")
    (tmp_path / "empty.mcap").write_bytes(b"")
    cases["empty file"] = (tmp_path / "empty.mcap", "empty file")
    (tmp_path / "text.mcap").write_text("hello, not a bag\n")
    cases["not mcap"] = (tmp_path / "text.mcap", "not an MCAP file")
    (tmp_path / "emptydir").mkdir()
    cases["no mcap in dir"] = (tmp_path / "emptydir", "without .mcap")
    full = _write_small_bag(tmp_path / "full", "zstd")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    cases["truncated"] = (cut, "truncated")
    crc = _write_small_bag(tmp_path / "crc", "none")
    _flip_byte_in_a_chunk(crc)
    cases["bad CRC"] = (tmp_path / "crc", "CRC mismatch")
    zcrc = _write_small_bag(tmp_path / "zcrc", "zstd")
    _flip_byte_in_a_chunk(zcrc)
    cases["corrupt zstd chunk"] = (zcrc, "corrupt chunk")
    with open(tmp_path / "json.mcap", "wb") as f:  # a valid MCAP, but a JSON one
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema("Point", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/points", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b'{"x": 1}')
        w.finish()
    cases["json profile"] = (tmp_path / "json.mcap", "not a ROS 2 bag")
    with open(tmp_path / "ros2json.mcap", "wb") as f:  # says ros2, holds JSON
        w = Writer(f)
        w.start(profile="ros2", library="test")
        cid = w.register_channel("/points", "json", 0)
        w.add_message(cid, log_time=1, publish_time=1, data=b'{"x": 1}')
        w.finish()
    cases["json encoding"] = (tmp_path / "ros2json.mcap", "message encoding 'json'")
    assert BagReader(tmp_path / "full").message_count == 200  # the intact one is fine
    for name, (path, needle) in cases.items():
        for command in (["info"], ["play", "--rate", "1"]) if name in ("truncated", "bad CRC") else (["info"],):
            r = bag_cli(command[0], path, *command[1:])
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 2, (name, command, r.stderr)
            assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], (name, r.stderr)
            assert "Traceback" not in r.stderr
    r = bag_cli("recover", tmp_path / "nope")
    assert r.returncode == 2 and r.stderr.startswith("error: ") and len(r.stderr.strip().splitlines()) == 1
    r = bag_cli("play", tmp_path / "full", "--rate", "0")
    assert r.returncode == 2 and "rate" in r.stderr
    r = bag_cli("frobnicate")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_unknown_types_are_reported_and_skipped(tmp_path, monkeypatch):
    use_domain(monkeypatch, "tools")
    from rclpy.serialization import serialize_message
    with BagWriter(tmp_path / "mixed") as w:
        w.add_topic("/known", "geometry_msgs/msg/Twist", [common.QOS_COMMAND])
        w.add_topic("/alien", "alien_msgs/msg/Probe", [], type_hash="", schema_text="int32 depth\n")
        for i in range(5):
            w.write("/known", 10 + i, serialize_message(Twist(linear=Vector3(x=float(i)))))
            w.write("/alien", 10 + i, struct.pack("<4xi", i))
    bag = BagReader(tmp_path / "mixed")
    assert bag.topic_counts() == {"/alien": 5, "/known": 5}
    with pytest.warns(UserWarning, match="alien_msgs/msg/Probe"):
        got = list(bag.messages())
    assert [m.topic for m in got] == ["/known"] * 5 and "alien_msgs/msg/Probe" in bag.unknown_types
    assert len(list(bag.messages(decode=False))) == 10  # the raw bytes are still there
    r = bag_cli("info", tmp_path / "mixed")
    assert r.returncode == 0 and "unknown type" in r.stdout and "Count: 5" in r.stdout, r.stdout + r.stderr
    r = bag_cli("play", tmp_path / "mixed", "--topics", "/alien")
    assert r.returncode == 2 and "nothing to play" in r.stderr


# -- replay uses on a recorded stack run -----------------------------------------------------------

@pytest.fixture(scope="module")
def stack_bag(tmp_path_factory):
    """A 2 s walk of the in-process stack, every topic recorded on its executor (sim time)."""
    out = tmp_path_factory.mktemp("stack") / "walk"
    with pytest.MonkeyPatch.context() as mp:
        use_domain(mp, "stack")
        with InProcessStack(schedule=[CommandStep(0.0, 0.2, 0.0, 0.0, "walk")], record_dir=out) as stack:
            summary = stack.run(2.0)
    assert not summary["fell"]
    return out


def assert_every_tick(bag_dir) -> int:
    """The bag holds the /joint_states of every simulated tick from the first: header stamps 0,
    dt, 2 dt ... without a gap, each tick once (tick 0 may come more than once: the simulator
    offers it again until the first command), at least up to the last tick the simulator's
    /diagnostics reported; dt from those reports (sim_time_s / ticks). Returns the last tick."""
    bag = BagReader(bag_dir)
    stamps = Counter(common.header_stamp_ns(m.data) for m in bag.messages(topics=["/joint_states"], decode=False))
    reports = [{kv.key: kv.value for kv in status.values} for m in bag.messages(topics=["/diagnostics"])
               for status in m.msg.status if status.name == "pybullet_sim"]
    reported = [(int(r["ticks"]), float(r["sim_time_s"])) for r in reports if int(r["ticks"]) > 0]
    assert reported, "no /diagnostics of the simulator after tick 0 in the bag"
    ticks, sim_time_s = reported[-1]
    tick_ns = round(sim_time_s * 1e9 / ticks)
    last = max(stamps) // tick_ns
    assert last >= ticks, (last, ticks)
    missing = [k for k in range(last + 1) if stamps.get(k * tick_ns, 0) == 0]
    assert not missing, f"{len(missing)} of {last + 1} ticks missing, the first {missing[:5]}"
    assert len(stamps) == last + 1, sorted(set(stamps) - {k * tick_ns for k in range(last + 1)})[:5]
    repeated = [s // tick_ns for s, n in stamps.items() if n > 1 and s > 0]
    assert not repeated, f"ticks recorded more than once: {repeated[:5]}"
    return last


def test_recording_a_stack_run_gets_every_topic(stack_bag):
    bag = BagReader(stack_bag)
    counts = bag.topic_counts()
    for topic in ("/clock", "/joint_states", "/imu/data", "/gait/state", "/ground_truth/odom", "/odom",
                  "/joint_commands", "/plan/reference", "/cmd_vel", "/diagnostics"):
        assert counts.get(topic, 0) > 0, (topic, counts)
    assert assert_every_tick(stack_bag) >= 1000  # 500 Hz for 2 s of sim time
    assert 1.9e9 < bag.duration_ns < 2.2e9  # log times are sim time
    r = bag_cli("info", stack_bag)
    assert r.returncode == 0 and "Topic: /joint_states" in r.stdout, r.stderr
    print("\n" + r.stdout)


def test_replay_into_the_estimator_alone_reproduces_the_ground_truth(stack_bag, monkeypatch):
    domain = use_domain(monkeypatch, "estimator")
    bag = BagReader(stack_bag)
    truth = {}
    live = {}
    for m in bag.messages(topics=["/ground_truth/odom", "/odom"]):
        (truth if m.topic == "/ground_truth/odom" else live)[common.stamp_ns(m.msg.header.stamp)] = m.msg
    ctx = ros_context(domain)
    replayed = {}
    try:
        estimator = StateEstimatorNode(context=ctx, cli_args=["--ros-args", "--params-file", default_params_file()])
        listener = Node("bag_test_odom", context=ctx)
        listener.create_subscription(Odometry, "odom", lambda m: replayed.__setitem__(
            common.stamp_ns(m.header.stamp), m), common.QOS_STREAM)
        player = BagPlayer(bag, topics=["/joint_states", "/imu/data", "/gait/state"], context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        for n in (estimator, listener, player):
            executor.add_node(n)
        assert player.wait_for_subscribers(5.0)
        # lockstep: the three inputs of a tick (one log time), then wait for the tick's /odom, so a
        # slow (loaded) machine cannot make the estimator's keep-last-10 queues drop input
        ticks = 0
        missed = 0
        imu_in_tick = False
        while (step := player.play_next()) is not None:
            imu_in_tick |= step[0] == "/imu/data"
            following = player.peek_next()
            if following is None or following[1] != step[1]:
                # a tick has its /imu/data; the first log times can hold /joint_states alone (the
                # recorder joined after the first ticks and got their transient-local history)
                if imu_in_tick:
                    ticks += 1
                    missed += not spin_until(executor, lambda: len(replayed) >= ticks - missed, timeout_s=1.0)
                imu_in_tick = False
        expected = ticks
        for n in (player, listener, estimator):
            n.destroy_node()
        executor.shutdown()
    finally:
        ctx.shutdown()
    stamps = sorted(set(replayed) & set(truth))
    assert missed == 0 and len(replayed) == expected, (missed, len(replayed), expected)
    # the ground truth of every replayed tick was recorded, but perhaps the last one's (the run
    # stopped at it: the recorder may not have taken it yet)
    assert set(replayed) - set(truth) <= {max(replayed)}, sorted(set(replayed) - set(truth))[:5]
    est = np.array([odometry_arrays(replayed[s])[0] for s in stamps])
    gt = np.array([odometry_arrays(truth[s])[0] for s in stamps])
    v_est = np.array([odometry_arrays(replayed[s])[3] for s in stamps])
    v_gt = np.array([odometry_arrays(truth[s])[3] for s in stamps])
    p_err = np.linalg.norm(est - gt, axis=1)
    v_err = np.linalg.norm(v_est - v_gt, axis=1)
    both = sorted(set(replayed) & set(live))
    vs_live = max(np.linalg.norm(odometry_arrays(replayed[s])[0] - odometry_arrays(live[s])[0]) for s in both)
    travelled = np.linalg.norm(gt[-1, :2] - gt[0, :2])
    print(f"\nestimator replay: {len(stamps)} ticks, the robot went {travelled:.3f} m; position error vs ground truth "
          f"max {p_err.max() * 1e3:.1f} mm, final {p_err[-1] * 1e3:.1f} mm; velocity error RMS "
          f"{np.sqrt(np.mean(v_err ** 2)):.3f} m/s, max {v_err.max():.3f} m/s; vs the live run's /odom "
          f"max {vs_live * 1e3:.3f} mm over {len(both)} ticks")
    assert vs_live < 1e-6  # the same inputs in the same order: the live run's estimate, exactly
    assert p_err.max() < 0.05  # measured 29 mm after 0.41 m (leg odometry drift)
    assert np.sqrt(np.mean(v_err ** 2)) < 0.1  # measured 0.024 m/s


def test_player_options_rate_offset_filter_remap_and_clock(stack_bag, monkeypatch):
    domain = use_domain(monkeypatch, "tools")
    bag = BagReader(stack_bag)
    recorded = [m.log_time_ns for m in bag.messages(topics=["/cmd_vel"], decode=False)]
    ctx = ros_context(domain)
    clocks, cmds = [], []
    try:
        node = Node("bag_test_options", context=ctx)
        node.create_subscription(Clock, "/clock", lambda m: clocks.append(common.stamp_ns(m.clock)), common.QOS_STREAM)
        node.create_subscription(Twist, "/replayed/cmd_vel", lambda m: cmds.append(time.monotonic()),
                                 common.QOS_COMMAND)
        player = BagPlayer(bag, rate=4.0, start_offset_s=1.0, topics=["/cmd_vel"], clock=True, context=ctx,
                           remap=["/cmd_vel:=/replayed/cmd_vel"], wait_for_subscribers_s=5.0)
        assert list(player.publishers_by_topic) == ["/cmd_vel"]
        assert player.publishers_by_topic["/cmd_vel"].topic_name == "/replayed/cmd_vel"
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        player.start()
        assert spin_until(executor, player.done.is_set, timeout_s=10)
        spin_until(executor, lambda: len(cmds) == len(player.messages), timeout_s=1.0)
        player.destroy_node()
        node.destroy_node()
    finally:
        ctx.shutdown()
    expected = [t for t in recorded if t >= recorded[0] + 1_000_000_000]
    assert len(cmds) == len(expected) == len(player.messages)
    assert clocks == expected  # /clock carries each message's log time (sim time here)
    wall = cmds[-1] - cmds[0]
    assert wall == pytest.approx((expected[-1] - expected[0]) * 1e-9 / 4.0, abs=0.03)


def test_replayed_cmd_vel_drives_a_live_stack_forward(stack_bag, monkeypatch):
    use_domain(monkeypatch, "cmd_vel")
    with InProcessStack(schedule=[], gait="walk") as stack:
        player = BagPlayer(stack_bag, topics=["/cmd_vel"], loop=True, context=stack.context)
        stack.executor.add_node(player)
        player.start()
        try:
            summary = stack.run(2.5)
            samples = np.array(stack.monitor.samples)
        finally:
            player.stop()
            stack.executor.remove_node(player)
            player.destroy_node()
    assert not summary["fell"]
    dx = samples[-1, 1] - samples[0, 1]
    print(f"\n/cmd_vel replay into a live stack: {player.passes} passes of the recorded commands, "
          f"the robot walked {dx:.3f} m forward in {summary['sim_time_s']:.1f} s of sim time")
    assert dx > 0.2
