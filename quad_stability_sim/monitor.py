"""The run's observer and commander: sends a timed /cmd_vel schedule (and gait
switches), watches /ground_truth/odom, and writes the summary.

Used by the launcher (in its own process, beside the stack) and by the
in-process stack of the tests.
"""
import json
import math
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node

from quad_stability.nodes import common
from quad_stability.nodes.conversions import quat_xyzw, vec
from quad_stability.rotations import quat_to_rotation, rotation_to_rpy

FALL_HEIGHT_M = 0.20  # base below this, or tilted more than FALL_TILT_RAD: fallen
FALL_TILT_RAD = 0.6
SAMPLE_PERIOD_NS = 10_000_000  # ground truth sampled for the summary at 100 Hz (every tick for sim time)
FIRST_COMMAND_REPEAT_S, FIRST_COMMAND_REPEAT_PERIOD_S = 0.5, 0.05  # wall time (Monitor.send_first_step)
SETTLE_S = 1.0  # a segment's first second (ramp, gait switch) is left out of its mean velocity


@dataclass
class CommandStep:
    t_start_s: float
    vx: float
    vy: float
    wz: float
    gait: str | None = None  # switch the gait scheduler to this gait at t_start_s

    @classmethod
    def parse(cls, text: str) -> "CommandStep":
        """'T:VX,VY,WZ[,GAIT]', e.g. '0:0.2,0.1,0.1,walk'."""
        try:
            t, rest = text.split(":")
            parts = rest.split(",")
            gait = parts[3].strip() if len(parts) > 3 else None
            if len(parts) not in (3, 4) or gait not in (None, "walk", "trot", "stand"):
                raise ValueError
            return cls(float(t), float(parts[0]), float(parts[1]), float(parts[2]), gait)
        except ValueError:
            raise ValueError(f"bad command step {text!r}: expected T:VX,VY,WZ[,walk|trot|stand]") from None


class Monitor(Node):
    def __init__(self, schedule=(), cmd_rate_hz=50.0, **kwargs):
        super().__init__("run_monitor", **kwargs)
        self.schedule = sorted(schedule, key=lambda s: s.t_start_s)
        self.cmd_period_ns = round(1e9 / cmd_rate_hz)
        self.cmd_pub = self.create_publisher(Twist, "cmd_vel", common.QOS_COMMAND)
        self.gait_client = self.create_client(SetParameters, "gait_scheduler/set_parameters")
        # sim time from ground truth's stamps (every tick, or at SAMPLE_PERIOD_NS where the launcher
        # has the simulator send it at this monitor's rate): no /clock subscription
        self.sim_clock = common.SimClockFromStamps(self)
        # raw: every tick's stamp is read from the bytes (the schedule, sim time), and only one
        # sample every SAMPLE_PERIOD_S is decoded (the summary): 500 decoded Odometry messages a
        # second cost this process more CPU than a node
        self.create_subscription(Odometry, "ground_truth/odom", self.on_truth_raw, common.QOS_GROUND_TRUTH, raw=True)
        self.next_sample_ns = 0
        self.samples_missed = 0  # samples due at a stamp that did not come: the summary is then another one
        self.create_subscription(DiagnosticArray, "diagnostics", self.on_diagnostics, common.QOS_DIAGNOSTICS)
        self.sim_time_s = 0.0
        self.last_cmd_ns = None
        self.gait_sent = set()
        self.samples = []  # (t, x, y, z, yaw, vx_base, vy_base, wz, tilt)
        self.fell_at_s = None
        self.diagnostics = {}
        self.wall_start = time.monotonic()

    def step_at(self, t: float):
        current = None
        for step in self.schedule:
            if step.t_start_s <= t + 1e-9:
                current = step
        return current

    def on_tick(self, now_ns: int):
        """The command schedule at sim time now_ns."""
        self.sim_clock.advance(now_ns)
        self.sim_time_s = now_ns * 1e-9
        step = self.step_at(self.sim_time_s)
        if step is None:
            return
        if step.gait and id(step) not in self.gait_sent and self.gait_client.service_is_ready():
            self.gait_sent.add(id(step))
            self.set_gait(step.gait)
        if self.last_cmd_ns is None or now_ns - self.last_cmd_ns >= self.cmd_period_ns:
            self.last_cmd_ns = now_ns
            self.send_command(step)

    def send_command(self, step: CommandStep):
        cmd = Twist()
        cmd.linear.x, cmd.linear.y, cmd.angular.z = step.vx, step.vy, step.wz
        self.cmd_pub.publish(cmd)

    def send_first_step(self, spin_once, timeout_s: float = 10.0) -> bool:
        """Before the simulator's first tick: the schedule's step at t = 0 (gait switch and
        command) goes to the gait scheduler and the planner now, so that they take it at tick 0,
        not at whichever tick its messages happen to reach them (in lockstep a run would depend
        on the machine's load). spin_once() runs the executor once. True when the gait switch
        was acknowledged and /cmd_vel was sent to both its subscribers (or nothing starts at 0)."""
        step = self.step_at(0.0)
        if step is None:
            return True
        deadline = time.monotonic() + timeout_s

        def wait(condition):
            while not condition() and time.monotonic() < deadline:
                spin_once()
            return condition()

        ok = True
        if step.gait:
            ok = wait(self.gait_client.service_is_ready)
            if ok:
                self.gait_sent.add(id(step))
                future = self.set_gait(step.gait)
                ok = wait(future.done)
        ok = wait(lambda: self.cmd_pub.get_subscription_count() >= 2) and ok  # gait scheduler, planner
        # sent again for a while: a subscriber this side sees as matched may not yet have matched this
        # publisher on its own side, and drops what comes before (/cmd_vel is volatile). Seen once under
        # load: the gait scheduler's tick 0 had no command and stood, so the walk came out 12 % slower.
        # The simulator starts only after this, so every copy arrives before its tick 0.
        repeat_until = time.monotonic() + FIRST_COMMAND_REPEAT_S
        while True:
            self.send_command(step)
            next_send = time.monotonic() + FIRST_COMMAND_REPEAT_PERIOD_S
            while time.monotonic() < min(next_send, repeat_until):
                spin_once()
            if time.monotonic() >= repeat_until:
                break
        self.last_cmd_ns = 0
        return ok

    def set_gait(self, gait: str):
        request = SetParameters.Request(parameters=[ParameterMsg(
            name="gait", value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=gait))])
        future = self.gait_client.call_async(request)
        self.get_logger().info(f"t = {self.sim_time_s:.2f} s: gait -> {gait}")
        return future

    def on_truth_raw(self, raw: bytes):
        ns = common.header_stamp_ns(raw)
        self.on_tick(ns)
        if ns >= self.next_sample_ns:
            self.samples_missed += (ns - self.next_sample_ns) // SAMPLE_PERIOD_NS + (ns % SAMPLE_PERIOD_NS != 0)
            self.next_sample_ns = (ns // SAMPLE_PERIOD_NS + 1) * SAMPLE_PERIOD_NS
            self.on_truth(deserialize_message(raw, Odometry))

    def on_truth(self, msg: Odometry):
        t = common.stamp_s(msg.header.stamp)
        R = quat_to_rotation(quat_xyzw(msg.pose.pose.orientation))
        p = vec(msg.pose.pose.position)
        tilt = math.acos(max(-1.0, min(1.0, R[2, 2])))
        v = vec(msg.twist.twist.linear)
        self.samples.append((t, p[0], p[1], p[2], rotation_to_rpy(R)[2], v[0], v[1], msg.twist.twist.angular.z, tilt))
        if self.fell_at_s is None and (p[2] < FALL_HEIGHT_M or tilt > FALL_TILT_RAD):
            self.fell_at_s = t
            self.get_logger().error(f"the robot fell at t = {t:.2f} s (height {p[2]:.3f} m, tilt {tilt:.2f} rad)")

    def on_diagnostics(self, msg: DiagnosticArray):
        for status in msg.status:
            self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}

    def summary(self) -> dict:
        """The run in numbers (docs/running.md: "summary.json")."""
        a = np.array(self.samples) if self.samples else np.zeros((0, 9))
        wall = time.monotonic() - self.wall_start
        out = {"fell": self.fell_at_s is not None, "fell_at_s": self.fell_at_s,
               "sim_time_s": self.sim_time_s, "wall_time_s": wall,
               "real_time_factor": self.sim_time_s / wall if wall > 0 else 0.0}
        if len(a):
            out["distance_m"] = float(np.hypot(a[-1, 1] - a[0, 1], a[-1, 2] - a[0, 2]))
            out["min_height_m"] = float(a[:, 3].min())
            out["max_tilt_rad"] = float(a[:, 8].max())
        segments = []
        for i, step in enumerate(self.schedule):
            t_end = self.schedule[i + 1].t_start_s if i + 1 < len(self.schedule) else self.sim_time_s
            sel = (a[:, 0] >= step.t_start_s + SETTLE_S) & (a[:, 0] < t_end) if len(a) else np.zeros(0, bool)
            mean = [float(a[sel, c].mean()) if sel.any() else float("nan") for c in (5, 6, 7)]
            segments.append({"t_start_s": step.t_start_s, "t_end_s": t_end, "gait": step.gait,
                             "commanded_velocity": {"vx": step.vx, "vy": step.vy, "wz": step.wz},
                             "mean_velocity": dict(zip(("vx", "vy", "wz"), mean))})
        out["segments"] = segments
        weights = np.array([max(s["t_end_s"] - s["t_start_s"] - SETTLE_S, 0.0) for s in segments])
        if segments and weights.sum() > 0:
            for key in ("commanded_velocity", "mean_velocity"):
                out[key] = {c: float(np.nansum([s[key][c] * w for s, w in zip(segments, weights)]) / weights.sum())
                            for c in ("vx", "vy", "wz")}
        else:  # no schedule, or too short: the whole run after the settle time (or all of it)
            sel = a[:, 0] >= SETTLE_S if len(a) else np.zeros(0, bool)
            sel = sel if sel.any() else np.ones(len(a), bool)
            out["mean_velocity"] = {c: float(a[sel, i].mean()) if sel.any() else None
                                    for c, i in (("vx", 5), ("vy", 6), ("wz", 7))}
            step = self.step_at(self.sim_time_s)
            out["commanded_velocity"] = None if step is None else {"vx": step.vx, "vy": step.vy, "wz": step.wz}
        out.setdefault("distance_m", 0.0)
        sim = self.diagnostics.get("pybullet_sim", {})
        out["deadline_misses"] = int(sim.get("deadline_misses", 0))
        out["ground_truth_samples_missed"] = self.samples_missed
        return json_safe(out)

    def write_summary(self, path: str, summary: dict | None = None) -> dict:
        summary = summary if summary is not None else self.summary()
        with open(path, "w") as f:
            json.dump(json_safe(summary), f, indent=2, allow_nan=False)
        return summary


def json_safe(o):
    """NaN and infinities as None (JSON null), all the way down."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    return o


def _num(v, fmt="+.3f"):
    return "n/a" if v is None else format(v, fmt)


def format_summary(s: dict) -> str:
    lines = [f"sim time {s['sim_time_s']:.1f} s in {s['wall_time_s']:.1f} s wall "
             f"(real-time factor {s['real_time_factor']:.2f}), deadline misses {s['deadline_misses']}",
             f"fell: {'YES at %.2f s' % s['fell_at_s'] if s['fell'] else 'no'}; "
             f"distance {s['distance_m']:.2f} m"]
    for seg in s["segments"]:
        c, m = seg["commanded_velocity"], seg["mean_velocity"]
        lines.append(f"  {seg['t_start_s']:5.1f}-{seg['t_end_s']:5.1f} s {seg['gait'] or '':5s} "
                     f"commanded vx {c['vx']:+.2f} vy {c['vy']:+.2f} wz {c['wz']:+.2f} | "
                     f"measured vx {_num(m['vx'])} vy {_num(m['vy'])} wz {_num(m['wz'])}")
    if not s["segments"] and s["mean_velocity"]:
        m = s["mean_velocity"]
        lines.append(f"  measured vx {_num(m['vx'])} vy {_num(m['vy'])} wz {_num(m['wz'])}")
    return "\n".join(lines)
