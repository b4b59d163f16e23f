"""grf_controller node: Eq. 15-26, from the plan and the state to the joint drives' command.

Inputs of tick k: /imu/data stamped k and tick k of /gait/state (a message holds several
ticks: common.put_input), the /joint_states message the
simulator sent at tick k (counted, common.StampSync per_tick: after a lost sample it is
the one before again, at most sensor_timeout_s old, so the tick does not stall), and
/odom and /plan/reference of tick k-1 (of tick 0 at tick 0), carried forward one tick
(controller.py). So the command of tick k waits only for the simulator's sensors:
the estimator and planner compute tick k while the controller computes it too.
With newest_inputs (real time) nothing waits for a particular tick: the newest
/imu/data is the tick, and the newest /joint_states, /gait/state, /odom and
/plan/reference (each at most sensor_timeout_s old) are carried forward by their age.

Output, stamped k: /joint_commands (quad_stability_msgs/JointCommand: q_d, qd_d,
tau_ff and Table 2's kp, kd per joint; the drives close the PD). Then the tick's
data for the metrics and the recorder: /grf_controller/forces (the QP's
ground-on-foot forces) and /grf_controller/qp (the solver's result).

Safe mode: when /imu/data of a tick arrives and an input the tick needs is older
than sensor_timeout_s of sim time (or never came), or the last inputs were
malformed, the command is pure joint damping (kp = 0, kd = safe_mode_kd) and the
node says so; the forces are then zero and no /grf_controller/qp is sent.

Watchdog (wall time): when no input at all comes for stall_timeout_s, sim time
itself has stopped (a stalled simulator or driver), so the sim-time check above
cannot fire; the node then says so, reports ERROR and sends one damping command.

Per gait: the gains and the QP run with the values of the gait /gait/state describes
(params.GaitValues, gait_scheduler.gait_name), from the gait's first tick; a change of
set builds the controller anew (the QP's warm start is lost once, as at a run-time change).
"""
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.clock import Clock as RclpyClock, ClockType
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from quad_stability.controller import GrfController, Reference, base_state_carried_forward
from quad_stability.gait_scheduler import gait_name, gait_state_from_phases
from quad_stability.legs import LEG_NAMES
from quad_stability.nodes import common, validate, wire
from quad_stability.params import GAITS, GaitValues, for_gait
from quad_stability.nodes.conversions import (FORCE_NAMES, gait_ticks, imu_arrays,
                                              joint_command_msg, joint_state_arrays, joint_state_msg, odometry_arrays,
                                              plan_arrays)
from quad_stability.rotations import quat_to_rotation
from quad_stability.robot_model import RobotModel
from quad_stability_msgs.msg import JointCommand

INPUTS = ("joints", "imu", "gait", "odom", "plan")
DIAGNOSTICS_EVERY_TICKS = 50  # 10 Hz at 500 Hz


class NewestInputs:
    """The tick's inputs in real time: the trigger (stamp k) with the newest of each other input
    stamped at most k and at most max_age_ns old (the gait scheduler sends the state of tick k+1
    before the sensors of k: the last few of each are kept), returned as (item, stamp ns) as
    StampSync's lagged inputs are. The same put() as StampSync; nothing waits for a tick."""

    def __init__(self, trigger, others, max_age_ns, depth=4, depths=None):
        self.trigger, self.max_age_ns = trigger, max_age_ns
        self.depths = {name: depth for name in others} | dict(depths or {})  # as StampSync's
        self.kept = {name: [] for name in others}  # name -> the last `depth` (stamp ns, item), by stamp
        self.last_trigger_ns = -1

    def older(self, name, ns) -> str:
        """Why a stamp can no longer be used ('' if it can): older than the newest kept (a trigger:
        than the last tick computed); one kept already is a start-up re-offer, not an error."""
        if name == self.trigger:
            return "the last tick computed" if ns < self.last_trigger_ns else ""
        box = self.kept[name]
        return "the newest one kept" if box and ns < box[-1][0] and all(k != ns for k, _ in box) else ""

    def put(self, name, item, ns):
        if name != self.trigger:
            # a stamp offered again replaces its copy: the start-up re-offers of ticks 0 and 1 would
            # otherwise fill the box with copies of tick 1 and push tick 0 out before tick 0 is computed
            box = [pair for pair in self.kept[name] if pair[0] != ns] + [(ns, item)]
            box.sort(key=lambda pair: pair[0])
            self.kept[name] = box[-self.depths[name]:]
            return None
        self.last_trigger_ns = max(self.last_trigger_ns, ns)
        inputs = {self.trigger: item}
        for other, box in self.kept.items():
            usable = [pair for pair in box if 0 <= ns - pair[0] <= self.max_age_ns]
            if not usable:
                return None  # missing or stale: check_stale() says so when it lasts
            stamp, kept = usable[-1]
            inputs[other] = kept if other == "joints" else (kept, stamp)
        return ns, inputs


def gait_at(t, gait_arrays_then, stamp_ns):
    """The gait state at t from the /gait/state arrays of an earlier tick: each leg's phase moved on
    by the time since (the schedule is periodic while the gait does not change)."""
    phase, period, duty = gait_arrays_then
    dt = t - stamp_ns * 1e-9
    T = float(np.max(period))
    if T <= 0.0:
        return gait_state_from_phases(t, phase, period, duty)
    moved = np.mod(np.asarray(phase) + dt / T, 1.0)
    return gait_state_from_phases(t, moved, period, duty)


class GrfControllerNode(common.ParameterNode):
    def __init__(self, **kwargs):
        super().__init__("grf_controller", **kwargs)
        self.p = common.declare_parameters(self, "grf_controller")
        self.effort_limit = RobotModel.load().effort_limit
        self.gait_values = GaitValues(self.p)  # the plain values until a walk or trot runs
        self.check_parameters(self.p)  # every gait's set, not only the one it starts with
        self.controller = self.make_controller(self.p)
        self.tick_ns = round(1e9 / self.p["control_rate_hz"])
        self.timeout_ns = round(self.p["sensor_timeout_s"] * 1e9)
        if self.p["newest_inputs"]:  # real time: the newest of everything, its age carried forward
            self.sync = NewestInputs("imu", ["joints", "gait", "odom", "plan"], max_age_ns=self.timeout_ns,
                                     depths={"gait": common.GAIT_KEPT})
        else:  # lockstep: the tick's sensors and gait, the estimate and plan of exactly the tick before
            self.sync = common.StampSync(["imu", "gait"], per_tick=["joints"], tick_ns=self.tick_ns,
                                         lagged=["odom", "plan"], lag_ns=self.tick_ns, max_age_ns=self.timeout_ns,
                                         depths={"gait": common.GAIT_KEPT})
        self.newest_ns = {name: None for name in INPUTS}
        self.last_command_ns = -1
        self.safe_mode = False
        self.safe_reason = ""
        self.counts = {"ticks": 0, "qp_failures": 0, "qp_iteration_limit": 0, "limited_inputs": 0,
                       "safe_ticks": 0, "saturated_ticks": 0, "watchdog_trips": 0}
        self.guard = validate.InputGuard(self, {"joints": "joint_states", "imu": "imu/data", "gait": "gait/state",
                                                "odom": "odom", "plan": "plan/reference"},
                                         validate.lead_ns(self.p), self.sync.older)
        self.last_input_wall = None
        self.stalled = False
        self.last_qp = None
        self.sim_clock = common.SimClockFromStamps(self)
        self.pub = self.create_publisher(JointCommand, "joint_commands", common.QOS_STREAM)
        self.diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", common.QOS_DIAGNOSTICS)
        self.forces_pub = self.create_publisher(JointState, "grf_controller/forces", common.QOS_STREAM)
        self.qp_pub = self.create_publisher(DiagnosticArray, "grf_controller/qp", common.QOS_STREAM)
        # the per-tick messages: the command as CDR bytes written in place (wire.py), the rest filled again
        self.command_wire = wire.FixedLayout(lambda stamp, *arrays: joint_command_msg(stamp, *arrays), [12] * 5)
        self.forces_msg = JointState(name=list(FORCE_NAMES))
        self.qp_msg = DiagnosticArray(status=[common.diagnostic_status(
            "grf_controller/qp", "quad_stability", DiagnosticStatus.OK, "",
            dict.fromkeys(("ok", "fallback", "iterations", "solve_time_us", "eco"), 0))])
        common.subscribe_sensors_and_gait(self, self.on_input, self.p["newest_inputs"])
        common.create_decoded_subscription(self, Odometry, "odom", lambda m: self.on_input("odom", m),
                                           common.QOS_STREAM)
        common.create_decoded_subscription(self, JointTrajectory, "plan/reference", lambda m: self.on_input("plan", m),
                                           common.QOS_STREAM)
        self.create_timer(0.1, self.on_watchdog, clock=RclpyClock(clock_type=ClockType.STEADY_TIME))

    def make_controller(self, p, gait="") -> GrfController:
        try:
            return GrfController(p, self.effort_limit)
        except ValueError as e:  # e.g. fz_min_N above fz_max_N
            of = f" (the {gait}'s)" if gait else ""
            raise common.ParameterError(f"{self.get_name()}: invalid parameters{of}: {e}") from None

    def check_parameters(self, values):
        self.make_controller(values)
        for gait in GAITS:  # and each gait's own set, where it has one
            gait_set = for_gait(values, gait)
            if gait_set != values:
                self.make_controller(gait_set, gait)

    def on_parameters_changed(self, changed):
        # built anew from the values (gains, QP weights and bounds): the QP's warm start is lost once
        self.controller = self.make_controller(self.gait_values.refresh())
        self.timeout_ns = round(self.p["sensor_timeout_s"] * 1e9)
        self.sync.max_age_ns = self.timeout_ns

    def on_input(self, name, msg):
        self.apply_parameter_changes()
        self.last_input_wall = time.monotonic()
        if self.stalled:
            self.stalled = False
            self.get_logger().info("inputs again: watchdog cleared")
        span_ns = common.span_ns(name, msg, self.tick_ns)  # to a /gait/state message's last tick
        taken = self.guard.take(name, msg.header.stamp, lambda m: self.parse(name, m), msg, span_ns)
        if taken is None:
            return  # a stamp it cannot use: counted and said
        ns, item = taken
        # a rejected content is not filed (nor counted, for joint_states): the tick waits for a good
        # one, or goes safe when none comes within sensor_timeout_s; a tick's /imu/data still says
        # that the tick is there
        if item is not None:
            self.sim_clock.advance(ns)
            last_ns = ns + span_ns
            self.newest_ns[name] = max(last_ns, self.newest_ns[name] if self.newest_ns[name] is not None else last_ns)
            for tick in common.put_input(self.sync, name, item, ns, self.tick_ns):
                if tick[0] > self.last_command_ns:
                    self.compute(*tick)
        if name == "imu" and ns > self.last_command_ns:
            self.check_stale(ns)

    @staticmethod
    def parse(name, msg):
        """The arrays of one input, parsed when it arrives (off the tick's critical path where it
        comes early); MalformedMessage when it cannot be used."""
        if name == "joints":
            return joint_state_arrays(msg)
        if name == "imu":
            quat, gyro, _ = imu_arrays(msg)
            return quat_to_rotation(quat), gyro
        if name == "gait":
            return gait_ticks(msg)
        if name == "odom":
            p_com, _, _, v_com, _ = odometry_arrays(msg)
            return p_com, v_com
        return plan_arrays(msg)

    def compute(self, ns, m):
        t = ns * 1e-9
        q, qd = m["joints"]
        R, gyro = m["imu"]
        gait = gait_at(t, *m["gait"]) if self.p["newest_inputs"] else gait_state_from_phases(t, *m["gait"])
        values = self.gait_values.select(gait_name(*(m["gait"][0] if self.p["newest_inputs"] else m["gait"])))
        if values is not None:  # another gait runs, with other values: its own from this tick on
            self.controller = self.make_controller(values)
        (p_com, v_com), odom_ns = m["odom"]
        (p_com_d, v_com_d, yaw_d, yaw_rate_d, p_feet_d, v_feet_d), plan_ns = m["plan"]
        base = base_state_carried_forward(p_com, v_com, R, gyro, (ns - odom_ns) * 1e-9)
        ref = Reference(p_com_d, v_com_d, yaw_d, yaw_rate_d, p_feet_d, v_feet_d).carried_forward((ns - plan_ns) * 1e-9)
        if self.safe_mode:
            self.get_logger().info("inputs fresh again: leaving safe mode")
            self.safe_mode = False
        out = self.controller.compute(base, q, qd, gait.contact, ref)
        self.last_qp = out.qp
        self.counts["ticks"] += 1
        self.counts["qp_failures"] += not out.qp.ok
        self.counts["qp_iteration_limit"] += out.qp.status == "PROXQP_MAX_ITER_REACHED"  # bounded: fallback forces
        self.counts["limited_inputs"] += out.inputs_limited  # an implausible error or wrench, limited
        self.counts["saturated_ticks"] += bool(out.saturated.any())
        self.publish(ns, (out.q_d, out.qd_d, out.tau_ff, out.kp, out.kd))  # first: the simulator waits for it
        self.publish_tick_data(ns, out.f_world, out.qp)

    def check_stale(self, now_ns):
        """At a tick (its /imu/data) that has not been commanded: a needed input older than
        sensor_timeout_s means safe mode for this tick."""
        needed = {"joints": now_ns, "imu": now_ns, "gait": now_ns,
                  "odom": now_ns - self.tick_ns, "plan": now_ns - self.tick_ns}
        stale = [n for n, ns in self.newest_ns.items() if ns is None or needed[n] - ns > self.timeout_ns]
        if not stale or now_ns < self.timeout_ns:  # fresh (the tick waits for it), or still starting up
            return
        reason = "stale inputs: " + ", ".join(f"/{n}" for n in stale)
        if not self.safe_mode or reason != self.safe_reason:
            self.get_logger().error(f"SAFE MODE (joint damping only): {reason}")
        self.safe_mode, self.safe_reason = True, reason
        self.counts["safe_ticks"] += 1
        self.publish(now_ns, self.controller.safe_command())
        self.publish_tick_data(now_ns, np.zeros((len(LEG_NAMES), 3)), None)

    def on_watchdog(self):
        self.apply_parameter_changes()
        # armed by the first command: before it the drives hold their start-up state, and a damping
        # command stamped tick 0 would be taken by a lockstep simulator as tick 0's (a start-up slow
        # under load then decided the run)
        if self.stalled or self.last_input_wall is None or self.last_command_ns < 0:
            return
        silent_s = time.monotonic() - self.last_input_wall
        if silent_s < self.p["stall_timeout_s"]:
            return
        self.stalled = True
        self.counts["watchdog_trips"] += 1
        self.get_logger().error(f"WATCHDOG: no input for {silent_s:.2f} s of wall time (simulator stalled?): "
                                "joint damping sent")
        # stamped with the last tick commanded: a lockstep simulator ignores it, a driver applies it
        self.pub.publish(self.command_wire.encode(max(self.last_command_ns, 0), *self.controller.safe_command()))
        self.publish_diagnostics()

    def publish_tick_data(self, ns, f_world, qp):
        """The tick's forces and (when a QP ran) its result, for metrics and bags: built and sent
        only while someone listens (a recorder, a viewer), as they cost CPU every tick."""
        forces_wanted = self.forces_pub.get_subscription_count() > 0
        qp_wanted = qp is not None and self.qp_pub.get_subscription_count() > 0
        if not (forces_wanted or qp_wanted):
            return
        stamp = common.time_msg(ns)
        if forces_wanted:
            self.forces_pub.publish(joint_state_msg(stamp, effort=np.asarray(f_world).reshape(-1),
                                                    out=self.forces_msg))
        if not qp_wanted:
            return
        status = self.qp_msg.status[0]
        status.level = DiagnosticStatus.OK if qp.ok else DiagnosticStatus.WARN
        status.message = qp.status
        for kv, value in zip(status.values, (int(qp.ok), int(qp.fallback), qp.iterations, float(qp.solve_time_us),
                                             int(self.p["eco"]))):
            kv.value = common.format_value(value)
        self.qp_msg.header.stamp = stamp
        self.qp_pub.publish(self.qp_msg)

    def publish(self, ns, command):
        self.last_command_ns = ns
        self.pub.publish(self.command_wire.encode(ns, *command))
        if (ns // self.tick_ns) % DIAGNOSTICS_EVERY_TICKS == 0:
            self.publish_diagnostics()

    def publish_diagnostics(self):
        qp = self.last_qp
        level = DiagnosticStatus.ERROR if self.safe_mode or self.stalled else (
            DiagnosticStatus.WARN if qp is not None and not qp.ok else DiagnosticStatus.OK)
        values = dict(self.counts, **self.guard.diagnostic_values())
        values.update({"safe_mode": self.safe_mode, "stalled": self.stalled,
                       "qp_status": qp.status if qp else "none", "qp_iterations": qp.iterations if qp else 0,
                       "qp_solve_us": qp.solve_time_us if qp else 0.0, "qp_fallback": qp.fallback if qp else False})
        common.publish_diagnostics(self, self.diag_pub, [common.diagnostic_status(
            "grf_controller", "quad_stability", level,
            "stalled: no input" if self.stalled else self.safe_reason if self.safe_mode else "ok", values)])


def main(args=None):
    return common.run(GrfControllerNode, args)
