"""state_estimator node: leg odometry (Sec. 3.4) from /joint_states, /imu/data, /gait/state -> /odom."""
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from quad_stability.estimator import LegOdometry
from quad_stability.gait_scheduler import gait_state_from_phases
from quad_stability.nodes import common
from quad_stability.nodes.conversions import MalformedMessage, gait_arrays, imu_arrays, joint_state_arrays, odometry_msg


class StateEstimatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("state_estimator", **kwargs)
        self.p = common.declare_parameters(self, "state_estimator")
        self.odometry = LegOdometry.from_params(self.p)
        self.sync = common.StampSync(["imu", "gait"], held=["joints"],
                                     max_age_ns=round(self.p["joint_states_max_age_s"] * 1e9))
        self.rejected = 0
        self.published = 0
        self.pub = self.create_publisher(Odometry, "/odom", common.QOS_STREAM)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", common.QOS_DIAGNOSTICS)
        self.create_subscription(JointState, "/joint_states", lambda m: self.on_input("joints", m), common.QOS_STREAM)
        self.create_subscription(Imu, "/imu/data", lambda m: self.on_input("imu", m), common.QOS_STREAM)
        self.create_subscription(JointState, "/gait/state", lambda m: self.on_input("gait", m), common.QOS_STREAM)

    def on_input(self, name, msg):
        tick = self.sync.put(name, msg)
        if tick is None:
            return
        ns, m = tick
        try:
            q, qd = joint_state_arrays(m["joints"])
            quat, gyro, _ = imu_arrays(m["imu"])
            gait = gait_state_from_phases(ns * 1e-9, *gait_arrays(m["gait"]))
        except MalformedMessage as e:
            self.rejected += 1
            self.get_logger().warn(f"input rejected: {e}", throttle_duration_sec=1.0)
            return
        state = self.odometry.update(ns * 1e-9, q, qd, quat, gyro, gait.contact)
        self.pub.publish(odometry_msg(m["imu"].header.stamp, state.p_com_in_world, state.quat_xyzw,
                                      state.v_com_in_world, state.omega_in_base))
        self.published += 1
        if self.published % 50 == 1:
            level = DiagnosticStatus.OK if state.healthy else DiagnosticStatus.WARN
            common.publish_diagnostics(self, self.diag_pub, [common.diagnostic_status(
                "state_estimator", "quad_stability", level, state.message or "ok",
                {"healthy": state.healthy, "stance_legs": state.n_stance, "rejected_inputs": self.rejected})])


def main(args=None):
    return common.run(StateEstimatorNode, args)
