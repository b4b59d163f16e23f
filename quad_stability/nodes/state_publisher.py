"""state_publisher node: the robot for viewers (RViz, Foxglove): tf, tf_static, robot_description.

What robot_state_publisher does (it is not installable here), with pinocchio for the kinematics:

- robot_description (std_msgs/String, transient local): the URDF text, once.
- tf_static (transient local, keep last 1): one message with every fixed joint of the URDF
  (base_link -> trunk, base_link -> imu_link, {LEG}_shank -> {LEG}_FOOT) and world -> odom,
  the identity: the estimator starts at the world's x-y origin, where the simulator puts the
  robot, with z above the same ground and the IMU's absolute orientation.
- tf, at tf_rate_hz of sim time: at the first joint_states sample of each period, each leg
  joint's parent -> child link, stamped with that sample.

The rest of the tree comes from where the poses are made, at the same rate: odom -> base_link
from the estimator, world -> base_link_truth from the simulator (common.TfAtRate). Taking
/odom and /ground_truth/odom here as well would cost every tick: in the multi-process stack
(2 cores, loaded, 2026-12-15) this node took 5.8 % of a core with the three 500 Hz inputs and
2.4 % with joint_states alone (the gait scheduler: 7.1 % and 5.5 % in the same runs), mostly
waking up for each message; a publish once a tf period in the nodes that have the poses
costs them about 1-3 us a tick.

/joint_states is taken only while /tf has a subscriber (a viewer, a recorder, a tf listener), as
lazy ROS publishers do: with nothing on /tf, a delivery to this node every tick bought nothing.
/tf's matched event makes and drops the subscription; the next sample comes within a tick.

While it is taken, the 500 Hz tick pays little: joint_states is taken best effort (a reliable
reader in another process costs the publisher about 27 us a message, a best-effort one about
4) and raw (not deserialised); only its header stamp is read, the rest is done at tf_rate_hz.
"""
import xml.etree.ElementTree as ET

import numpy as np
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from quad_stability.nodes import common, validate
from quad_stability.legs import JOINT_NAMES
from quad_stability.nodes.conversions import (SIM_WORLD_FRAME, WORLD_FRAME, joint_state_arrays, set_transform,
                                              transform_msg)
from quad_stability.paths import default_urdf_path
from quad_stability.robot_model import RobotModel

MOVING_JOINTS = ("revolute", "continuous", "prismatic")
STAMP_LEAD_S = 1.0  # it takes one sample per tf period, best effort: stamps may jump by several periods


def urdf_joints(urdf_text: str):
    """(name, type, parent link, child link) of each joint of a URDF, in file order."""
    return [(j.get("name"), j.get("type"), j.find("parent").get("link"), j.find("child").get("link"))
            for j in ET.fromstring(urdf_text).findall("joint")]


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

        self.tf_pub = self.create_publisher(TFMessage, "tf", common.QOS_TF,
                                            event_callbacks=PublisherEventCallbacks(matched=self.on_tf_matched))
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

        self.legs_msg = TFMessage(transforms=[transform_msg(*moving[name]) for name in JOINT_NAMES])  # reused
        self.last_period = -1
        # only the first sample of each tf period is looked at; one far ahead would stop tf
        self.guard = validate.InputGuard(self, {"joints": "joint_states"}, round(STAMP_LEAD_S * 1e9))
        self.diagnosed = 0
        self.diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", common.QOS_DIAGNOSTICS)
        self.joints_sub = None  # while /tf has a subscriber (on_tf_matched)

    def on_tf_matched(self, info):
        if info.current_count > 0 and self.joints_sub is None:
            self.joints_sub = self.create_subscription(JointState, "joint_states", self.on_joints,
                                                       common.QOS_SAMPLED, raw=True)
        elif info.current_count == 0 and self.joints_sub is not None:
            self.destroy_subscription(self.joints_sub)
            self.joints_sub = None

    def on_joints(self, raw: bytes):
        sec, nanosec = common.header_stamp(raw)
        if (sec * 1_000_000_000 + nanosec) // self.period_ns <= self.last_period:
            return  # not the first sample of a tf period (or older: tf is sent in stamp order)
        taken = self.guard.take("joints", validate.Stamp(sec, nanosec),
                                lambda r: joint_state_arrays(deserialize_message(r, JointState)), raw)
        if taken is None or taken[1] is None:
            return  # counted and said; the next period's first sample is tried
        ns, (q12, _) = taken
        self.last_period = ns // self.period_ns
        self.sim_clock.advance(ns)
        if self.last_period % round(self.p["tf_rate_hz"]) == 0 or (self.guard.total != self.diagnosed):
            self.diagnosed = self.guard.total  # about once a second, and at once after a rejection
            common.publish_diagnostics(self, self.diag_pub, [common.diagnostic_status(
                "state_publisher", "quad_stability", DiagnosticStatus.WARN if self.guard.total else DiagnosticStatus.OK,
                "ok", self.guard.diagnostic_values())])
        msg_stamp = TimeMsg(sec=sec, nanosec=nanosec)
        translations, quats = self.robot.joint_transforms(q12)
        for t, p, q in zip(self.legs_msg.transforms, translations, quats):
            t.header.stamp = msg_stamp
            set_transform(t, p, q)
        self.tf_pub.publish(self.legs_msg)


def main(args=None):
    return common.run(StatePublisherNode, args)
