"""The nodes one by one, in this process on one executor, with sim time."""
import glob
import math
import os
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Twist, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_srvs.srv import Trigger

from quad_stability.gait_scheduler import gait_state_from_phases
from quad_stability.legs import JOINT_NAMES, LEG_NAMES
from quad_stability.nodes import common
from quad_stability.nodes.com_planner import ComPlannerNode
from quad_stability.nodes.conversions import gait_arrays, gait_ticks, joint_command_msg, joint_state_msg
from quad_stability.nodes.gait_scheduler import GaitSchedulerNode
from quad_stability.nodes.grf_controller import GrfControllerNode
from quad_stability.nodes.state_estimator import StateEstimatorNode
from quad_stability.nodes.state_publisher import StatePublisherNode
from quad_stability import params
from quad_stability.params import ParameterError, load_yaml
from quad_stability_msgs.msg import JointCommand
from quad_stability_sim.sim_node import PybulletSimNode

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG_FILES = sorted(glob.glob(os.path.join(ROOT, "config", "*.yaml")))
NODE_CLASSES = {"gait_scheduler": GaitSchedulerNode, "state_estimator": StateEstimatorNode,
                "com_planner": ComPlannerNode, "grf_controller": GrfControllerNode, "pybullet_sim": PybulletSimNode,
                "state_publisher": StatePublisherNode}
SIM_TIME = [Parameter("use_sim_time", value=True)]
ZEROS = np.zeros(12)


def torque_command(stamp, tau):
    """A drive command of pure torque (zero gains)."""
    return joint_command_msg(stamp, ZEROS, ZEROS, tau, ZEROS, ZEROS)


def spin_until(executor, condition, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.02)
    return condition()


def qos_of(topic):
    """A driver's QoS for a node input: the simulator's for /joint_states (transient local: in
    lockstep the nodes count its messages), the stream's for the rest."""
    return common.QOS_JOINT_STATES if topic.lstrip("/") == "joint_states" else common.QOS_STREAM


def stamp_of(t_s):
    return rclpy.time.Time(nanoseconds=round(t_s * 1e9)).to_msg()


@pytest.mark.parametrize("path", CONFIG_FILES, ids=os.path.basename)
@pytest.mark.parametrize("node_name", sorted(NODE_CLASSES))
@pytest.mark.parametrize("namespace", ["/", "/robot1/front"])
def test_every_config_file_loads_with_params_file(ctx, path, node_name, namespace):
    # the files' "/**/<node>" sections apply in any namespace ("<node>" alone would only at the root)
    node = NODE_CLASSES[node_name](context=ctx, cli_args=["--ros-args", "--params-file", path, "-r", f"__ns:={namespace}"])
    assert node.get_namespace() == namespace
    try:
        expected = load_yaml(path, node_name)
        declared = {s.name for s in params.declared(node_name)}  # per-gait forms (walk.x) too
        assert expected, "the file says nothing for this node"
        for name, value in expected.items():
            if name in declared:
                got = node.get_parameter(name).value
                assert (list(got) if isinstance(value, list) else got) == pytest.approx(value) \
                    if not isinstance(value, (str, bool)) else got == value, name
    finally:
        node.destroy_node()


def test_stamp_sync_never_completes_a_tick_older_than_the_last_but_the_same_one_again():
    def msg(t_s):
        m = JointState()
        m.header.stamp = stamp_of(t_s)
        return m

    sync = common.StampSync(["odom", "gait"])
    assert sync.put("gait", msg(0.0)) is None and sync.put("gait", msg(0.002)) is None  # a tick ahead
    assert sync.put("odom", msg(0.0))[0] == 0
    assert sync.put("odom", msg(0.0))[0] == 0  # a start-up re-offer of the same tick
    assert sync.put("odom", msg(0.002))[0] == 2_000_000
    assert sync.put("gait", msg(0.0)) is None  # the gait scheduler's re-offer of tick 0, late
    assert sync.put("gait", msg(0.004)) is None and sync.put("odom", msg(0.004))[0] == 4_000_000


@pytest.mark.parametrize("depths,completed", [({"gait": common.GAIT_KEPT}, 11), (None, 8)])
def test_the_ticks_of_one_gait_message_each_complete_their_tick(depths, completed):
    """put_input files a /gait/state message's ticks at their own stamps; the estimator's sync then
    completes ticks 0 ... 10 one by one as their joints and IMU come. With the default depth of 8 the
    nearest three ticks of an 11-tick message are pushed out, and those ticks never complete."""
    sync = common.StampSync(["imu", "gait"], per_tick=["joints"], tick_ns=2_000_000, max_age_ns=10_000_000,
                            depths=depths)
    assert common.put_input(sync, "gait", [f"gait{i}" for i in range(11)], 0, 2_000_000) == []
    done = []
    for k in range(11):
        assert common.put_input(sync, "imu", f"imu{k}", k * 2_000_000, 2_000_000) == []
        done += common.put_input(sync, "joints", f"joints{k}", k * 2_000_000, 2_000_000)
    assert len(done) == completed
    for ns, inputs in done:
        k = ns // 2_000_000
        assert inputs == {"imu": f"imu{k}", "gait": f"gait{k}", "joints": f"joints{k}"}


@pytest.mark.parametrize("override,needle", [
    (Parameter("walk_duty", value=2.0), "'walk_duty' = 2.0 is invalid: allowed in [0.5, 0.95]"),
    (Parameter("gait", value="gallop"), "allowed one of walk, trot, stand"),
    (Parameter("walk_period_s", value="fast"), "walk_period_s"),
])
def test_an_invalid_parameter_stops_the_node_naming_it(ctx, override, needle):
    with pytest.raises(ParameterError) as info:
        GaitSchedulerNode(context=ctx, parameter_overrides=[override])
    assert needle in str(info.value)


def test_controller_rejects_a_bad_gain_vector(ctx):
    with pytest.raises(ParameterError, match="kp_swing.*3 numbers"):
        GrfControllerNode(context=ctx, parameter_overrides=[Parameter("kp_swing", value=[1.0, 2.0])])


def test_asynchronous_scheme_without_four_leg_windows_is_refused(ctx):
    with pytest.raises(ParameterError, match="scheme"):
        ComPlannerNode(context=ctx, parameter_overrides=[Parameter("scheme", value="asynchronous")])


class Driver(Node):
    """Plays the simulator's part for a node under test: /clock ticks and whatever else."""

    def __init__(self, ctx):
        super().__init__("test_driver", context=ctx)
        self.clock = self.create_publisher(Clock, "/clock", common.QOS_STREAM)
        self.cmd = self.create_publisher(Twist, "cmd_vel", common.QOS_COMMAND)
        self.received = {}

    def record(self, topic, msg_type):
        self.received[topic] = []
        self.create_subscription(msg_type, topic, self.received[topic].append, common.QOS_STREAM)


@pytest.mark.parametrize("clock_every", [1, 10])
def test_gait_scheduler_walks_in_the_paper_order_when_commanded(ctx, clock_every):
    """At each /clock tick k the states up to the next /clock's tick are out (the launcher's
    simulator sends /clock every 10th tick: clock_rate_hz); one message holds ahead_ticks ticks
    (10 at 500 Hz), the messages follow one another without a gap or an overlap."""
    node = GaitSchedulerNode(context=ctx, parameter_overrides=SIM_TIME)
    driver = Driver(ctx)
    driver.record("gait/state", JointState)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(driver)
    assert spin_until(executor, lambda: node.count_subscribers("/gait/state") >= 1 and
                      driver.count_subscribers("/clock") >= 1)
    messages = driver.received["gait/state"]
    states = {}  # tick ns -> (phase, period, duty)
    read = [0]  # messages read into states

    def has(tick_ns):
        for msg in messages[read[0]:]:
            for i, arrays in enumerate(gait_ticks(msg)):
                assert states.setdefault(common.stamp_ns(msg.header.stamp) + i * 2_000_000, arrays) is arrays
        read[0] = len(messages)
        return tick_ns in states

    for k in range(0, 1001, clock_every):  # 2 s of 2 ms ticks
        driver.clock.publish(Clock(clock=stamp_of(k * 0.002)))
        if k % 50 == 0:
            driver.cmd.publish(Twist())  # a (zero) command keeps it stepping
        assert spin_until(executor, lambda: has((k + clock_every) * 2_000_000), 5.0)
    assert node.ahead_ticks == 10 and len(messages) == 1 + 1000 // 10
    ends = [common.stamp_ns(m.header.stamp) + (len(m.name) // 4 - 1) * 2_000_000 for m in messages]
    assert [common.stamp_ns(m.header.stamp) for m in messages] == [0] + [end + 2_000_000 for end in ends[:-1]]
    swing_order = []
    for ns in sorted(states):
        state = gait_state_from_phases(ns * 1e-9, *states[ns])
        swinging = [LEG_NAMES[i] for i in range(4) if not state.contact[i]]
        assert len(swinging) <= 1
        if swinging and (not swing_order or swing_order[-1] != swinging[0]):
            swing_order.append(swinging[0])
    assert gait_state_from_phases(0.0, *states[0]).contact.all()  # starts standing
    assert swing_order[:5] == ["LF", "RH", "RF", "LH", "LF"]
    node.destroy_node()
    driver.destroy_node()


def estimator_and_driver(ctx, odom_topic):
    """A state estimator on sim time, a driver recording its odom_topic and publishing the
    simulator's /joint_states (transient local, as the simulator's), /imu/data and /gait/state (all
    matched), and an executor with both."""
    node = StateEstimatorNode(context=ctx, parameter_overrides=SIM_TIME)
    driver = Driver(ctx)
    driver.record(odom_topic, Odometry)
    joints = driver.create_publisher(JointState, "/joint_states", common.QOS_JOINT_STATES)
    imu = driver.create_publisher(Imu, "/imu/data", common.QOS_STREAM)
    gait = driver.create_publisher(JointState, "/gait/state", common.QOS_STREAM)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(driver)
    assert spin_until(executor, lambda: joints.get_subscription_count() and imu.get_subscription_count()
                      and gait.get_subscription_count())
    return node, driver, joints, imu, gait, executor


def test_estimator_rejects_a_malformed_joint_state(ctx):
    node, driver, joints, imu, gait, executor = estimator_and_driver(ctx, "odom")

    def send(t, joint_msg):
        joint_msg.header.stamp = stamp_of(t)
        m = Imu()
        m.header.stamp = stamp_of(t)
        m.orientation.w = 1.0
        m.linear_acceleration.z = 9.81
        g = joint_state_msg(stamp_of(t), [0.5] * 4, [0.0] * 4, [1.0] * 4, names=LEG_NAMES)
        joints.publish(joint_msg)
        imu.publish(m)
        gait.publish(g)

    good = joint_state_msg(None, np.zeros(12), np.zeros(12), np.zeros(12))
    send(0.002, good)
    assert spin_until(executor, lambda: len(driver.received["odom"]) == 1)
    bad_cases = [
        joint_state_msg(None, np.zeros(11), np.zeros(11), names=JOINT_NAMES[:11]),  # a joint missing
        joint_state_msg(None, np.zeros(12), np.zeros(12), names=JOINT_NAMES[:11] + ("XX_KFE",)),  # unknown
        joint_state_msg(None, np.zeros(12), np.zeros(10)),  # wrong length
        joint_state_msg(None, [math.nan] + [0.0] * 11, np.zeros(12)),  # NaN
    ]
    for k, bad in enumerate(bad_cases):
        send(0.004 + 0.002 * k, bad)
    assert spin_until(executor, lambda: node.rejected == len(bad_cases))
    assert len(driver.received["odom"]) == 1  # nothing published from bad input
    node.destroy_node()
    driver.destroy_node()


# A fixed shuffle of the 12 joints: docs/topics.md says /joint_states and /joint_commands may come in any order.
SHUFFLED = [JOINT_NAMES[i] for i in np.random.default_rng(12).permutation(12)]
assert SHUFFLED != list(JOINT_NAMES)


def by_name(names, values):
    """Values given in `names` order, in JOINT_NAMES order."""
    lookup = dict(zip(names, values))
    return np.array([lookup[n] for n in JOINT_NAMES])


def test_estimator_maps_shuffled_joint_states_by_name(ctx):
    """The /odom of joint states sent in a shuffled order is the core's on the same joints in
    JOINT_NAMES order (LegOdometry, the same parameters): each joint a different angle and rate."""

    from quad_stability.estimator import LegOdometry
    from quad_stability.kinematics import nominal_joint_positions
    node, driver, joints, imu, gait, executor = estimator_and_driver(ctx, "/odom")
    oracle = LegOdometry.from_params(node.p)
    rng = np.random.default_rng(5)
    q0 = nominal_joint_positions()
    for k in range(1, 6):
        t = 0.002 * k
        q, qd = q0 + rng.uniform(-0.1, 0.1, 12), rng.uniform(-1.0, 1.0, 12)  # JOINT_NAMES order
        order = [JOINT_NAMES.index(n) for n in SHUFFLED]
        joints.publish(joint_state_msg(stamp_of(t), q[order], qd[order], names=SHUFFLED))
        m = Imu()
        m.header.stamp = stamp_of(t)
        m.orientation.w = 1.0
        m.linear_acceleration.z = 9.81
        imu.publish(m)
        gait.publish(joint_state_msg(stamp_of(t), [0.5] * 4, [0.0] * 4, [1.0] * 4, names=LEG_NAMES))  # standing
        assert spin_until(executor, lambda: len(driver.received["/odom"]) == k)
        expected = oracle.update(t, q, qd, np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.ones(4, bool))
        odom = driver.received["/odom"][-1]
        p = odom.pose.pose.position
        v = odom.twist.twist.linear  # base frame = world here (level, no yaw)
        np.testing.assert_allclose([p.x, p.y, p.z], expected.p_com_in_world, rtol=0, atol=1e-12)
        np.testing.assert_allclose([v.x, v.y, v.z], expected.v_com_in_world, rtol=0, atol=1e-12)
    assert np.linalg.norm(expected.v_com_in_world) > 0.01  # the rates moved it: the check has teeth
    assert node.rejected == 0
    node.destroy_node()
    driver.destroy_node()


def test_the_estimator_takes_each_tick_of_a_gait_message_and_refuses_only_one_whose_ticks_are_all_past(ctx):
    """One /gait/state message for ticks 0-10: the estimator computes ticks 0, 1, 2 from it as their
    sensors come. The same message offered again (the gait scheduler's start-up re-offer) is not
    too old: ticks 3-10 are still to come. A one-tick message of tick 0 is (stamp_past)."""
    from quad_stability.kinematics import nominal_joint_positions
    from quad_stability.nodes.conversions import gait_msg
    node, driver, joints, imu, gait, executor = estimator_and_driver(ctx, "/odom")
    standing = gait_msg(stamp_of(0.0), np.zeros((11, 4)), np.zeros((11, 4)), np.ones((11, 4)))
    gait.publish(standing)
    for k in range(3):
        if k == 2:
            gait.publish(standing)  # re-offered after ticks 0 and 1 were computed
        joints.publish(joint_state_msg(stamp_of(0.002 * k), nominal_joint_positions(), np.zeros(12)))
        m = Imu()
        m.header.stamp = stamp_of(0.002 * k)
        m.orientation.w = 1.0
        m.linear_acceleration.z = 9.81
        imu.publish(m)
        assert spin_until(executor, lambda: len({common.stamp_ns(o.header.stamp)
                                                 for o in driver.received["/odom"]}) == k + 1)
    assert node.rejected == 0
    gait.publish(gait_msg(stamp_of(0.0), np.zeros(4), np.zeros(4), np.ones(4)))
    assert spin_until(executor, lambda: node.rejected == 1)
    assert node.guard.rejected("gait", "stamp_past") == 1
    node.destroy_node()
    driver.destroy_node()


class ControllerTicks:
    """A grf_controller node fed by hand, one lockstep tick at a time: standing, level, the joints
    given in JOINT_NAMES order and sent under `names`."""

    P_DESIRED, V_DESIRED, YAW_DESIRED = np.array([0.0, 0.0, 0.315]), np.array([0.1, 0.0, 0.0]), 0.1

    def __init__(self, ctx):
        from nav_msgs.msg import Odometry
        from trajectory_msgs.msg import JointTrajectory

        from quad_stability.kinematics import feet_positions_in_base, nominal_joint_positions
        self.node = GrfControllerNode(context=ctx, parameter_overrides=SIM_TIME)
        self.driver = Driver(ctx)
        self.driver.record("/joint_commands", JointCommand)
        self.pubs = {topic: self.driver.create_publisher(kind, topic, qos_of(topic)) for topic, kind in (
            ("/joint_states", JointState), ("/odom", Odometry), ("/plan/reference", JointTrajectory),
            ("/gait/state", JointState), ("/imu/data", Imu))}
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.driver)
        assert spin_until(self.executor, lambda: all(pub.get_subscription_count() for pub in self.pubs.values()))
        self.p_feet_d = self.P_DESIRED + feet_positions_in_base(nominal_joint_positions())

    def tick(self, t, q, qd, names, p_base, v_base):
        """Sends the five inputs of tick t; returns the /joint_commands answering it."""
        from quad_stability.nodes.conversions import odometry_msg, plan_msg
        stamp = stamp_of(t)
        order = [JOINT_NAMES.index(n) for n in names]
        self.pubs["/joint_states"].publish(joint_state_msg(stamp, q[order], qd[order], names=names))
        self.pubs["/odom"].publish(odometry_msg(stamp, p_base, [0.0, 0.0, 0.0, 1.0], v_base, np.zeros(3)))
        self.pubs["/plan/reference"].publish(plan_msg(stamp, self.P_DESIRED, self.V_DESIRED, np.zeros(3),
                                                      self.YAW_DESIRED, 0.0, self.p_feet_d, np.zeros((4, 3)),
                                                      np.zeros((4, 3))))
        self.pubs["/gait/state"].publish(joint_state_msg(stamp, [0.5] * 4, [0.0] * 4, [1.0] * 4, names=LEG_NAMES))
        imu = Imu()
        imu.header.stamp = stamp
        imu.orientation.w = 1.0
        self.pubs["/imu/data"].publish(imu)
        received = self.driver.received["/joint_commands"]
        assert spin_until(self.executor, lambda: any(common.stamp_ns(c.header.stamp) == round(t * 1e9)
                                                     for c in received))
        return received[-1]

    def reference(self):
        from quad_stability.controller import Reference
        return Reference(self.P_DESIRED, self.V_DESIRED, self.YAW_DESIRED, 0.0, self.p_feet_d, np.zeros((4, 3)))

    def close(self):
        self.node.destroy_node()
        self.driver.destroy_node()


def random_joints(seed):
    from quad_stability.kinematics import nominal_joint_positions
    rng = np.random.default_rng(seed)
    return nominal_joint_positions() + rng.uniform(-0.1, 0.1, 12), rng.uniform(-1.0, 1.0, 12)  # JOINT_NAMES order


def test_controller_maps_shuffled_joint_states_by_name(ctx):
    """The command of a tick whose /joint_states come shuffled is the core's (GrfController, the
    same parameters) on those joints in JOINT_NAMES order."""
    from quad_stability.controller import BaseState, GrfController
    ticks = ControllerTicks(ctx)
    oracle = GrfController(ticks.node.p, ticks.node.effort_limit)
    q, qd = random_joints(6)
    p_base, v_base = np.array([0.01, -0.02, 0.30]), np.array([0.05, 0.0, 0.0])
    sent = ticks.tick(0.0, q, qd, SHUFFLED, p_base, v_base)
    out = oracle.compute(BaseState(p_base, v_base, np.eye(3), np.zeros(3)), q, qd, np.ones(4, bool), ticks.reference())
    assert out.qp.ok and np.abs(out.tau_ff).max() > 1.0
    for field, expected in (("position", out.q_d), ("velocity", out.qd_d), ("effort", out.tau_ff), ("kp", out.kp),
                            ("kd", out.kd)):
        np.testing.assert_allclose(by_name(sent.name, getattr(sent, field)), expected, rtol=0, atol=1e-9,
                                   err_msg=field)
    assert ticks.node.guard.total == 0
    ticks.close()


def test_controller_counts_limited_inputs_and_qp_iteration_limits(ctx):
    """An estimate 15 m/s off (within the input checks' 20 m/s: a 1e6 m/s /odom is rejected,
    test_bad_input) is limited (counted, the QP solves it); a QP stopped by its iteration bound
    gives the fallback forces (counted; the command stays finite)."""
    ticks = ControllerTicks(ctx)
    q, qd = random_joints(8)
    p_base = np.array([0.0, 0.0, 0.31])
    ticks.tick(0.0, q, qd, JOINT_NAMES, p_base, np.array([15.0, 0.0, 0.0]))
    counts = ticks.node.counts
    assert counts["limited_inputs"] == 1 and counts["qp_iteration_limit"] == 0 and counts["qp_failures"] == 0
    ticks.node.controller.qp.solver_settings.max_iter = 1  # one outer iteration never meets eps_abs
    sent = ticks.tick(0.002, q, qd, JOINT_NAMES, p_base, np.array([15.0, 0.0, 0.0]))
    assert counts["qp_iteration_limit"] == 1 and counts["qp_failures"] == 1 and counts["limited_inputs"] == 2
    assert ticks.node.last_qp.fallback and ticks.node.last_qp.status == "PROXQP_MAX_ITER_REACHED"
    assert np.all(np.isfinite(np.array(sent.effort)))
    ticks.close()


def test_planner_maps_shuffled_joint_states_by_name(ctx):
    """The plan of a tick whose /joint_states come shuffled is the core's (the same planner, feet by
    Eq. 8 from the joints in JOINT_NAMES order): standing, the stance feet are planned where they stand."""
    from trajectory_msgs.msg import JointTrajectory

    from quad_stability.kinematics import feet_positions_in_world, nominal_joint_positions
    from quad_stability.nodes.com_planner import make_planner
    from quad_stability.nodes.conversions import odometry_msg, plan_arrays
    node = ComPlannerNode(context=ctx, parameter_overrides=SIM_TIME)
    oracle = make_planner(node.p)
    driver = Driver(ctx)
    driver.record("/plan/reference", JointTrajectory)
    pubs = {topic: driver.create_publisher(kind, topic, qos_of(topic)) for topic, kind in (
        ("/joint_states", JointState), ("/odom", Odometry), ("/gait/state", JointState))}
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(driver)
    assert spin_until(executor, lambda: all(pub.get_subscription_count() for pub in pubs.values()))
    q = nominal_joint_positions() + np.random.default_rng(7).uniform(-0.15, 0.15, 12)  # JOINT_NAMES order
    p_com = np.array([0.02, -0.01, 0.31])
    stamp = stamp_of(0.0)
    order = [JOINT_NAMES.index(n) for n in SHUFFLED]
    pubs["/joint_states"].publish(joint_state_msg(stamp, q[order], np.zeros(12), names=SHUFFLED))
    gait = joint_state_msg(stamp, [0.5] * 4, [0.0] * 4, [1.0] * 4, names=LEG_NAMES)  # standing
    pubs["/gait/state"].publish(gait)
    pubs["/odom"].publish(odometry_msg(stamp, p_com, [0.0, 0.0, 0.0, 1.0], np.zeros(3), np.zeros(3)))
    assert spin_until(executor, lambda: len(driver.received["/plan/reference"]) == 1)
    p_feet = feet_positions_in_world(p_com, np.eye(3), q)
    expected = oracle.update(0.0, p_com, np.zeros(3), 0.0, p_feet, np.zeros(3),
                             gait=gait_state_from_phases(0.0, *gait_arrays(gait)))
    got = plan_arrays(driver.received["/plan/reference"][0])
    np.testing.assert_allclose(got[4], expected.p_feet_d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[0], expected.p_com_d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[4], p_feet, rtol=0, atol=1e-12)  # standing: where they stand
    assert node.rejected == 0
    node.destroy_node()
    driver.destroy_node()


def lockstep_simulator(ctx, params, *recorded):
    """A lockstep simulator with `params`, a driver recording the (topic, type) pairs, the driver's
    /joint_commands publisher (matched) and an executor with both."""
    sim = PybulletSimNode(context=ctx, parameter_overrides=[Parameter("mode", value="lockstep"), *params])
    driver = Driver(ctx)
    for topic, msg_type in recorded:
        driver.record(topic, msg_type)
    commands = driver.create_publisher(JointCommand, "/joint_commands", common.QOS_STREAM)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(sim)
    executor.add_node(driver)
    assert spin_until(executor, lambda: commands.get_subscription_count())
    return sim, driver, commands, executor


def test_simulator_maps_shuffled_joint_commands_by_name(ctx):
    """A pure torque command in a shuffled order: each joint's applied torque (the next
    /joint_states' effort, read by name) is the one sent for its name."""
    sim, driver, commands, executor = lockstep_simulator(ctx, [], ("/joint_states", JointState))
    tau_shuffled = np.linspace(-1.2, 1.0, 12)  # N m, one value per name of SHUFFLED, within every limit
    commands.publish(joint_command_msg(stamp_of(0.0), ZEROS, ZEROS, tau_shuffled, ZEROS, ZEROS, names=SHUFFLED))
    assert spin_until(executor, lambda: sim.tick == 1 and any(
        common.stamp_ns(m.header.stamp) == 2_000_000 for m in driver.received["/joint_states"]))
    after = next(m for m in driver.received["/joint_states"] if common.stamp_ns(m.header.stamp) == 2_000_000)
    np.testing.assert_allclose(by_name(after.name, after.effort), by_name(SHUFFLED, tau_shuffled), rtol=0, atol=1e-9)
    assert sim.rejected_commands == 0
    sim.destroy_node()
    driver.destroy_node()


def test_simulator_sends_ground_truth_at_its_rate_and_refuses_a_rate_that_does_not_divide_the_ticks(ctx):
    """ground_truth_rate_hz 100 at 500 Hz control: the truth of every fifth tick, stamped with it;
    /joint_states still every tick."""
    with pytest.raises(ParameterError, match="ground_truth_rate_hz"):
        PybulletSimNode(context=ctx, parameter_overrides=[Parameter("ground_truth_rate_hz", value=300.0)])
    sim, driver, commands, executor = lockstep_simulator(ctx, [Parameter("ground_truth_rate_hz", value=100.0)],
                                                         ("/joint_states", JointState),
                                                         ("/ground_truth/odom", Odometry))
    for k in range(12):
        commands.publish(torque_command(stamp_of(k * 0.002), ZEROS))
        assert spin_until(executor, lambda: sim.tick == k + 1)
    assert spin_until(executor, lambda: len(driver.received["/joint_states"]) == 13)
    truth_ns = sorted(common.stamp_ns(m.header.stamp) for m in driver.received["/ground_truth/odom"])
    assert [ns for ns in truth_ns if ns > 0] == [10_000_000, 20_000_000]  # tick 0's: before the match
    sim.destroy_node()
    driver.destroy_node()


def test_simulator_sends_clock_at_its_rate_and_refuses_one_that_does_not_divide_the_gait_messages(ctx):
    """clock_rate_hz 50 at 500 Hz control: /clock of every tenth tick (each gait scheduler message's
    last); a period of 4 ticks (125 Hz) would leave gait ticks unsent when a /clock came."""
    for bad in (300.0, 125.0):
        with pytest.raises(ParameterError, match="clock_rate_hz"):
            PybulletSimNode(context=ctx, parameter_overrides=[Parameter("clock_rate_hz", value=bad)])
    sim, driver, commands, executor = lockstep_simulator(ctx, [Parameter("clock_rate_hz", value=50.0)],
                                                         ("/joint_states", JointState), ("/clock", Clock))
    for k in range(22):
        commands.publish(torque_command(stamp_of(k * 0.002), ZEROS))
        assert spin_until(executor, lambda: sim.tick == k + 1)
    assert spin_until(executor, lambda: len(driver.received["/joint_states"]) == 23)
    clock_ns = sorted({common.stamp_ns(m.clock) for m in driver.received["/clock"]})
    assert [ns for ns in clock_ns if ns > 0] == [20_000_000, 40_000_000]
    sim.destroy_node()
    driver.destroy_node()


def test_simulator_rejects_bad_commands_resets_and_takes_pushes(ctx):
    sim = PybulletSimNode(context=ctx, parameter_overrides=[Parameter("mode", value="lockstep")])
    driver = Driver(ctx)
    commands = driver.create_publisher(JointCommand, "joint_commands", common.QOS_STREAM)
    push = driver.create_publisher(WrenchStamped, "sim/push", common.QOS_COMMAND)
    reset = driver.create_client(Trigger, "sim/reset")
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(sim)
    executor.add_node(driver)
    assert spin_until(executor, lambda: commands.get_subscription_count() and push.get_subscription_count()
                      and reset.service_is_ready())
    bad = joint_command_msg(stamp_of(0.0), *([np.zeros(11)] * 5), names=JOINT_NAMES[:11])
    commands.publish(bad)
    assert spin_until(executor, lambda: sim.rejected_commands == 1)
    negative_gain = torque_command(stamp_of(0.0), ZEROS)
    negative_gain.kd[3] = -1.0
    commands.publish(negative_gain)
    assert spin_until(executor, lambda: sim.rejected_commands == 2)
    assert sim.tick == 0  # a rejected command does not step the lockstep simulation
    wrench = WrenchStamped()
    wrench.wrench.force.y = 200.0  # N, for push_duration_s = 0.1 s: 20 N s sideways
    push.publish(wrench)
    assert spin_until(executor, lambda: len(sim.backend._pushes) == 1)
    for k in range(50):  # 0.1 s of zero-torque ticks
        commands.publish(torque_command(stamp_of(k * 0.002), ZEROS))
        assert spin_until(executor, lambda: sim.tick == k + 1)
    assert sim.backend.ground_truth().v_base_in_world[1] > 0.5
    future = reset.call_async(Trigger.Request())
    assert spin_until(executor, future.done)
    assert future.result().success
    truth = sim.backend.ground_truth()
    assert np.allclose(truth.v_base_in_world, 0.0) and abs(truth.p_base_in_world[1]) < 1e-9
    sim.destroy_node()
    driver.destroy_node()


def test_controller_goes_to_safe_mode_when_sensor_data_is_older_than_50_ms(ctx):
    node = GrfControllerNode(context=ctx, parameter_overrides=SIM_TIME)
    driver = Driver(ctx)
    driver.record("joint_commands", JointCommand)
    joints = driver.create_publisher(JointState, "joint_states", common.QOS_JOINT_STATES)  # the simulator's
    imu = driver.create_publisher(Imu, "imu/data", common.QOS_STREAM)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(driver)
    assert spin_until(executor, lambda: joints.get_subscription_count() and imu.get_subscription_count())
    joints.publish(joint_state_msg(stamp_of(0.0), np.zeros(12), np.full(12, 40.0), np.zeros(12)))
    assert spin_until(executor, lambda: node.newest_ns["joints"] == 0)
    commands = driver.received["joint_commands"]
    for k in range(1, 41):  # the IMU goes on, nothing else: 80 ms
        msg = Imu()
        msg.header.stamp = stamp_of(k * 0.002)
        msg.orientation.w = 1.0
        imu.publish(msg)
        assert spin_until(executor, lambda: node.newest_ns["imu"] == round(k * 2e6))
    assert spin_until(executor, lambda: len(commands) >= 40 - 25 + 1)  # every tick from 50 ms to 80 ms
    assert node.safe_mode and "/joints" in node.safe_reason and "/odom" in node.safe_reason
    first = min(common.stamp_ns(c.header.stamp) for c in commands)
    assert first == 50_000_000  # not before sensor_timeout_s has passed
    assert len(commands) == 40 - 25 + 1
    for c in commands:  # pure damping, closed by the drives
        assert list(c.name) == list(JOINT_NAMES)
        assert np.all(np.array(c.kp) == 0.0) and np.all(np.array(c.effort) == 0.0)
        assert np.all(np.array(c.velocity) == 0.0) and np.all(np.array(c.kd) == node.p["safe_mode_kd"])
    node.destroy_node()
    driver.destroy_node()


def test_realtime_simulator_counts_a_command_later_than_one_period_as_missed(ctx):
    # 50 Hz control so that a prompt answer in this executor is surely within the 20 ms period
    # (and 1 kHz physics: 20 steps a tick keep the simulator's own share of the period small)
    params = [Parameter("mode", value="realtime"), Parameter("control_rate_hz", value=50.0),
              Parameter("physics_rate_hz", value=1000.0)]
    sim = PybulletSimNode(context=ctx, parameter_overrides=params)
    driver = Driver(ctx)
    commands = driver.create_publisher(JointCommand, "joint_commands", common.QOS_STREAM)
    answering = [True]

    def answer(msg):  # the command of each tick, stamped like its sensors
        if answering[0]:
            commands.publish(torque_command(msg.header.stamp, ZEROS))

    driver.create_subscription(JointState, "joint_states", answer, common.QOS_STREAM)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(sim)
    executor.add_node(driver)
    assert spin_until(executor, lambda: sim.commands_received > 0)
    start = sim.tick
    assert spin_until(executor, lambda: sim.tick >= start + 25)
    assert sim.deadline_misses <= 1  # on time: each command comes well within its period
    answering[0] = False
    misses, tick = sim.deadline_misses, sim.tick
    assert spin_until(executor, lambda: sim.tick >= tick + 10)
    assert sim.deadline_misses - misses >= sim.tick - tick - 1  # every tick without its command
    sim.destroy_node()
    driver.destroy_node()


def test_the_simulator_holds_tick_0_until_as_many_subscribers_as_the_launcher_saw_have_matched(ctx):
    """The launcher passes the subscriptions it sees on /joint_states and /clock: the simulator's own
    view of the graph may not list them all yet, and a recorder would then miss the first ticks (157
    of a 2 s run's 1002, once, in a CI run)."""
    params = [Parameter("mode", value="lockstep"), Parameter("startup_joint_states_subscribers", value=2)]
    sim = PybulletSimNode(context=ctx, parameter_overrides=params)
    driver = Driver(ctx)
    first, second = [], []
    driver.create_subscription(JointState, "joint_states", lambda m: first.append(common.stamp_ns(m.header.stamp)),
                               common.QOS_JOINT_STATES)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(sim)
    executor.add_node(driver)
    assert not spin_until(executor, lambda: first, timeout_s=1.0)  # one subscription of two: tick 0 waits
    driver.create_subscription(JointState, "joint_states", lambda m: second.append(common.stamp_ns(m.header.stamp)),
                               common.QOS_JOINT_STATES)
    assert spin_until(executor, lambda: first and second)
    assert first[0] == second[0] == 0  # both from tick 0
    sim.destroy_node()
    driver.destroy_node()


def test_realtime_simulator_waits_at_tick_0_for_the_first_command(ctx):
    """Start-up: a realtime simulator does not let the robot fall before its controller is up."""
    sim = PybulletSimNode(context=ctx, parameter_overrides=[Parameter("mode", value="realtime")])
    driver = Driver(ctx)
    commands = driver.create_publisher(JointCommand, "joint_commands", common.QOS_STREAM)
    stamps = []
    driver.create_subscription(JointState, "joint_states", lambda m: stamps.append(common.stamp_ns(m.header.stamp)),
                               common.QOS_STREAM)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(sim)
    executor.add_node(driver)
    assert spin_until(executor, lambda: len(stamps) >= 4)  # re-offered every 50 ms
    assert sim.tick == 0 and set(stamps) == {0} and sim.deadline_misses == 0
    commands.publish(torque_command(stamp_of(0.0), ZEROS))
    assert spin_until(executor, lambda: sim.tick >= 10)
    sim.destroy_node()
    driver.destroy_node()


def test_newest_inputs_take_the_newest_fresh_sample_of_each_input():
    from quad_stability.nodes.grf_controller import NewestInputs
    sync = NewestInputs("imu", ["joints", "odom"], max_age_ns=50)
    assert sync.put("imu", "imu0", 0) is None  # nothing else yet
    sync.put("joints", "j10", 10)
    sync.put("odom", "o20", 20)
    sync.put("odom", "o15", 15)  # older than the one kept: ignored
    assert sync.put("imu", "imu30", 30) == (30, {"imu": "imu30", "joints": "j10", "odom": ("o20", 20)})
    assert sync.put("imu", "imu65", 65) is None  # joints 55 old: stale
    sync.put("joints", "j60", 60)
    assert sync.put("imu", "imu66", 66)[1]["joints"] == "j60"
    sync.put("odom", "o70", 70)  # ahead of the next trigger, as the gait state of k+1 comes before k's sensors
    assert sync.put("imu", "imu69", 69)[1]["odom"] == ("o20", 20)  # the newest at most 69
    assert sync.put("imu", "imu75", 75)[1]["odom"] == ("o70", 70)


def test_newest_inputs_keep_a_re_offered_tick_until_it_is_computed():
    """At start-up the gait scheduler sends the states of ticks 0 and 1 again with every re-offered
    /clock of tick 0: tick 0 stays usable however often (realtime start-up stalled on this once)."""
    from quad_stability.nodes.grf_controller import NewestInputs
    sync = NewestInputs("imu", ["gait"], max_age_ns=50)
    for _ in range(10):
        sync.put("gait", "g0", 0)
        sync.put("gait", "g2", 2)
    assert not sync.older("gait", 0)
    assert sync.put("imu", "imu0", 0) == (0, {"imu": "imu0", "gait": ("g0", 0)})


def test_a_gait_state_carried_forward_equals_the_schedulers_own():
    """gait_at(t) from the /gait/state of an earlier tick: the scheduler's own state at t."""
    from quad_stability.gait_scheduler import GaitScheduler, patterns_from_params
    from quad_stability.nodes.grf_controller import gait_at
    from quad_stability.params import resolve
    for gait in ("walk", "trot"):
        scheduler = GaitScheduler(patterns_from_params(resolve("gait_scheduler")), gait)
        for k in range(1000):
            scheduler.update(k * 0.002)  # past the stand at the start
        then = scheduler.wire(scheduler.update(2.0))
        for dt in (0.002, 0.01, 0.05, 0.3):
            own = scheduler.update(2.0 + dt)
            carried = gait_at(2.0 + dt, then, 2_000_000_000)
            circular = np.abs((carried.phase - own.phase + 0.5) % 1.0 - 0.5)
            assert circular.max() < 1e-9, (carried.phase, own.phase)
            # a phase on a lift-off or touch-down boundary may round to either side of it
            swing_share = 1.0 - float(np.min(then[2]))
            tie = (np.abs(own.phase - swing_share) < 1e-9) | (np.minimum(own.phase, 1.0 - own.phase) < 1e-9)
            np.testing.assert_array_equal(carried.contact[~tie], own.contact[~tie])


def test_the_monitors_first_command_reaches_a_subscriber_that_matches_only_after_it_was_first_sent(ctx):
    """Monitor.send_first_step sends the t = 0 command again for a while: a subscriber that had not
    matched yet when it was first sent (as a node can be, on its own side, under load) still gets it
    before the simulator starts."""
    from quad_stability_sim.monitor import CommandStep, Monitor
    monitor = Monitor([CommandStep(0.0, 0.2, 0.1, 0.1, None)], context=ctx)
    driver = Driver(ctx)
    early, late = [], []
    for _ in range(2):  # the gait scheduler's and the planner's subscriptions
        driver.create_subscription(Twist, "cmd_vel", early.append, common.QOS_COMMAND)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(monitor)
    executor.add_node(driver)
    published = []
    send = monitor.send_command
    monitor.send_command = lambda step: (published.append(step), send(step))

    def spin_once():
        if published and not driver.received.get("late"):  # one comes after the first send
            driver.received["late"] = driver.create_subscription(Twist, "cmd_vel", late.append, common.QOS_COMMAND)
        executor.spin_once(timeout_sec=0.01)

    assert monitor.send_first_step(spin_once)
    assert early and late and late[-1].linear.x == 0.2
    monitor.destroy_node()
    driver.destroy_node()
