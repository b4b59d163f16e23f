"""state_estimator node: leg odometry (Sec. 3.4) from /joint_states, /imu/data, /gait/state -> /odom,
and the same pose as odom -> base_link on tf at tf_rate_hz (REP 105)."""
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry

from quad_stability.estimator import LegOdometry, trusted_stance_legs
from quad_stability.gait_scheduler import gait_state_from_phases
from quad_stability.nodes import common, validate, wire
from quad_stability.nodes.conversions import (BASE_FRAME, WORLD_FRAME, gait_ticks, imu_arrays, joint_state_arrays,
                                              odometry_msg_in_base)
from quad_stability.rotations import quat_to_rotation


def joint_states_sync(p, synced):
    """The estimator's and the planner's tick: `synced` inputs stamped k and /joint_states, in
    lockstep the one the simulator sent at tick k (counted), with newest_inputs the newest."""
    max_age_ns = round(p["joint_states_max_age_s"] * 1e9)
    depths = {"gait": common.GAIT_KEPT}
    if p["newest_inputs"]:
        return common.StampSync(synced, held=["joints"], max_age_ns=max_age_ns, depths=depths)
    return common.StampSync(synced, per_tick=["joints"], tick_ns=round(1e9 / p["control_rate_hz"]),
                            max_age_ns=max_age_ns, depths=depths)


class StateEstimatorNode(common.ParameterNode):
    def __init__(self, **kwargs):
        super().__init__("state_estimator", **kwargs)
        self.p = common.declare_parameters(self, "state_estimator")
        self.odometry = LegOdometry.from_params(self.p)
        self.sync = joint_states_sync(self.p, ["imu", "gait"])
        self.tick_ns = round(1e9 / self.p["control_rate_hz"])
        self.guard = validate.InputGuard(self, {"joints": "joint_states", "imu": "imu/data", "gait": "gait/state"},
                                         validate.lead_ns(self.p), self.sync.older)
        self.published = 0
        self.state = None
        self.last_joints_ns = None
        self.sim_clock = common.SimClockFromStamps(self)
        self.pub = self.create_publisher(Odometry, "odom", common.QOS_STREAM)
        # /odom as CDR bytes written in place (wire.py): position, orientation, linear and angular velocity
        self.odom_wire = wire.FixedLayout(lambda stamp, *a: odometry_msg_in_base(stamp, *a), [3, 4, 3, 3])
        self.tf = common.TfAtRate(self, WORLD_FRAME, BASE_FRAME, self.p["tf_rate_hz"])
        self.diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", common.QOS_DIAGNOSTICS)
        common.subscribe_sensors_and_gait(self, self.on_input, self.p["newest_inputs"])

    def on_parameters_changed(self, changed):
        self.odometry.lowpass_cutoff_hz = self.p["lowpass_cutoff_hz"]
        self.sync.max_age_ns = round(self.p["joint_states_max_age_s"] * 1e9)

    def parse(self, name, msg):
        if name == "joints":
            return joint_state_arrays(msg)
        if name == "imu":
            return imu_arrays(msg)  # (quat, gyro, specific force)
        return gait_ticks(msg)

    def on_input(self, name, msg):
        self.apply_parameter_changes()
        taken = self.guard.take(name, msg.header.stamp, lambda m: self.parse(name, m), msg,
                                common.span_ns(name, msg, self.tick_ns))
        if taken is None or taken[1] is None:
            # rejected: counted and said (validate.InputGuard); the tick waits for a good one. On
            # /diagnostics at once, and while nothing else comes every 50th, as ticks are
            if self.guard.total % 50 == 1:
                self.publish_diagnostics()
            return
        msg_ns, item = taken
        self.sim_clock.advance(msg_ns)
        for tick in common.put_input(self.sync, name, (msg_ns, item) if name == "joints" else item, msg_ns,
                                     self.tick_ns):
            self.estimate(*tick)

    def estimate(self, ns, m):
        # A late /joint_states sample (delayed or the last one before a loss) is paired
        # with the IMU and gait of its own tick, so the leg odometry sees one instant;
        # the position is then carried forward to this tick with the estimated velocity.
        joints_ns, (q, qd) = m["joints"]
        quat, gyro, accel = self.sync.synced_at("imu", joints_ns) or m["imu"]
        quat_now, gyro_now, _ = m["imu"]
        gait = gait_state_from_phases(joints_ns * 1e-9, *(self.sync.synced_at("gait", joints_ns) or m["gait"]))
        if joints_ns != self.last_joints_ns:  # a new sample (the same one again after a loss)
            self.state = self.odometry.update(joints_ns * 1e-9, q, qd, quat, gyro, gait.contact,
                                              accel_in_base=accel, trusted=trusted_stance_legs(gait))
            self.last_joints_ns = joints_ns
        state = self.state
        p_now = state.p_com_in_world + state.v_com_in_world * (ns - joints_ns) * 1e-9
        late = joints_ns != ns  # then the orientation and rate of this tick's IMU are the newer ones
        quat = quat_now if late else state.quat_xyzw
        v_in_base = quat_to_rotation(quat).T @ state.v_com_in_world
        self.pub.publish(self.odom_wire.encode(ns, p_now, quat, v_in_base, gyro_now if late else state.omega_in_base))
        self.tf.offer(ns, p_now, quat)
        self.published += 1
        if self.published % 50 == 1:
            self.publish_diagnostics()

    def publish_diagnostics(self):
        state = self.state
        healthy = state is not None and state.healthy
        message = "no estimate yet" if state is None else state.message or "ok"
        common.publish_diagnostics(self, self.diag_pub, [common.diagnostic_status(
            "state_estimator", "quad_stability", DiagnosticStatus.OK if healthy else DiagnosticStatus.WARN, message,
            {"healthy": healthy, "stance_legs": state.n_stance if state is not None else 0,
             **self.guard.diagnostic_values()})])

    @property
    def rejected(self) -> int:
        return self.guard.total


def main(args=None):
    return common.run(StateEstimatorNode, args)
