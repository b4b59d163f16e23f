"""Recording: BagWriter (writes a rosbag2-compatible MCAP bag directory; no node needed) and
BagRecorderNode (raw subscriptions to all topics or a chosen list, written with a BagWriter).

The bag directory, as rosbag2 (Jazzy, storage mcap) lays it out (DESIGN.md 6):

    <dir>/<name>_0.mcap    profile ros2; per type a ros2msg schema; per topic a cdr channel with
                           metadata offered_qos_profiles and topic_type_hash; messages with
                           log_time = publish_time = receive time (ns, node clock); chunks
                           (zstd / lz4 / none) with message indexes; at close a Metadata record
                           'rosbag2' {serialized_metadata} and the summary (schemas, channels,
                           Statistics, chunk and metadata indexes)
    <dir>/metadata.yaml    rosbag2_bagfile_information, version 9 (written at close)

A chunk is written at least every flush_period_s (and whenever it reaches chunk_size), and the
file is flushed then, so after a SIGKILL everything up to the last chunk can be read and
`quad-stability-bag recover` makes a complete bag of it.
"""
import os
import threading
import time

from mcap.writer import CompressionType, Writer
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from quad_stability_sim.bag import schema as bag_schema
from quad_stability_sim.bag.reader import BagError, get_message_class

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
LIBRARY = "quad_stability_sim.bag"


def _check_compression(compression: str) -> str:
    compression = (compression or "none").lower()
    if compression == "":
        compression = "none"
    if compression not in COMPRESSION:
        raise BagError(f"unknown compression {compression!r}: expected zstd, lz4 or none")
    return compression


class BagWriter:
    """Writes one rosbag2-compatible bag directory. Thread-safe; close() is idempotent.

    out_dir must not exist or be empty. The .mcap file is named after the directory.
    """

    def __init__(self, out_dir: str, compression: str = "zstd", chunk_size: int = 1 << 20):
        self.compression = _check_compression(compression)
        out_dir = os.path.abspath(out_dir)
        if os.path.exists(out_dir) and (not os.path.isdir(out_dir) or os.listdir(out_dir)):
            raise BagError(f"{out_dir} already exists and is not an empty directory")
        os.makedirs(out_dir, exist_ok=True)
        self.dir = out_dir
        self.file_name = f"{os.path.basename(out_dir)}_0.mcap"
        self.path = os.path.join(out_dir, self.file_name)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=COMPRESSION[self.compression])
        self._writer.start(profile="ros2", library=LIBRARY)
        self._file.flush()
        self._lock = threading.RLock()
        self._schemas = {}  # type -> schema id
        self.topics = {}  # topic -> dict(type, channel_id, offered_qos_profiles, type_description_hash, count)
        self._by_channel = {}
        self.message_count = 0
        self.start_ns = None
        self.end_ns = None
        self.unflushed = 0
        self.last_flush = time.monotonic()
        self.closed = False

    def add_topic(self, topic: str, type_name: str, offered_qos_profiles=(), type_hash=None, schema_text=None,
                  schema_encoding="ros2msg", qos_yaml=None) -> int:
        """Registers a channel (and its type's schema once). offered_qos_profiles: rclpy
        QoSProfiles or qos_dict() dicts; qos_yaml: the channel metadata text as is (recover)."""
        with self._lock:
            if topic in self.topics:
                return self.topics[topic]["channel_id"]
            type_name = bag_schema.normalize_type_name(type_name)
            if type_name not in self._schemas:
                if schema_text is None:
                    schema_text = bag_schema.ros2msg_schema(type_name)
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding=schema_encoding, data=schema_text.encode("utf-8"))
            profiles = [p if isinstance(p, dict) else bag_schema.qos_dict(p) for p in offered_qos_profiles]
            if qos_yaml is None:
                qos_yaml = bag_schema.qos_yaml(profiles)
            else:
                profiles = bag_schema.parse_qos_yaml(qos_yaml)
            if type_hash is None:
                type_hash = bag_schema.type_hash(type_name)
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name],
                metadata={"offered_qos_profiles": qos_yaml, "topic_type_hash": type_hash})
            self.topics[topic] = {"type": type_name, "channel_id": channel_id, "offered_qos_profiles": profiles,
                                  "type_description_hash": type_hash, "count": 0}
            self._by_channel[channel_id] = self.topics[topic]
            return channel_id

    def write(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns=None, sequence=None):
        with self._lock:
            if self.closed:
                return
            info = self.topics[topic]
            self._writer.add_message(channel_id=info["channel_id"], log_time=int(log_time_ns), data=bytes(data),
                                     publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                                     sequence=info["count"] if sequence is None else int(sequence))
            info["count"] += 1
            self.message_count += 1
            self.unflushed += 1
            self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
            self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)

    def flush(self):
        """Writes the chunk in progress (if it holds messages) and flushes the file."""
        with self._lock:
            if self.closed:
                return
            if self.unflushed:
                self._writer.flush()
                self.unflushed = 0
            self.last_flush = time.monotonic()

    def maybe_flush(self, period_s: float):
        if self.unflushed and time.monotonic() - self.last_flush >= period_s:
            self.flush()

    def bag_metadata(self) -> dict:
        """rosbag2's BagMetadata (version 9) as a dict, in rosbag2's key order."""
        start = self.start_ns or 0
        duration = (self.end_ns - start) if self.end_ns is not None else 0
        topics = [{"topic_metadata": {"name": name, "type": t["type"], "serialization_format": "cdr",
                                      "offered_qos_profiles": t["offered_qos_profiles"],
                                      "type_description_hash": t["type_description_hash"]},
                   "message_count": t["count"]} for name, t in self.topics.items()]
        return {"version": METADATA_VERSION, "storage_identifier": "mcap",
                "duration": {"nanoseconds": duration}, "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": self.message_count, "topics_with_message_count": topics,
                "compression_format": "", "compression_mode": "",
                "relative_file_paths": [self.file_name],
                "files": [{"path": self.file_name, "starting_time": {"nanoseconds_since_epoch": start},
                           "duration": {"nanoseconds": duration}, "message_count": self.message_count}],
                "custom_data": None, "ros_distro": ROS_DISTRO}

    def close(self):
        """The rosbag2 metadata record, the summary and footer, then metadata.yaml."""
        with self._lock:
            if self.closed:
                return
            self._writer.flush()
            meta = self.bag_metadata()
            self._writer.add_metadata("rosbag2", {"serialized_metadata": bag_schema.dump_yaml(meta)})
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            self.closed = True
            tmp = os.path.join(self.dir, "metadata.yaml.tmp")
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(bag_schema.dump_yaml({"rosbag2_bagfile_information": meta}))
            os.replace(tmp, os.path.join(self.dir, "metadata.yaml"))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def default_bag_name() -> str:
    return time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


# The stack's topics and their types: the one list of them. Relative names resolve in the
# recorder's namespace (only /clock is absolute: rclpy's time source reads it). The recorder
# subscribes to these when it starts, before anything publishes, so that a bag started before
# the simulator holds every tick of the run; other topics are found by discovery.
STACK_TOPICS = {
    "/clock": "rosgraph_msgs/msg/Clock",
    "joint_states": "sensor_msgs/msg/JointState",
    "imu/data": "sensor_msgs/msg/Imu",
    "ground_truth/odom": "nav_msgs/msg/Odometry",
    "ground_truth/foot_forces": "sensor_msgs/msg/JointState",
    "joint_commands": "quad_stability_msgs/msg/JointCommand",
    "gait/state": "sensor_msgs/msg/JointState",
    "odom": "nav_msgs/msg/Odometry",
    "grf_controller/forces": "sensor_msgs/msg/JointState",
    "grf_controller/qp": "diagnostic_msgs/msg/DiagnosticArray",
    "plan/reference": "trajectory_msgs/msg/JointTrajectory",
    "plan/support_triangle": "visualization_msgs/msg/MarkerArray",
    "cmd_vel": "geometry_msgs/msg/Twist",
    "sim/push": "geometry_msgs/msg/WrenchStamped",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "tf": "tf2_msgs/msg/TFMessage",
    "tf_static": "tf2_msgs/msg/TFMessage",
    "robot_description": "std_msgs/msg/String",
}
# Published transient local (latched): subscribed so too, or what was sent before is not received.
# Subscribed transient local: the latched ones, and the simulator's /joint_states and ground truth
# (offered transient local: lockstep sends tick 0 once, and a reader matched after it gets it from
# the writer's history, so a bag holds every tick however late the match came)
TRANSIENT_LOCAL_TOPICS = frozenset({"tf_static", "robot_description", "joint_states", "ground_truth/odom",
                                    "ground_truth/foot_forces"})


def installed_topics(known_topics=STACK_TOPICS) -> dict:
    """The known topics whose message types are installed here: those a recorder subscribes
    to up front (the launcher waits for as many subscriptions); the others are left to discovery."""
    out = {}
    for name, type_name in known_topics.items():
        try:
            get_message_class(type_name)
        except BagError:
            continue
        out[name] = type_name
    return out


def subscription_qos(offered, depth: int) -> QoSProfile:
    """What a raw subscription that takes everything the publishers send uses: reliable when every
    publisher offers reliable (else best effort), transient local when every one offers it."""
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    transient = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


class BagRecorderNode(Node):
    """Records topics into the bag directory `out_dir`; add it to any executor, then close().

    known_topics ({name: type}, STACK_TOPICS by default; relative names resolve in this node's
    namespace) are subscribed at once, before any publisher exists: reliable, volatile (transient
    local for TRANSIENT_LOCAL_TOPICS), so that a recorder started before the stack gets its first
    message. A known topic whose type is not installed here is left to discovery (installed_topics).
    topics: None = every topic (but hidden ones) with a publisher other than this node,
    discovered every discovery_period_s (wall time); or a list of names (these and no others).
    Discovered topics are subscribed reliable when every publisher offers reliable (else best
    effort), transient local when every publisher offers it; a known topic's subscription is made
    again so when a publisher would not match it. All subscriptions are raw (the exact bytes
    that arrived), keep last `qos_depth`; a topic's channel is written with its first message.
    log_time (and publish_time) is the node clock's now() at receipt: sim time with
    use_sim_time:=true. A chunk is written at least every flush_period_s (wall time).
    node_kwargs go to rclpy's Node (context=, parameter_overrides=, node_name= ...).
    """

    def __init__(self, out_dir, topics=None, compression="zstd", flush_period_s=1.0, discovery_period_s=0.5,
                 qos_depth=1000, chunk_size=1 << 20, exclude=(), known_topics=STACK_TOPICS, **node_kwargs):
        if flush_period_s <= 0:
            raise BagError(f"flush period must be > 0 s, got {flush_period_s}")
        super().__init__(node_kwargs.pop("node_name", "bag_recorder"), **node_kwargs)
        try:
            self.writer = BagWriter(out_dir, compression=compression, chunk_size=chunk_size)
        except Exception:
            super().destroy_node()
            raise
        self.flush_period_s = float(flush_period_s)
        self.qos_depth = int(qos_depth)
        # relative names are this node's namespace's (and remaps apply), as for any subscription
        self.requested = None if topics is None else list(dict.fromkeys(self.resolve_topic_name(t) for t in topics))
        self.exclude = {self.resolve_topic_name(t) for t in exclude}
        self.subscribed = {}  # topic -> (subscription, type, qos)
        self.known = set()  # topics subscribed up front (their QoS is checked against the publishers')
        self.skipped = {}  # topic -> reason (warned once)
        self.closed = False
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._own_timers = [self.create_timer(self.flush_period_s, self._on_flush_timer, clock=self._steady),
                        self.create_timer(discovery_period_s, self.discover, clock=self._steady)]
        self._subscribe_known(known_topics or {})
        self.discover()
        self.get_logger().info(f"recording into {self.writer.path} "
                               f"({'all topics' if self.requested is None else ', '.join(self.requested)}; "
                               f"compression {self.writer.compression}, chunk every <= {self.flush_period_s:g} s)")

    @property
    def bag_dir(self) -> str:
        return self.writer.dir

    @property
    def message_count(self) -> int:
        return self.writer.message_count

    def _own(self, info) -> bool:
        return info.node_name == self.get_name() and info.node_namespace == self.get_namespace()

    def _wanted(self, topic) -> bool:
        return topic not in self.exclude and (self.requested is None or topic in self.requested)

    def _publishers_of(self, topic):
        return [p for p in self.get_publishers_info_by_topic(topic) if not self._own(p)]

    def _subscribe_known(self, known_topics):
        for name, type_name in installed_topics(known_topics).items():
            topic = self.resolve_topic_name(name)
            if not self._wanted(topic):
                continue
            transient = name.lstrip("/") in TRANSIENT_LOCAL_TOPICS
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.qos_depth,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)
            if self._subscribe(topic, type_name, qos):
                self.known.add(topic)

    def _in_namespace(self, topic) -> bool:
        ns = self.get_namespace()
        return ns == "/" or topic.startswith(ns + "/")

    def discover(self):
        if self.closed:
            return
        for topic, types in self.get_topic_names_and_types():
            if not self._wanted(topic) or topic in self.skipped:
                continue
            if topic in self.subscribed:
                if topic in self.known:
                    self._check_known(topic)
                continue
            if self.requested is None and any(part.startswith("_") for part in topic.split("/")):
                continue  # hidden topics (rosbag2 leaves them out too unless asked)
            if self.requested is None and not self._in_namespace(topic):
                continue  # in a namespace: that robot's topics (and its clock), not another robot's
            publishers = self._publishers_of(topic)
            if not publishers:
                continue  # only subscribers so far, or only this node (its /rosout, /parameter_events)
            if len(types) != 1:
                self._skip(topic, f"it has {len(types)} types ({', '.join(types)})")
                continue
            self._subscribe(topic, types[0], subscription_qos([p.qos_profile for p in publishers], self.qos_depth))

    def _check_known(self, topic):
        """A known topic published with another type, or whose reliable (or transient local)
        subscription does not match a best-effort (or volatile) publisher: subscribe again as
        the publishers offer."""
        _, type_name, qos = self.subscribed[topic]
        publishers = self._publishers_of(topic)
        if not publishers:
            return
        offered = [p.qos_profile for p in publishers]
        types = sorted({p.topic_type for p in publishers})  # not the graph's: that has this node's too
        best_effort = any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered)
        volatile = any(q.durability == DurabilityPolicy.VOLATILE for q in offered)
        other_type = [t for t in types if t != type_name]
        if other_type or (best_effort and qos.reliability == ReliabilityPolicy.RELIABLE) or (
                volatile and qos.durability == DurabilityPolicy.TRANSIENT_LOCAL):
            self.destroy_subscription(self.subscribed.pop(topic)[0])
            self.known.discard(topic)
            if len(types) != 1:
                self._skip(topic, f"it has {len(types)} types ({', '.join(types)})")
                return
            self._subscribe(topic, types[0], subscription_qos(offered, self.qos_depth))

    def _skip(self, topic, reason):
        if topic not in self.skipped:
            self.skipped[topic] = reason
            self.get_logger().warn(f"not recording {topic}: {reason}")

    def _subscribe(self, topic, type_name, qos) -> bool:
        try:
            msg_class = get_message_class(type_name)
            bag_schema.ros2msg_schema(type_name)  # checked now, written with the first message
        except (BagError, bag_schema.SchemaError) as e:
            self._skip(topic, str(e))
            return False
        try:
            sub = self.create_subscription(msg_class, topic, lambda data, t=topic: self._on_message(t, data), qos,
                                           raw=True)
        except Exception as e:  # e.g. this process has the topic with another type already
            self.get_logger().warn(f"cannot subscribe to {topic} [{type_name}] now: {e}")
            return False
        self.subscribed[topic] = (sub, type_name, qos)
        self.get_logger().info(f"recording {topic} [{type_name}]")
        return True

    def unmatched(self):
        """Subscribed topics with a publisher in the graph that this node's subscription has not
        matched yet (in-process: wait until this is empty before the first step)."""
        return [topic for topic, (sub, _, _) in self.subscribed.items()
                if sub.get_publisher_count() < len(self._publishers_of(topic))]

    def _on_message(self, topic, data):
        if self.closed:
            return
        if topic not in self.writer.topics:
            _, type_name, qos = self.subscribed[topic]
            # the publishers' offered QoS; if the graph does not know them yet, what was asked for
            offered = [p.qos_profile for p in self._publishers_of(topic)] or [qos]
            self.writer.add_topic(topic, type_name, offered)
        now = self.get_clock().now().nanoseconds
        self.writer.write(topic, now, data, publish_time_ns=now)
        self.writer.maybe_flush(self.flush_period_s)

    def _on_flush_timer(self):
        if not self.closed:
            self.writer.flush()

    def close(self):
        """Stops recording and completes the bag (summary, metadata.yaml). Idempotent."""
        if self.closed:
            return
        self.closed = True
        for timer in self._own_timers:
            self.destroy_timer(timer)
        for sub, _, _ in self.subscribed.values():
            self.destroy_subscription(sub)
        self.writer.close()
        self.get_logger().info(f"bag closed: {self.writer.message_count} messages on "
                               f"{len(self.writer.topics)} topics in {self.writer.dir}")

    def destroy_node(self):
        self.close()
        return super().destroy_node()
