"""pybullet_sim node: the robot's motor drives and IMU, /clock (every tick or at clock_rate_hz), and the
ground truth (on /ground_truth/odom every tick or at ground_truth_rate_hz, and as world ->
base_link_truth on tf at tf_rate_hz).

The drives: each /joint_commands (quad_stability_msgs/JointCommand: q_d, qd_d, tau_ff,
kp, kd per named joint) is held by the joints' drives, which apply
tau = tau_ff + kp (q_d - q) + kd (qd_d - qd), clipped to the limits, at every physics
step until the next command (pybullet_backend), as real quadruped drives do.

Lockstep (default): the node publishes the sensors of tick k and steps the
physics only when the /joint_commands of tick k (same header stamp) arrived,
so a run is the same whatever the CPU load. A command that does not come
within lockstep_timeout_s of wall time (time in which the simulator's process did
not run, under CPU load, does not count) is a missed deadline: the last command
is held and the simulation goes on, and while commands stay missing it goes
on in real time (the world does not wait for a dead controller); the first
new command brings lockstep back (a slow controller catches up). Until a first command arrives (for up to startup_timeout_s) the
tick-0 sensors are re-sent every 50 ms instead: the nodes may still be
discovering each other. Realtime mode waits for it the same way.

Either mode: without a fresh command for command_timeout_s of sim time the
motors go to joint damping (motor_damping_kd), as a motor driver whose command
stream stopped would. The /joint_states "bus" can drop a share of the samples
and delay them by whole control ticks (it sends one message a tick, the newest
sample it has delivered, which the lockstep nodes count), and the /joint_commands one can lose a share
of the commands or all of them for a while (a controller stall); the drives then
hold the last command they got and lockstep steps on at once, so these runs stay
deterministic (fault injection, seeded; none by default, never at tick 0).

Realtime: a wall timer steps the physics at the control rate and applies
whatever command came last (zero-order hold); a tick whose command did not
arrive in time is a missed deadline.
"""
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock as RclpyClock, ClockType
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_srvs.srv import Trigger

from quad_stability.nodes import common, wire
from quad_stability.legs import LEG_NAMES
from quad_stability.nodes.conversions import (SIM_WORLD_FRAME, TRUTH_BASE_FRAME, MalformedMessage, gait_ahead_ticks,
                                              joint_command_arrays, joint_state_msg, odometry_msg, push_force,
                                              set_quaternion, set_vector3)
from quad_stability.nodes.validate import InputGuard
from quad_stability_msgs.msg import JointCommand
from quad_stability_sim.pybullet_backend import DriveCommand, PybulletBackend, SimConfig

def _covariance(std):
    # sensor_msgs/Imu: row-major 3x3; all zeros would mean "unknown", so a noise-free
    # simulated sensor reports a tiny variance instead.
    var = max(std * std, 1e-12)
    return [var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, var]


class PybulletSimNode(common.ParameterNode):
    def __init__(self, **kwargs):
        super().__init__("pybullet_sim", **kwargs)
        self.p = common.declare_parameters(self, "pybullet_sim")
        ratio = self.p["physics_rate_hz"] / self.p["control_rate_hz"]
        if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise common.ParameterError("pybullet_sim: physics_rate_hz must be a whole multiple of control_rate_hz")
        self.steps_per_tick = int(round(ratio))
        self.truth_every_ticks = self.ticks_per_message("ground_truth_rate_hz")
        # /clock: the gait scheduler's tick, so it must come at each of its messages' last ticks
        self.clock_every_ticks = self.ticks_per_message("clock_rate_hz", gait_ahead_ticks(self.p["control_rate_hz"]))
        self.tick_ns = round(1e9 / self.p["control_rate_hz"])
        self.backend = PybulletBackend(SimConfig.from_params(self.p))
        self.tick = 0
        self.drive_command = DriveCommand.torque(np.zeros(12))  # the last command received
        self.applied_command = None  # the one the backend's drives hold
        self.command_tick = -1  # tick of the last command received
        self.commands_received = 0
        self.commands_lost = 0  # by the fault injection below
        self.command_bus_rng = np.random.default_rng(self.p["seed"] + 2)
        self.deadline_misses = 0
        # the stamp gate's lead is never reached: a command for a tick not yet sent is rejected before
        self.guard = InputGuard(self, {"joint_commands": "joint_commands", "push": "sim/push"}, 2**62,
                                self.command_older, self.command_newer)
        self.damping = False
        self.free_running = None  # the wall timer that steps while commands are missing (lockstep)
        self.bus_rng = np.random.default_rng(self.p["seed"] + 1)  # not the sensor-noise stream
        self.on_parameters_changed({})  # what is made of the live parameters
        self.bus = []  # (tick to publish at, JointState CDR bytes) of delayed samples
        self.delivered = None  # the newest sample the bus delivered, sent again while no newer one comes
        self.dropped_joint_states = 0
        self.wall = RclpyClock(clock_type=ClockType.STEADY_TIME)
        self.last_publish_wall = self.start_wall = self.tick_published_wall = time.monotonic()

        # reliable: matches rclpy's best-effort time source and the gait scheduler's reliable tick input
        self.clock_pub = self.create_publisher(Clock, "/clock", common.QOS_STREAM)
        self.joint_pub = self.create_publisher(JointState, "joint_states", common.QOS_JOINT_STATES)
        self.imu_pub = self.create_publisher(Imu, "imu/data", common.QOS_STREAM)
        self.truth_pub = self.create_publisher(Odometry, "ground_truth/odom", common.QOS_GROUND_TRUTH)
        # the realized ground reaction (metrics: mean_fz_realized_N), one message per tick
        self.foot_force_pub = self.create_publisher(JointState, "ground_truth/foot_forces", common.QOS_GROUND_TRUTH)
        self.diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", common.QOS_DIAGNOSTICS)
        # /joint_states and /imu/data as CDR bytes written in place (wire.py): q, qd, tau; orientation, rate, force
        self.joint_wire = wire.FixedLayout(lambda stamp, *a: joint_state_msg(stamp, *a), [12, 12, 12])
        self.foot_force_msg = JointState(name=list(LEG_NAMES))
        self.imu_msg = Imu()
        self.imu_msg.header.frame_id = "imu_link"  # the URDF's, fixed at base_link's origin
        cfg = self.backend.config
        self.imu_msg.orientation_covariance = _covariance(cfg.orientation_noise_std)
        self.imu_msg.angular_velocity_covariance = _covariance(cfg.gyro_noise_std)
        self.imu_msg.linear_acceleration_covariance = _covariance(cfg.accel_noise_std)
        self.imu_wire = wire.FixedLayout(self.fill_imu, [4, 3, 3])
        self.clock_msg = Clock()
        self.truth_msg = Odometry(child_frame_id=TRUTH_BASE_FRAME)  # the truth in world, also on tf:
        self.truth_tf = common.TfAtRate(self, SIM_WORLD_FRAME, TRUTH_BASE_FRAME, self.p["tf_rate_hz"])
        self.create_subscription(JointCommand, "joint_commands", self.on_command, common.QOS_STREAM)
        self.create_subscription(WrenchStamped, "sim/push", self.on_push, common.QOS_COMMAND)
        self.create_service(Trigger, "sim/reset", self.on_reset)
        self.check_period_s = min(self.p["lockstep_timeout_s"], 0.05)
        self.last_check_wall = time.monotonic()
        if self.p["mode"] == "lockstep":
            self.create_timer(self.check_period_s, self.on_lockstep_timeout, clock=self.wall)
        else:
            self.create_timer(1.0 / self.p["control_rate_hz"], self.on_realtime_tick, clock=self.wall)
        self.published = False  # tick 0's sensors go out at the first timer: once the node spins, so
        # that a recorder built with it (in process) is listening

    def ticks_per_message(self, rate_param: str, must_divide: int = 0) -> int:
        """Control ticks from one message to the next of a topic whose rate parameter (Hz) is
        rate_param: 1 for 0 (every tick); a rate that is no whole divisor of the control rate, or
        whose period in ticks does not divide must_divide (if given), is refused."""
        ratio = self.p["control_rate_hz"] / (self.p[rate_param] or self.p["control_rate_hz"])
        ticks = round(ratio)
        if abs(ratio - ticks) > 1e-9 or ticks < 1 or (must_divide and must_divide % ticks):
            also = f" and a period in ticks that divides {must_divide}" if must_divide else ""
            raise common.ParameterError(f"pybullet_sim: {rate_param} must be 0 or a whole divisor of "
                                        f"control_rate_hz{also}")
        return ticks

    def on_parameters_changed(self, changed):
        p, rate = self.p, self.p["control_rate_hz"]
        self.push_point = np.array(p["push_point_in_base_m"])
        self.push_duration = p["push_duration_s"]
        zeros = np.zeros(12)  # without commands: pure damping, closed by the drives at every step
        self.damping_command = DriveCommand(zeros, zeros, zeros, zeros, np.full(12, p["motor_damping_kd"]))
        stall_at, stall_s = p["joint_commands_stall_at_s"], p["joint_commands_stall_s"]
        self.stall_ticks = (range(round(stall_at * rate), round((stall_at + stall_s) * rate)) if stall_at >= 0
                            else range(0))
        self.command_timeout_ticks = p["command_timeout_s"] * rate
        self.bus_delay_ticks = int(np.ceil(p["joint_states_delay_s"] * rate - 1e-9))

    # -- time --
    def stamp(self):
        return common.time_msg(self.tick * self.tick_ns)

    def sim_time_s(self) -> float:
        return self.tick * self.tick_ns * 1e-9

    # -- stepping --
    def advance(self):
        self.apply_parameter_changes()
        stale = self.tick - self.command_tick > self.command_timeout_ticks
        if stale != self.damping:
            self.damping = stale
            if stale:
                self.get_logger().error(f"no command for {self.p['command_timeout_s']:g} s of sim time: "
                                        f"MOTORS DAMPING (kd {self.p['motor_damping_kd']:g} N m s/rad)")
            else:
                self.get_logger().info("commands again: motors follow them")
        command = self.damping_command if stale else self.drive_command
        if command is not self.applied_command:  # the drives hold it: hand it over when it changes
            self.backend.set_joint_command(*command.arrays())
            self.applied_command = command
        self.backend.step(self.steps_per_tick)
        self.tick += 1
        self.publish_sensors()

    def publish_sensors(self, first_time=True):
        """The sensors of this tick: the controller's inputs first (CDR bytes written in place,
        wire.py; a delayed /joint_states sample keeps its own), then /clock and ground truth."""
        ns = self.tick * self.tick_ns
        s = self.backend.read_sensors()
        self.publish_joint_states(self.joint_wire.encode(ns, s.q, s.qd, s.tau_applied_mean), first_time)
        self.imu_pub.publish(self.imu_wire.encode(ns, s.imu_quat_xyzw, s.imu_gyro_in_base, s.imu_accel_in_base))
        stamp = self.stamp()
        if self.tick % self.clock_every_ticks == 0:  # every tick unless clock_rate_hz says less
            self.clock_msg.clock = stamp
            self.clock_pub.publish(self.clock_msg)
        truth = self.backend.base_truth()
        if self.tick % self.truth_every_ticks == 0:  # every tick unless ground_truth_rate_hz says less
            self.truth_pub.publish(odometry_msg(stamp, *truth, out=self.truth_msg, frame=SIM_WORLD_FRAME))
        self.truth_tf.offer(ns, truth[0], truth[1])
        if self.foot_force_pub.get_subscription_count():  # for metrics and bags: a contact query a tick
            self.foot_force_msg.header.stamp = stamp
            self.foot_force_msg.effort = self.backend.foot_normal_forces().tolist()
            self.foot_force_pub.publish(self.foot_force_msg)
        self.last_publish_wall = time.monotonic()
        self.published = True
        if first_time:
            self.tick_published_wall = self.last_publish_wall
        if self.tick % 250 == 0:
            self.publish_diagnostics()

    def fill_imu(self, stamp, quat_xyzw, gyro_in_base, accel_in_base) -> Imu:
        """The /imu/data message of these numbers, the covariances set at start-up (imu_wire's shape)."""
        imu = self.imu_msg
        imu.header.stamp = stamp
        set_quaternion(imu.orientation, quat_xyzw)
        set_vector3(imu.angular_velocity, gyro_in_base)
        set_vector3(imu.linear_acceleration, accel_in_base)
        return imu

    def publish_joint_states(self, msg, first_time):
        """The /joint_states bus: exactly one message per tick, the newest sample it has
        delivered: without faults this tick's; after a lost or delayed one the one before, again.
        In lockstep the consumers count them (common.StampSync's per_tick inputs), so the
        start-up re-offers of tick 0 do not send it again: the topic is transient local, a
        subscriber that comes later gets it. In real time nothing is counted: re-offered."""
        if not first_time:
            if self.p["mode"] != "lockstep":
                self.joint_pub.publish(self.delivered)
            return
        if self.tick > 0:
            if self.bus_rng.random() < self.p["joint_states_drop_fraction"]:
                self.dropped_joint_states += 1
                msg = None
            if msg is not None and self.bus_delay_ticks:
                self.bus.append((self.tick + self.bus_delay_ticks, msg))
                msg = None
            while self.bus and self.bus[0][0] <= self.tick:
                self.delivered = self.bus.pop(0)[1]
        if msg is not None:
            self.delivered = msg
        self.joint_pub.publish(self.delivered)

    def publish_diagnostics(self):
        fell = self.backend.fell()
        level = DiagnosticStatus.ERROR if fell else (DiagnosticStatus.WARN if self.deadline_misses else DiagnosticStatus.OK)
        common.publish_diagnostics(self, self.diag_pub, [common.diagnostic_status(
            "pybullet_sim", "quad_stability", level, "fell" if fell else "ok",
            {"mode": self.p["mode"], "sim_time_s": self.sim_time_s(), "ticks": self.tick,
             "deadline_misses": self.deadline_misses, "commands_received": self.commands_received,
             "rejected_commands": self.rejected_commands, "commands_lost": self.commands_lost,
             "motors_damping": self.damping, "dropped_joint_states": self.dropped_joint_states,
             "fell": fell, **self.guard.diagnostic_values()})])

    # -- callbacks --
    @property
    def rejected_commands(self) -> int:
        return self.guard.rejected("joint_commands")

    def command_older(self, name, ns) -> str:
        """Why a command stamped ns is too old to apply ('' if it is not): older than the last one
        received, whose tick the drives hold (a command of the future is rejected in on_command)."""
        return f"the last command received (tick {self.command_tick})" if ns // self.tick_ns < self.command_tick else ""

    def command_newer(self, name, ns) -> str:
        """Why a command stamped ns is of the future ('' if it is not): exact here, the simulator is the clock."""
        tick = ns // self.tick_ns
        return f"for tick {tick}, whose sensors were not sent yet (now tick {self.tick})" if tick > self.tick else ""

    def on_command(self, msg: JointCommand):
        taken = self.guard.take("joint_commands", msg.header.stamp, lambda m: DriveCommand(*joint_command_arrays(m)),
                                msg)
        if taken is None or taken[1] is None:
            return  # counted and said: the drives hold the last command; lockstep waits for a good one
        ns, command = taken
        tick = ns // self.tick_ns
        lockstep = self.p["mode"] == "lockstep"
        newer = tick > self.command_tick
        if tick > 0 and self.command_lost(tick):
            self.commands_lost += 1
        else:
            self.drive_command = command
        self.command_tick = tick
        self.commands_received += 1
        if lockstep and newer and self.free_running is not None:
            # the controller is back (or was only slow): wait for it again
            self.destroy_timer(self.free_running)
            self.free_running = None
            self.tick_published_wall = time.monotonic()
            self.get_logger().info(f"commands again (tick {tick}): lockstep")
        if lockstep and tick == self.tick:
            self.advance()

    def command_lost(self, tick) -> bool:
        """Fault injection on the command bus: lost at random (seeded) or in the stall window."""
        return tick in self.stall_ticks or self.command_bus_rng.random() < self.p["joint_commands_drop_fraction"]

    def on_lockstep_timeout(self):
        self.apply_parameter_changes()  # lockstep_timeout_s, startup_timeout_s while no tick comes
        now = time.monotonic()
        stalled_s = now - self.last_check_wall - self.check_period_s
        self.last_check_wall = now
        if stalled_s > self.check_period_s:
            # this process did not run for a while (CPU load; in process, the whole stack): that
            # is nobody's late command, and a command may be waiting to be handled
            self.tick_published_wall += stalled_s
            self.start_wall += stalled_s
            return
        if self.waiting_for_first_command():
            return
        if now - self.tick_published_wall < self.p["lockstep_timeout_s"]:
            return
        if self.free_running is not None:
            return
        self.deadline_misses += 1
        self.get_logger().warn(f"no command for tick {self.tick}: deadline missed, last command held; "
                               "stepping in real time until commands come again", throttle_duration_sec=1.0)
        self.advance()
        self.free_running = self.create_timer(1.0 / self.p["control_rate_hz"], self.on_free_running_tick,
                                              clock=self.wall)

    def on_free_running_tick(self):
        """Lockstep without commands: one tick per control period of wall time."""
        if self.command_tick != self.tick:
            self.deadline_misses += 1
            self.advance()

    def on_realtime_tick(self):
        if self.waiting_for_first_command():
            return
        # the deadline: the command computed from the sensors of this tick, one period after them
        if self.command_tick != self.tick:
            self.deadline_misses += 1
        self.advance()

    def sensor_subscribers_matched(self) -> bool:
        """Every subscription the ROS graph lists on the sensor topics, and at least as many as the
        launcher saw (startup_*_subscribers), has matched this node's publisher. Discovery and
        matching are separate steps of DDS: a recorder (or a node) that is in the graph but not yet
        matched, or not yet in this node's view of it, would not get tick 0."""
        seen_by_launcher = {self.joint_pub.topic_name: self.p["startup_joint_states_subscribers"],
                            self.clock_pub.topic_name: self.p["startup_clock_subscribers"]}
        return all(pub.get_subscription_count() >= max(self.count_subscribers(pub.topic_name),
                                                       seen_by_launcher.get(pub.topic_name, 0))
                   for pub in (self.joint_pub, self.imu_pub, self.clock_pub, self.truth_pub))

    def waiting_for_first_command(self) -> bool:
        """Start-up, either mode: until the first command comes (for up to startup_timeout_s of wall
        time) the world does not move and the tick-0 sensors are offered again every 50 ms (the
        nodes may still be discovering each other); a robot would otherwise fall before its
        controller is up."""
        now = time.monotonic()
        if not self.published:
            if not self.sensor_subscribers_matched() and now - self.start_wall < self.p["startup_timeout_s"]:
                return True  # a subscriber the graph lists (a recorder) would miss tick 0
            self.publish_sensors()
            return True
        if self.commands_received or now - self.start_wall >= self.p["startup_timeout_s"]:
            return False
        if now - self.last_publish_wall >= 0.05:
            self.publish_sensors(first_time=False)
        return True

    def on_push(self, msg: WrenchStamped):
        try:
            force = push_force(msg)  # applied when it comes: the stamp is not looked at
        except MalformedMessage as e:
            self.guard.reject("push", e)
            return
        self.backend.apply_external_force(force, self.push_point, self.push_duration)
        self.get_logger().info(f"push {force.round(2).tolist()} N for {self.push_duration} s")

    def on_reset(self, request, response):
        self.backend.reset()
        self.drive_command = DriveCommand.torque(np.zeros(12))
        self.applied_command = None  # the reset backend holds none
        response.success = True
        response.message = f"robot reset to the initial stand at sim time {self.sim_time_s():.3f} s"
        return response

    def destroy_node(self):
        self.backend.close()
        return super().destroy_node()


def main(args=None):
    argv = list(sys.argv if args is None else args)
    if "--gui" in argv:  # a plain flag for the common case; -p gui:=true works too
        argv.remove("--gui")
        argv += ["--ros-args", "-p", "gui:=true"]
    return common.run(PybulletSimNode, argv)
