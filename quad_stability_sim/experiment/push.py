"""push: push recovery. Walk (vx 0.1 m/s) or trot (0.2 m/s); after 2 s one push along world
+y (lateral) or +x (longitudinal) of push_duration_s (0.1 s), centred on mid-stance (trot:
the LF+RH stance; walk: the RF, RH, LH support while LF swings), then 4 s more. Impulses
rise by a step up to a cap and stop at the first fall (the monitor's: base below 0.20 m or
tilted over 0.6 rad); `refine` bisects between the last survived and that one. Each trial is
a fresh in-process stack (lockstep, waiting up to 30 s wall for each command; no sensor
noise: repeatable), one after another in this process."""
import math
import os
import sys
import time

import numpy as np

from quad_stability_sim.experiment.plots import pyplot, save
from quad_stability_sim.experiment import runner

PUSH_SPEED_M_S = {"walk": 0.1, "trot": 0.2}  # commanded vx: the slower speeds of Sec. 4.3
# The robot heads along world +x (yaw stays near 0 on a straight command), so base +y is world +y.
PUSH_DIRECTION_IN_WORLD = {"lateral": (0.0, 1.0, 0.0), "longitudinal": (1.0, 0.0, 0.0)}
PUSH_SETTLE_S = 2.0  # walking this long before the push (the command ramp and first steps are over)
# and this long after the push's end: the walk fell up to 2.3 s after a push (at 2.0 N s lateral,
# 6.25 N s longitudinal), while those that survived 8 s had their largest tilt within 2 s
PUSH_AFTER_S = 4.0
PUSH_STEP_NS = 0.5
# The simulator waits this long (wall time) for each command before it steps without one: on a
# loaded machine the default (1 s) was once exceeded and the trial fell for it, not for the push.
PUSH_OVERRIDES = {"pybullet_sim": {"lockstep_timeout_s": 30.0}}
PUSH_MAX_IMPULSE_NS = 20.0  # trot lateral first fell at 12 N s (tuned.yaml)


def push_start_s(pattern, t_gait_start_s, push_duration_s, not_before_s, tick_s) -> float:
    """Start (s, on the control tick grid) of the first push at or after not_before_s whose middle is
    the middle of a support phase of the gait started at t_gait_start_s. Trot: the stance of the
    diagonal LF+RH; walk: the three-leg support RF, RH, LH while LF swings. Phases count from
    LF's lift-off."""
    T = pattern.period_s
    sw = pattern.swing_fraction
    mid_phase = pattern.swing_start[0] + (sw / 2.0 if pattern.name == "walk" else sw + pattern.duty / 2.0)
    k = math.ceil((not_before_s + push_duration_s / 2.0 - t_gait_start_s) / T - mid_phase - 1e-9)
    t_mid_s = t_gait_start_s + (k + mid_phase) * T
    return round(round((t_mid_s - push_duration_s / 2.0) / tick_s) * tick_s, 9)


class LockstepBroken(RuntimeError):
    """The simulator stepped without a command (a missed deadline): the trial depends on the
    machine's load and says nothing about the controller."""


def _push_node_class():
    from geometry_msgs.msg import WrenchStamped
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from quad_stability.gait_scheduler import gait_state_from_phases
    from quad_stability.nodes import common
    from quad_stability.nodes.conversions import gait_ticks, to_vector3

    class PushNode(Node):
        """Sends one push on /sim/push at the /clock tick of t_push_s, and notes which legs
        /gait/state has in stance during it."""

        def __init__(self, t_push_s, force_in_world_N, duration_s, tick_rate_hz, **kwargs):
            super().__init__("push_trial", **kwargs)
            self.tick_rate_hz = tick_rate_hz  # the control rate: /gait/state's ticks are its periods
            self.t_push_s, self.t_end_s = t_push_s, t_push_s + duration_s
            self.force = np.asarray(force_in_world_N, float)
            self.pub = self.create_publisher(WrenchStamped, "sim/push", common.QOS_COMMAND)
            self.create_subscription(Clock, "/clock", self.on_clock, common.QOS_STREAM)
            self.create_subscription(JointState, "gait/state", self.on_gait, common.QOS_STREAM)
            self.sent_at_s = None
            self.stance_during_push = np.ones(4, bool)  # AND over the push's ticks
            self.gait_ticks_in_push = 0

        def on_clock(self, msg):
            t = common.stamp_s(msg.clock)
            if self.sent_at_s is None and t >= self.t_push_s - 1e-9:
                push = WrenchStamped()
                push.header.stamp = msg.clock
                push.header.frame_id = "odom"
                push.wrench.force = to_vector3(self.force)
                self.pub.publish(push)
                self.sent_at_s = t

        def on_gait(self, msg):
            t0, tick_s = common.stamp_s(msg.header.stamp), 1.0 / self.tick_rate_hz
            for i, arrays in enumerate(gait_ticks(msg)):  # a message holds the next few ticks
                t = t0 + i * tick_s
                if self.t_push_s - 1e-9 <= t < self.t_end_s - 1e-9:
                    self.stance_during_push &= gait_state_from_phases(t, *arrays).contact
                    self.gait_ticks_in_push += 1

    return PushNode


def push_trial(gait: str, direction: str, impulse_Ns: float, params_file=None, speed_m_s=None,
               settle_s=PUSH_SETTLE_S, after_s=PUSH_AFTER_S) -> dict:
    """One push on a fresh in-process stack: walk or trot forward, one push of impulse_Ns at
    mid-stance after settle_s, after_s more. survived: the monitor's fall test (base height and
    tilt, monitor.FALL_HEIGHT_M / FALL_TILT_RAD) never fired."""
    from rclpy.parameter import Parameter

    from quad_stability.legs import LEG_NAMES
    from quad_stability_sim.monitor import CommandStep
    from quad_stability_sim.stack import InProcessStack

    vx = PUSH_SPEED_M_S[gait] if speed_m_s is None else float(speed_m_s)
    wall0 = time.monotonic()
    with InProcessStack(params_file, overrides=PUSH_OVERRIDES, gait=gait,
                        schedule=[CommandStep(0.0, vx, 0.0, 0.0)]) as stack:
        sim_p = stack.nodes["pybullet_sim"].p
        duration_s = float(sim_p["push_duration_s"])
        scheduler = stack.nodes["gait_scheduler"].scheduler
        # the scheduler stands from t = 0 and starts the gait settle_s later (the command is there from t = 0)
        t_push = push_start_s(scheduler.patterns[gait], scheduler.settle_s, duration_s, settle_s,
                              1.0 / sim_p["control_rate_hz"])
        force_N = impulse_Ns / duration_s
        force_in_world = force_N * np.array(PUSH_DIRECTION_IN_WORLD[direction])
        pusher = _push_node_class()(t_push, force_in_world, duration_s, sim_p["control_rate_hz"],
                                    context=stack.context, parameter_overrides=[Parameter("use_sim_time", value=True)])
        stack.executor.add_node(pusher)
        t_end = t_push + duration_s + after_s
        try:
            summary = stack.run(t_end)
        finally:
            stack.executor.remove_node(pusher)
            pusher.destroy_node()
        misses = stack.nodes["pybullet_sim"].deadline_misses
        if misses:
            raise LockstepBroken(f"{misses} missed deadline(s) in the {gait} {direction} {impulse_Ns:g} N s trial")
        if not summary["fell"] and stack.monitor.sim_time_s < t_end - 1e-6:
            raise RuntimeError(f"push trial stopped at {stack.monitor.sim_time_s:.2f} s of {t_end:.2f} s (wall timeout)")
        if pusher.sent_at_s is None:
            raise RuntimeError(f"the {gait} fell at {summary['fell_at_s']:.2f} s, before the push")
        samples = np.array(stack.monitor.samples)
    return {
        "impulse_Ns": float(impulse_Ns), "force_N": float(force_N), "push_time_s": float(t_push),
        "push_duration_s": duration_s, "force_in_world_N": force_in_world.tolist(),
        "survived": not summary["fell"], "fell_at_s": summary["fell_at_s"],
        **motion_after_push(samples, t_push, duration_s, vx, direction),
        "stance_legs_during_push": [LEG_NAMES[i] for i in np.flatnonzero(pusher.stance_during_push)],
        "sim_time_s": summary["sim_time_s"], "wall_time_s": time.monotonic() - wall0,
    }


def motion_after_push(s, t_push, duration_s, vx, direction) -> dict:
    """Tilt, height, displacement and velocity change from the monitor's samples s (columns:
    t, x, y, z, yaw, vx_base, vy_base, wz, tilt) of a push at t_push."""
    before = s[s[:, 0] < t_push]
    after = s[s[:, 0] >= t_push]
    p0 = before[-1, 1:3]  # world x, y at the push
    dx = after[:, 1] - p0[0] - vx * (after[:, 0] - t_push)  # from the commanded forward motion
    dy = after[:, 2] - p0[1]

    def v_world_xy(row):  # base-frame velocity turned by yaw (roll and pitch are small)
        c, sn = math.cos(row[4]), math.sin(row[4])
        return np.array([c * row[5] - sn * row[6], sn * row[5] + c * row[6]])

    in_push = after[after[:, 0] <= t_push + duration_s + 1e-9]
    dv = v_world_xy(in_push[-1]) - v_world_xy(before[-1])
    return {
        "max_tilt_rad": float(after[:, 8].max()), "max_tilt_before_push_rad": float(before[:, 8].max()),
        "min_height_m": float(after[:, 3].min()),
        "max_lateral_displacement_m": float(np.abs(dy).max()),
        "max_longitudinal_displacement_m": float(np.abs(dx).max()),
        "velocity_change_along_push_m_s": float(dv @ np.array(PUSH_DIRECTION_IN_WORLD[direction])[:2]),
    }


def push_impulses(step_Ns, max_impulse_Ns):
    """step, 2 step, ... up to the cap (rounded: 0.1 + 0.2 is not 0.3 in floats)."""
    n = int(math.floor(max_impulse_Ns / step_Ns + 1e-9))
    return [round(k * step_Ns, 9) for k in range(1, n + 1)]


def push_campaign(gait, direction, step_Ns=PUSH_STEP_NS, max_impulse_Ns=PUSH_MAX_IMPULSE_NS, refine=0,
                  params_file=None, progress=runner.progress) -> dict:
    """Rising impulses until the first fall (or the cap), then `refine` bisections between the
    last impulse survived and the first that was not. push.json's content."""
    impulses = push_impulses(step_Ns, max_impulse_Ns)
    trials = []
    t0 = time.monotonic()

    def run(impulse, label):
        for attempt in range(3):
            try:
                r = push_trial(gait, direction, impulse, params_file=params_file)
                break
            except LockstepBroken as e:
                progress(f"[{label}] {e}: the machine is too loaded; again")
        else:
            raise LockstepBroken(f"{gait} {direction} {impulse:g} N s: three trials missed deadlines")
        trials.append(r)
        status = "survived" if r["survived"] else f"FELL at {r['fell_at_s']:.2f} s"
        progress(f"[{label}] push {gait} {direction} {impulse:.3g} N s ({r['force_N']:.4g} N for "
                 f"{r['push_duration_s']:g} s from t = {r['push_time_s']:.3f} s) ... {status}, "
                 f"max tilt {r['max_tilt_rad']:.3f} rad, {r['wall_time_s']:.0f} s")
        return r["survived"]

    survived_Ns, failed_Ns = 0.0, None
    for k, impulse in enumerate(impulses, 1):
        if not run(impulse, f"{k}/{len(impulses)}"):
            failed_Ns = impulse
            break
        survived_Ns = impulse
    for k in range(refine if failed_Ns is not None else 0):
        mid = round((survived_Ns + failed_Ns) / 2.0, 9)
        if run(mid, f"refine {k + 1}/{refine}"):
            survived_Ns = mid
        else:
            failed_Ns = mid
    from quad_stability_sim.monitor import FALL_HEIGHT_M, FALL_TILT_RAD
    return {
        "gait": gait, "direction": direction, "max_survived_impulse_Ns": survived_Ns,
        "first_failed_impulse_Ns": failed_Ns, "capped": failed_Ns is None,
        "commanded_vx_m_s": PUSH_SPEED_M_S[gait], "direction_in_world": list(PUSH_DIRECTION_IN_WORLD[direction]),
        "settle_s": PUSH_SETTLE_S, "after_push_s": PUSH_AFTER_S, "step_Ns": step_Ns,
        "max_impulse_Ns": max_impulse_Ns, "refine": refine,
        "timing": ("push centred on mid-stance: trot, the stance of LF+RH; walk, the three-leg support "
                   "RF, RH, LH while LF swings"),
        "survival_criterion": (f"the monitor's fall test never fires until {PUSH_AFTER_S:g} s after the push: "
                               f"base height >= {FALL_HEIGHT_M} m and tilt <= {FALL_TILT_RAD} rad"),
        "params_file": params_file, "wall_time_s": time.monotonic() - t0, "trials": trials,
    }


def push_plot(result, path):
    from quad_stability_sim.monitor import FALL_TILT_RAD
    fig, ax = pyplot().subplots(figsize=(7, 4))
    for ok, marker, color, label in ((True, "o", "C2", "survived"), (False, "x", "C3", "fell")):
        sel = [t for t in result["trials"] if t["survived"] is ok]
        ax.plot([t["impulse_Ns"] for t in sel], [t["max_tilt_rad"] for t in sel], marker, color=color,
                ls="none", ms=8, label=label)
    ax.axhline(FALL_TILT_RAD, color="k", ls="--", lw=0.8, label="fall tilt")
    ax.axvline(result["max_survived_impulse_Ns"], color="C0", ls=":", label="max survived")
    ax.set_xlabel("impulse (N s), 0.1 s push")
    ax.set_ylabel("max tilt after the push (rad)")
    ax.set_title(f"push recovery: {result['gait']}, {result['direction']} push at mid-stance")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, path)


def main(args, out_dir, params_file, command_line) -> int:
    """quad-stability-experiment push: the campaign of the parsed arguments into out_dir (push.json, push.png)."""
    from quad_stability_sim.report import write_json
    # the trials run here, one after another: this process takes the domain of job slot 0
    runner.use_ros_domain(os.environ, args.domain_base)
    os.makedirs(out_dir, exist_ok=True)
    n = len(push_impulses(args.step, args.max_impulse))
    runner.progress(f"push: {args.gait}, {args.direction}, up to {n} impulses of {args.step:g} N s steps to "
                    f"{args.max_impulse:g} N s (+ {args.refine} refinements), domain {args.domain_base}, "
                    f"into {out_dir}")
    try:
        result = push_campaign(args.gait, args.direction, args.step, args.max_impulse, args.refine, params_file)
    except LockstepBroken as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    result["command"] = command_line
    write_json(os.path.join(out_dir, "push.json"), result)
    push_plot(result, os.path.join(out_dir, "push.png"))
    capped = " (the cap: none fell)" if result["capped"] else f", first failure {result['first_failed_impulse_Ns']:g} N s"
    runner.progress(f"push: {len(result['trials'])} trials in {result['wall_time_s']:.0f} s; "
                    f"see {os.path.join(out_dir, 'push.json')}")
    print(f"{args.gait} {args.direction}: max survived impulse {result['max_survived_impulse_Ns']:g} N s{capped}")
    return 0

