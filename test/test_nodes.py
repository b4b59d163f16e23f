"""The nodes one by one, in this process on one executor, with sim time."""
import glob
import math
import os
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Twist, WrenchStamped
from rclpy.context import Context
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
from quad_stability.nodes.conversions import gait_arrays, joint_command_msg, joint_state_msg
from quad_stability.nodes.gait_scheduler import GaitSchedulerNode
from quad_stability.nodes.grf_controller import GrfControllerNode
from quad_stability.nodes.state_estimator import StateEstimatorNode
from quad_stability.params import NODE_PARAMS, ParameterError, load_yaml
from quad_stability_msgs.msg import JointCommand
from quad_stability_sim.sim_node import PybulletSimNode

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG_FILES = sorted(glob.glob(os.path.join(ROOT, "config", "*.yaml")))
NODE_CLASSES = {"gait_scheduler": GaitSchedulerNode, "state_estimator": StateEstimatorNode,
                "com_planner": ComPlannerNode, "grf_controller": GrfControllerNode, "pybullet_sim": PybulletSimNode}
SIM_TIME = [Parameter("use_sim_time", value=True)]
ZEROS = np.zeros(12)


def torque_command(stamp, tau):
    """A drive command of pure torque (zero gains)."""
    return joint_command_msg(stamp, ZEROS, ZEROS, tau, ZEROS, ZEROS)


@pytest.fixture
def ctx():
    context = Context()
    rclpy.init(context=context)
    yield context
    context.shutdown()


def spin_until(executor, condition, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.02)
    return condition()


def stamp_of(t_s):
    return rclpy.time.Time(nanoseconds=round(t_s * 1e9)).to_msg()


@pytest.mark.parametrize("path", CONFIG_FILES, ids=os.path.basename)
@pytest.mark.parametrize("node_name", sorted(NODE_CLASSES))
def test_every_config_file_loads_with_params_file(ctx, path, node_name):
    node = NODE_CLASSES[node_name](context=ctx, cli_args=["--ros-args", "--params-file", path])
    try:
        expected = load_yaml(path, node_name)
        declared = {s.name for s in NODE_PARAMS[node_name]}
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
        self.cmd = self.create_publisher(Twist, "/cmd_vel", common.QOS_COMMAND)
        self.received = {}

    def record(self, topic, msg_type):
        self.received[topic] = []
        self.create_subscription(msg_type, topic, self.received[topic].append, common.QOS_STREAM)


def test_gait_scheduler_walks_in_the_paper_order_when_commanded(ctx):
    node = GaitSchedulerNode(context=ctx, parameter_overrides=SIM_TIME)
    driver = Driver(ctx)
    driver.record("/gait/state", JointState)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(driver)
    assert spin_until(executor, lambda: node.count_subscribers("/gait/state") >= 0 and
                      driver.count_subscribers("/clock") >= 1)
    swing_order = []
    for k in range(0, 1001):  # 2 s of 2 ms ticks
        t = k * 0.002
        driver.clock.publish(Clock(clock=stamp_of(t)))
        if k % 25 == 0:
            driver.cmd.publish(Twist())  # a (zero) command keeps it stepping
        assert spin_until(executor, lambda: len(driver.received["/gait/state"]) > k, 5.0)
        msg = driver.received["/gait/state"][-1]
        assert common.stamp_ns(msg.header.stamp) == round(t * 1e9)
        state = gait_state_from_phases(t, *gait_arrays(msg))
        swinging = [LEG_NAMES[i] for i in range(4) if not state.contact[i]]
        assert len(swinging) <= 1
        if swinging and (not swing_order or swing_order[-1] != swinging[0]):
            swing_order.append(swinging[0])
    first_msg = driver.received["/gait/state"][0]
    assert gait_state_from_phases(0.0, *gait_arrays(first_msg)).contact.all()  # starts standing
    assert swing_order[:5] == ["LF", "RH", "RF", "LH", "LF"]
    node.destroy_node()
    driver.destroy_node()


def test_estimator_rejects_a_malformed_joint_state(ctx):
    node = StateEstimatorNode(context=ctx, parameter_overrides=SIM_TIME)
    driver = Driver(ctx)
    driver.record("/odom", __import__("nav_msgs.msg", fromlist=["Odometry"]).Odometry)
    joints = driver.create_publisher(JointState, "/joint_states", common.QOS_JOINT_STATES)  # the simulator's
    imu = driver.create_publisher(Imu, "/imu/data", common.QOS_STREAM)
    gait = driver.create_publisher(JointState, "/gait/state", common.QOS_STREAM)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(driver)
    assert spin_until(executor, lambda: joints.get_subscription_count() and imu.get_subscription_count()
                      and gait.get_subscription_count())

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
    assert spin_until(executor, lambda: len(driver.received["/odom"]) == 1)
    bad_cases = [
        joint_state_msg(None, np.zeros(11), np.zeros(11), names=JOINT_NAMES[:11]),  # a joint missing
        joint_state_msg(None, np.zeros(12), np.zeros(12), names=JOINT_NAMES[:11] + ("XX_KFE",)),  # unknown
        joint_state_msg(None, np.zeros(12), np.zeros(10)),  # wrong length
        joint_state_msg(None, [math.nan] + [0.0] * 11, np.zeros(12)),  # NaN
    ]
    for k, bad in enumerate(bad_cases):
        send(0.004 + 0.002 * k, bad)
    assert spin_until(executor, lambda: node.rejected == len(bad_cases))
    assert len(driver.received["/odom"]) == 1  # nothing published from bad input
    node.destroy_node()
    driver.destroy_node()


def test_simulator_rejects_bad_commands_resets_and_takes_pushes(ctx):
    sim = PybulletSimNode(context=ctx, parameter_overrides=[Parameter("mode", value="lockstep")])
    driver = Driver(ctx)
    commands = driver.create_publisher(JointCommand, "/joint_commands", common.QOS_STREAM)
    push = driver.create_publisher(WrenchStamped, "/sim/push", common.QOS_COMMAND)
    reset = driver.create_client(Trigger, "/sim/reset")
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
    driver.record("/joint_commands", JointCommand)
    joints = driver.create_publisher(JointState, "/joint_states", common.QOS_JOINT_STATES)  # the simulator's
    imu = driver.create_publisher(Imu, "/imu/data", common.QOS_STREAM)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(driver)
    assert spin_until(executor, lambda: joints.get_subscription_count() and imu.get_subscription_count())
    joints.publish(joint_state_msg(stamp_of(0.0), np.zeros(12), np.full(12, 40.0), np.zeros(12)))
    assert spin_until(executor, lambda: node.newest_ns["joints"] == 0)
    commands = driver.received["/joint_commands"]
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
    commands = driver.create_publisher(JointCommand, "/joint_commands", common.QOS_STREAM)
    answering = [True]

    def answer(msg):  # the command of each tick, stamped like its sensors
        if answering[0]:
            commands.publish(torque_command(msg.header.stamp, ZEROS))

    driver.create_subscription(JointState, "/joint_states", answer, common.QOS_STREAM)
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


def test_realtime_simulator_waits_at_tick_0_for_the_first_command(ctx):
    """Start-up: a realtime simulator does not let the robot fall before its controller is up."""
    sim = PybulletSimNode(context=ctx, parameter_overrides=[Parameter("mode", value="realtime")])
    driver = Driver(ctx)
    commands = driver.create_publisher(JointCommand, "/joint_commands", common.QOS_STREAM)
    stamps = []
    driver.create_subscription(JointState, "/joint_states", lambda m: stamps.append(common.stamp_ns(m.header.stamp)),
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
