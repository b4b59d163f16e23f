"""What every node shares: parameter declaration, QoS, stamp sync, diagnostics, main()."""
import math
import sys

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import ParameterException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from quad_stability.params import NODE_PARAMS, ParameterError

# Sensor streams and per-tick plans: reliable, keep the last few. Reliable so that
# lockstep never loses a tick; depth > 1 so that a burst is not overwritten.
QOS_STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Commands from users (/cmd_vel): reliable.
QOS_COMMAND = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Diagnostics: reliable, a short history.
QOS_DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)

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


def stamp_s(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


class StampSync:
    """Collects the newest message of each named input; `ready(ns)` when all carry stamp `ns`.

    Lockstep ticks are chains (sim -> estimator -> planner -> controller -> sim):
    a node computes tick k only from inputs of tick k, so a run does not depend
    on the order in which one executor happens to deliver messages.
    """

    def __init__(self, names):
        self.latest = {name: None for name in names}

    def put(self, name, msg) -> int:
        self.latest[name] = msg
        return stamp_ns(msg.header.stamp)

    def ready(self, ns: int) -> bool:
        return all(m is not None and stamp_ns(m.header.stamp) == ns for m in self.latest.values())


def diagnostic_status(name: str, hardware_id: str, level: int, message: str, values: dict) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=name, hardware_id=hardware_id, message=message,
                            values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()])


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def publish_diagnostics(node, publisher, statuses) -> None:
    msg = DiagnosticArray()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.status = list(statuses)
    publisher.publish(msg)


def run(node_class, args=None) -> int:
    """main() of every node executable: one node, spun until Ctrl-C; a bad parameter exits 2."""
    rclpy.init(args=args if args is not None else sys.argv)
    node = None
    try:
        node = node_class()
        rclpy.spin(node)
    except ParameterError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    except rclpy.executors.ExternalShutdownException:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
