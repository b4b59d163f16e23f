"""state_publisher node: the robot for viewers (RViz, Foxglove): tf, tf_static, robot_description.

What robot_state_publisher does (it is not installable here), with pinocchio for the
kinematics, plus the two base poses:

- robot_description (std_msgs/String, transient local): the URDF text, once.
- tf_static (transient local, keep last 1): one message with every fixed joint of the URDF
  (base_link -> trunk, base_link -> imu_link, {LEG}_shank -> {LEG}_FOOT) and world -> odom,
  the identity: the estimator starts at the world's x-y origin, where the simulator puts the
  robot, with z above the same ground and the IMU's absolute orientation.
- tf, at tf_rate_hz of sim time: at the first joint_states sample of each period one
  message with each leg joint's parent -> child link (from that sample), odom -> base_link
  from the newest odom (the estimate, REP 105) and world -> base_link_truth from the newest
  ground_truth/odom (the simulator's truth; none on a real robot), each of these two only
  when a new sample came since the last message. Each transform carries the stamp of the
  sample it comes from. The estimate's drift is the distance between base_link and
  base_link_truth in a viewer whose fixed frame is world.

The 500 Hz tick pays little for it: the three inputs are best effort (a reliable reader in
another process costs each publisher about 27 us a message, a best-effort one about 4) and
taken raw (not deserialised); only a joint_states header stamp is read, the rest is done at
tf_rate_hz. Why odom -> base_link is made here and not by the estimator: in the
multi-process stack the estimator, on the control chain, would pay for tf's reliable
delivery to every viewer and recorder; here the chain pays about 4 us a tick for odom, and
the viewers are this process's cost. (In one process the estimator's own tf would be about
10 us a tick cheaper: the odom callback here costs about 7 us a tick plus a deserialisation
at tf_rate_hz.)
"""
import xml.etree.ElementTree as ET

import numpy as np
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from quad_stability.nodes import common
from quad_stability.legs import JOINT_NAMES
from quad_stability.nodes.conversions import (BASE_FRAME, SIM_WORLD_FRAME, TRUTH_BASE_FRAME, WORLD_FRAME,
                                              MalformedMessage, joint_state_arrays, quat_xyzw, set_quaternion,
                                              set_vector3, vec)
from quad_stability.paths import default_urdf_path
from quad_stability.robot_model import RobotModel

MOVING_JOINTS = ("revolute", "continuous", "prismatic")


def urdf_joints(urdf_text: str):
    """(name, type, parent link, child link) of each joint of a URDF, in file order."""
    return [(j.get("name"), j.get("type"), j.find("parent").get("link"), j.find("child").get("link"))
            for j in ET.fromstring(urdf_text).findall("joint")]


def transform_msg(parent: str, child: str, translation=(0.0, 0.0, 0.0), quat=(0.0, 0.0, 0.0, 1.0)):
    t = TransformStamped(child_frame_id=child)
    t.header.frame_id = parent
    set_transform(t, translation, quat)
    return t


def set_transform(t: TransformStamped, translation, quat) -> None:
    set_vector3(t.transform.translation, translation)
    set_quaternion(t.transform.rotation, quat)


class StatePublisherNode(Node):
    def __init__(self, **kwargs):
        super().__init__("state_publisher", **kwargs)
        self.p = common.declare_parameters(self, "state_publisher")
        self.period_ns = round(1e9 / self.p["tf_rate_hz"])
        self.sim_clock = common.SimClockFromStamps(self)  # no /clock subscription: the inputs' stamps
        urdf_path = default_urdf_path()
        with open(urdf_path) as f:
            self.urdf_text = f.read()
        self.robot = RobotModel.load(urdf_path)
        joints = urdf_joints(self.urdf_text)
        unknown = [name for name, kind, _, _ in joints if kind not in MOVING_JOINTS + ("fixed",)]
        if unknown:
            raise ValueError(f"state_publisher: URDF joints of a type it cannot publish: {unknown}")
        moving = {name: (parent, child) for name, kind, parent, child in joints if kind in MOVING_JOINTS}
        if set(moving) != set(JOINT_NAMES):
            raise ValueError(f"state_publisher: the URDF's moving joints {sorted(moving)} are not {JOINT_NAMES}")
        fixed_links = [(parent, child) for _, kind, parent, child in joints if kind == "fixed"]

        self.tf_pub = self.create_publisher(TFMessage, "tf", common.QOS_TF)
        self.static_pub = self.create_publisher(TFMessage, "tf_static", common.QOS_LATCHED)
        self.description_pub = self.create_publisher(String, "robot_description", common.QOS_LATCHED)
        self.description_pub.publish(String(data=self.urdf_text))
        static = [transform_msg(SIM_WORLD_FRAME, WORLD_FRAME)]  # world -> odom: the identity (docstring)
        translations, quats = self.robot.link_transforms(np.zeros(12), fixed_links)  # fixed: any q
        static += [transform_msg(parent, child, p, q) for (parent, child), p, q in zip(fixed_links, translations, quats)]
        stamp = self.get_clock().now().to_msg()
        for t in static:
            t.header.stamp = stamp
        self.static_pub.publish(TFMessage(transforms=static))

        # the transforms published, filled again at each period
        self.legs = [transform_msg(*moving[name]) for name in JOINT_NAMES]
        self.base_poses = {"odom": transform_msg(WORLD_FRAME, BASE_FRAME),
                           "ground_truth/odom": transform_msg(SIM_WORLD_FRAME, TRUTH_BASE_FRAME)}
        self.newest = {}  # base pose topic -> its newest raw sample not yet published
        self.last_period = -1
        self.rejected = 0
        qos = common.QOS_SAMPLED  # best effort, keep last 1: the publishers pay least, the newest is enough
        self.create_subscription(JointState, "joint_states", self.on_joints, qos, raw=True)
        for topic in self.base_poses:
            self.create_subscription(Odometry, topic, lambda raw, t=topic: self.newest.__setitem__(t, raw), qos,
                                     raw=True)

    def on_joints(self, raw: bytes):
        ns = common.header_stamp_ns(raw)
        if ns // self.period_ns <= self.last_period:
            return  # not the first sample of a tf period
        self.last_period = ns // self.period_ns
        self.sim_clock.advance(ns)
        msg = deserialize_message(raw, JointState)
        try:
            (q12,) = joint_state_arrays(msg, ("position",))
        except MalformedMessage as e:
            self.rejected += 1
            self.get_logger().warn(f"joint_states rejected: {e}", throttle_duration_sec=1.0)
            return
        translations, quats = self.robot.joint_transforms(q12)
        for t, p, q in zip(self.legs, translations, quats):
            t.header.stamp = msg.header.stamp
            set_transform(t, p, q)
        out = TFMessage(transforms=self.legs + [t for t in map(self.base_pose, list(self.newest)) if t])
        self.newest.clear()
        self.tf_pub.publish(out)

    def base_pose(self, topic: str):
        """The transform of the newest nav_msgs/Odometry on `topic`, or None for a bad pose."""
        msg = deserialize_message(self.newest[topic], Odometry)
        p, quat = vec(msg.pose.pose.position), quat_xyzw(msg.pose.pose.orientation)
        norm = np.linalg.norm(quat)
        if not (np.all(np.isfinite(p)) and np.isfinite(norm) and norm > 0.5):
            self.rejected += 1
            self.get_logger().warn(f"{topic}: a non-finite or degenerate pose, not published",
                                   throttle_duration_sec=1.0)
            return None
        t = self.base_poses[topic]
        t.header.stamp = msg.header.stamp
        set_transform(t, p, quat / norm)
        return t


def main(args=None):
    return common.run(StatePublisherNode, args)
