"""What every node shares: parameter declaration, QoS, stamp sync, diagnostics, main()."""
import math
import struct
import sys

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from rclpy.experimental import EventsExecutor
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.clock_type import ClockType
from rclpy.exceptions import ParameterException
from rclpy.time import Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from quad_stability.nodes import stopping
from quad_stability.params import NODE_PARAMS, ParameterError

# Sensor streams and per-tick plans: reliable, keep the last few. Reliable so that
# lockstep never loses a tick; depth > 1 so that a burst is not overwritten.
QOS_STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# The trigger of a tick with newest_inputs (real time): only the newest sample is kept, so a
# node that fell behind computes the present tick, not a backlog.
QOS_NEWEST = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# /joint_states in lockstep: the simulator sends exactly one per tick and the nodes count them
# (StampSync's per_tick inputs), so none may be lost: reliable, a deep queue (a node that
# lags by up to sensor_timeout_s of ticks still gets every one), transient local so that a
# node that subscribes after the first tick still gets the tick-0 sample (the simulator
# sends it once). A real robot's driver (real time) may publish it volatile: QOS_STREAM.
QOS_JOINT_STATES = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Ground truth, for observers outside the lockstep chain (the run monitor), which may fall
# behind under load or be matched with the simulator after its first ticks: a deep queue
# (1 s of ticks), transient local, so that none of the samples a summary is made of is lost.
QOS_GROUND_TRUTH = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=500, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Commands from users (/cmd_vel): reliable.
QOS_COMMAND = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Diagnostics: reliable, a short history.
QOS_DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)

def joint_states_qos(newest_inputs: bool) -> QoSProfile:
    """A consumer's /joint_states subscription: with newest_inputs (real time) any reliable
    publisher's; in lockstep the simulator's every message (QOS_JOINT_STATES)."""
    return QOS_STREAM if newest_inputs else QOS_JOINT_STATES


_ROS_TYPE = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
             float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
             list: ParameterType.PARAMETER_DOUBLE_ARRAY}


def declare_parameters(node, node_kind: str) -> dict:
    """Declares `node_kind`'s parameters (params.py) on `node` and returns their checked values.

    A wrong type or an out-of-range value raises ParameterError naming the
    parameter and its allowed range, so the node stops at start-up.
    """
    values = {}
    for spec in NODE_PARAMS[node_kind]:
        kind = type(spec.default)
        descriptor = ParameterDescriptor(name=spec.name, type=_ROS_TYPE[kind], description=spec.description,
                                         additional_constraints=f"allowed: {spec.allowed()}",
                                         # a YAML integer for a double parameter is fine
                                         dynamic_typing=kind is float)
        # The range goes in additional_constraints, not in rclpy's range fields: then
        # spec.check() below, not rclpy, rejects a bad value, with one clear message.
        try:
            value = node.declare_parameter(spec.name, spec.default, descriptor).value
        except ParameterException as e:  # a value of the wrong type
            raise ParameterError(f"{node.get_name()}: parameter '{spec.name}' has the wrong type ({e}): "
                                 f"allowed {spec.allowed()}") from None
        values[spec.name] = spec.check(list(value) if kind is list else value, node.get_name())
    return values


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def time_msg(ns: int) -> TimeMsg:
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header_stamp_ns(raw: bytes) -> int:
    """header.stamp of a serialized message whose first field is a std_msgs/Header (or of a
    rosgraph_msgs/Clock), read from the bytes: CDR's 4-byte encapsulation header (little-endian
    here: byte 1 is 1), then int32 sec, uint32 nanosec."""
    if raw[1] != 1:
        raise ValueError("not little-endian CDR")
    sec, nanosec = struct.unpack_from("<iI", raw, 4)
    return sec * 1_000_000_000 + nanosec


def stamp_s(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


class StampSync:
    """Matches a tick's inputs by header stamp.

    Lockstep ticks are chains (sim -> estimator -> planner, sim -> controller -> sim):
    a node computes tick k only from inputs of known ticks, so a run does not depend on
    the order in which an executor happens to deliver messages. `put` files an input
    (a message, or what was parsed from it, with its stamp) and returns (k, {name: item})
    when that completes tick k, else None; never a tick older than the last one completed.

    synced inputs must carry stamp k. lagged inputs are those of tick k - lag_ns (of tick
    0 at the first ticks), returned as (item, stamp ns). The last `depth` stamps of each
    are kept (one node may run a tick ahead of another).

    per_tick inputs come exactly once per tick, in order, each stamped with its sample's
    time, which may be older than the tick (the simulator's /joint_states bus: a lost or
    late sample is replaced by the newest one delivered). They are counted, not matched
    by stamp: the message after the one of tick j is that of tick j + 1, or of its stamp's
    tick if that is later (the first one, or after messages were lost: a message is never
    sent before its sample was taken). So tick k waits for the message of tick k whatever
    the order in which topics are delivered; one older than max_age_ns does not complete
    the tick. An item None (a malformed message) counts but does not complete it either.

    held inputs are sampled (real time, where nothing is counted): the newest one stamped
    at most k and not older than max_age_ns, so that a lost or late /joint_states does not
    stall the chain; which one that is depends on the delivery order.
    """

    def __init__(self, synced, held=(), max_age_ns=0, depth=8, lagged=(), lag_ns=0, per_tick=(), tick_ns=0):
        if per_tick and tick_ns <= 0:
            raise ValueError("per_tick inputs need tick_ns")
        self.synced = {name: {} for name in synced}  # name -> {stamp ns: item}
        self.lagged = {name: {} for name in lagged}  # name -> {stamp ns: item}
        self.held = {name: [] for name in held}  # name -> the last `depth` (stamp ns, item), in arrival order
        self.per_tick = {name: {} for name in per_tick}  # name -> {tick ns: (stamp ns, item)}
        self.last_per_tick_ns = {name: None for name in per_tick}  # the tick of the last one counted
        self.max_age_ns = max_age_ns
        self.lag_ns = lag_ns
        self.tick_ns = tick_ns
        self.depth = depth
        self.last_tick_ns = None

    def put(self, name, item, ns=None):
        ns = stamp_ns(item.header.stamp) if ns is None else ns
        if name in self.held:
            box = self.held[name]
            box.append((ns, item))
            del box[:-self.depth]
            # a sample that comes after the rest of a tick completes the newest such tick
            pending = [k for k in self._synced_stamps() if self.last_tick_ns is None or k > self.last_tick_ns]
            return self._complete(max(pending)) if pending else None
        if name in self.per_tick:
            last = self.last_per_tick_ns[name]
            stamp_tick_ns = ns // self.tick_ns * self.tick_ns
            tick_ns = stamp_tick_ns if last is None else max(last + self.tick_ns, stamp_tick_ns)
            self.last_per_tick_ns[name] = tick_ns
            box = self.per_tick[name]
            box[tick_ns] = (ns, item)
            for old in sorted(box)[:-self.depth]:
                del box[old]
            return self._complete(tick_ns)
        box = self.synced[name] if name in self.synced else self.lagged[name]
        box[ns] = item
        for old in sorted(box)[:-self.depth]:
            del box[old]
        if name in self.synced:
            return self._complete(ns)
        # a lagged input of tick j completes tick j + lag (and, at the start, the ticks that use tick 0's)
        for k in sorted({ns + self.lag_ns} | ({k for k in self._synced_stamps() if k <= self.lag_ns} if ns == 0 else set())):
            if self.last_tick_ns is None or k > self.last_tick_ns:
                tick = self._complete(k)
                if tick is not None:
                    return tick
        return None

    def counts(self, name) -> bool:
        """Whether every message of input `name` must be put, a malformed one too (as None)."""
        return name in self.per_tick

    def synced_at(self, name, ns):
        """The kept item of synced input `name` stamped ns, or None."""
        return self.synced[name].get(ns)

    def _synced_stamps(self):
        stamps = None
        for box in self.synced.values():
            stamps = set(box) if stamps is None else stamps & set(box)
        return stamps or set()

    def _complete(self, ns):
        if any(ns not in box for box in self.synced.values()) or any(ns not in box for box in self.per_tick.values()):
            return None
        if self.last_tick_ns is not None and ns < self.last_tick_ns:
            # late: e.g. the gait scheduler's re-offer of tick 0 at start-up arriving after
            # tick 1 completed (the planner would see time go backwards). The same tick
            # again is fine: start-up re-offers rely on it.
            return None
        inputs = {name: box[ns] for name, box in self.synced.items()}
        for name, box in self.per_tick.items():
            sample_ns, item = box[ns]
            if item is None or not 0 <= ns - sample_ns <= self.max_age_ns:
                return None
            inputs[name] = item
        lagged_ns = max(ns - self.lag_ns, 0)
        for name, box in self.lagged.items():
            if lagged_ns not in box:
                return None
            inputs[name] = (box[lagged_ns], lagged_ns)
        for name, box in self.held.items():
            usable = [(k, item) for k, item in box if 0 <= ns - k <= self.max_age_ns]
            if not usable:
                return None
            inputs[name] = max(usable, key=lambda pair: pair[0])[1]
        self.last_tick_ns = ns
        return ns, inputs


class SimClockFromStamps:
    """use_sim_time without a /clock subscription: the node's clock is set from the stamps of
    its tick inputs, which are the simulator's sim time (`advance(ns)` at each input).

    A node with use_sim_time gets, from rclpy's TimeSource, one more subscription to /clock
    at the control rate, which costs a take and a deserialisation every tick in each node;
    the nodes whose work is driven by stamped inputs need no /clock of their own. The
    clock is the newest input stamp seen (it never goes back).
    """

    def __init__(self, node):
        self.clock = node.get_clock()
        self.newest_ns = -1
        source = node._time_source  # rclpy's: there is no public way to drop its /clock subscription
        self.active = source.ros_time_is_active
        if self.active and source._clock_sub is not None:
            node.destroy_subscription(source._clock_sub)
            source._clock_sub = None

    def advance(self, ns: int) -> None:
        if self.active and ns > self.newest_ns:
            self.newest_ns = ns
            self.clock.set_ros_time_override(Time(nanoseconds=ns, clock_type=ClockType.ROS_TIME))


def diagnostic_status(name: str, hardware_id: str, level: int, message: str, values: dict) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=name, hardware_id=hardware_id, message=message,
                            values=[KeyValue(key=k, value=format_value(v)) for k, v in values.items()])


def format_value(v) -> str:
    """A diagnostic value as text: floats to 6 significant digits."""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def publish_diagnostics(node, publisher, statuses) -> None:
    msg = DiagnosticArray()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.status = list(statuses)
    publisher.publish(msg)


def run(node_class, args=None) -> int:
    """main() of every node executable: one node, spun until SIGINT or SIGTERM (exit 0);
    a bad parameter exits 2.

    The stop is a flag (nodes/stopping.py), looked at between callbacks: a tick in
    progress finishes, then the node, the executor and rclpy shut down in that order.
    rclpy's own signal handlers are not installed (they raise KeyboardInterrupt inside
    the callback and shut the context down under it). Before the node spins (rclpy
    start-up, node construction) a stop ends it at once, also with exit code 0.
    """
    state = {}
    try:
        try:
            stop = stopping.install(raising=True)
            return _spin(node_class, args, stop, state)
        finally:
            stopping.STOP.raising = False
            _close(state)
    except (stopping.StopRequested, KeyboardInterrupt):  # KeyboardInterrupt: a SIGINT just before install()
        _close(state)  # in case it came before the finally's first line
        return 0


def _spin(node_class, args, stop, state) -> int:
    rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    state["rclpy"] = True
    try:
        state["node"] = node = node_class()
    except ParameterError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    # EventsExecutor: its wait-set-free dispatch is what makes a 500 Hz chain of
    # processes possible here (SingleThreadedExecutor rebuilds the wait set each spin)
    state["executor"] = executor = EventsExecutor()
    executor.add_node(node)
    stop.raising = False  # from here on callbacks run: the signal only sets the flag
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except rclpy.executors.ExternalShutdownException:
        pass
    return 0


def _close(state) -> None:
    """Executor, node, rclpy: each once, whatever of them exists."""
    executor = state.pop("executor", None)
    if executor is not None:
        executor.shutdown()
    node = state.pop("node", None)
    if node is not None:
        node.destroy_node()
    if state.pop("rclpy", False) and rclpy.ok():
        rclpy.shutdown()
