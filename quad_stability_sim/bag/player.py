"""Playback: BagPlayer publishes a bag's messages (the recorded bytes) on their log_time schedule.

    player = BagPlayer("run1", topics=["/cmd_vel"], rate=1.0, context=ctx)
    player.start()              # in a thread; or player.play() to block
    ...                         # spin whatever listens, in this thread
    player.wait(); player.destroy_node()

    while player.play_next():   # or lockstep: one message at a time, whatever the schedule
        ...                     # spin until the consumer has handled it

A consumer in the same process must keep up with the schedule (a reliable keep-last-N
subscription drops what it has not taken when N newer messages arrive); on a loaded machine
play slower (rate < 1) or in lockstep with play_next().

Message k of the selection is sent at start + (log_time_k - t_first - start_offset) / rate (wall
clock, monotonic); `sent` keeps (topic, due_s, sent_s) per message, both relative to the start.
Publishers take the recorded offered QoS (reliability, durability, liveliness, deadline,
lifespan; the depth when it is known) when all recorded publishers of a topic offered the same,
rosbag2's rule; else rclpy's default (reliable, volatile, keep last 10). clock=True publishes
rosgraph_msgs/Clock on /clock with each message's log time, before the message (a recorded
/clock is then not played).
"""
import threading
import time

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock

from quad_stability_sim.bag.reader import BagError, BagReader, get_message_class, UnknownTypeError
from quad_stability_sim.bag.schema import RMW_DURATION_INFINITE_NS

DEFAULT_DEPTH = 10
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}
_LIVELINESS = {"automatic": LivelinessPolicy.AUTOMATIC, "manual_by_topic": LivelinessPolicy.MANUAL_BY_TOPIC}
_COMPAT_KEYS = ("reliability", "durability", "deadline", "liveliness", "liveliness_lease_duration")


def parse_remap(items) -> dict:
    """['/a:=/b', ...] -> {'/a': '/b'}."""
    out = {}
    for item in items or ():
        if isinstance(item, (tuple, list)):
            src, dst = item
        else:
            src, sep, dst = str(item).partition(":=")
            if not sep or not src or not dst:
                raise BagError(f"bad remapping {item!r}: expected FROM:=TO, e.g. /cmd_vel:=/robot/cmd_vel")
        out[src] = dst
    return out


def _duration(d):
    try:
        ns = int(d["sec"]) * 1_000_000_000 + int(d["nsec"])
    except (KeyError, TypeError, ValueError):
        return None
    return None if ns <= 0 or ns >= RMW_DURATION_INFINITE_NS else Duration(nanoseconds=ns)


def playback_qos(profiles, topic="", logger=None) -> QoSProfile:
    """The QoS to offer on playback from a topic's recorded offered_qos_profiles (dicts)."""
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEFAULT_DEPTH)
    if not profiles:
        return qos
    first = profiles[0]
    if any(any(p.get(k) != first.get(k) for k in _COMPAT_KEYS) for p in profiles[1:]):
        if logger:
            logger.warn(f"{topic}: the recorded publishers offered different QoS; playing with the default")
        return qos
    qos.reliability = _RELIABILITY.get(first.get("reliability"), qos.reliability)
    qos.durability = _DURABILITY.get(first.get("durability"), qos.durability)
    qos.liveliness = _LIVELINESS.get(first.get("liveliness"), qos.liveliness)
    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
        d = _duration(first.get(key, {}))
        if d is not None:
            setattr(qos, key, d)
    depth = first.get("depth")
    if first.get("history") == "keep_last" and isinstance(depth, int) and depth > 0:
        qos.depth = depth
    return qos


class BagPlayer(Node):
    def __init__(self, bag, rate=1.0, start_offset_s=0.0, topics=None, remap=None, loop=False, clock=False,
                 wait_for_subscribers_s=0.0, **node_kwargs):
        if not rate > 0:
            raise BagError(f"rate must be > 0, got {rate}")
        if start_offset_s < 0:
            raise BagError(f"start offset must be >= 0 s, got {start_offset_s}")
        super().__init__(node_kwargs.pop("node_name", "bag_player"), **node_kwargs)
        self.reader = bag if isinstance(bag, BagReader) else BagReader(bag)
        self.rate = float(rate)
        self.loop = loop
        self.clock = clock
        self.wait_for_subscribers_s = float(wait_for_subscribers_s)
        self.remap = parse_remap(remap) if not isinstance(remap, dict) else dict(remap)
        missing = [t for t in (topics or ()) if t not in self.reader.topics]
        if missing:
            raise BagError(f"topic {missing[0]} is not in the bag (it has {', '.join(sorted(self.reader.topics))})")
        selected = [t for t in sorted(self.reader.topics) if topics is None or t in topics]
        if clock and "/clock" in selected:
            selected.remove("/clock")
            self.get_logger().info("--clock: the recorded /clock is not played")
        self.publishers_by_topic = {}
        self.skipped = {}
        for topic in selected:
            info = self.reader.topics[topic]
            try:
                cls = get_message_class(info.type)
            except UnknownTypeError as e:
                self.skipped[topic] = str(e)
                self.get_logger().warn(f"skipping {topic}: {e}")
                continue
            qos = playback_qos(info.offered_qos_profiles, topic, self.get_logger())
            self.publishers_by_topic[topic] = self.create_publisher(cls, self.remap.get(topic, topic), qos)
        if not self.publishers_by_topic:
            raise BagError("nothing to play: no selected topic has a known type" if selected
                           else "nothing to play: the selection is empty")
        self.clock_pub = self.create_publisher(Clock, "/clock", QoSProfile(depth=DEFAULT_DEPTH)) if clock else None
        msgs = [(m.log_time_ns, m.topic, m.data) for m in self.reader.messages(topics=list(self.publishers_by_topic),
                                                                              decode=False)]
        msgs.sort(key=lambda m: m[0])  # stable: file order among equal times
        if not msgs:
            raise BagError("nothing to play: the selected topics have no messages")
        self.t_first_ns = msgs[0][0] + round(start_offset_s * 1e9)
        self.messages = [m for m in msgs if m[0] >= self.t_first_ns]
        if not self.messages:
            raise BagError(f"nothing to play: the start offset {start_offset_s} s is past the bag's end")
        self.sent = []  # (topic, due_s, sent_s) relative to the start of the (last) pass
        self.passes = 0
        self._next = 0  # play_next()'s position
        self._stop = threading.Event()
        self.done = threading.Event()
        self._thread = None

    @property
    def duration_s(self) -> float:
        return (self.messages[-1][0] - self.t_first_ns) * 1e-9 / self.rate

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Waits (wall time) until every publisher has a subscriber; False on timeout."""
        deadline = time.monotonic() + timeout_s
        pubs = list(self.publishers_by_topic.values()) + ([self.clock_pub] if self.clock_pub else [])
        while time.monotonic() < deadline and not self._stop.is_set():
            if all(p.get_subscription_count() > 0 for p in pubs):
                return True
            time.sleep(0.01)
        return all(p.get_subscription_count() > 0 for p in pubs)

    def _sleep_until(self, due: float) -> bool:
        while True:
            dt = due - time.monotonic()
            if dt <= 0:
                return True
            if self._stop.wait(min(dt, 0.1)):
                return False

    def play(self) -> int:
        """Plays (loops until stop() with loop=True) in this thread; returns the messages sent."""
        self.done.clear()
        try:
            if self.wait_for_subscribers_s > 0 and not self.wait_for_subscribers(self.wait_for_subscribers_s):
                self.get_logger().warn(f"not every topic has a subscriber after {self.wait_for_subscribers_s:g} s; "
                                       f"playing anyway")
            count = 0
            while not self._stop.is_set():
                self.sent = []
                self.passes += 1
                t0 = time.monotonic()
                last_clock = None
                for log_ns, topic, data in self.messages:
                    due = (log_ns - self.t_first_ns) * 1e-9 / self.rate
                    if not self._sleep_until(t0 + due):
                        return count
                    last_clock = self._publish(log_ns, topic, data, last_clock)
                    self.sent.append((topic, due, time.monotonic() - t0))
                    count += 1
                if not self.loop:
                    break
            return count
        finally:
            self.done.set()

    def _publish(self, log_ns, topic, data, last_clock):
        if self.clock_pub is not None and log_ns != last_clock:
            self.clock_pub.publish(Clock(clock=Time(nanoseconds=log_ns).to_msg()))
        self.publishers_by_topic[topic].publish(data)
        return log_ns

    def play_next(self):
        """Publishes the next message now, whatever the schedule (rosbag2's play_next): replay
        in lockstep with a consumer that must not miss a message (publish, spin until it has
        answered, repeat). Returns (topic, log_time_ns), or None after the last message."""
        if self._next >= len(self.messages):
            return None
        log_ns, topic, data = self.messages[self._next]
        previous = self.messages[self._next - 1][0] if self._next else None
        self._publish(log_ns, topic, data, previous)
        self._next += 1
        return topic, log_ns

    def peek_next(self):
        """(topic, log_time_ns) of the message play_next() would send, or None."""
        if self._next >= len(self.messages):
            return None
        log_ns, topic, _ = self.messages[self._next]
        return topic, log_ns

    def start(self) -> "BagPlayer":
        """Plays in a background thread (publishing is thread-safe in rclpy)."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.play, name="bag_player", daemon=True)
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def wait(self, timeout_s=None) -> bool:
        return self.done.wait(timeout_s)

    def destroy_node(self):
        self.stop()
        return super().destroy_node()
