"""quad-stability-report: the paper's metrics, plots and pictures from a recorded run.

    quad-stability-report RUN_OR_BAG_DIR [--out DIR] [--settle S] [--no-plots] [--no-render]

Reads a bag recorded from the stack (quad_stability_sim.bag.reader) and writes
into --out (default: the run directory, the one holding run.json, or the bag
directory itself):

  metrics.json   the run in numbers (see `compute_metrics`)
  series.npz     per-tick time series the experiment's comparison plots use
  fig*.png       plots in the manner of the paper's figures (Fig. 4, 8, 9, 11-14)
  snapshot_*.png, robot.gif
                 the robot replayed from ground truth in pybullet's software
                 renderer, the support triangle and the CoM projection drawn on
                 the ground

What is read (docs/topics.md): /ground_truth/odom (CoM pose and twist),
/ground_truth/foot_forces (contact normal forces), /joint_states (q, qd),
/gait/state (contacts), /plan/support_triangle,
/plan/reference, /joint_commands, /grf_controller/{forces,qp},
/odom (the estimate), /diagnostics, /cmd_vel. Every per-tick stream is joined on its header stamp
(the control tick). run.json (written by quad-stability-experiment beside the
bag) gives the condition: gait, scheme, eco, command, mass, wall time; without
it they come from /diagnostics and /grf_controller/qp.

Definitions (all from ground truth unless said otherwise; averages over the
ticks from `settle_s` after the first tick to the end, or to a fall):
  stability_margin        Sec. 4.4: signed distance of the CoM projection to the
                          planner's support triangle (/plan/support_triangle, 50 Hz, each
                          held for the ticks until the next, at most 0.1 s). The
                          triangle is in the estimator's odom frame, which drifts from
                          the simulator's world with the leg odometry (13 cm in 10 s of
                          walking, measured); it is carried into the world by the tick's
                          estimation error (/odom against ground truth) first, so that
                          its stance vertices sit on the real feet. The uncorrected value
                          is stability_margin_odom.
  stability_margin_feet   the paper's (Sec. 3.3.1, 4.4; metrics.feet_support_triangle):
                          the CoM against the triangle of the real stance feet and the
                          swing leg's planned Eq. 2 foothold. Walk: the swinging leg's
                          foothold and the two stance feet that do not lift off next;
                          trot: the two stance feet and the front swing leg's foothold.
                          The foothold is read off /plan/reference: a swing leg's desired
                          foot at the tick it touches down is where its spline ends, the
                          last planned foothold (Eq. 2 at lift-off, or at every tick with
                          foothold_update every_tick); carried into the world by the
                          tick's estimation error as the triangle is. Ticks of a swing
                          that does not touch down within the recording have none.
                          Each margin also as positive_points (percent of the ticks) and
                          positive_negative_ratio (positive ticks : negative ticks).
  support_polygon_margin  the same against the convex hull of the stance feet
                          (stance from /gait/state, feet by forward kinematics of
                          /joint_states on the ground-truth base pose)
  mean_fz_N, mean_fz_commanded_N
                          the QP's f_d,z (/grf_controller/forces) averaged over stance
                          feet (scheduled stance) and ticks
  mean_fz_realized_N      the same for the simulator's contact normal force
                          (/ground_truth/foot_forces, the tick's last physics step);
                          swing_feet_fz_realized_N the force on the feet scheduled in swing
  mean_fz_rf_N            the QP's f_d,z of the RF leg over its stance ticks (Fig. 8)
  internal_force_mean_N   per tick sum_i |f_i,xy| - |sum_i f_i,xy| of the QP's forces, mean
  power, energy, CoT      metrics.MotorModel on the torque the drives applied over each tick
                          (the effort of the next /joint_states: its mean over the tick)
                          and /joint_states velocity
  average_power_tau_W     the paper's reading, P proportional to |tau|: sum_j V |tau_j| /
                          (N_j K_t) at the motor model's bus voltage (metrics.torque_power_W)
  velocity_rmse           base-frame vx, vy and wz against the command
  orientation_rmse_rad    roll, pitch against 0, yaw against the plan's yaw
A fall is the monitor's: base below 0.20 m or tilted more than 0.6 rad.
"""
import argparse
import json
import math
import os
import sys
import warnings
from collections import defaultdict

import numpy as np

from quad_stability.gait_scheduler import gait_state_from_phases
from quad_stability.kinematics import feet_positions_in_world
from quad_stability.legs import JOINT_NAMES, JOINT_SUFFIXES, LEG_NAMES, N_LEGS
from quad_stability.nodes.common import stamp_ns
from quad_stability.nodes.conversions import (FORCE_NAMES, JOINT_COMMAND_FIELDS, MalformedMessage, gait_names,
                                              plan_arrays, quat_xyzw, vec)
from quad_stability.metrics import MINI_CHEETAH_MOTOR, MetricsAccumulator, feet_support_triangle, \
    stability_margin, support_polygon_margin, total_power_W
from quad_stability.rotations import quat_to_rotation, rotation_to_rpy, wrap_angle

FALL_HEIGHT_M = 0.20  # the monitor's (quad_stability_sim.monitor) fall criterion
FALL_TILT_RAD = 0.6
DEFAULT_SETTLE_S = 1.0
DEFAULT_MASS_KG = 10.5  # grf_controller mass_kg, Table 1
RF = LEG_NAMES.index("RF")

T_TRUTH, T_JOINTS, T_GAIT = "/ground_truth/odom", "/joint_states", "/gait/state"
T_TRIANGLE, T_PLAN, T_COMMANDS = "/plan/support_triangle", "/plan/reference", "/joint_commands"
T_FORCES, T_QP = "/grf_controller/forces", "/grf_controller/qp"
T_FOOT_FORCES = "/ground_truth/foot_forces"
TRIANGLE_HOLD_S = 0.1  # s: a support triangle stands for the ticks until the next one, at most this long
T_DIAG, T_CMD, T_ODOM = "/diagnostics", "/cmd_vel", "/odom"
REQUIRED = (T_TRUTH, T_JOINTS, T_GAIT, T_COMMANDS)


# ---------------------------------------------------------------- reading

READ_TOPICS = (T_TRUTH, T_JOINTS, T_GAIT, T_TRIANGLE, T_PLAN, T_COMMANDS, T_FORCES, T_QP, T_DIAG, T_CMD,
               T_ODOM, T_FOOT_FORCES)


def read_bag(bag_dir, topics=READ_TOPICS):
    """BagMessage (topic, type, log_time_ns, publish_time_ns, data, msg) of the topics the report uses.
    A run in a namespace (quad-stability-launch --namespace NS): its /NS/... topics, named as at the root."""
    from quad_stability_sim.bag.reader import BagReader  # imported only when a bag is read
    reader = BagReader(bag_dir)
    ns = bag_namespace(reader.topics)
    if not ns:
        return reader.messages(topics=list(topics))
    return (m._replace(topic=m.topic[len(ns):]) for m in reader.messages(topics=[ns + t for t in topics]))


def bag_namespace(topic_names) -> str:
    """'' for a run at the root, '/NS' for one robot's run in namespace NS (from its ground truth's name)."""
    truth = sorted(t for t in topic_names if t == T_TRUTH or t.endswith(T_TRUTH))
    if len(truth) > 1:
        raise ValueError(f"the bag holds the ground truth of several robots ({', '.join(truth)}): "
                         f"record one robot (quad-stability-bag record --namespace NS)")
    return truth[0][:-len(T_TRUTH)] if truth else ""


def _named(msg_names, values, names):
    """values (as listed for msg_names) reordered to `names`; NaN where absent or short."""
    index = {n: i for i, n in enumerate(msg_names)}
    values = list(values)
    out = np.full(len(names), np.nan)
    for k, n in enumerate(names):
        i = index.get(n)
        if i is not None and i < len(values):
            out[k] = values[i]
    return out


def _gait_rows(msg):
    """(phase, period, duty) per leg for each tick of a /gait/state message (its names:
    conversions.gait_names), NaN where absent."""
    ticks = max(1, len(msg.name) // N_LEGS)
    fields = [_named(msg.name, getattr(msg, f), gait_names(ticks)).reshape(ticks, N_LEGS)
              for f in ("position", "velocity", "effort")]
    return [tuple(field[i] for field in fields) for i in range(ticks)]


def _tick_ns(joint_state_stamps):
    """The control period (ns): the most common step between /joint_states stamps (one a tick)."""
    steps = np.diff(np.array(sorted(joint_state_stamps), dtype=np.int64))
    steps = steps[steps > 0]
    if not len(steps):
        return None
    values, counts = np.unique(steps, return_counts=True)
    return int(values[np.argmax(counts)])


def _parse_float(text):
    try:
        return float(text)
    except (TypeError, ValueError):
        if str(text) in ("True", "False"):
            return float(text == "True")
        return math.nan


class RunData:
    """The recorded run as per-tick arrays (n ticks, joined on the header stamp).

    t (n,) s; p (n, 3) m and quat (n, 4), R (n, 3, 3), rpy (n, 3) of base_link in odom;
    v_world (n, 3), v_base (n, 3) m/s; w_base (n, 3) rad/s; p_est, quat_est (n, 3), (n, 4)
    the estimator's pose (/odom); q, qd, effort (n, 12); phase, period, duty (n, 4) and contact
    (n, 4) bool; triangle (n, 3, 2), target (n, 2) in the world (see collect), triangle_odom
    (n, 3, 3), target_odom (n, 3) as published; p_com_d, v_com_d (n, 3), yaw_d, yaw_rate_d (n,); q_d, qd_d, tau_ff, kp, kd (n, 12) commanded;
    f (n, 4, 3) N; tau_ff, tau_fb, tau (n, 12); qp_ok, qp_fallback, qp_iterations,
    qp_solve_us (n,), NaN where no QP ran; p_feet (n, 4, 3). NaN where a stream had
    no message for the tick. diagnostics: status name -> list of (stamp_s, {key: value}).
    cmd_vel: list of (log_time_ns, vx, vy, wz).
    """

    def __init__(self):
        self.n = 0
        self.diagnostics = defaultdict(list)
        self.cmd_vel = []
        self.topics = set()


def collect(messages) -> RunData:
    """RunData from an iterable of messages: the bag reader's BagMessage, or tuples
    (topic, type, log_time_ns, raw, msg) (a list kept in memory); the decoded msg is last."""
    per = defaultdict(dict)  # topic -> stamp_ns -> parsed tuple (the last message of a stamp wins)
    gait_messages = []  # (stamp ns, rows): a /gait/state message holds the ticks from its stamp on
    data = RunData()
    for item in messages:
        # a bag's BagMessage (..., data, msg) or a list's (topic, type, log_time_ns, raw, msg)
        topic, log_ns = item[0], item[2]
        msg = getattr(item, "msg", None) or item[-1]
        data.topics.add(topic)
        if topic in (T_TRUTH, T_ODOM):
            pose, tw = msg.pose.pose, msg.twist.twist
            quat = quat_xyzw(pose.orientation)
            per[topic][stamp_ns(msg.header.stamp)] = (vec(pose.position), quat, vec(tw.linear), vec(tw.angular))
        elif topic == T_JOINTS:
            per[topic][stamp_ns(msg.header.stamp)] = tuple(
                _named(msg.name, getattr(msg, f), JOINT_NAMES) for f in ("position", "velocity", "effort"))
        elif topic == T_COMMANDS:
            per[topic][stamp_ns(msg.header.stamp)] = tuple(
                _named(msg.name, getattr(msg, f), JOINT_NAMES) for f in JOINT_COMMAND_FIELDS)
        elif topic == T_GAIT:
            gait_messages.append((stamp_ns(msg.header.stamp), _gait_rows(msg)))
        elif topic == T_FORCES:
            per[topic][stamp_ns(msg.header.stamp)] = _named(msg.name, msg.effort, FORCE_NAMES).reshape(N_LEGS, 3)
        elif topic == T_FOOT_FORCES:
            per[topic][stamp_ns(msg.header.stamp)] = _named(msg.name, msg.effort, LEG_NAMES)
        elif topic == T_TRIANGLE:
            tri = next((m for m in msg.markers if m.id == 0), None)
            target = next((m for m in msg.markers if m.id == 1), None)
            if tri is None or len(tri.points) < 3:
                continue
            per[topic][stamp_ns(tri.header.stamp)] = (
                np.array([[p.x, p.y, p.z] for p in tri.points[:3]]),
                vec(target.pose.position) if target else np.full(3, np.nan))
        elif topic == T_PLAN:
            try:
                p_com_d, v_com_d, yaw_d, yaw_rate_d, p_feet_d, _ = plan_arrays(msg)
            except MalformedMessage:
                continue
            per[topic][stamp_ns(msg.header.stamp)] = (p_com_d, v_com_d, yaw_d, yaw_rate_d, p_feet_d)
        elif topic == T_QP:
            for status in msg.status:
                values = {kv.key: _parse_float(kv.value) for kv in status.values}
                per[topic][stamp_ns(msg.header.stamp)] = values
        elif topic == T_DIAG:
            t = stamp_ns(msg.header.stamp) * 1e-9
            for status in msg.status:
                data.diagnostics[status.name].append((t, {kv.key: kv.value for kv in status.values}))
        elif topic == T_CMD:
            data.cmd_vel.append((log_ns, msg.linear.x, msg.linear.y, msg.angular.z))
    tick_ns = _tick_ns(per[T_JOINTS])
    for stamp, rows in gait_messages:
        for i, row in enumerate(rows[:1] if tick_ns is None else rows):
            per[T_GAIT][stamp + i * (tick_ns or 0)] = row
    missing = [t for t in REQUIRED if not per[t]]
    if missing:
        raise ValueError(f"the recording has no {', '.join(missing)}: cannot compute the metrics")
    stamps = sorted(set.intersection(*(set(per[t]) for t in REQUIRED)))
    n = data.n = len(stamps)
    data.stamps_ns = np.array(stamps, dtype=np.int64)
    data.t = data.stamps_ns * 1e-9

    def column(topic, k, shape, default=np.nan):
        out = np.full((n,) + shape, default, dtype=float)
        table = per[topic]
        for i, s in enumerate(stamps):
            row = table.get(s)
            if row is not None:
                out[i] = row[k] if k is not None else row
        return out

    data.p = column(T_TRUTH, 0, (3,))
    data.quat = column(T_TRUTH, 1, (4,))
    data.v_base = column(T_TRUTH, 2, (3,))
    data.w_base = column(T_TRUTH, 3, (3,))
    data.R = np.array([quat_to_rotation(qt) for qt in data.quat]) if n else np.zeros((0, 3, 3))
    data.rpy = np.array([rotation_to_rpy(R) for R in data.R]) if n else np.zeros((0, 3))
    data.v_world = np.einsum("nij,nj->ni", data.R, data.v_base)
    data.q, data.qd, data.effort = (column(T_JOINTS, k, (12,)) for k in range(3))
    data.phase, data.period, data.duty = (column(T_GAIT, k, (4,)) for k in range(3))
    data.gait = [gait_state_from_phases(t, ph, pe, du)
                 for t, ph, pe, du in zip(data.t, data.phase, data.period, data.duty)]
    data.contact = np.array([g.contact for g in data.gait], dtype=bool).reshape(n, N_LEGS)
    data.p_est = column(T_ODOM, 0, (3,))
    data.quat_est = column(T_ODOM, 1, (4,))
    # The planner's triangle and target are in the estimator's odom frame, which drifts from the
    # simulator's world (leg odometry). Carried into the world by the tick's estimation error,
    # x_world = p + R R_est^T (x_odom - p_est): then a vertex on an estimated foot lands on the real
    # foot. Without /odom they are taken as they are.
    # published at the planner's marker_rate_hz (50 Hz): held to the ticks in between, at most
    # TRIANGLE_HOLD_S (the triangle changes only when the support does)
    data.triangle_odom = _held(data.t, column(T_TRIANGLE, 0, (3, 3)), TRIANGLE_HOLD_S)
    data.target_odom = _held(data.t, column(T_TRIANGLE, 1, (3,)), TRIANGLE_HOLD_S)
    data.frame_corrected = bool(per[T_ODOM])
    data.triangle = data.triangle_odom[:, :, :2].copy()
    data.target = data.target_odom[:, :2].copy()
    data.p_feet_d_odom = column(T_PLAN, 4, (N_LEGS, 3))
    data.footholds_odom = footholds_at_touch_down(data.contact, data.p_feet_d_odom)
    data.footholds = data.footholds_odom.copy()
    if data.frame_corrected:
        for i in range(n):
            if not np.all(np.isfinite(data.quat_est[i])):
                continue
            M = data.R[i] @ quat_to_rotation(data.quat_est[i]).T
            data.triangle[i] = ((data.triangle_odom[i] - data.p_est[i]) @ M.T + data.p[i])[:, :2]
            data.target[i] = (M @ (data.target_odom[i] - data.p_est[i]) + data.p[i])[:2]
            data.footholds[i] = (data.footholds_odom[i] - data.p_est[i]) @ M.T + data.p[i]
    data.fz_realized = column(T_FOOT_FORCES, None, (N_LEGS,))
    data.p_com_d = column(T_PLAN, 0, (3,))
    data.v_com_d = column(T_PLAN, 1, (3,))
    data.yaw_d = column(T_PLAN, 2, ())
    data.yaw_rate_d = column(T_PLAN, 3, ())
    data.q_d, data.qd_d, data.tau_ff, data.kp, data.kd = (column(T_COMMANDS, k, (12,)) for k in range(5))
    data.f = column(T_FORCES, None, (N_LEGS, 3))
    # the drives' torque over tick k -> k+1: the mean the next /joint_states reports (at the last
    # tick, the last one reported)
    data.tau = data.effort.copy()
    data.tau[:-1] = data.effort[1:]
    data.tau_fb = data.tau - data.tau_ff  # Eq. 26 as the drives closed it (mean over the tick)
    qp = per[T_QP]
    data.qp_ok, data.qp_fallback, data.qp_iterations, data.qp_solve_us = (
        np.array([qp[s].get(key, np.nan) if s in qp else np.nan for s in stamps], dtype=float)
        for key in ("ok", "fallback", "iterations", "solve_time_us"))
    data.qp_eco = [qp[s]["eco"] for s in stamps if s in qp and "eco" in qp[s]]
    data.p_feet = np.array([feet_positions_in_world(p, R, np.nan_to_num(q))
                            for p, R, q in zip(data.p, data.R, data.q)]).reshape(n, N_LEGS, 3)
    data.feet_triangle = np.full((n, 3, 2), np.nan)
    for i in range(n):
        tri = feet_support_triangle(data.gait[i], data.p_feet[i], data.footholds[i])
        if tri is not None:
            data.feet_triangle[i] = tri
    return data


def footholds_at_touch_down(contact, p_feet_d):
    """(n, 4, 3): at each tick where a leg swings, its planned foothold: the desired foot position
    p_feet_d (n, 4, 3) at the first later tick where the leg is in stance (its spline's end, the
    last planned foothold); NaN for stance ticks and for a swing the recording does not see end."""
    out = np.full(p_feet_d.shape, np.nan)
    for leg in range(contact.shape[1]):
        landing = np.full(3, np.nan)
        for i in range(len(contact) - 1, -1, -1):  # backwards: the next touch-down is known
            if contact[i, leg]:
                landing = p_feet_d[i, leg]
            else:
                out[i, leg] = landing
    return out


def _held(t, values, hold_s):
    """values (n, ...) with NaN rows filled from the last finite row at most hold_s earlier."""
    out = values.copy()
    last = None
    for i in range(len(t)):
        if np.all(np.isfinite(values[i])):
            last = i
        elif last is not None and t[i] - t[last] <= hold_s + 1e-9:
            out[i] = values[last]
    return out


# ---------------------------------------------------------------- metrics

def load_run_info(run_dir):
    path = os.path.join(run_dir, "run.json")
    if os.path.isfile(path):
        with open(path) as f:
            return json.load(f)
    return None


def _last_diag(data, name, key):
    for _, values in reversed(data.diagnostics.get(name, [])):
        if key in values:
            return values[key]
    return None


def _mostly(data, name, key, skip=("stand",)):
    values = [v[key] for _, v in data.diagnostics.get(name, []) if key in v and v[key] not in skip]
    return max(set(values), key=values.count) if values else None


def _json_float(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def fall_time(data):
    """Sim time (s) of the first tick the base is below FALL_HEIGHT_M or tilted past FALL_TILT_RAD."""
    tilt = np.arccos(np.clip(data.R[:, 2, 2], -1.0, 1.0)) if data.n else np.zeros(0)
    fallen = (data.p[:, 2] < FALL_HEIGHT_M) | (tilt > FALL_TILT_RAD)
    return float(data.t[np.argmax(fallen)]) if fallen.any() else None


def commanded_per_tick(data, run_info):
    """(n, 3) vx, vy, wz commanded at each tick (base frame): run.json's command, else the
    com_planner's filtered command in /diagnostics (held between reports), else /cmd_vel's mean."""
    n = data.n
    if run_info and run_info.get("command"):
        c = run_info["command"]
        return np.tile([c["vx"], c["vy"], c["wz"]], (n, 1)).astype(float)
    reports = [(t, [_parse_float(v.get(k)) for k in ("cmd_vx", "cmd_vy", "cmd_wz")])
               for t, v in data.diagnostics.get("com_planner", []) if "cmd_vx" in v]
    if reports:
        times = np.array([r[0] for r in reports])
        values = np.array([r[1] for r in reports])
        idx = np.clip(np.searchsorted(times, data.t, side="right") - 1, 0, len(times) - 1)
        return values[idx]
    if data.cmd_vel:
        return np.tile(np.mean([c[1:] for c in data.cmd_vel], axis=0), (n, 1))
    return np.zeros((n, 3))


def margins_per_tick(data):
    """(stability margin, support-polygon margin, margin against the triangle as published
    in odom, margin against the paper's feet triangle) per tick (n,) in m, NaN where undefined."""
    sm = np.full(data.n, np.nan)
    pm = np.full(data.n, np.nan)
    fm = np.full(data.n, np.nan)
    raw = np.full(data.n, np.nan)
    for i in range(data.n):
        if np.all(np.isfinite(data.triangle[i])):
            sm[i] = stability_margin(data.p[i, :2], data.triangle[i])
            raw[i] = stability_margin(data.p[i, :2], data.triangle_odom[i, :, :2])
        if data.contact[i].any():
            pm[i] = support_polygon_margin(data.p[i, :2], data.p_feet[i], data.contact[i])
        if np.all(np.isfinite(data.feet_triangle[i])):
            fm[i] = stability_margin(data.p[i, :2], data.feet_triangle[i])
    return sm, pm, raw, fm


def power_per_tick(data, motor=MINI_CHEETAH_MOTOR):
    return np.array([total_power_W(np.nan_to_num(tau), np.nan_to_num(qd), motor)
                     for tau, qd in zip(data.tau, data.qd)])


def compute_metrics(data, run_info=None, settle_s=DEFAULT_SETTLE_S, mass_kg=None, motor=MINI_CHEETAH_MOTOR):
    """metrics.json's dict for RunData (see the module docstring for each definition)."""
    run_info = run_info or {}
    if mass_kg is None:
        mass_kg = run_info.get("mass_kg", DEFAULT_MASS_KG)
    n = data.n
    if n == 0:
        raise ValueError("the recording holds no complete control tick")
    t0, t_end = float(data.t[0]), float(data.t[-1])
    fell_at = fall_time(data)
    last = fell_at if fell_at is not None else t_end
    window = (data.t >= t0 + settle_s - 1e-9) & (data.t <= last + 1e-9)
    if not window.any():  # shorter than the settling time: use every tick
        window = data.t <= last + 1e-9
    idx = np.flatnonzero(window)
    cmd = commanded_per_tick(data, run_info)

    acc = MetricsAccumulator(mass_kg, motor=motor)
    for i in idx:
        tri = data.triangle[i] if np.all(np.isfinite(data.triangle[i])) else None
        fz = data.f[i, :, 2]
        rpy_d = np.array([0.0, 0.0, data.yaw_d[i] if np.isfinite(data.yaw_d[i]) else data.rpy[i, 2]])
        feet_tri = data.feet_triangle[i] if np.all(np.isfinite(data.feet_triangle[i])) else None
        fz_real = data.fz_realized[i] if np.all(np.isfinite(data.fz_realized[i])) else None
        acc.add(data.t[i], data.p[i, :2], tri, data.p_feet[i], data.contact[i], np.nan_to_num(data.tau[i]),
                np.nan_to_num(data.qd[i]), np.where(np.isfinite(fz), fz, 0.0), data.rpy[i], rpy_d,
                data.v_world[i], data.v_world[i],  # velocity tracking is computed below, in the base frame
                bool(data.qp_ok[i] == 1.0), None, feet_triangle=feet_tri, fz_realized=fz_real,
                f_world=np.nan_to_num(data.f[i]))
    s = acc.summary()
    raw = [stability_margin(data.p[i, :2], data.triangle_odom[i, :, :2]) for i in idx
           if np.all(np.isfinite(data.triangle_odom[i, :, :2]))]
    drift = data.p[idx, :2] - data.p_est[idx, :2]
    total_fz = np.where(data.contact[idx], np.nan_to_num(data.f[idx, :, 2]), 0.0).sum(axis=1)
    tau_w, qd_w = np.nan_to_num(data.tau[idx]), np.nan_to_num(data.qd[idx])
    p_mech = np.maximum(tau_w * qd_w, 0.0).sum(axis=1).mean()
    p_joule = ((tau_w / (motor.gear_ratios() * motor.torque_constant_Nm_per_A)) ** 2
               * motor.winding_resistance_ohm).sum(axis=1).mean()

    vel = np.column_stack([data.v_base[:, 0], data.v_base[:, 1], data.w_base[:, 2]])
    mean_v = vel[idx].mean(axis=0)
    mean_cmd = cmd[idx].mean(axis=0)
    rmse_v = np.sqrt(np.mean((vel[idx] - cmd[idx]) ** 2, axis=0))
    end = int(idx[-1])
    qp_ran = np.isfinite(data.qp_ok[idx])
    solve_us = data.qp_solve_us[idx][qp_ran & np.isfinite(data.qp_solve_us[idx])]

    sim_diag = {"deadline_misses": _last_diag(data, "pybullet_sim", "deadline_misses")}
    deadline_misses = run_info.get("deadline_misses")
    if deadline_misses is None and sim_diag["deadline_misses"] is not None:
        deadline_misses = int(float(sim_diag["deadline_misses"]))
    eco = run_info.get("eco")
    if eco is None and data.qp_eco:
        eco = bool(data.qp_eco[-1])
    keys3 = ("vx", "vy", "wz")
    return {
        "gait": run_info.get("gait") or _mostly(data, "gait_scheduler", "gait"),
        "scheme": run_info.get("scheme") or _last_diag(data, "com_planner", "scheme"),
        "eco": eco,
        "seed": run_info.get("seed"),
        "duration_s": t_end - t0,
        "fell": fell_at is not None,
        "fell_at_s": fell_at,
        "distance_m": float(np.hypot(*(data.p[end, :2] - data.p[0, :2]))),
        "mean_velocity": dict(zip(keys3, map(float, mean_v))),
        "commanded_velocity": dict(zip(keys3, map(float, mean_cmd))),
        "velocity_rmse": dict(zip(keys3, map(float, rmse_v))),
        "orientation_rmse_rad": s["orientation_rmse_rad"],
        "stability_margin": s["stability_margin"],
        "stability_margin_feet": s["stability_margin_feet"],
        "support_polygon_margin": s["support_polygon_margin"],
        # the ground-truth CoM against the triangle as published (estimator's odom frame, uncorrected)
        "stability_margin_odom": {"mean_m": _json_float(np.mean(raw)) if raw else None,
                                  "positive_fraction": float(np.mean(np.array(raw) > 0)) if raw else None,
                                  "samples": len(raw)},
        "triangle_frame": "world (odom carried by the estimation error)" if data.frame_corrected else "odom",
        # ground truth minus estimate, x-y (m): the leg odometry's drift over the window
        "estimation_drift_m": {"start": _json_float(np.hypot(*drift[0])), "end": _json_float(np.hypot(*drift[-1]))}
        if data.frame_corrected else None,
        "mean_fz_N": s["mean_fz_N"],
        "mean_fz_commanded_N": s["mean_fz_commanded_N"],
        "mean_fz_realized_N": s["mean_fz_realized_N"],
        "swing_feet_fz_realized_N": s["swing_feet_fz_realized_N"],
        "mean_fz_rf_N": s["mean_fz_rf_N"],
        "internal_force_mean_N": s["internal_force_mean_N"],
        "mean_total_fz_N": float(total_fz.mean()),
        "average_power_W": s["average_power_W"],
        "average_power_tau_W": s["average_power_tau_W"],
        "energy_J": s["energy_J"],
        # the two terms of the motor model, mean over the window's ticks (W)
        "power_split_W": {"mechanical": float(p_mech), "joule": float(p_joule)},
        "cost_of_transport": s["cost_of_transport"],
        "qp": {"solves": int(qp_ran.sum()),
               "failures": int(np.sum(data.qp_ok[idx][qp_ran] != 1.0)),
               "fallbacks": int(np.nansum(data.qp_fallback[idx])),
               "solve_us_p50": _json_float(np.percentile(solve_us, 50)) if solve_us.size else None,
               "solve_us_p99": _json_float(np.percentile(solve_us, 99)) if solve_us.size else None},
        "deadline_misses": deadline_misses,
        "real_time_factor": _json_float(run_info.get("real_time_factor")),
        "window": {"t_start_s": float(data.t[idx[0]]), "t_end_s": float(data.t[end]), "ticks": int(idx.size),
                   "settle_s": settle_s},
        "mass_kg": mass_kg,
        "mean_speed_m_s": s["mean_speed_m_s"],
        "ticks": n,
    }


def series(data, run_info=None):
    """Per-tick arrays for series.npz (the experiment's comparison plots read them)."""
    sm, pm, raw, fm = margins_per_tick(data)
    stance_fz = np.where(data.contact, data.f[:, :, 2], np.nan)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a tick without a stance force: NaN, said here
        mean_fz = np.nanmean(np.where(np.isfinite(stance_fz), stance_fz, np.nan), axis=1) \
            if data.n else np.zeros(0)
    return {"t": data.t, "p": data.p, "rpy": data.rpy, "v_world": data.v_world, "v_base": data.v_base,
            "w_base": data.w_base, "p_com_d": data.p_com_d, "v_com_d": data.v_com_d, "yaw_d": data.yaw_d,
            "stability_margin": sm, "support_polygon_margin": pm, "stability_margin_odom": raw,
            "stability_margin_feet": fm,
            "p_est": data.p_est, "power_W": power_per_tick(data),
            "mean_stance_fz_N": mean_fz, "contact": data.contact,
            "command": commanded_per_tick(data, run_info)}


# ---------------------------------------------------------------- plots

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _shade_swing(ax, t, contact_leg):
    """Grey bands where the leg swings."""
    swing = ~contact_leg
    if not swing.any():
        return
    edges = np.diff(np.concatenate([[0], swing.astype(int), [0]]))
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.9", lw=0)


def _label(metrics):
    return f"{metrics.get('gait') or '?'}, scheme {metrics.get('scheme') or '?'}, ECO {metrics.get('eco')}"


def plot_run(data, metrics, ser, out_dir):
    """The per-run figures; returns their paths."""
    plt = _plt()
    t = data.t
    title = _label(metrics)
    paths = []

    def save(fig, name):
        path = os.path.join(out_dir, name)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    rf = slice(3 * RF, 3 * RF + 3)
    # Fig. 8: RF GRFs and torques
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for k, c in enumerate("xyz"):
        axes[0].plot(t, data.f[:, RF, k], label=f"f{c}")
    axes[0].set_ylabel("RF GRF (N)")
    axes[0].legend(loc="upper right", ncol=3)
    for j, joint in enumerate(JOINT_SUFFIXES):
        ax = axes[j + 1]
        ax.plot(t, data.tau[:, rf][:, j], "k", lw=1.2, label="tau_d")
        ax.plot(t, data.tau_ff[:, rf][:, j], "--", label="tau_ff")
        ax.plot(t, data.tau_fb[:, rf][:, j], ":", label="tau_fb")
        ax.set_ylabel(f"RF {joint} (N m)")
        ax.legend(loc="upper right", ncol=3)
    for ax in axes:
        _shade_swing(ax, t, data.contact[:, RF])
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"Fig. 8: RF leg GRFs and joint torques ({title}); grey: swing")
    save(fig, "fig08_rf_grf_torques.png")

    # Fig. 9: RF joint tracking
    fig, axes = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
    for j, joint in enumerate(JOINT_SUFFIXES):
        axes[j, 0].plot(t, data.q_d[:, rf][:, j], "k", label="desired")
        axes[j, 0].plot(t, data.q[:, rf][:, j], "--", label="simulated")
        axes[j, 0].set_ylabel(f"{joint} q (rad)")
        axes[j, 1].plot(t, data.qd_d[:, rf][:, j], "k", label="desired")
        axes[j, 1].plot(t, data.qd[:, rf][:, j], "--", label="simulated")
        axes[j, 1].set_ylabel(f"{joint} qd (rad/s)")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    fig.suptitle(f"Fig. 9: RF joint positions and velocities ({title})")
    save(fig, "fig09_rf_joint_tracking.png")

    # Fig. 11: CoM and orientation tracking
    fig, axes = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
    rpy_d = np.column_stack([np.zeros(data.n), np.zeros(data.n), data.yaw_d])
    for k, c in enumerate("xyz"):
        axes[k, 0].plot(t, data.p_com_d[:, k], "k", label="desired")
        axes[k, 0].plot(t, data.p[:, k], "--", label="simulated (ground truth)")
        axes[k, 0].plot(t, data.p_est[:, k], ":", label="estimated (/odom)")
        axes[k, 0].set_ylabel(f"CoM {c} (m)")
    rpy_unwrapped = data.rpy.copy()
    if data.n:
        rpy_unwrapped[:, 2] = np.unwrap(data.rpy[:, 2])
        rpy_d[:, 2] = np.unwrap(np.nan_to_num(rpy_d[:, 2]))
    for k, c in enumerate(("roll", "pitch", "yaw")):
        axes[k, 1].plot(t, rpy_d[:, k], "k", label="desired")
        axes[k, 1].plot(t, rpy_unwrapped[:, k], "--", label="simulated")
        axes[k, 1].set_ylabel(f"{c} (rad)")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best")
    fig.suptitle(f"Fig. 11: CoM position and base orientation ({title})")
    save(fig, "fig11_com_orientation.png")

    # Fig. 12: orientation boxplot and RMSE bars
    w = _window_mask(data, metrics)
    err = wrap_angle(data.rpy[w] - np.nan_to_num(np.column_stack(
        [np.zeros(data.n), np.zeros(data.n), data.yaw_d]))[w])
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.boxplot([np.degrees(err[:, k]) for k in range(3)], tick_labels=["roll", "pitch", "yaw"], showfliers=True)
    a.set_ylabel("orientation error (deg)")
    a.grid(alpha=0.3)
    rm = metrics["orientation_rmse_rad"]
    b.bar(["roll", "pitch", "yaw"], [np.degrees(rm[k] or 0.0) for k in ("roll", "pitch", "yaw")], color="C0")
    b.set_ylabel("RMSE (deg)")
    b.grid(alpha=0.3, axis="y")
    fig.suptitle(f"Fig. 12: base orientation tracking errors ({title})")
    save(fig, "fig12_orientation_errors.png")

    # Fig. 13: stability margin
    fig, ax = plt.subplots(figsize=(10, 4))
    has = np.isfinite(ser["stability_margin"])  # the triangle comes at the planner's marker_rate_hz
    sm, t_sm = ser["stability_margin"][has], t[has]
    ax.plot(t_sm, sm, "C0", lw=1, label="support triangle (planner)")
    ax.plot(t, ser["support_polygon_margin"], "C1", lw=0.8, alpha=0.7, label="stance-feet polygon")
    ax.plot(t_sm, ser["stability_margin_odom"][has], "0.6", lw=0.6, label="triangle as published (odom, uncorrected)")
    ax.fill_between(t_sm, 0, sm, where=sm < 0, color="C3", alpha=0.3, lw=0)
    ax.axhline(0, color="k", lw=0.8)
    m = metrics["stability_margin"]
    ax.set_title(f"Fig. 13: stability margin ({title}); mean {_fmt(m['mean_m'], '.4f')} m, "
                 f"positive {_fmt(m['positive_fraction'], '.1%')}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("margin (m)")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    save(fig, "fig13_stability_margin.png")

    # Fig. 14: power, mean fz and average power
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 1]})
    a.plot(t, ser["power_W"], lw=0.8, label="IP")
    if metrics["average_power_W"] is not None:
        a.axhline(metrics["average_power_W"], color="C3", ls="--", label=f"AP {metrics['average_power_W']:.1f} W")
    a.set_xlabel("t (s)")
    a.set_ylabel("power (W)")
    a.legend(loc="upper right")
    a.grid(alpha=0.3)
    b.bar(["mean fz (N)", "AP (W)"], [metrics["mean_fz_N"] or 0.0, metrics["average_power_W"] or 0.0],
          color=["C2", "C3"])
    b.grid(alpha=0.3, axis="y")
    fig.suptitle(f"Fig. 14: instantaneous and average power, mean f_z ({title})")
    save(fig, "fig14_power.png")

    # Fig. 4c-d: CoM velocity
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for k, c in enumerate("xy"):
        axes[k].plot(t, data.v_com_d[:, k], "k", label="planned")
        axes[k].plot(t, data.v_world[:, k], "--", lw=0.8, label="simulated")
        axes[k].set_ylabel(f"CoM v{c} (m/s)")
        axes[k].grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"Fig. 4c-d: CoM velocity ({title})")
    save(fig, "fig04_com_velocity.png")
    return paths


def _fmt(x, spec):
    return "n/a" if x is None else format(x, spec)


def _window_mask(data, metrics):
    w = metrics.get("window", {})
    return (data.t >= w.get("t_start_s", -np.inf) - 1e-9) & (data.t <= w.get("t_end_s", np.inf) + 1e-9)


# ---------------------------------------------------------------- pictures of the robot

def _gl_matrix(m):
    """pybullet's column-major 16 floats as a 4x4 numpy matrix."""
    return np.asarray(m, dtype=float).reshape(4, 4).T


class RobotRenderer:
    """The URDF in a DIRECT pybullet client, posed from ground truth, drawn by ER_TINY_RENDERER."""

    def __init__(self, width=480, height=360):
        import pybullet
        import pybullet_data
        from pybullet_utils import bullet_client

        from quad_stability.paths import default_urdf_path
        from quad_stability_sim.pybullet_backend import load_robot
        self.pb = pybullet
        self.width, self.height = width, height
        self.client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        c = self.client
        c.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.plane = c.loadURDF("plane.urdf")  # the checkered ground shows the motion
        self.robot = load_robot(c, default_urdf_path())  # as the simulator has it: no frame-only links
        joints = {}
        for j in range(c.getNumJoints(self.robot)):
            info = c.getJointInfo(self.robot, j)
            joints[info[1].decode()] = j
            link_name = info[12].decode()
            color = [0.15, 0.15, 0.15, 1] if "FOOT" in link_name else (
                [0.85, 0.35, 0.1, 1] if link_name.startswith("RF") else [0.55, 0.6, 0.65, 1])
            c.changeVisualShape(self.robot, j, rgbaColor=color)
        c.changeVisualShape(self.robot, -1, rgbaColor=[0.2, 0.35, 0.6, 1])
        self.joint_ids = [joints[n] for n in JOINT_NAMES]
        self.com_in_base = np.array(c.getDynamicsInfo(self.robot, -1)[3])
        self.projection = c.computeProjectionMatrixFOV(fov=45, aspect=width / height, nearVal=0.05, farVal=20)

    def frame(self, p_base, quat, q, triangle=None, com_xy=None, target_xy=None, contact=None, p_feet=None,
              view="side"):
        """PIL image of the robot at this pose, overlays drawn on the ground (hidden where the
        robot is in front of them; in the top view the body would hide them all, so not there)."""
        from PIL import Image, ImageDraw
        c = self.client
        R = quat_to_rotation(quat)
        c.resetBasePositionAndOrientation(self.robot, (np.asarray(p_base) + R @ self.com_in_base).tolist(),
                                          list(quat))
        for jid, angle in zip(self.joint_ids, q):
            c.resetJointState(self.robot, jid, float(angle))
        target = [float(p_base[0]), float(p_base[1]), 0.15]
        yaw, pitch, dist = {"side": (30.0, -25.0, 1.3), "top": (0.0, -89.0, 1.4)}.get(view, (30.0, -25.0, 1.3))
        view_m = c.computeViewMatrixFromYawPitchRoll(target, dist, yaw, pitch, 0.0, 2)
        _, _, rgba, depth, _ = c.getCameraImage(self.width, self.height, view_m, self.projection,
                                                renderer=self.pb.ER_TINY_RENDERER)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[:, :, :3]
        depth = np.asarray(depth, dtype=float).reshape(self.height, self.width)
        image = Image.fromarray(np.ascontiguousarray(rgb))
        draw = ImageDraw.Draw(image)
        M = _gl_matrix(self.projection) @ _gl_matrix(view_m)
        z = 0.002  # just above the ground

        def visible_dots(points_xyz, color, radius):
            for x, y, zz in points_xyz:
                clip = M @ np.array([x, y, zz, 1.0])
                if clip[3] <= 0:
                    continue
                ndc = clip[:3] / clip[3]
                u = (ndc[0] + 1) * 0.5 * self.width
                v = (1 - ndc[1]) * 0.5 * self.height
                if not (0 <= u < self.width and 0 <= v < self.height):
                    continue
                d = (ndc[2] + 1) * 0.5  # window depth, as the depth buffer stores it
                if view != "top" and d > depth[int(v), int(u)] + 2e-4:  # hidden behind the robot
                    continue
                draw.ellipse([u - radius, v - radius, u + radius, v + radius], fill=color)

        if triangle is not None and np.all(np.isfinite(triangle)):
            pts = []
            for a, b in zip(triangle, np.roll(triangle, -1, axis=0)):
                for s in np.linspace(0, 1, 60):
                    xy = a + s * (b - a)
                    pts.append((xy[0], xy[1], z))
            visible_dots(pts, (0, 170, 0), 1.2)
        if p_feet is not None and contact is not None:
            visible_dots([(f[0], f[1], z) for f, cn in zip(p_feet, contact) if cn], (20, 20, 20), 3)
        if target_xy is not None and np.all(np.isfinite(target_xy)):
            visible_dots([(target_xy[0], target_xy[1], z)], (0, 90, 255), 4)
        if com_xy is not None:
            visible_dots([(com_xy[0], com_xy[1], z)], (230, 0, 0), 4)
        return image

    def close(self):
        self.client.disconnect()


def render_run(data, out_dir, title="", n_snapshots=4, gif_seconds=4.0, gif_fps=10, width=480, height=360):
    """snapshot_*.png, snapshots.png (side by side) and robot.gif (the last gif_seconds, in real
    time: one frame per 1/gif_fps sim seconds) from ground truth; returns the paths written."""
    from PIL import ImageDraw
    if data.n == 0:
        return []
    renderer = RobotRenderer(width, height)
    paths = []
    try:
        def at(i, view="side"):
            img = renderer.frame(data.p[i], data.quat[i], np.nan_to_num(data.q[i]), data.triangle[i],
                                 data.p[i, :2], data.target[i], data.contact[i], data.p_feet[i], view=view)
            draw = ImageDraw.Draw(img)
            draw.text((6, 4), f"{title}   t = {data.t[i]:.2f} s", fill=(0, 0, 0))
            draw.text((6, 16), "green: support triangle, red: CoM, blue: CoM target, black: stance feet",
                      fill=(0, 0, 0))
            return img

        t0, t1 = data.t[0], data.t[-1]
        shots = []
        for k, ts in enumerate(np.linspace(t0 + 0.25 * (t1 - t0), t1, n_snapshots)):
            i = int(np.searchsorted(data.t, ts - 1e-9).clip(0, data.n - 1))
            path = os.path.join(out_dir, f"snapshot_{k}_t{data.t[i]:05.2f}s.png")
            shots.append(at(i))
            shots[-1].save(path)
            paths.append(path)
        if shots:  # side by side, as the paper's Fig. 7
            from PIL import Image
            strip = Image.new("RGB", (width * len(shots), height), "white")
            for k, shot in enumerate(shots):
                strip.paste(shot, (k * width, 0))
            path = os.path.join(out_dir, "snapshots.png")
            strip.save(path)
            paths.append(path)
        i_top = data.n - 1
        path = os.path.join(out_dir, "snapshot_top.png")
        at(i_top, view="top").save(path)
        paths.append(path)
        span = (t1 - t0) if gif_seconds is None else min(gif_seconds, t1 - t0)
        times = np.arange(t1 - span, t1 + 1e-9, 1.0 / gif_fps)  # real time: one GIF frame per 1/fps sim s
        frames = [at(int(np.searchsorted(data.t, ts - 1e-9).clip(0, data.n - 1))).quantize(colors=128)
                  for ts in times]
        if frames:
            path = os.path.join(out_dir, "robot.gif")
            frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / gif_fps), loop=0)
            paths.append(path)
    finally:
        renderer.close()
    return paths


# ---------------------------------------------------------------- the command

def _json_safe(o):
    if isinstance(o, dict):
        return {k: _json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_safe(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def write_json(path, obj):
    with open(path, "w") as f:
        json.dump(_json_safe(obj), f, indent=2, allow_nan=False)


def resolve_dirs(path):
    """(run_dir, bag_dir) for a run directory (holding bag/) or a bag directory."""
    path = os.path.abspath(path)
    if os.path.isdir(os.path.join(path, "bag")):
        return path, os.path.join(path, "bag")
    parent = os.path.dirname(path)
    if os.path.isfile(os.path.join(parent, "run.json")):
        return parent, path
    return path, path


def report(messages, out_dir, run_info=None, settle_s=DEFAULT_SETTLE_S, plots=True, render=True,
           render_kwargs=None):
    """metrics.json, series.npz, plots and pictures in out_dir from recorded messages; returns the metrics."""
    os.makedirs(out_dir, exist_ok=True)
    data = collect(messages)
    metrics = compute_metrics(data, run_info, settle_s)
    write_json(os.path.join(out_dir, "metrics.json"), metrics)
    ser = series(data, run_info)
    np.savez_compressed(os.path.join(out_dir, "series.npz"), **ser)
    if plots:
        plot_run(data, metrics, ser, out_dir)
    if render:
        render_run(data, out_dir, title=_label(metrics), **(render_kwargs or {}))
    return metrics


def report_dir(path, out_dir=None, settle_s=DEFAULT_SETTLE_S, plots=True, render=True, render_kwargs=None):
    run_dir, bag_dir = resolve_dirs(path)
    return report(read_bag(bag_dir), out_dir or run_dir, load_run_info(run_dir), settle_s, plots, render,
                  render_kwargs)


def format_metrics(m):
    sm, pm = m["stability_margin"], m["support_polygon_margin"]
    mv, cv = m["mean_velocity"], m["commanded_velocity"]
    return "\n".join([
        f"{_label(m)}: {m['duration_s']:.2f} s, fell: {'YES at %.2f s' % m['fell_at_s'] if m['fell'] else 'no'}, "
        f"distance {m['distance_m']:.2f} m",
        f"velocity vx {mv['vx']:+.3f} vy {mv['vy']:+.3f} wz {mv['wz']:+.3f} "
        f"(commanded {cv['vx']:+.2f} {cv['vy']:+.2f} {cv['wz']:+.2f})",
        f"stability margin mean {_fmt(sm['mean_m'], '.4f')} m, positive {_fmt(sm['positive_fraction'], '.1%')}; "
        f"stance polygon {_fmt(pm['mean_m'], '.4f')} m, {_fmt(pm['positive_fraction'], '.1%')}",
        f"mean fz {_fmt(m['mean_fz_N'], '.2f')} N, average power {_fmt(m['average_power_W'], '.2f')} W, "
        f"energy {m['energy_J']:.1f} J, CoT {_fmt(m['cost_of_transport'], '.3f')}",
        f"QP {m['qp']['solves']} solves, {m['qp']['failures']} failures, p50 {_fmt(m['qp']['solve_us_p50'], '.0f')} us, "
        f"p99 {_fmt(m['qp']['solve_us_p99'], '.0f')} us; deadline misses {m['deadline_misses']}"])


def _bag_error():
    try:
        from quad_stability_sim.bag.reader import BagError
    except ImportError:
        return RuntimeError
    return BagError


def main(argv=None):
    parser = argparse.ArgumentParser(prog="quad-stability-report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bag_dir", metavar="BAG_DIR", help="a run directory (holding bag/ and run.json) or a bag")
    parser.add_argument("--out", help="output directory (default: the run directory)")
    parser.add_argument("--settle", type=float, default=DEFAULT_SETTLE_S,
                        help=f"seconds left out at the start of the averages (default {DEFAULT_SETTLE_S})")
    parser.add_argument("--no-plots", action="store_true", help="metrics only, no figures")
    parser.add_argument("--no-render", action="store_true", help="no robot snapshots or GIF")
    args = parser.parse_args(argv)
    if not os.path.exists(args.bag_dir):
        parser.error(f"{args.bag_dir}: no such directory")
    try:
        metrics = report_dir(args.bag_dir, args.out, args.settle, not args.no_plots, not args.no_render)
    except (ValueError, RuntimeError, OSError, _bag_error()) as e:  # one line, not a traceback
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(format_metrics(metrics))
    out = args.out or resolve_dirs(args.bag_dir)[0]
    print(f"written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
