"""com_planner node: footholds, swing splines, support triangle and CoM plan (Sec. 3.2-3.3).

Inputs of tick k: /odom stamped k and tick k of /gait/state (common.put_input), the /joint_states message sent at
tick k (state_estimator.joint_states_sync); plus /cmd_vel whenever it comes. Outputs, stamped k: /plan/reference every tick and, for viewers and
the metrics, /plan/support_triangle at marker_rate_hz (markers cost more to build
than the whole plan).

Per gait: the planner runs with the values of the gait /gait/state describes
(params.GaitValues, gait_scheduler.gait_name), taken before the tick is planned, so
a new gait's first lift-off and support change use its values.
"""
import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from quad_stability.command import CommandFilter
from quad_stability.gait_scheduler import gait_name, gait_state_from_phases
from quad_stability.kinematics import feet_positions_in_world
from quad_stability.nodes import common, validate, wire
from quad_stability.nodes.state_estimator import joint_states_sync
from quad_stability.params import GaitValues
from quad_stability.nodes.conversions import (MalformedMessage, cmd_vel_arrays, gait_ticks, joint_state_arrays,
                                              odometry_arrays, plan_msg, triangle_markers)
from quad_stability.rotations import rotation_to_rpy
from quad_stability.state_machine import LocomotionPlanner


def make_planner(p: dict) -> LocomotionPlanner:
    try:
        return LocomotionPlanner.from_params(p)
    except ValueError as e:
        raise common.ParameterError(f"com_planner: parameters 'scheme' and 'walk_duty': {e}") from None


class ComPlannerNode(common.ParameterNode):
    def __init__(self, **kwargs):
        super().__init__("com_planner", **kwargs)
        self.p = common.declare_parameters(self, "com_planner")
        self.gait_values = GaitValues(self.p)  # the plain values until a walk or trot runs
        self.planner = make_planner(self.p)
        self.command = CommandFilter.from_params(self.p)
        self.sync = joint_states_sync(self.p, ["odom", "gait"])
        self.guard = validate.InputGuard(self, {"odom": "odom", "gait": "gait/state", "joints": "joint_states",
                                                "cmd_vel": "cmd_vel"}, validate.lead_ns(self.p), self.sync.older)
        self.ticks = 0
        self.marker_every_ticks = self.marker_period_ticks()
        self.tick_ns = round(1e9 / self.p["control_rate_hz"])
        self.pulled_in = 0
        self.last_tick_ns = None  # the tick last planned
        self.last_tick = (None, (0.0, 0.0, 0.0), 0.0)  # its (t, command used, yaw_d), for /diagnostics
        self.sim_clock = common.SimClockFromStamps(self)
        self.pub = self.create_publisher(JointTrajectory, "plan/reference", common.QOS_STREAM)
        # /plan/reference as CDR bytes written in place (wire.py): p, v, a of the CoM, yaw, yaw rate,
        # p, v, a of the feet
        self.plan_wire = wire.FixedLayout(lambda stamp, *a: plan_msg(stamp, *a), [3, 3, 3, 1, 1, 12, 12, 12])
        self.plan_raw = None  # the bytes last published
        self.triangle_pub = self.create_publisher(MarkerArray, "plan/support_triangle", common.QOS_STREAM)
        self.diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", common.QOS_DIAGNOSTICS)
        common.create_decoded_subscription(self, Odometry, "odom", lambda m: self.on_input("odom", m),
                                           common.QOS_NEWEST if self.p["newest_inputs"] else common.QOS_STREAM)
        common.create_decoded_subscription(self, JointState, "gait/state", lambda m: self.on_input("gait", m),
                                           common.gait_qos(self.p["newest_inputs"]))
        common.create_decoded_subscription(self, JointState, "joint_states", lambda m: self.on_input("joints", m),
                                           common.joint_states_qos(self.p["newest_inputs"]))
        self.create_subscription(Twist, "cmd_vel", self.on_cmd, common.QOS_COMMAND)

    def marker_period_ticks(self) -> int:
        rate = self.p["marker_rate_hz"]
        return round(self.p["control_rate_hz"] / rate) if rate > 0 else 0

    def check_parameters(self, values):
        make_planner(values)  # the scheme against the walk's duty, as at start-up

    def on_parameters_changed(self, changed):
        values = self.gait_values.refresh()
        self.planner.configure(values)
        self.command.configure(values)
        self.sync.max_age_ns = round(self.p["joint_states_max_age_s"] * 1e9)
        self.marker_every_ticks = self.marker_period_ticks()

    def on_cmd(self, msg: Twist):
        try:
            vx, vy, wz = cmd_vel_arrays(msg)
        except MalformedMessage as e:
            self.guard.reject("cmd_vel", e)
            return
        note = self.command.set(self.get_clock().now().nanoseconds * 1e-9, vx, vy, wz)
        if note:
            self.get_logger().warn(f"/cmd_vel {note}", throttle_duration_sec=1.0)

    @staticmethod
    def parse(name, msg):
        if name == "odom":
            p_com, _, R, v_com, _ = odometry_arrays(msg)
            return p_com, R, v_com
        if name == "gait":
            return gait_ticks(msg)
        return joint_state_arrays(msg)[0]  # checked as every node checks it; the velocities are not used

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
        self.sim_clock.advance(taken[0])
        for tick in common.put_input(self.sync, name, taken[1], taken[0], self.tick_ns):
            self.plan(*tick)

    def plan(self, ns, m):
        if ns == self.last_tick_ns:
            # a re-offered tick (start-up): sent again as computed, not planned again (the
            # planner moves on at every update; how many re-offers come depends on the load)
            self.pub.publish(self.plan_raw)
            return
        t = ns * 1e-9
        p_com, R, v_com = m["odom"]
        gait = gait_state_from_phases(t, *m["gait"])
        values = self.gait_values.select(gait_name(*m["gait"]))
        if values is not None:  # another gait runs, with other values: its own from this tick on
            self.planner.configure(values)
            self.command.configure(values)
        q = m["joints"]
        v_cmd = self.command.update(t, standing=gait.next_swing_leg < 0)
        p_feet = feet_positions_in_world(p_com, R, q)  # Eq. 8
        plan = self.planner.update(t, p_com, v_com, rotation_to_rpy(R)[2], p_feet, v_cmd, gait=gait)
        self.plan_raw = self.plan_wire.encode(ns, plan.p_com_d, plan.v_com_d, plan.a_com_d, plan.yaw_d, plan.yaw_rate_d,
                                              plan.p_feet_d, plan.v_feet_d, plan.a_feet_d)
        self.pub.publish(self.plan_raw)
        self.last_tick_ns = ns
        if (self.marker_every_ticks and (ns // self.tick_ns) % self.marker_every_ticks == 0
                and self.triangle_pub.get_subscription_count()):
            self.triangle_pub.publish(triangle_markers(common.time_msg(ns), plan.triangle, plan.com_target.p_xy))
        self.ticks += 1
        self.pulled_in += "target pulled in" in plan.events
        self.last_tick = (t, v_cmd, plan.yaw_d)
        if self.ticks % 50 == 1:
            self.publish_diagnostics()

    def publish_diagnostics(self):
        """The node's status, with the command and heading of the last tick planned."""
        t, v_cmd, yaw_d = self.last_tick
        timed_out = t is None or self.command.timed_out(t)
        level = DiagnosticStatus.WARN if timed_out or self.guard.total else DiagnosticStatus.OK
        common.publish_diagnostics(self, self.diag_pub, [common.diagnostic_status(
            "com_planner", "quad_stability", level, "cmd_vel timed out" if timed_out else "ok",
            {"scheme": self.p["scheme"], "cmd_vx": v_cmd[0], "cmd_vy": v_cmd[1], "cmd_wz": v_cmd[2],
             "cmd_vel_timeout": timed_out, "targets_pulled_in": self.pulled_in,
             "yaw_d": math.remainder(yaw_d, 2 * math.pi), **self.guard.diagnostic_values()})])

    @property
    def rejected(self) -> int:
        return self.guard.total


def main(args=None):
    return common.run(ComPlannerNode, args)
