"""grf_controller node: Eq. 15-26, from the plan and the state to /joint_commands.

Inputs of tick k (same stamp): /joint_states, /odom, /gait/state, /plan/reference.
When any input is older than sensor_timeout_s of sim time, or the last inputs
were malformed, it commands joint damping only (safe mode) and says so; a sim
clock tick without fresh inputs still gets a (safe) command, so a lockstep
simulator is never left waiting.

Per-tick data for the metrics and the recorder (README, topic table), all stamped
with the tick, published just before the /joint_commands of that tick:
/grf_controller/forces (the QP's ground-on-foot forces), /grf_controller/torques
(tau_ff, tau_fb, tau) and /grf_controller/qp (the solver's result). In safe mode
the forces are zero, tau_ff = 0 and tau_fb = tau = the damping torque, and no
/grf_controller/qp is sent (no QP was solved).

Watchdog (wall time): when no input at all comes for stall_timeout_s, sim time
itself has stopped (a stalled simulator or driver), so the sim-time check above
cannot fire; the node then says so, reports ERROR and sends one damping command.
"""
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.clock import Clock as RclpyClock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from quad_stability.controller import BaseState, GrfController, Reference
from quad_stability.gait_scheduler import gait_state_from_phases
from quad_stability.legs import LEG_NAMES
from quad_stability.nodes import common
from quad_stability.nodes.conversions import (FORCE_NAMES, MalformedMessage, gait_arrays, joint_state_arrays, joint_state_msg,
                                              odometry_arrays, plan_arrays)
from quad_stability.robot_model import RobotModel

INPUTS = ("joints", "odom", "gait", "plan")


class GrfControllerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("grf_controller", **kwargs)
        self.p = common.declare_parameters(self, "grf_controller")
        self.effort_limit = RobotModel.load().effort_limit
        self.controller = GrfController(self.p, self.effort_limit)
        self.tick_ns = round(1e9 / self.p["control_rate_hz"])
        self.timeout_ns = round(self.p["sensor_timeout_s"] * 1e9)
        # joints: the newest sample; older than sensor_timeout_s is stale (safe mode below)
        self.sync = common.StampSync(["odom", "gait", "plan"], held=["joints"], max_age_ns=self.timeout_ns)
        self.newest_ns = {name: None for name in INPUTS}
        self.last_qd = np.zeros(12)
        self.last_command_ns = None
        self.safe_mode = False
        self.safe_reason = ""
        self.counts = {"ticks": 0, "qp_failures": 0, "safe_ticks": 0, "rejected_inputs": 0, "saturated_ticks": 0,
                       "watchdog_trips": 0}
        self.last_input_wall = None
        self.stalled = False
        self.last_qp = None
        self.pub = self.create_publisher(JointState, "/joint_commands", common.QOS_STREAM)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", common.QOS_DIAGNOSTICS)
        self.forces_pub = self.create_publisher(JointState, "/grf_controller/forces", common.QOS_STREAM)
        self.torques_pub = self.create_publisher(JointState, "/grf_controller/torques", common.QOS_STREAM)
        self.qp_pub = self.create_publisher(DiagnosticArray, "/grf_controller/qp", common.QOS_STREAM)
        self.create_subscription(JointState, "/joint_states", lambda m: self.on_input("joints", m), common.QOS_STREAM)
        self.create_subscription(Odometry, "/odom", lambda m: self.on_input("odom", m), common.QOS_STREAM)
        self.create_subscription(JointState, "/gait/state", lambda m: self.on_input("gait", m), common.QOS_STREAM)
        self.create_subscription(MultiDOFJointTrajectory, "/plan/reference", lambda m: self.on_input("plan", m),
                                 common.QOS_STREAM)
        self.create_subscription(Clock, "/clock", self.on_clock, common.QOS_STREAM)
        self.create_timer(0.1, self.on_watchdog, clock=RclpyClock(clock_type=ClockType.STEADY_TIME))

    def on_input(self, name, msg):
        self.last_input_wall = time.monotonic()
        if self.stalled:
            self.stalled = False
            self.get_logger().info("inputs again: watchdog cleared")
        ns = common.stamp_ns(msg.header.stamp)
        fresh = True
        if name == "joints":  # safe mode damps with the newest measured velocities
            try:
                self.last_qd = joint_state_arrays(msg)[1]
            except MalformedMessage:
                fresh = False  # malformed sensor data does not count as fresh; compute() says why
        if fresh:
            self.newest_ns[name] = max(ns, self.newest_ns[name] or ns)
        tick = self.sync.put(name, msg)
        if tick is not None:
            self.compute(*tick)

    def compute(self, ns, m):
        t = ns * 1e-9
        try:
            q, qd = joint_state_arrays(m["joints"])
            p_com, _, R, v_com, omega = odometry_arrays(m["odom"])
            gait = gait_state_from_phases(t, *gait_arrays(m["gait"]))
            p_com_d, v_com_d, yaw_d, yaw_rate_d, p_feet_d, v_feet_d = plan_arrays(m["plan"])
            if not all(np.all(np.isfinite(a)) for a in (p_com, R, v_com, omega, p_com_d, v_com_d, p_feet_d, v_feet_d)):
                raise MalformedMessage("odometry or plan is not finite")
        except MalformedMessage as e:
            self.counts["rejected_inputs"] += 1
            self.get_logger().warn(f"input rejected: {e}", throttle_duration_sec=1.0)
            return
        if self.safe_mode:
            self.get_logger().info("inputs fresh again: leaving safe mode")
            self.safe_mode = False
        out = self.controller.compute(BaseState(p_com, v_com, R, omega), q, qd, gait.contact,
                                      Reference(p_com_d, v_com_d, yaw_d, yaw_rate_d, p_feet_d, v_feet_d))
        self.last_qp = out.qp
        self.counts["ticks"] += 1
        self.counts["qp_failures"] += not out.qp.ok
        self.counts["saturated_ticks"] += bool(out.saturated.any())
        stamp = m["odom"].header.stamp
        self.publish(stamp, ns, out.q_d, out.qd_d, out.tau)  # first: the simulator waits for it
        self.publish_tick_data(stamp, out.f_world, out.tau_ff, out.tau_fb, out.tau, out.qp)

    def on_clock(self, msg: Clock):
        """Watchdog: at a control tick whose inputs have not all arrived, a stale input
        (older than sensor_timeout_s) means safe mode for this tick."""
        now_ns = common.stamp_ns(msg.clock)
        if now_ns % self.tick_ns or now_ns == self.last_command_ns:
            return
        stale = [n for n, ns in self.newest_ns.items() if ns is None or now_ns - ns > self.timeout_ns]
        if not stale or now_ns < self.timeout_ns:  # fresh, or still starting up
            return
        reason = "stale inputs: " + ", ".join(f"/{n}" for n in stale)
        if not self.safe_mode or reason != self.safe_reason:
            self.get_logger().error(f"SAFE MODE (joint damping only): {reason}")
        self.safe_mode, self.safe_reason = True, reason
        self.counts["safe_ticks"] += 1
        tau = self.controller.safe_torque(self.last_qd)
        self.publish(msg.clock, now_ns, None, None, tau)
        self.publish_tick_data(msg.clock, np.zeros((len(LEG_NAMES), 3)), np.zeros(12), tau, tau, None)

    def on_watchdog(self):
        if self.stalled or self.last_input_wall is None:
            return
        silent_s = time.monotonic() - self.last_input_wall
        if silent_s < self.p["stall_timeout_s"]:
            return
        self.stalled = True
        self.counts["watchdog_trips"] += 1
        self.get_logger().error(f"WATCHDOG: no input for {silent_s:.2f} s of wall time (simulator stalled?): "
                                "joint damping sent")
        tau = self.controller.safe_torque(self.last_qd)
        # stamped with the last tick commanded: a lockstep simulator ignores it, a driver applies it
        self.pub.publish(joint_state_msg(common.time_msg(self.last_command_ns or 0), None, None, tau))
        self.publish_diagnostics()

    def publish_tick_data(self, stamp, f_world, tau_ff, tau_fb, tau, qp):
        """The tick's forces, torques and (when a QP ran) its result, for metrics and bags."""
        self.forces_pub.publish(joint_state_msg(stamp, effort=np.asarray(f_world).reshape(-1), names=FORCE_NAMES))
        self.torques_pub.publish(joint_state_msg(stamp, tau_ff, tau_fb, tau))
        if qp is None:
            return
        level = DiagnosticStatus.OK if qp.ok else DiagnosticStatus.WARN
        status = common.diagnostic_status("grf_controller/qp", "quad_stability", level, qp.status, {
            "ok": int(qp.ok), "fallback": int(qp.fallback), "iterations": qp.iterations,
            "solve_time_us": float(qp.solve_time_us), "eco": int(self.p["eco"])})
        qp_msg = DiagnosticArray(status=[status])
        qp_msg.header.stamp = stamp
        self.qp_pub.publish(qp_msg)

    def publish(self, stamp, ns, q_d, qd_d, tau):
        self.last_command_ns = ns
        self.pub.publish(joint_state_msg(stamp, q_d, qd_d, tau))
        if (ns // self.tick_ns) % 50 == 0:
            self.publish_diagnostics()

    def publish_diagnostics(self):
        qp = self.last_qp
        level = DiagnosticStatus.ERROR if self.safe_mode or self.stalled else (
            DiagnosticStatus.WARN if qp is not None and not qp.ok else DiagnosticStatus.OK)
        values = dict(self.counts)
        values.update({"safe_mode": self.safe_mode, "stalled": self.stalled,
                       "qp_status": qp.status if qp else "none", "qp_iterations": qp.iterations if qp else 0,
                       "qp_solve_us": qp.solve_time_us if qp else 0.0, "qp_fallback": qp.fallback if qp else False})
        common.publish_diagnostics(self, self.diag_pub, [common.diagnostic_status(
            "grf_controller", "quad_stability", level,
            "stalled: no input" if self.stalled else self.safe_reason if self.safe_mode else "ok", values)])


def main(args=None):
    return common.run(GrfControllerNode, args)
