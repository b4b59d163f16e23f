"""gait_scheduler node: publishes /gait/state, the schedule of the next GAIT_AHEAD_S (10 ticks at 500 Hz) in
one message, a tick before the first of them; its inputs (/cmd_vel, a new gait) take effect at the
next message."""
import numpy as np
from geometry_msgs.msg import Twist
from rosgraph_msgs.msg import Clock
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState

from quad_stability.gait_scheduler import GaitScheduler, patterns_from_params
from quad_stability.nodes import common, validate
from quad_stability.nodes.conversions import MalformedMessage, cmd_vel_arrays, gait_ahead_ticks, gait_msg


class GaitSchedulerNode(common.ParameterNode):
    def __init__(self, **kwargs):
        super().__init__("gait_scheduler", **kwargs)
        self.p = common.declare_parameters(self, "gait_scheduler")
        self.scheduler = GaitScheduler(patterns_from_params(self.p), self.p["gait"],
                                       switch_stand_s=self.p["switch_stand_s"])
        self.tick_ns = round(1e9 / self.p["control_rate_hz"])
        self.ahead_ticks = gait_ahead_ticks(self.p["control_rate_hz"])
        self.last_cmd_ns = None
        self.last_tick_ns = None  # the newest tick whose state was published
        self.last_clock_ns = None
        self.sent = []  # the last two states sent, offered again with a re-offered tick
        self.pub = self.create_publisher(JointState, "gait/state", common.QOS_STREAM)
        self.diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", common.QOS_DIAGNOSTICS)
        self.sim_clock = common.SimClockFromStamps(self)  # its own /clock subscription sets the node's clock
        # /clock: older than the last one is no tick (a second clock source?); far ahead is rejected
        # too, farther than a message's ticks (it may come only at their last: clock_rate_hz)
        self.guard = validate.InputGuard(self, {"clock": "clock", "cmd_vel": "cmd_vel"},
                                         validate.lead_ns(self.p) + self.ahead_ticks * self.tick_ns,
                                         lambda name, ns: "the last /clock" if ns < (self.last_clock_ns or 0) else "")
        self.create_subscription(Clock, "/clock", self.on_clock, common.QOS_STREAM)
        self.create_subscription(Twist, "cmd_vel", self.on_cmd, common.QOS_COMMAND)
        self.idle = False

    def on_parameters_changed(self, changed):
        # gait and cmd_timeout_s are read every tick; the timing goes to the scheduler, which
        # takes a new period at a cycle boundary and a new duty through a stand
        self.scheduler.set_patterns(patterns_from_params(self.p))
        self.scheduler.switch_stand_s = self.p["switch_stand_s"]

    def on_cmd(self, msg: Twist):
        try:
            cmd_vel_arrays(msg)  # the planner's check: a command it drops does not keep the robot stepping
        except MalformedMessage as e:
            self.guard.reject("cmd_vel", e)
            return
        self.last_cmd_ns = self.get_clock().now().nanoseconds

    def on_clock(self, msg: Clock):
        """At tick k, when the state of tick k+1 has not been sent: the states of the ticks from
        the first one not sent (k itself at the start) to k + ahead_ticks, in one message. The
        state is a function of time and the command, so it can be ready before the sensors of
        k+1 and the estimator need not wait for this node in the chain; one message for
        ahead_ticks ticks saves a publish and three deliveries a tick. The price: a /cmd_vel (its
        timeout) or a new gait reaches the schedule up to ahead_ticks later."""
        taken = self.guard.take("clock", msg.clock, lambda m: m, msg)
        if taken is None:
            return  # rejected: counted and said; the next tick publishes what this one would have
        now_ns = taken[0]
        self.sim_clock.advance(now_ns)
        if now_ns % self.tick_ns:
            return  # not a control tick
        if now_ns == self.last_clock_ns:  # the simulator offers a tick again (start-up): so do we
            for sent in self.sent:
                self.pub.publish(sent)
            return
        self.last_clock_ns = now_ns
        if self.last_tick_ns is None or self.last_tick_ns <= now_ns:
            first_ns = now_ns if self.last_tick_ns is None else max(self.last_tick_ns + self.tick_ns, now_ns)
            self.publish_ticks(first_ns, now_ns + self.ahead_ticks * self.tick_ns)

    def publish_ticks(self, first_ns, last_ns):
        """The schedule of the ticks first_ns ... last_ns, in one /gait/state message."""
        self.apply_parameter_changes()
        states = []
        for now_ns in range(first_ns, last_ns + 1, self.tick_ns):
            timed_out = self.last_cmd_ns is None or now_ns - self.last_cmd_ns > self.p["cmd_timeout_s"] * 1e9
            if timed_out != self.idle:
                self.idle = timed_out
                self.get_logger().info("no /cmd_vel: coming to a stand" if timed_out else "/cmd_vel received: stepping")
            self.scheduler.request("stand" if timed_out else self.p["gait"])
            states.append(self.scheduler.wire(self.scheduler.update(now_ns * 1e-9)))
            if (now_ns // self.tick_ns) % 50 == 0:  # 10 Hz at 500 Hz
                self.publish_diagnostics(timed_out)
        self.last_tick_ns = last_ns
        phase, period, duty = (np.array([s[i] for s in states]) for i in range(3))
        msg = gait_msg(common.time_msg(first_ns), phase, period, duty)
        self.pub.publish(msg)
        self.sent = (self.sent + [msg])[-2:]

    def publish_diagnostics(self, timed_out):
        level = DiagnosticStatus.OK if not timed_out else DiagnosticStatus.WARN
        common.publish_diagnostics(self, self.diag_pub, [common.diagnostic_status(
            "gait_scheduler", "quad_stability", level,
            "cmd_vel timed out: standing" if timed_out else "ok",
            {"gait": self.scheduler.current, "requested": self.scheduler.requested,
             "cmd_vel_timeout": timed_out, **self.guard.diagnostic_values()})])


def main(args=None):
    return common.run(GaitSchedulerNode, args)
