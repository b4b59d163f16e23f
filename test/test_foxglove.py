"""Viewing: quad-stability-foxglove (the Foxglove WebSocket protocol, checked from a plain
WebSocket client), and the viewer files (config/foxglove_layout.json, config/quad_stability.rviz)
and the recorder's topic list against the topic table of docs/topics.md.

ROS stays on loopback in a domain of its own (conftest.py, domains.py).
"""
import json
import os
import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, JointState

import domains
from quad_stability.legs import JOINT_NAMES
from quad_stability.nodes import common
from quad_stability.nodes.conversions import joint_state_msg, odometry_msg
from quad_stability_sim.bag.recorder import STACK_TOPICS
from quad_stability_sim.bag.schema import ros2msg_schema

REPO = Path(__file__).resolve().parents[1]
DOMAIN = domains.domain("foxglove")
SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk's name of ws-protocol v1
OP_MESSAGE_DATA = 0x01
TICK_NS = 2_000_000
TOPICS = {"/joint_states": JointState, "/imu/data": Imu, "/odom": Odometry}


class Publishers:
    """The three topics at 200 Hz from this process, stamps k * TICK_NS, k = 1, 2, ..."""

    def __init__(self, domain):
        self.context = Context()
        self.context.init(domain_id=domain)
        self.node = Node("foxglove_test_publisher", context=self.context)
        self.pubs = {t: self.node.create_publisher(cls, t, common.QOS_STREAM) for t, cls in TOPICS.items()}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        k = 0
        q = [0.1 * j for j in range(12)]
        while not self.stop.is_set():
            k += 1
            stamp = common.time_msg(k * TICK_NS)
            self.pubs["/joint_states"].publish(joint_state_msg(stamp, q, q, q))
            imu = Imu()
            imu.header.stamp, imu.header.frame_id = stamp, "imu_link"
            imu.linear_acceleration.z = 9.81
            self.pubs["/imu/data"].publish(imu)
            self.pubs["/odom"].publish(odometry_msg(stamp, (0.001 * k, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0),
                                                    (0.2, 0.0, 0.0), (0.0, 0.0, 0.0)))
            time.sleep(0.005)

    def close(self):
        self.stop.set()
        self.thread.join(5.0)
        self.node.destroy_node()
        self.context.shutdown()


@pytest.fixture
def bridge(tmp_path):
    """The executable as a user starts it, on a free port (--port 0: it prints the port); its
    output in bridge.log, shown when a test fails."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    log = tmp_path / "bridge.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "quad_stability_sim.foxglove_bridge", "--port", "0",
                                 "--domain-id", str(DOMAIN)], cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        port = None
        deadline = time.monotonic() + 60
        while port is None and time.monotonic() < deadline and proc.poll() is None:
            m = re.search(r"on ws://127\.0\.0\.1:(\d+)", log.read_text())
            port = int(m.group(1)) if m else time.sleep(0.05)
        assert port, "the bridge did not say where it serves:\n" + log.read_text()
        yield port
    finally:
        proc.terminate()
        try:
            assert proc.wait(10) == 0, "the bridge did not exit cleanly on SIGTERM"
        finally:
            proc.kill()
            print(log.read_text())  # shown with a failing test


def receive(ws, deadline):
    """The next frame: ('json', dict) or ('binary', bytes); None at the deadline."""
    from websockets.exceptions import ConnectionClosed
    try:
        frame = ws.recv(timeout=max(0.01, deadline - time.monotonic()))
    except TimeoutError:
        return None
    except ConnectionClosed:
        raise AssertionError("the server closed the connection") from None
    return ("json", json.loads(frame)) if isinstance(frame, str) else ("binary", frame)


def test_bridge_serves_three_topics_as_cdr_that_decodes(bridge):
    from websockets.sync.client import connect
    publishers = Publishers(DOMAIN)
    try:
        with connect(f"ws://127.0.0.1:{bridge}", subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
            channels = {}  # topic -> advertised channel
            deadline = time.monotonic() + 30
            while not set(TOPICS) <= set(channels) and time.monotonic() < deadline:
                frame = receive(ws, deadline)
                if frame and frame[0] == "json" and frame[1]["op"] == "advertise":
                    channels.update({c["topic"]: c for c in frame[1]["channels"]})
            assert set(TOPICS) <= set(channels), f"advertised: {sorted(channels)}"
            for topic, cls in TOPICS.items():
                c = channels[topic]
                type_name = f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"
                assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == ("cdr", type_name, "ros2msg"), c
                assert c["schema"] == ros2msg_schema(type_name)  # the text the bag recorder writes
            sub_ids = {k + 1: topic for k, topic in enumerate(TOPICS)}

            def subscribe(sids):
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": sid, "channelId": channels[sub_ids[sid]]["id"]} for sid in sids]}))
            subscribe(sub_ids)
            got = {topic: [] for topic in TOPICS}  # (log time, message)
            deadline = time.monotonic() + 30
            while min(len(v) for v in got.values()) < 100 and time.monotonic() < deadline:
                frame = receive(ws, deadline)
                unknown = frame and frame[0] == "json" and re.fullmatch(r"Unknown channel ID: (\d+)",
                                                                         frame[1].get("message", ""))
                if unknown:  # the SDK sent a channel's advertise before it knew it for this client: again
                    subscribe([sid for sid, t in sub_ids.items() if channels[t]["id"] == int(unknown.group(1))])
                if frame and frame[0] == "binary":
                    data = frame[1]
                    assert data[0] == OP_MESSAGE_DATA
                    sid, log_time = struct.unpack_from("<IQ", data, 1)
                    topic = sub_ids[sid]
                    got[topic].append((log_time, deserialize_message(data[13:], TOPICS[topic])))
            assert min(len(v) for v in got.values()) >= 100, {t: len(v) for t, v in got.items()}
    finally:
        publishers.close()
    for topic, received in got.items():
        ticks = [common.stamp_ns(m.header.stamp) // TICK_NS for _, m in received]
        # every message from the first one received on, in order: nothing lost, nothing twice
        assert ticks == list(range(ticks[0], ticks[0] + len(ticks))), (topic, ticks[:10])
        log_times = [t for t, _ in received]
        assert log_times == sorted(log_times) and abs(log_times[-1] / 1e9 - time.time()) < 60  # receive time, wall
    assert all(list(m.name) == list(JOINT_NAMES) and len(m.effort) == 12 for _, m in got["/joint_states"])
    assert all(m.header.frame_id == "imu_link" and m.linear_acceleration.z == 9.81 for _, m in got["/imu/data"])
    assert all(m.pose.pose.position.x == pytest.approx(0.001 * common.stamp_ns(m.header.stamp) / TICK_NS)
               for _, m in got["/odom"])
    print(f"\nfoxglove bridge: {sum(len(v) for v in got.values())} messages on 3 topics decoded, none lost")


def test_bridge_unadvertises_a_topic_whose_publisher_left(bridge):
    from websockets.sync.client import connect
    context = Context()
    context.init(domain_id=DOMAIN)
    try:
        node = Node("foxglove_test_leaving", context=context)
        pub = node.create_publisher(JointState, "/foxglove_test/leaving", common.QOS_STREAM)
        with connect(f"ws://127.0.0.1:{bridge}", subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
            channel_id = None
            deadline = time.monotonic() + 30
            while channel_id is None and time.monotonic() < deadline:
                frame = receive(ws, deadline)
                if frame and frame[0] == "json" and frame[1]["op"] == "advertise":
                    channel_id = next((c["id"] for c in frame[1]["channels"]
                                       if c["topic"] == "/foxglove_test/leaving"), None)
            assert channel_id is not None
            node.destroy_publisher(pub)
            gone = False
            deadline = time.monotonic() + 30
            while not gone and time.monotonic() < deadline:
                frame = receive(ws, deadline)
                gone = bool(frame and frame[0] == "json" and frame[1]["op"] == "unadvertise"
                            and channel_id in frame[1]["channelIds"])
            assert gone, "the channel of a topic without publishers was not unadvertised"
        node.destroy_node()
    finally:
        context.shutdown()


# -- viewer files and the topic table ---------------------------------------------------------------

def documented_topics() -> dict:
    """The topic table (docs/topics.md): name (without a leading /) -> type (pkg/msg/Type); services left out."""
    section = (REPO / "docs" / "topics.md").read_text()
    topics = {}
    for name, type_name, service in re.findall(r"^\| `([^`]+)` \| (\w+/\w+)( \(service\))? \|", section, re.M):
        if not service:
            pkg, msg = type_name.split("/")
            topics[name.lstrip("/")] = f"{pkg}/msg/{msg}"
    assert len(topics) > 10, "the topic table of docs/topics.md was not found"
    return topics


def foxglove_layout_topics(layout) -> set:
    """Every topic a Foxglove layout names: panel topics, 3D topics and URDF layers, plot paths."""
    topics = set()
    for config in layout["configById"].values():
        topics.update(config.get("topics", {}))
        topics.update(layer["topic"] for layer in config.get("layers", {}).values() if layer.get("topic"))
        topics.update(p["value"].split(".", 1)[0] for p in config.get("paths", []))
        if config.get("topicToRender"):
            topics.add(config["topicToRender"])
    return topics


def rviz_topics(rviz) -> set:
    topics = set()

    def walk(displays):
        for d in displays:
            for key in ("Topic", "Description Topic"):
                if isinstance(d.get(key), dict) and d[key].get("Value"):
                    topics.add(d[key]["Value"])
            walk(d.get("Displays", []))
    walk(rviz["Visualization Manager"]["Displays"])
    return topics


def test_every_topic_of_the_viewer_files_is_in_the_topic_table():
    table = documented_topics()
    layout = json.loads((REPO / "config" / "foxglove_layout.json").read_text())
    rviz = yaml.safe_load((REPO / "config" / "quad_stability.rviz").read_text())
    fox, rv = foxglove_layout_topics(layout), rviz_topics(rviz)
    for topics, what in ((fox, "foxglove_layout.json"), (rv, "quad_stability.rviz")):
        unknown = sorted(t for t in topics if t.lstrip("/") not in table)
        assert not unknown, f"{what} names topics docs/topics.md does not have: {unknown}"
    # what the issue asks to see, in both
    for needed in ("/robot_description", "/plan/support_triangle", "/odom"):
        assert needed in fox and needed in rv, needed
    for needed in ("/cmd_vel", "/joint_states", "/diagnostics"):
        assert needed in fox, needed
    kinds = {key.split("!")[0] for key in layout["configById"]}
    assert {"3D", "Plot", "DiagnosticSummary"} <= kinds, kinds
    assert {d["Class"] for d in rviz["Visualization Manager"]["Displays"]} >= {
        "rviz_default_plugins/RobotModel", "rviz_default_plugins/TF", "rviz_default_plugins/MarkerArray",
        "rviz_default_plugins/Odometry"}


def test_the_recorder_subscribes_up_front_to_every_topic_of_the_topic_table():
    table = documented_topics()
    known = {name.lstrip("/"): type_name for name, type_name in STACK_TOPICS.items()}
    missing = {t: ty for t, ty in table.items() if known.get(t) != ty}
    assert not missing, f"docs/topics.md topics not (or with another type) in recorder.STACK_TOPICS: {missing}"


def test_the_layout_file_is_what_its_script_makes():
    import importlib.util
    spec = importlib.util.spec_from_file_location("foxglove_layout", REPO / "scripts" / "foxglove_layout.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert (REPO / "config" / "foxglove_layout.json").read_text() == script.text(), \
        "config/foxglove_layout.json is stale: run scripts/foxglove_layout.py --write"
