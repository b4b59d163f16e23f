"""tf, tf_static and robot_description: the state publisher's frames against the closed-form
kinematics (not pinocchio), the latched topics for late joiners, the whole tree of a running
stack, and a bag of them."""
import math

import numpy as np
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from quad_stability.kinematics import feet_positions_in_base
from quad_stability.legs import FOOT_NAMES, SIGN_X, SIGN_Y, LegGeometry
from quad_stability.nodes import common
from quad_stability.nodes.conversions import joint_state_arrays, joint_state_msg
from quad_stability.nodes.state_publisher import StatePublisherNode
from quad_stability.paths import default_urdf_path
from quad_stability.robot_model import RobotModel
from quad_stability.rotations import quat_to_rotation
from quad_stability_sim.bag.reader import BagReader
from quad_stability_sim.bag.recorder import BagRecorderNode
from test_nodes import spin_until

G = LegGeometry()
TICK_NS = 2_000_000  # 500 Hz
FRAMES = {"world", "odom", "base_link", "base_link_truth", "imu_link", "trunk"} | {
    f"{leg}_{part}" for leg in ("LF", "RF", "RH", "LH") for part in ("hip", "thigh", "shank", "FOOT")}


def tree_of(*messages):
    """child -> (parent, 4x4 transform of the child's frame in the parent's), from TFMessages;
    a child given two different parents is an error."""
    tree = {}
    for msg in messages:
        for t in msg.transforms:
            parent = t.header.frame_id
            if t.child_frame_id in tree:
                assert tree[t.child_frame_id][0] == parent, f"{t.child_frame_id} has two parents"
            r, q = t.transform.translation, t.transform.rotation
            T = np.eye(4)
            T[:3, :3] = quat_to_rotation([q.x, q.y, q.z, q.w])
            T[:3, 3] = [r.x, r.y, r.z]
            tree[t.child_frame_id] = (parent, T)
    return tree


def pose_in(tree, frame, root):
    """The 4x4 pose of `frame` in `root`, composed along the tree (KeyError if not connected)."""
    T = np.eye(4)
    while frame != root:
        parent, T_parent_child = tree[frame]
        T = T_parent_child @ T
        frame = parent
    return T


def leg_tfs(q12):
    """The leg joints' TFMessage the state publisher computes (pinocchio) for q12, and its fixed ones."""
    robot = RobotModel.load()
    translations, quats = robot.joint_transforms(q12)
    moving = [("base_link", "{}_hip"), ("{}_hip", "{}_thigh"), ("{}_thigh", "{}_shank")]
    legs = ("LF", "RF", "RH", "LH")  # JOINT_NAMES order
    msg = TFMessage()
    k = 0
    for leg in legs:
        for parent, child in moving:
            t = TransformStamped(child_frame_id=child.format(leg))
            t.header.frame_id = parent.format(leg)
            (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z) = translations[k]
            (t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
             t.transform.rotation.w) = quats[k]
            msg.transforms.append(t)
            k += 1
    feet = TFMessage()
    for leg in legs:
        t = TransformStamped(child_frame_id=f"{leg}_FOOT")
        t.header.frame_id = f"{leg}_shank"
        t.transform.translation.z = -G.l5
        t.transform.rotation.w = 1.0
        feet.transforms.append(t)
    return msg, feet


def test_leg_transforms_put_the_feet_where_the_closed_form_kinematics_does():
    """Oracle: Eq. 9's closed form (kinematics.py, no pinocchio) and, at q = 0 and with the thigh
    forward, positions worked out by hand from Table 1's lengths."""
    rng = np.random.default_rng(3)
    for q12 in [np.zeros(12), *rng.uniform(-0.8, 0.8, (5, 12))]:
        tree = tree_of(*leg_tfs(q12))
        feet = np.array([pose_in(tree, foot, "base_link")[:3, 3] for foot in FOOT_NAMES])
        np.testing.assert_allclose(feet, feet_positions_in_base(q12), atol=1e-12)
    tree = tree_of(*leg_tfs(np.zeros(12)))
    for i, foot in enumerate(FOOT_NAMES):  # legs straight down under the HFE
        expected = [SIGN_X[i] * G.l2, SIGN_Y[i] * (G.l1 + G.l3), -(G.l4 + G.l5)]
        np.testing.assert_allclose(pose_in(tree, foot, "base_link")[:3, 3], expected, atol=1e-12)
    q12 = np.zeros(12)
    q12[1] = math.pi / 2  # LF's HFE: the straight leg swung forward (about -y), horizontal
    T = pose_in(tree_of(*leg_tfs(q12)), "LF_FOOT", "base_link")
    np.testing.assert_allclose(T[:3, 3], [G.l2 + G.l4 + G.l5, G.l1 + G.l3, 0.0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], atol=1e-12)  # its -z points ahead


class Listener(Node):
    """A late joiner: subscribes to tf, tf_static and robot_description as a viewer does."""

    def __init__(self, ctx):
        super().__init__("test_tf_listener", context=ctx)
        self.got = {"tf": [], "tf_static": [], "robot_description": []}
        self.create_subscription(TFMessage, "tf", self.got["tf"].append, common.QOS_TF)
        self.create_subscription(TFMessage, "tf_static", self.got["tf_static"].append, common.QOS_LATCHED)
        self.create_subscription(String, "robot_description", self.got["robot_description"].append,
                                 common.QOS_LATCHED)


def test_state_publisher_latched_topics_for_a_late_joiner_rate_and_a_foot(ctx):
    node = StatePublisherNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True)])
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    for _ in range(20):  # the latched messages are out before anyone listens
        executor.spin_once(timeout_sec=0.01)
    listener = Listener(ctx)
    driver = Node("test_tf_driver", context=ctx)
    joints = driver.create_publisher(JointState, "joint_states", common.QOS_STREAM)
    executor.add_node(listener)
    executor.add_node(driver)
    assert spin_until(executor, lambda: listener.got["tf_static"] and listener.got["robot_description"]
                      and joints.get_subscription_count() >= 1)

    with open(default_urdf_path()) as f:
        assert listener.got["robot_description"][0].data == f.read()
    q12 = np.random.default_rng(7).uniform(-0.6, 0.6, 12)
    for k in range(50):  # 0.1 s at 500 Hz: 5 periods of tf at 50 Hz
        joints.publish(joint_state_msg(common.time_msg(k * TICK_NS), q12, np.zeros(12), np.zeros(12)))
        if k % 10 == 0:  # a period's first sample: its tf before the next sample can replace it
            assert spin_until(executor, lambda: len(listener.got["tf"]) == k // 10 + 1), k
        else:
            for _ in range(3):
                executor.spin_once(timeout_sec=0.005)
    for _ in range(20):
        executor.spin_once(timeout_sec=0.01)
    tf = listener.got["tf"]
    # one message per 20 ms of sim time, stamped with the joint sample that started the period
    assert [common.stamp_ns(m.transforms[0].header.stamp) for m in tf] == [0, 20_000_000, 40_000_000,
                                                                           60_000_000, 80_000_000]
    assert len(listener.got["tf_static"]) == 1
    tree = tree_of(listener.got["tf_static"][0], tf[-1])
    np.testing.assert_allclose(pose_in(tree, "odom", "world"), np.eye(4))
    np.testing.assert_allclose(pose_in(tree, "imu_link", "base_link"), np.eye(4))
    feet = np.array([pose_in(tree, foot, "base_link")[:3, 3] for foot in FOOT_NAMES])
    np.testing.assert_allclose(feet, feet_positions_in_base(q12), atol=1e-12)
    executor.shutdown()
    for n in (node, listener, driver):
        n.destroy_node()


def test_joint_states_are_taken_only_while_tf_has_a_subscriber(ctx):
    """Lazy: no /joint_states subscription while nobody takes /tf; a viewer that comes gets the leg
    frames of the samples sent after it; when it goes, the subscription goes too."""
    node = StatePublisherNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True)])
    driver = Node("test_tf_driver", context=ctx)
    joints = driver.create_publisher(JointState, "joint_states", common.QOS_STREAM)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    executor.add_node(driver)
    for _ in range(50):
        executor.spin_once(timeout_sec=0.01)
    assert joints.get_subscription_count() == 0 and node.joints_sub is None
    listener = Listener(ctx)
    executor.add_node(listener)
    assert spin_until(executor, lambda: joints.get_subscription_count() == 1)
    for k in (0, 10):  # two tf periods (50 Hz)
        joints.publish(joint_state_msg(common.time_msg(k * 2 * TICK_NS), np.zeros(12), np.zeros(12), np.zeros(12)))
        assert spin_until(executor, lambda: len(listener.got["tf"]) == k // 10 + 1), k
    executor.remove_node(listener)
    listener.destroy_node()
    assert spin_until(executor, lambda: node.joints_sub is None and joints.get_subscription_count() == 0)
    executor.shutdown()
    for n in (node, driver):
        n.destroy_node()


def test_the_stack_tree_is_connected_and_a_foot_in_world_is_where_estimate_and_kinematics_say():
    """The in-process stack (one executor, sim time), a viewer joining after start-up: tf from three
    nodes (legs: state_publisher; odom -> base_link: the estimator; world -> base_link_truth: the
    simulator) at 50 Hz, one tree; a foot in world = the /odom pose and Eq. 9 of that tick's joints."""
    from quad_stability_sim.monitor import CommandStep
    from quad_stability_sim.stack import InProcessStack

    with InProcessStack(schedule=[CommandStep(0.0, 0.2, 0.0, 0.0, "walk")]) as stack:
        listener = Listener(stack.context)
        odom, joint_states = {}, {}
        listener.create_subscription(Odometry, "odom", lambda m: odom.__setitem__(
            common.stamp_ns(m.header.stamp), m), common.QOS_STREAM)
        listener.create_subscription(JointState, "joint_states", lambda m: joint_states.__setitem__(
            common.stamp_ns(m.header.stamp), m), common.QOS_STREAM)
        stack.executor.add_node(listener)
        stack.run(0.5)
        stack.executor.remove_node(listener)
    got = listener.got
    assert len(got["tf_static"]) == 1 and len(got["robot_description"]) == 1
    by_child = {}
    for m in got["tf"]:
        for t in m.transforms:
            by_child.setdefault(t.child_frame_id, []).append(t)
    assert 20 <= len(by_child["base_link"]) <= 26  # odom -> base_link at 50 Hz over 0.5 s
    assert 20 <= len(by_child["base_link_truth"]) <= 26
    tree = tree_of(got["tf_static"][0], *got["tf"])
    assert set(tree) | {"world"} == FRAMES
    for frame in FRAMES - {"world"}:  # connected: every frame reaches world (each child one parent)
        pose_in(tree, frame, "world")

    # a period whose estimate and legs share a stamp: compose that tick's transforms
    legs_at = {common.stamp_ns(m.transforms[0].header.stamp): m for m in got["tf"]
               if m.transforms[0].child_frame_id == "LF_hip"}
    base_at = {common.stamp_ns(t.header.stamp): t for t in by_child["base_link"]}
    ns = max(set(legs_at) & set(base_at) & set(odom) & set(joint_states))
    base_msg = TFMessage(transforms=[base_at[ns]])
    tree = tree_of(got["tf_static"][0], legs_at[ns], base_msg)
    o = odom[ns].pose.pose
    R = quat_to_rotation([o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w])
    q12 = joint_state_arrays(joint_states[ns], ("position",))[0]
    expected = np.array([o.position.x, o.position.y, o.position.z]) + feet_positions_in_base(q12) @ R.T  # Eq. 8
    for i, foot in enumerate(FOOT_NAMES):
        np.testing.assert_allclose(pose_in(tree, foot, "world")[:3, 3], expected[i], atol=1e-9)
    print(f"\nstack tf: {len(got['tf'])} messages in 0.5 s of sim time, {len(tree) + 1} frames")


def test_recorder_started_later_records_tf_static_and_robot_description(ctx, tmp_path):
    node = StatePublisherNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True)])
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    for _ in range(20):
        executor.spin_once(timeout_sec=0.01)
    recorder = BagRecorderNode(tmp_path / "bag", context=ctx)  # every topic, found by discovery
    executor.add_node(recorder)
    latched = ("/tf_static", "/robot_description")
    assert spin_until(executor, lambda: all(recorder.writer.topics.get(t, {}).get("count") for t in latched))
    recorder.close()
    executor.shutdown()
    recorder.destroy_node()
    node.destroy_node()
    bag = BagReader(tmp_path / "bag")
    counts = bag.topic_counts()
    assert counts["/tf_static"] == 1 and counts["/robot_description"] == 1, counts
    assert bag.topics["/tf_static"].offered_qos_profiles[0]["durability"] == "transient_local"
    messages = {m.topic: m.msg for m in bag.messages() if m.topic in ("/tf_static", "/robot_description")}
    assert "<robot name=\"quad_stability\">" in messages["/robot_description"].data
    assert {t.child_frame_id for t in messages["/tf_static"].transforms} >= {"odom", "trunk", "imu_link", "LF_FOOT"}


def test_tf2_msgs_is_the_standard_definition():
    """The venv's tf2_msgs (built from interfaces/tf2_msgs) has ROS 2 Jazzy's type hash: rosbags'
    own table of Jazzy's types is the oracle."""
    from rosbags.typesys import Stores, get_typestore

    from quad_stability_sim.bag.schema import type_hash

    assert type_hash("tf2_msgs/msg/TFMessage") == get_typestore(Stores.ROS2_JAZZY).hash_rihs01("tf2_msgs/msg/TFMessage")
