"""What every node shares: parameters (declared, checked, changed live), QoS, stamp sync, diagnostics, main()."""
import array
import functools
import math
import struct
import sys
import time

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from rclpy.experimental import EventsExecutor
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from sensor_msgs.msg import Imu, JointState
from tf2_msgs.msg import TFMessage
from rclpy.clock_type import ClockType
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from quad_stability.legs import N_LEGS
from quad_stability.nodes import stopping
from quad_stability.nodes.conversions import MAX_GAIT_TICKS, set_transform, transform_msg
from quad_stability.params import READ_ONLY, ParameterError, declared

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
# Inputs a node only samples (the state publisher's, for tf at 50 Hz): best effort, keep last 1.
# Measured here: a reliable reader in another process costs the publisher about 27 us of CPU a
# message, a best-effort one about 4 (the reliability protocol's traffic), which the 500 Hz
# publishers would pay every tick.
QOS_SAMPLED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)
# tf: as tf2's broadcaster (reliable, keep last 100).
QOS_TF = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
# Published once for whoever comes later (tf_static, robot_description): transient local, keep last 1.
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Diagnostics: reliable, a short history.
QOS_DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)

def gait_qos(newest_inputs: bool) -> QoSProfile:
    """A consumer's /gait/state subscription: in lockstep every message (QOS_STREAM); with
    newest_inputs (real time) the newest, as the tick's other inputs (QOS_NEWEST). A message
    holds 10 ticks: a node that fell behind would otherwise take ten messages, 0.2 s of the
    schedule, before the newest, and the controller went to safe mode on a stale gait while its
    IMU was fresh."""
    return QOS_NEWEST if newest_inputs else QOS_STREAM


def joint_states_qos(newest_inputs: bool) -> QoSProfile:
    """A consumer's /joint_states subscription: with newest_inputs (real time) any reliable
    publisher's; in lockstep the simulator's every message (QOS_JOINT_STATES)."""
    return QOS_STREAM if newest_inputs else QOS_JOINT_STATES


_ROS_TYPE = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
             float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
             list: ParameterType.PARAMETER_DOUBLE_ARRAY}


def _python_value(value):
    """A parameter value as Param.check takes it: arrays (array.array from a message) as lists."""
    return list(value) if isinstance(value, (array.array, tuple)) else value


def read_only_reason(node_name: str, spec) -> str:
    return (f"{node_name}: parameter '{spec.name}' is read-only: the node is built from it at start-up "
            f"(set it in the params file or with -p {spec.name}:=VALUE and restart the node)")


def declare_parameters(node, node_kind: str) -> dict:
    """Declares `node_kind`'s parameters (params.py) on `node` and returns their checked values.

    A wrong type or an out-of-range value raises ParameterError naming the parameter
    and its allowed range, so the node stops at start-up. On a ParameterNode a change
    at run time is checked and applied (params.py's `live`); on any other node every
    parameter is read-only: a change the node would not apply is refused, not ignored.
    A per-gait form (`walk.raibert_k`, params.per_gait_forms) is declared unset: its value
    is None unless the params file or an override gives one.
    """
    live_node = isinstance(node, ParameterNode)
    specs = {spec.name: spec for spec in declared(node_kind)}
    if live_node:
        node._param_specs, node._param_pending = specs, {}
    values = {}
    for spec in specs.values():
        kind = type(spec.default)
        # dynamic_typing: spec.check(), not rclpy, judges the type as well as the range, with
        # one message at start-up and at run time (a YAML integer for a double is fine). The
        # range goes in additional_constraints, not in rclpy's range fields, for the same reason.
        descriptor = ParameterDescriptor(name=spec.name, type=_ROS_TYPE[kind], description=spec.description,
                                         additional_constraints=f"allowed: {spec.allowed()}; live: {spec.live}",
                                         read_only=spec.live == READ_ONLY or not live_node, dynamic_typing=True)
        value = node.declare_parameter(spec.name, None if spec.gait else spec.default, descriptor).value
        values[spec.name] = None if spec.gait and value is None else spec.check(_python_value(value), node.get_name())
    return values


class ParameterNode(Node):
    """A node whose parameters are params.py's, declared by declare_parameters().

    Every change through the parameter services (rclpy's service calls
    set_parameters_atomically) is checked here before rclpy stores it: a read-only
    parameter (params.READ_ONLY) is refused, a value goes through Param.check (the
    start-up check: the same one-line reason) and check_parameters() (across
    parameters). An accepted value is stored converted to the parameter's type and
    waits: the node takes the changes between two ticks with apply_parameter_changes(),
    which updates self.p and calls on_parameters_changed(changed), so a tick never
    sees half of a change.
    """

    def check_parameters(self, values: dict) -> None:
        """Checks across parameters of a whole set (values as they would be after a change);
        raises ParameterError. Nodes whose parameters constrain each other override it."""

    def on_parameters_changed(self, changed: dict) -> None:
        """Rebuilds or updates what the node made from the `changed` values (self.p holds them all)."""

    def apply_parameter_changes(self) -> dict:
        """Takes the accepted changes into self.p and the node's objects; call it between ticks."""
        if not self._param_pending:
            return {}
        changed, self._param_pending = self._param_pending, {}
        self.p.update(changed)
        self.on_parameters_changed(changed)
        self.get_logger().info("parameters changed: " + ", ".join(f"{k} = {v}" for k, v in changed.items()))
        return changed

    def set_parameters(self, parameter_list):
        return [self.set_parameters_atomically([param]) for param in parameter_list]

    def set_parameters_atomically(self, parameter_list):
        specs = getattr(self, "_param_specs", {})
        checked, changes = [], {}
        for param in parameter_list:
            spec = specs.get(param.name)
            if spec is None and not self.has_parameter(param.name):
                raise ParameterNotDeclaredException([param.name])  # as rclpy's, with the name
            if spec is None:  # use_sim_time: rclpy's
                checked.append(param)
                continue
            if spec.live == READ_ONLY:
                return SetParametersResult(successful=False, reason=read_only_reason(self.get_name(), spec))
            try:
                value = spec.check(_python_value(param.value), self.get_name())
            except ParameterError as e:
                return SetParametersResult(successful=False, reason=str(e))
            changes[param.name] = value
            checked.append(Parameter(param.name, value=value))
        if changes:
            try:
                self.check_parameters({**self.p, **self._param_pending, **changes})
            except ParameterError as e:
                return SetParametersResult(successful=False, reason=str(e))
        result = super().set_parameters_atomically(checked)
        if result.successful:
            self._param_pending.update(changes)
        return result


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def time_msg(ns: int) -> TimeMsg:
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


@functools.lru_cache(maxsize=None)
def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def cdr_decoder(msg_type):
    """CDR bytes of msg_type -> an object with the message's fields (rosbags' deserializer; float64
    sequences as read-only numpy arrays). What rosbags cannot read, rclpy does: rosbags 0.11 rejects
    messages with an empty float64 sequence (a JointState without efforts, as many drivers send)."""
    from rclpy.serialization import deserialize_message
    from rosbags.serde import SerdeError
    typename = f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"
    rosbags_decode = _typestore().deserialize_cdr

    def decode(raw):
        try:
            return rosbags_decode(raw, typename)
        except SerdeError:
            return deserialize_message(raw, msg_type)
    return decode


def create_decoded_subscription(node, msg_type, topic: str, callback, qos):
    """A subscription taken as CDR bytes and decoded by cdr_decoder, for the 500 Hz inputs. On a slow
    machine a delivery cost about 100 us (JointState) to 190 us (Odometry) less CPU than rclpy's own
    message, which builds a Python object per nested message; on a faster one the two cost about the
    same (benchmarks/message_cost.py, docs/speed.md, 2026-12-23)."""
    decode = cdr_decoder(msg_type)
    return node.create_subscription(msg_type, topic, lambda raw: callback(decode(raw)), qos, raw=True)


def subscribe_sensors_and_gait(node, on_input, newest_inputs: bool) -> None:
    """/joint_states, /imu/data and /gait/state, decoded, into on_input("joints" | "imu" | "gait",
    msg), with the mode's QoS: the 500 Hz inputs the estimator and the controller share."""
    create_decoded_subscription(node, JointState, "joint_states", lambda m: on_input("joints", m),
                                joint_states_qos(newest_inputs))
    create_decoded_subscription(node, Imu, "imu/data", lambda m: on_input("imu", m),
                                QOS_NEWEST if newest_inputs else QOS_STREAM)
    create_decoded_subscription(node, JointState, "gait/state", lambda m: on_input("gait", m),
                                gait_qos(newest_inputs))


def header_stamp(raw: bytes) -> tuple:
    """(sec, nanosec) of header.stamp of a serialized message whose first field is a std_msgs/Header
    (or of a rosgraph_msgs/Clock), read from the bytes: CDR's 4-byte encapsulation header
    (little-endian here: byte 1 is 1), then int32 sec, uint32 nanosec."""
    if raw[1] != 1:
        raise ValueError("not little-endian CDR")
    return struct.unpack_from("<iI", raw, 4)


def header_stamp_ns(raw: bytes) -> int:
    """header_stamp() in ns."""
    sec, nanosec = header_stamp(raw)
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
    are kept (one node may run a tick ahead of another; `depths`: another number for some,
    such as /gait/state's ticks, which come up to MAX_GAIT_TICKS ahead).

    per_tick inputs come exactly once per tick, in order, each stamped with its sample's
    time, which may be older than the tick (the simulator's /joint_states bus: a lost or
    late sample is replaced by the newest one delivered). They are counted, not matched
    by stamp: the message after the one of tick j is that of tick j + 1, or of its stamp's
    tick if that is later (the first one, or after messages were lost: a message is never
    sent before its sample was taken). So tick k waits for the message of tick k whatever
    the order in which topics are delivered; one older than max_age_ns does not complete
    the tick. A message rejected before it is put (validate.InputGuard, which asks older())
    is not counted: the next one, stamped with its own tick, takes that tick's place.

    held inputs are sampled (real time, where nothing is counted): the newest one stamped
    at most k and not older than max_age_ns, so that a lost or late /joint_states does not
    stall the chain; which one that is depends on the delivery order.
    """

    def __init__(self, synced, held=(), max_age_ns=0, depth=8, lagged=(), lag_ns=0, per_tick=(), tick_ns=0,
                 depths=None):
        if per_tick and tick_ns <= 0:
            raise ValueError("per_tick inputs need tick_ns")
        self.depths = {name: depth for name in (*synced, *held, *lagged, *per_tick)} | dict(depths or {})
        self.synced = {name: {} for name in synced}  # name -> {stamp ns: item}
        self.lagged = {name: {} for name in lagged}  # name -> {stamp ns: item}
        self.held = {name: [] for name in held}  # name -> the last `depth` (stamp ns, item), in arrival order
        self.per_tick = {name: {} for name in per_tick}  # name -> {tick ns: (stamp ns, item)}
        self.last_per_tick_ns = {name: None for name in per_tick}  # the tick of the last one counted
        self.max_age_ns = max_age_ns
        self.lag_ns = lag_ns
        self.tick_ns = tick_ns
        self.last_tick_ns = None

    def put(self, name, item, ns=None):
        ns = stamp_ns(item.header.stamp) if ns is None else ns
        if name in self.held:
            box = self.held[name]
            box.append((ns, item))
            del box[:-self.depths[name]]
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
            self._prune(name, box)
            return self._complete(tick_ns)
        box = self.synced[name] if name in self.synced else self.lagged[name]
        box[ns] = item
        self._prune(name, box)
        if name in self.synced:
            return self._complete(ns)
        # a lagged input of tick j completes tick j + lag (and, at the start, the ticks that use tick 0's)
        for k in sorted({ns + self.lag_ns} | ({k for k in self._synced_stamps() if k <= self.lag_ns} if ns == 0 else set())):
            if self.last_tick_ns is None or k > self.last_tick_ns:
                tick = self._complete(k)
                if tick is not None:
                    return tick
        return None

    def _prune(self, name, box) -> None:
        if len(box) > self.depths[name]:  # the oldest stamps go
            for old in sorted(box)[:-self.depths[name]]:
                del box[old]

    def older(self, name, ns) -> str:
        """Why a message of input `name` stamped ns can no longer be used ('' if it can): a
        synced one older than the last tick completed, a lagged one older than that tick's, a
        per_tick one older than the last one counted (it would take the next tick's place: the
        simulator's bus never sends an older sample after a newer one), a held one older than
        the newest kept. (The same stamp again is a start-up re-offer or the bus's repeat.)"""
        last = self.last_tick_ns
        if name in self.synced:
            return "the last tick computed" if last is not None and ns < last else ""
        if name in self.lagged:
            return "the last tick's" if last is not None and ns < last - self.lag_ns else ""
        if name in self.per_tick:
            tick_ns = self.last_per_tick_ns[name]
            return "the last one counted" if tick_ns is not None and ns < self.per_tick[name][tick_ns][0] else ""
        box = self.held[name]
        return "the newest one kept" if box and ns < max(k for k, _ in box) else ""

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
            if not 0 <= ns - sample_ns <= self.max_age_ns:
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


GAIT_KEPT = 2 * MAX_GAIT_TICKS + 8  # /gait/state ticks a node keeps: two messages' worth and a few more


def span_ns(name, msg, tick_ns) -> int:
    """From a message's stamp to the last tick it holds (InputGuard.take's span_ns): a /gait/state
    message's ticks after its first (by its names: checked when it is parsed); 0 for the rest."""
    if name != "gait":
        return 0
    return (min(max(len(msg.name) // N_LEGS, 1), MAX_GAIT_TICKS) - 1) * tick_ns


def put_input(sync, name, item, ns, tick_ns) -> list:
    """sync.put (StampSync's or NewestInputs') of one parsed input; of a /gait/state message
    (item: conversions.gait_ticks' list), each of its ticks at its own stamp, one control period
    apart. The ticks this completed, in order: (k, inputs) each."""
    items = enumerate(item) if name == "gait" else [(0, item)]
    ticks = (sync.put(name, one, ns + i * tick_ns) for i, one in items)
    return [tick for tick in ticks if tick is not None]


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


class TfAtRate:
    """One transform, parent -> child, on tf at rate_hz of sim time: `offer(ns, p, quat_xyzw)` every
    tick with the tick's pose of child in parent; the first tick of each period is published (its
    own stamp). What the estimator (odom -> base_link) and the simulator (world -> base_link_truth)
    use: a publish every tf period costs the 500 Hz tick less than another node taking the pose every
    tick (docs/frames.md)."""

    def __init__(self, node, parent: str, child: str, rate_hz: float):
        self.pub = node.create_publisher(TFMessage, "tf", QOS_TF)
        self.msg = TFMessage(transforms=[transform_msg(parent, child)])
        self.period_ns = round(1e9 / rate_hz)
        self.last_period = -1

    def offer(self, ns: int, p, quat_xyzw) -> bool:
        if ns // self.period_ns <= self.last_period:
            return False
        self.last_period = ns // self.period_ns
        t = self.msg.transforms[0]
        t.header.stamp = time_msg(ns)
        set_transform(t, p, quat_xyzw)
        self.pub.publish(self.msg)
        return True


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


CONTEXT_CHECK_PERIOD_S = 0.1  # wall time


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
    # the context is looked at about every 0.1 s, not after each callback: rclpy.ok() takes a lock
    # and costs about 7 us of CPU on a slow machine, at several callbacks per 2 ms tick (a shutdown
    # wakes the executor)
    context = rclpy.get_default_context()
    next_check = 0.0
    try:
        while not stop:
            executor.spin_once(timeout_sec=0.1)
            if time.monotonic() >= next_check:
                if not context.ok():
                    break
                next_check = time.monotonic() + CONTEXT_CHECK_PERIOD_S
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
