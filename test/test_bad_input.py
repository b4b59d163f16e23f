"""Bad input over every subscribed topic: the node keeps running, counts and says what it
rejected, and the robot stays safe.

The unit tests check each kind of rejection (conversions.py, nodes/validate.py) without ROS.
The stack tests run the walking in-process stack (lockstep, sim time) and inject, from a node
of their own on the same executor, one bad message of each kind every 10 ticks on one topic:
every node that takes the topic counts each one under its kind on /diagnostics, and the
ground truth is that of a run without them (lockstep is deterministic), to the last bit: a
rejected message changed nothing. The lockstep tests corrupt a message the simulator itself
sends (then no good one comes for that tick) and check that the stack goes on.
"""
import math
import time

import numpy as np
import pytest
from geometry_msgs.msg import Twist, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import JointTrajectory

from quad_stability.kinematics import feet_positions_in_base, nominal_joint_positions
from quad_stability.legs import JOINT_NAMES, LEG_NAMES
from quad_stability.nodes import common, validate
from quad_stability.nodes.conversions import (MAX_GAIT_TICKS, PLAN_COORDINATES, cmd_vel_arrays, gait_arrays,
                                              gait_msg, gait_names, gait_ticks, imu_arrays,
                                              joint_command_arrays, joint_command_msg, joint_state_arrays,
                                              joint_state_msg, odometry_arrays, odometry_msg, plan_arrays, plan_msg,
                                              push_force)
from quad_stability.nodes.validate import MalformedMessage, StampGate
from quad_stability_msgs.msg import JointCommand
from quad_stability_sim.monitor import CommandStep
from quad_stability_sim.stack import InProcessStack

TICK_NS = 2_000_000
WALK = [CommandStep(0.0, 0.1, 0.0, 0.0, "walk")]
INJECT_FROM_TICK = 500  # 1 s: walking
INJECT_EVERY_TICKS = 10  # one bad message each, stamped with the first tick of a tf period (50 Hz)
RUN_S = 2.0
PAST_NS = -100_000_000  # 0.1 s before the tick
FUTURE_NS = 100 * 1_000_000_000  # 100 s after it
Q0 = nominal_joint_positions()
ZEROS = np.zeros(12)


def ts(ns):
    return common.time_msg(ns)


# -- good messages of each topic at stamp ns, and what makes them bad --

def good_joint_states(ns):
    return joint_state_msg(ts(ns), Q0, ZEROS, ZEROS)


def good_imu(ns):
    m = Imu()
    m.header.stamp = ts(ns)
    m.orientation.w = 1.0
    m.linear_acceleration.z = 9.81
    return m


def good_gait(ns):
    return joint_state_msg(ts(ns), [0.5] * 4, [0.0] * 4, [1.0] * 4, names=LEG_NAMES)


def good_gait_ticks(ns, ticks=3):
    """Consecutive ticks of a walk in one message, as the gait scheduler sends them."""
    phase = np.array([[0.1, 0.35, 0.6, 0.85]]) + 0.002 * np.arange(ticks)[:, None]
    return gait_msg(ts(ns), phase, np.full((ticks, 4), 1.0), np.full((ticks, 4), 0.75))


def good_odom(ns):
    return odometry_msg(ts(ns), [0.0, 0.0, 0.315], [0.0, 0.0, 0.0, 1.0], np.zeros(3), np.zeros(3))


def good_plan(ns):
    p_feet = np.array([0.0, 0.0, 0.315]) + feet_positions_in_base(Q0)
    return plan_msg(ts(ns), [0.0, 0.0, 0.315], np.zeros(3), np.zeros(3), 0.0, 0.0, p_feet, np.zeros((4, 3)),
                    np.zeros((4, 3)))


def good_command(ns):
    return joint_command_msg(ts(ns), Q0, ZEROS, ZEROS, np.full(12, 10.0), np.full(12, 1.0))


def good_twist(ns):
    m = Twist()
    m.linear.x = 0.1
    return m


def good_push(ns):
    m = WrenchStamped()
    m.header.stamp = ts(ns)
    m.wrench.force.y = 10.0
    return m


def good_clock(ns):
    return Clock(clock=ts(ns))


def renamed(names, i, new):
    names = list(names)
    names[i] = new
    return names


def with_field(make, **fields):
    """make(ns) with some fields of the message (dotted paths) set."""
    def build(ns):
        msg = make(ns)
        for path, value in fields.items():
            *parents, leaf = path.split("__")
            target = msg
            for p in parents:
                target = target[int(p)] if p.isdigit() else getattr(target, p)
            setattr(target, leaf, value(getattr(target, leaf)) if callable(value) else value)
        return msg
    return build


def restamped(make, offset_ns=0, nanosec=None):
    def build(ns):
        msg = make(ns + offset_ns)
        stamp = msg.clock if isinstance(msg, Clock) else msg.header.stamp
        if nanosec is not None:
            stamp.nanosec = nanosec
        return msg
    return build


def stamp_cases(make):
    return [("stamp_past", restamped(make, PAST_NS)), ("stamp_future", restamped(make, FUTURE_NS)),
            ("malformed", restamped(make, nanosec=1_500_000_000))]


def set_index(i, value):
    def change(values):
        values = list(values)
        values[i] = value
        return values
    return change


def duplicated(make):
    """make(ns) with its first name once more, and a value for it in every array"""
    def build(ns):
        msg = make(ns)
        msg.name = list(msg.name) + [msg.name[0]]
        for field in ("position", "velocity", "effort", "kp", "kd"):
            if hasattr(msg, field):
                setattr(msg, field, list(getattr(msg, field)) + [0.0])
        return msg
    return build


def joint_state_cases(make, names):
    """What is wrong with a JointState-like message: names, lengths, values (field 'position')."""
    n = len(names)
    return [
        ("length", with_field(make, position=lambda v: list(v)[:-1])),
        ("names", with_field(make, name=renamed(names, 1, "XX_unknown"))),
        ("names", duplicated(make)),  # every name and one twice
        ("names", with_field(make, name=renamed(names, 1, names[0]))),  # a duplicate instead of one
        ("names", with_field(make, name=list(names)[:-1], position=lambda v: list(v)[:-1],
                             velocity=lambda v: list(v)[:-1], effort=lambda v: list(v)[:-1])),  # one missing
        ("not_finite", with_field(make, position=set_index(n - 1, math.nan))),
        ("not_finite", with_field(make, velocity=set_index(0, math.inf))),
        ("implausible", with_field(make, position=set_index(2, 1e6))),
    ]


JOINT_STATES_CASES = joint_state_cases(good_joint_states, JOINT_NAMES) + stamp_cases(good_joint_states)
IMU_CASES = [
    ("not_finite", with_field(good_imu, orientation__x=math.nan)),
    ("not_finite", with_field(good_imu, angular_velocity__z=math.inf)),
    ("implausible", with_field(good_imu, angular_velocity__x=1e6)),
    ("implausible", with_field(good_imu, linear_acceleration__z=-1e9)),
    ("implausible", with_field(good_imu, orientation__w=0.0)),  # no rotation: norm 0
] + stamp_cases(good_imu)
GAIT_CASES = joint_state_cases(good_gait, LEG_NAMES) + [
    ("implausible", with_field(good_gait, velocity=set_index(0, 1e9))),  # a period of 30 years
    ("implausible", with_field(good_gait, position=set_index(3, 2.0))),  # phase beyond the cycle
    ("implausible", with_field(good_gait, effort=set_index(1, -0.5))),  # negative duty
] + stamp_cases(good_gait)
GAIT_TICKS_CASES = joint_state_cases(good_gait_ticks, gait_names(3)) + [
    ("names", with_field(good_gait_ticks, name=renamed(gait_names(3), 5, "RF+3"))),  # a tick it does not hold
    ("names", with_field(good_gait_ticks, name=renamed(gait_names(3), 4, "LF"))),  # LF+1 named as tick 0's
    ("names", lambda ns: good_gait_ticks(ns, MAX_GAIT_TICKS + 1)),  # more ticks than a node keeps
    ("implausible", with_field(good_gait_ticks, position=set_index(9, 2.0))),  # the last tick's RF beyond the cycle
    ("implausible", with_field(good_gait_ticks, effort=set_index(6, -0.5))),  # negative duty
]
ODOM_CASES = [
    ("not_finite", with_field(good_odom, pose__pose__position__x=math.nan)),
    ("not_finite", with_field(good_odom, twist__twist__angular__y=-math.inf)),
    ("implausible", with_field(good_odom, twist__twist__linear__x=1e6)),
    ("implausible", with_field(good_odom, pose__pose__position__z=1e9)),
    ("implausible", with_field(good_odom, pose__pose__orientation__w=3.0)),
] + stamp_cases(good_odom)
PLAN_CASES = [
    ("names", with_field(good_plan, joint_names=renamed(PLAN_COORDINATES, 5, "XX/x"))),
    ("names", with_field(good_plan, joint_names=renamed(PLAN_COORDINATES, 5, PLAN_COORDINATES[4]))),
    ("names", with_field(good_plan, joint_names=list(PLAN_COORDINATES)[:-1])),
    ("length", with_field(good_plan, points__0__positions=lambda v: list(v)[:-1])),
    ("length", with_field(good_plan, points=lambda pts: list(pts) * 2)),
    ("not_finite", with_field(good_plan, points__0__velocities=set_index(0, math.nan))),
    ("not_finite", with_field(good_plan, points__0__positions=set_index(7, math.inf))),
    ("implausible", with_field(good_plan, points__0__velocities=set_index(1, 1e6))),
] + stamp_cases(good_plan)
COMMAND_CASES = joint_state_cases(good_command, JOINT_NAMES) + [
    ("implausible", with_field(good_command, effort=set_index(4, 1e6))),
    ("implausible", with_field(good_command, kp=set_index(0, 1e9))),
    ("implausible", with_field(good_command, kd=set_index(5, -1.0))),  # a negative gain
    ("not_finite", with_field(good_command, kd=set_index(5, math.nan))),
    # two ticks on: their sensors are not out yet (when it comes the simulator may be at the next tick)
    ("stamp_future", restamped(good_command, 2 * TICK_NS)),
] + stamp_cases(good_command)
TWIST_CASES = [
    ("not_finite", with_field(good_twist, linear__x=math.nan)),
    ("not_finite", with_field(good_twist, angular__z=math.inf)),
    ("not_finite", with_field(good_twist, linear__z=math.nan)),  # unused, but no sane command has it
    ("implausible", with_field(good_twist, linear__y=1e6)),
    ("implausible", with_field(good_twist, angular__z=-1e3)),
]
PUSH_CASES = [
    ("not_finite", with_field(good_push, wrench__force__x=math.nan)),
    ("implausible", with_field(good_push, wrench__force__z=1e6)),
]
CLOCK_CASES = stamp_cases(good_clock)


# -- the checks alone --

PARSERS = [
    ("joint_states", joint_state_arrays, good_joint_states, JOINT_STATES_CASES),
    ("imu", imu_arrays, good_imu, IMU_CASES),
    ("gait", gait_arrays, good_gait, GAIT_CASES),
    ("gait_ticks", gait_ticks, good_gait_ticks, GAIT_TICKS_CASES),
    ("odom", odometry_arrays, good_odom, ODOM_CASES),
    ("plan", plan_arrays, good_plan, PLAN_CASES),
    ("joint_commands", joint_command_arrays, good_command, COMMAND_CASES),
    ("cmd_vel", cmd_vel_arrays, good_twist, TWIST_CASES),
    ("push", push_force, good_push, PUSH_CASES),
]


@pytest.mark.parametrize("topic,parse,good,cases", PARSERS, ids=[p[0] for p in PARSERS])
def test_each_bad_content_is_rejected_with_its_kind(topic, parse, good, cases):
    parse(good(0))  # the good message passes
    for i, (kind, make) in enumerate(cases):
        if kind.startswith("stamp") or kind == "malformed":
            continue  # the stamp gate's (next test)
        with pytest.raises(MalformedMessage) as info:
            parse(make(0))
        assert info.value.kind == kind, (i, kind, str(info.value))


DECODED = [p for p in PARSERS if p[0] in ("joint_states", "imu", "gait", "odom")]  # the nodes' decoded inputs


@pytest.mark.parametrize("topic,parse,good,cases", DECODED, ids=[p[0] for p in DECODED])
def test_a_decoded_message_parses_as_rclpys_own(topic, parse, good, cases):
    """common.cdr_decoder's objects (the nodes' 500 Hz inputs) against rclpy's messages, the oracle:
    the same stamp, the same arrays to the bit, the same rejections."""
    from rclpy.serialization import serialize_message
    decode = common.cdr_decoder(type(good(0)))
    extra = []
    if topic == "joint_states":  # no efforts, as many drivers send: rosbags cannot read it, rclpy does
        extra = [("no efforts", lambda k: joint_state_msg(ts(k), Q0, ZEROS))]
    for kind, make in [("good", good)] + extra + list(cases):
        msg = make(0)
        decoded = decode(serialize_message(msg))
        assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == \
            (msg.header.stamp.sec, msg.header.stamp.nanosec), kind
        try:
            expected = parse(msg)
        except MalformedMessage as e:
            with pytest.raises(MalformedMessage) as info:
                parse(decoded)
            assert info.value.kind == e.kind, kind
            continue
        got = parse(decoded)
        assert len(got) == len(expected)
        for a, b in zip(got, expected):
            np.testing.assert_array_equal(a, b, err_msg=kind)


def test_a_good_joint_state_in_any_order_passes_and_values_at_the_bounds_pass():
    order = np.random.default_rng(3).permutation(12)
    q = Q0.copy()
    q[0] = validate.MAX_JOINT_ANGLE_RAD  # on the bound: plausible
    msg = joint_state_msg(ts(0), q[order], ZEROS, ZEROS, names=[JOINT_NAMES[i] for i in order])
    np.testing.assert_array_equal(joint_state_arrays(msg)[0], q)


def test_the_stamp_gate_rejects_far_future_and_no_times_and_takes_a_stream_that_moved_on():
    gate = StampGate(lead_ns=3 * TICK_NS)
    assert gate.check("a", 5, 0) == 5_000_000_000  # the first stamp: nothing to compare with
    gate.accept(5_000_000_000)
    assert gate.check("a", 5, 3 * TICK_NS) == 5_006_000_000  # within the lead
    for bad in ((-1, 0), (5, 1_000_000_000)):
        with pytest.raises(MalformedMessage) as info:
            gate.check("a", *bad)
        assert info.value.kind == "malformed"
    with pytest.raises(MalformedMessage) as info:
        gate.check("a", 5, 4 * TICK_NS)
    assert info.value.kind == "stamp_future"
    gate.check("a", 5, TICK_NS)  # a good one between: the run of future ones starts again
    for k in range(validate.RESYNC_AFTER):  # a stream 1 s ahead (the node was stopped): dropped ...
        with pytest.raises(MalformedMessage):
            gate.check("b", 6, k * TICK_NS)
    assert gate.check("b", 6, validate.RESYNC_AFTER * TICK_NS)  # ... then taken
    # a stray one far ahead, again and again (each not newer than the one before) is never taken
    for _ in range(2 * validate.RESYNC_AFTER):
        with pytest.raises(MalformedMessage):
            gate.check("c", 100, 0)


def test_the_guard_counts_per_topic_and_kind_and_logs_one_line_a_second_per_topic(monkeypatch):
    lines = []

    class FakeNode:
        def get_logger(self):
            return type("Logger", (), {"warn": lambda self, text: lines.append(text)})()

    now = [100.0]
    monkeypatch.setattr(validate.time, "monotonic", lambda: now[0])
    guard = validate.InputGuard(FakeNode(), {"joints": "joint_states", "imu": "imu/data"}, 3 * TICK_NS)
    assert guard.take("joints", ts(0), joint_state_arrays, good_joint_states(0))[0] == 0
    bad = with_field(good_joint_states, position=set_index(0, math.nan))
    for _ in range(5):  # (a rejected one does not move the node's clock on)
        assert guard.take("joints", ts(TICK_NS), joint_state_arrays, bad(TICK_NS)) == (TICK_NS, None)
    assert guard.take("joints", ts(100 * TICK_NS), joint_state_arrays, good_joint_states(100 * TICK_NS)) is None
    assert guard.take("imu", ts(TICK_NS), imu_arrays, with_field(good_imu, orientation__w=0.0)(TICK_NS)) is not None
    assert lines == ["/joint_states rejected: not_finite: position is not finite",
                     "/imu/data rejected: implausible: orientation norm 0 is not 1"]  # one topic does not hide another
    now[0] += validate.LOG_PERIOD_S
    guard.take("joints", ts(TICK_NS), joint_state_arrays, bad(TICK_NS))
    assert lines[-1] == "/joint_states rejected: not_finite: position is not finite (5 more since the last line)"
    values = guard.diagnostic_values()
    assert values["rejected_inputs"] == 8 and values["rejected_joint_states"] == 7
    assert values["rejected_joint_states_kinds"] == "not_finite: 6, stamp_future: 1"
    assert values["rejected_imu_data"] == 1 and values["rejected_imu_data_kinds"] == "implausible: 1"


def test_stamp_sync_says_which_stamps_can_no_longer_be_used():
    sync = common.StampSync(["imu"], per_tick=["joints"], tick_ns=TICK_NS, lagged=["odom"], lag_ns=TICK_NS,
                            max_age_ns=10 * TICK_NS)
    for k in range(3):
        sync.put("odom", None, k * TICK_NS)
        sync.put("imu", "imu", k * TICK_NS)
        assert sync.put("joints", "q", (k - 1 if k == 2 else k) * TICK_NS) is not None  # tick 2: the sample of 1 again
    assert sync.last_tick_ns == 2 * TICK_NS
    assert sync.older("imu", TICK_NS) and not sync.older("imu", 2 * TICK_NS)  # the same tick again: a re-offer
    assert sync.older("odom", 0) and not sync.older("odom", TICK_NS)
    assert sync.older("joints", 0) and not sync.older("joints", TICK_NS)  # the bus may send the same sample again


# -- the running robot --

class Injector(Node):
    """Sends make(ns) of each (kind, make) in `cases` on `topic`, one every INJECT_EVERY_TICKS ticks
    from INJECT_FROM_TICK, each stamped (ns) with the first tick of the next tf period (the one
    of the tick itself for /joint_commands: the next one's sensors are not out yet). Paced by
    the simulator's ground truth (its own /clock would hear what it sends on /clock)."""

    def __init__(self, context, topic, msg_type, qos, cases, same_tick=False):
        super().__init__("bad_input_injector", context=context)
        self.pub = self.create_publisher(msg_type, topic, qos)
        self.pending = list(cases)
        self.same_tick = same_tick
        self.sent_at = []
        self.create_subscription(Odometry, "ground_truth/odom", self.on_truth, common.QOS_GROUND_TRUTH, raw=True)

    def on_truth(self, raw):
        k = common.header_stamp_ns(raw) // TICK_NS
        if not self.pending or k < INJECT_FROM_TICK or (k + 1) % INJECT_EVERY_TICKS:
            return
        _, make = self.pending.pop(0)
        self.pub.publish(make(k * TICK_NS if self.same_tick else (k + 1) * TICK_NS))
        self.sent_at.append(k)


_reference = {}


def reference_walk():
    """The ground truth of the walk without bad input (once per run of the tests)."""
    if not _reference:
        with InProcessStack(schedule=WALK) as stack:
            summary = stack.run(RUN_S)
            assert not summary["fell"]
            _reference["samples"] = np.array(stack.monitor.samples)
    return _reference["samples"]


def kinds_text(cases):
    counts = {}
    for kind, _ in cases:
        counts[kind] = counts.get(kind, 0) + 1
    return ", ".join(f"{k}: {counts[k]}" for k in validate.KINDS if k in counts)


TOPICS = [  # topic, type, the injector's QoS, cases, the nodes that take it (each counts every one)
    ("joint_states", JointState, common.QOS_JOINT_STATES, JOINT_STATES_CASES,
     {"state_estimator": "all", "com_planner": "all", "grf_controller": "all"}),  # state_publisher: below, with tf
    ("imu/data", Imu, common.QOS_STREAM, IMU_CASES, {"state_estimator": "all", "grf_controller": "all"}),
    ("gait/state", JointState, common.QOS_STREAM, GAIT_CASES,
     {"state_estimator": "all", "com_planner": "all", "grf_controller": "all"}),
    ("odom", Odometry, common.QOS_STREAM, ODOM_CASES, {"com_planner": "all", "grf_controller": "all"}),
    ("plan/reference", JointTrajectory, common.QOS_STREAM, PLAN_CASES, {"grf_controller": "all"}),
    ("cmd_vel", Twist, common.QOS_COMMAND, TWIST_CASES, {"gait_scheduler": "all", "com_planner": "all"}),
    ("/clock", Clock, common.QOS_STREAM, CLOCK_CASES, {"gait_scheduler": "all"}),
    ("joint_commands", JointCommand, common.QOS_STREAM, COMMAND_CASES, {"pybullet_sim": "all"}),
    ("sim/push", WrenchStamped, common.QOS_COMMAND, PUSH_CASES, {"pybullet_sim": "all"}),
]


@pytest.mark.parametrize("topic,msg_type,qos,cases,takers", TOPICS, ids=[t[0].strip("/") for t in TOPICS])
def test_bad_messages_on_a_topic_are_counted_and_change_nothing(topic, msg_type, qos, cases, takers):
    reference = reference_walk()
    key = "rejected_" + topic.strip("/").replace("/", "_")
    with InProcessStack(schedule=WALK) as stack:
        injector = Injector(stack.context, topic, msg_type, qos, cases, same_tick=topic == "joint_commands")
        stack.extra_nodes.append(injector)
        stack.executor.add_node(injector)
        # (the state publisher takes /joint_states only while /tf has a subscriber: none here)
        assert stack.spin_until(lambda: injector.pub.get_subscription_count() >= len(takers), 30.0)
        summary = stack.run(RUN_S)
        assert injector.sent_at and injector.sent_at[0] == INJECT_FROM_TICK + INJECT_EVERY_TICKS - 1, \
            "matched too late: the first bad message must come at the planned tick"
        assert not injector.pending
        diagnostics = stack.monitor.diagnostics
        nodes = stack.nodes
        samples = np.array(stack.monitor.samples)
        # safe: the robot did exactly what it does without them, in lockstep all the way
        assert not summary["fell"], summary["fell_at_s"]
        assert samples.shape == reference.shape
        np.testing.assert_allclose(samples, reference, rtol=0, atol=1e-9)  # as test_lockstep_order: runs differ by 1e-13
        assert nodes["pybullet_sim"].deadline_misses == 0 and nodes["grf_controller"].counts["safe_ticks"] == 0
        # each one counted by each node that takes the topic, under its kind, on /diagnostics
        for name in takers:
            guard = nodes[name].guard
            assert guard.total == len(cases), (name, dict(guard.counts))
            assert diagnostics[name][key] == str(len(cases)), (name, diagnostics[name])
            assert diagnostics[name][key + "_kinds"] == kinds_text(cases), (name, diagnostics[name])
            assert diagnostics[name][key + "_last"].startswith(cases[-1][0] + ": "), diagnostics[name]
        for name, node in nodes.items():  # no node took any of them for something else
            if name not in takers and name != "state_publisher":
                assert node.guard.total == 0, (name, dict(node.guard.counts))


def test_the_state_publisher_counts_bad_joint_states_and_goes_on_with_tf(ctx):
    """It looks at the first sample of each tf period (20 ms): each bad one (a past stamp is
    only an old period's, skipped) is counted, the next good one goes out on tf, and the counts
    on /diagnostics."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from diagnostic_msgs.msg import DiagnosticArray
    from tf2_msgs.msg import TFMessage

    from quad_stability.nodes.state_publisher import StatePublisherNode
    node = StatePublisherNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True)])
    driver = Node("bad_input_driver", context=ctx)
    joints = driver.create_publisher(JointState, "joint_states", common.QOS_STREAM)
    got = {"tf": [], "diagnostics": []}
    driver.create_subscription(TFMessage, "tf", got["tf"].append, common.QOS_TF)
    driver.create_subscription(DiagnosticArray, "diagnostics", got["diagnostics"].append, common.QOS_DIAGNOSTICS)
    executor = SingleThreadedExecutor(context=ctx)
    for n in (node, driver):
        executor.add_node(n)

    def spin_until(condition, timeout_s=10.0):
        deadline = time.monotonic() + timeout_s
        while not condition() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        return condition()

    assert spin_until(lambda: joints.get_subscription_count() and driver.count_publishers("tf"))
    period_ns = 20_000_000
    cases = [c for c in JOINT_STATES_CASES if c[0] != "stamp_past"]
    joints.publish(good_joint_states(0))
    assert spin_until(lambda: len(got["tf"]) == 1)
    for i, (kind, make) in enumerate(cases):
        joints.publish(make((i + 1) * period_ns))
        assert spin_until(lambda: node.guard.total == i + 1), (i, kind)
        assert node.guard.rejected("joints", kind) == sum(k == kind for k, _ in cases[:i + 1])
    joints.publish(good_joint_states((len(cases) + 1) * period_ns))
    assert spin_until(lambda: len(got["tf"]) == 2 and len(got["diagnostics"]) == 2)  # the first at tick 0
    assert common.stamp_ns(got["tf"][-1].transforms[0].header.stamp) == (len(cases) + 1) * period_ns
    values = {kv.key: kv.value for kv in got["diagnostics"][-1].status[0].values}
    assert values["rejected_joint_states"] == str(len(cases))
    assert values["rejected_joint_states_kinds"] == kinds_text(cases)
    executor.shutdown()
    node.destroy_node()
    driver.destroy_node()


# -- a tick whose only message of an input is bad (the simulator's own) --

def spoil_where(publisher, spoils_tick, spoil):
    """The publisher's messages whose tick (by stamp) spoils_tick(tick) says go out spoiled. The
    simulator publishes CDR bytes (wire.py): they are read into a message, spoiled and sent so."""
    publish = publisher.publish

    def spoiled(raw):
        msg = deserialize_message(raw, publisher.msg_type)
        if spoils_tick(common.stamp_ns(msg.header.stamp) // TICK_NS):
            spoil(msg)
            publish(msg)
        else:
            publish(raw)

    publisher.publish = spoiled


def corrupt_once(publisher, tick, spoil):
    """The publisher's message of `tick` goes out spoiled: no good one comes for that tick."""
    spoil_where(publisher, lambda k: k == tick, spoil)


def nan_orientation(msg):
    msg.orientation.x = math.nan


def nan_position(msg):
    msg.position = [math.nan] * 12


@pytest.mark.parametrize("sensor,spoil,takers", [
    ("imu_pub", nan_orientation, ("state_estimator", "grf_controller")),
    ("joint_pub", nan_position, ("state_estimator", "com_planner", "grf_controller")),
], ids=["imu", "joint_states"])
def test_a_tick_without_a_good_input_costs_a_missed_deadline_not_the_run(sensor, spoil, takers):
    """Lockstep: a node whose input of tick k was rejected does not compute tick k (joint_states:
    the rejected one is not counted, the next takes tick k+1's place by its stamp); the simulator's
    lockstep timeout then steps on with the command held, and the next tick is computed again."""
    overrides = {"pybullet_sim": {"lockstep_timeout_s": 0.05}}
    with InProcessStack(schedule=WALK, overrides=overrides) as stack:
        sim = stack.nodes["pybullet_sim"]
        corrupt_once(getattr(sim, sensor), INJECT_FROM_TICK, spoil)
        summary = stack.run(RUN_S)
        for name in takers:
            assert stack.nodes[name].guard.total == 1, name
        misses = sim.deadline_misses
        ticks = stack.nodes["grf_controller"].counts["ticks"]
        print(f"\none bad {sensor} message: {misses} missed deadline(s), {ticks} controller ticks")
        # the tick itself and the next (whose /odom and plan did not come), then those the simulator
        # stepped in real time before the controller's next command came (wall time: 3-5 seen);
        # 10 ticks of the held command is within command_timeout_s (25 ticks)
        assert 1 <= misses <= 10, misses
        assert sim.free_running is None  # lockstep again
        assert stack.nodes["grf_controller"].counts["safe_ticks"] == 0
        assert ticks >= RUN_S * 500 - misses - 2
    assert not summary["fell"] and summary["sim_time_s"] >= RUN_S - 1e-9


def test_bad_imu_for_100_ms_puts_the_controller_in_safe_mode_and_the_walk_goes_on_after():
    """No good /imu/data for 50 ticks: the estimator says so on /diagnostics at once; after
    sensor_timeout_s (50 ms) of them the controller damps (each rejected /imu/data still marks
    its tick), and on good ones again it leaves safe mode; the robot does not fall."""
    overrides = {"pybullet_sim": {"lockstep_timeout_s": 0.05}}
    first, last = INJECT_FROM_TICK, INJECT_FROM_TICK + 49
    with InProcessStack(schedule=WALK, overrides=overrides) as stack:
        sim = stack.nodes["pybullet_sim"]

        def infinite_rate(msg):
            msg.angular_velocity.x = math.inf

        spoil_where(sim.imu_pub, lambda k: first <= k <= last, infinite_rate)
        stack.run((first + 20) * TICK_NS * 1e-9)  # within: the estimator has no tick to publish it with
        estimator_diag = dict(stack.monitor.diagnostics["state_estimator"])
        summary = stack.run(RUN_S)
        controller = stack.nodes["grf_controller"]
        assert controller.guard.rejected("imu", "not_finite") == 50
        assert stack.nodes["state_estimator"].guard.rejected("imu", "not_finite") == 50
        assert int(estimator_diag["rejected_imu_data"]) >= 1  # said while it happened
        assert estimator_diag["rejected_imu_data_last"].startswith("not_finite: ")
        assert controller.counts["safe_ticks"] >= 20  # from 50 ms after the first bad one
        assert not controller.safe_mode  # and out of it again
        assert sim.free_running is None
    assert not summary["fell"] and summary["sim_time_s"] >= RUN_S - 1e-9


def test_a_gait_message_of_several_ticks_reads_as_the_ticks_it_holds():
    """gait_ticks: tick i of a message is its entries LF+i ... LH+i (LF ... LH for i = 0), whatever the
    order of the names."""
    msg = good_gait_ticks(0, ticks=4)
    order = np.random.default_rng(3).permutation(16)
    shuffled = joint_state_msg(msg.header.stamp, np.array(msg.position)[order], np.array(msg.velocity)[order],
                               np.array(msg.effort)[order], names=[msg.name[i] for i in order])
    for ticks in (gait_ticks(msg), gait_ticks(shuffled)):
        assert len(ticks) == 4
        for i, (phase, period, duty) in enumerate(ticks):
            np.testing.assert_allclose(phase, [0.1 + 0.002 * i, 0.35 + 0.002 * i, 0.6 + 0.002 * i, 0.85 + 0.002 * i])
            assert list(period) == [1.0] * 4 and list(duty) == [0.75] * 4
    assert [list(a) for a in gait_arrays(shuffled)] == [list(a) for a in gait_ticks(msg)[0]]
