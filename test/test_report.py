"""quad-stability-report on a tiny synthetic recording whose metrics are known by hand:
five control ticks, first as a list of messages in memory, then written to an MCAP bag."""
import json
import math
import os

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry

from quad_stability.kinematics import nominal_joint_positions
from quad_stability.legs import JOINT_NAMES, LEG_NAMES
from quad_stability.nodes import common
from quad_stability.nodes.conversions import FORCE_NAMES, joint_command_msg, joint_state_msg, plan_msg, triangle_markers
from quad_stability_sim import report

DT = 0.002
N = 5
TRIANGLE_IN = np.array([[-0.1, -0.1], [0.2, -0.1], [-0.1, 0.2]])  # CoM (0, 0) is 0.1/sqrt(2) inside
TRIANGLE_OUT = TRIANGLE_IN + [0.2, 0.0]  # CoM is 0.1 outside (left of the edge x = 0.1)
TAU_KFE, QD_KFE = 2.0, 3.0  # the only joint torque and velocity: LF_KFE
KFE = JOINT_NAMES.index("LF_KFE")
# metrics.MINI_CHEETAH_MOTOR by hand: knee gear 9.33, K_t 0.068 N m/A, R 0.173 ohm
JOULE_W = (TAU_KFE / (9.33 * 0.068)) ** 2 * 0.173
YAW_D = 0.1
# The estimator's odom frame is off the world by this (leg-odometry drift): /odom and the
# planner's triangle are published shifted by it; the report carries the triangle back.
ODOM_OFFSET = np.array([0.05, -0.03])


def stamp(k):
    ns = round(k * DT * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def messages(fall=False, odom=True):
    """(topic, type, log_time_ns, raw, msg) of 5 ticks. Ticks 0-2: standing, the CoM inside the
    planner's triangle; ticks 3-4: trot with LF and RH on the ground (the CoM on their diagonal),
    the triangle moved so that the CoM is 0.1 m outside."""
    out = []

    def add(topic, msg, k):
        out.append((topic, type(msg).__name__, round(k * DT * 1e9), None, msg))

    q = nominal_joint_positions()
    for k in range(N):
        st = stamp(k)
        truth = Odometry()
        truth.header.stamp = st
        truth.pose.pose.position.z = 0.1 if (fall and k == 4) else 0.3
        truth.pose.pose.orientation.w = 1.0
        truth.twist.twist.linear.x = 0.25
        add("/ground_truth/odom", truth, k)
        if odom:
            est = Odometry()
            est.header.stamp = st
            est.pose.pose.position.x, est.pose.pose.position.y = ODOM_OFFSET
            est.pose.pose.position.z = truth.pose.pose.position.z
            est.pose.pose.orientation.w = 1.0
            add("/odom", est, k)
        qd = np.zeros(12)
        qd[KFE] = -QD_KFE if k == 1 else QD_KFE  # tick 1 brakes: no mechanical power counted
        tau = np.zeros(12)
        tau[KFE] = TAU_KFE
        add("/joint_states", joint_state_msg(st, q, qd, tau), k)  # the drives' torque over the last tick
        if k < 3:
            gait = joint_state_msg(st, [0.0] * 4, [0.0] * 4, [1.0] * 4, names=LEG_NAMES)  # stand
        else:
            gait = joint_state_msg(st, [0.75, 0.25, 0.75, 0.25], [0.3] * 4, [0.5] * 4, names=LEG_NAMES)
        add("/gait/state", gait, k)
        shift = ODOM_OFFSET if odom else 0.0
        add("/plan/support_triangle", triangle_markers(
            st, (TRIANGLE_IN if k < 3 else TRIANGLE_OUT) + shift, np.zeros(2) + shift), k)
        zeros = np.zeros((4, 3))
        add("/plan/reference", plan_msg(st, (0, 0, 0.315), (0.2, 0, 0), (0, 0, 0), YAW_D, 0.0, zeros, zeros, zeros), k)
        add("/joint_commands", joint_command_msg(st, q, np.zeros(12), tau, np.zeros(12), np.zeros(12)), k)
        f = np.zeros((4, 3))
        if k < 3:
            f[:, 2] = 25.0
        else:
            f[[0, 2], 2] = 50.0
        add("/grf_controller/forces", joint_state_msg(st, effort=f.reshape(-1), names=FORCE_NAMES), k)
        qp = DiagnosticArray(status=[common.diagnostic_status(
            "grf_controller/qp", "quad_stability", 0, "PROXQP_SOLVED",
            {"ok": int(k != 4), "fallback": int(k == 4), "iterations": 3, "solve_time_us": 10.0 * (k + 1),
             "eco": 0})])
        qp.header.stamp = st
        add("/grf_controller/qp", qp, k)
    diag = DiagnosticArray(status=[
        common.diagnostic_status("pybullet_sim", "q", 0, "ok", {"deadline_misses": 3}),
        common.diagnostic_status("gait_scheduler", "q", 0, "ok", {"gait": "trot"}),
        common.diagnostic_status("com_planner", "q", 0, "ok", {"scheme": "none", "cmd_vx": 0.2, "cmd_vy": 0.0,
                                                               "cmd_wz": 0.0})])
    diag.header.stamp = stamp(0)
    add("/diagnostics", diag, 0)
    add("/cmd_vel", Twist(), 0)
    return out


def expected():
    inside = 0.1 / math.sqrt(2.0)
    power = QD_KFE * TAU_KFE + JOULE_W
    energy = DT * (power + JOULE_W + power + power)  # zero-order hold: the last tick adds nothing
    return {
        "stability_margin": {"mean_m": (3 * inside - 2 * 0.1) / 5, "positive_fraction": 0.6, "samples": 5},
        # standing: the stance rectangle's half width l1 + l3 = 0.111 m; trot: on the diagonal, 0
        "support_polygon_margin": {"mean_m": 3 * 0.111 / 5, "positive_fraction": 0.6, "samples": 5},
        "mean_fz_N": (3 * 4 * 25.0 + 2 * 2 * 50.0) / (3 * 4 + 2 * 2),
        "energy_J": energy,
        "average_power_W": energy / (4 * DT),
    }


def check(m):
    e = expected()
    for key in ("stability_margin", "support_polygon_margin"):
        assert m[key]["mean_m"] == pytest.approx(e[key]["mean_m"], abs=1e-9), key
        assert m[key]["positive_fraction"] == pytest.approx(e[key]["positive_fraction"]), key
        assert m[key]["samples"] == e[key]["samples"]
    for key in ("mean_fz_N", "energy_J", "average_power_W"):
        assert m[key] == pytest.approx(e[key], rel=1e-9), key
    assert m["duration_s"] == pytest.approx(4 * DT)
    assert m["fell"] is False and m["fell_at_s"] is None
    assert m["mean_velocity"]["vx"] == pytest.approx(0.25)
    assert m["commanded_velocity"] == pytest.approx({"vx": 0.2, "vy": 0.0, "wz": 0.0})
    assert m["velocity_rmse"]["vx"] == pytest.approx(0.05)
    assert m["orientation_rmse_rad"] == pytest.approx({"roll": 0.0, "pitch": 0.0, "yaw": YAW_D})
    assert m["qp"]["solves"] == 5 and m["qp"]["failures"] == 1 and m["qp"]["fallbacks"] == 1
    assert m["qp"]["solve_us_p50"] == pytest.approx(30.0)
    assert m["deadline_misses"] == 3
    # CoT = P / (m g v) with the mean horizontal speed 0.25 m/s
    assert m["cost_of_transport"] == pytest.approx(e["average_power_W"] / (10.5 * 9.81 * 0.25))


def test_metrics_from_a_message_list_match_the_hand_computation():
    data = report.collect(messages())
    assert data.n == N
    assert data.contact.tolist() == [[True] * 4] * 3 + [[True, False, True, False]] * 2
    m = report.compute_metrics(data, settle_s=0.0)
    check(m)
    # without run.json the condition comes from /diagnostics and /grf_controller/qp
    assert (m["gait"], m["scheme"], m["eco"]) == ("trot", "none", False)


def test_the_triangle_is_carried_from_the_estimators_frame_into_the_world():
    with_odom = report.compute_metrics(report.collect(messages()), settle_s=0.0)
    without = report.compute_metrics(report.collect(messages(odom=False)), settle_s=0.0)
    assert with_odom["stability_margin"] == pytest.approx(without["stability_margin"])
    assert with_odom["estimation_drift_m"]["end"] == pytest.approx(math.hypot(*ODOM_OFFSET))
    # uncorrected: the CoM (0, 0) against the shifted triangles is 0.05 m inside, then 0.15 m outside
    assert with_odom["stability_margin_odom"]["mean_m"] == pytest.approx((3 * 0.05 - 2 * 0.15) / 5)
    assert without["triangle_frame"] == "odom" and without["estimation_drift_m"] is None


def test_run_json_gives_the_condition_and_the_command():
    info = {"gait": "walk", "scheme": "synchronous", "eco": True, "seed": 4,
            "command": {"vx": 0.25, "vy": 0.0, "wz": 0.0}, "real_time_factor": 0.5}
    m = report.compute_metrics(report.collect(messages()), info, settle_s=0.0)
    assert (m["gait"], m["scheme"], m["eco"], m["seed"]) == ("walk", "synchronous", True, 4)
    assert m["velocity_rmse"]["vx"] == pytest.approx(0.0)
    assert m["real_time_factor"] == 0.5


def test_a_fall_ends_the_averages_at_the_fall():
    m = report.compute_metrics(report.collect(messages(fall=True)), settle_s=0.0)
    assert m["fell"] is True and m["fell_at_s"] == pytest.approx(4 * DT)


def test_the_settling_time_is_left_out():
    m = report.compute_metrics(report.collect(messages()), settle_s=3 * DT)
    assert m["window"]["ticks"] == 2
    assert m["stability_margin"]["mean_m"] == pytest.approx(-0.1)


def test_a_recording_without_the_controller_streams_is_refused():
    msgs = [m for m in messages() if m[0] != "/joint_commands"]
    with pytest.raises(ValueError, match="/joint_commands"):
        report.collect(msgs)


def write_bag(bag_dir):
    from rclpy.serialization import serialize_message
    from quad_stability_sim.bag.recorder import BagWriter
    types = {"Odometry": "nav_msgs/msg/Odometry", "JointState": "sensor_msgs/msg/JointState",
             "MarkerArray": "visualization_msgs/msg/MarkerArray",
             "JointTrajectory": "trajectory_msgs/msg/JointTrajectory",
             "DiagnosticArray": "diagnostic_msgs/msg/DiagnosticArray", "Twist": "geometry_msgs/msg/Twist",
             "JointCommand": "quad_stability_msgs/msg/JointCommand"}
    with BagWriter(bag_dir) as writer:
        for topic, type_name, log_ns, _, msg in messages():
            writer.add_topic(topic, types[type_name])
            writer.write(topic, log_ns, serialize_message(msg))


def test_the_report_cli_on_a_recorded_bag_gives_the_hand_computed_values(tmp_path, capsys):
    bag = tmp_path / "bag"
    write_bag(str(bag))
    out = tmp_path / "report"
    assert report.main([str(bag), "--out", str(out), "--settle", "0", "--no-render"]) == 0
    assert "stability margin mean" in capsys.readouterr().out
    with open(out / "metrics.json") as f:
        check(json.load(f))
    for name in ("fig04_com_velocity.png", "fig08_rf_grf_torques.png", "fig09_rf_joint_tracking.png",
                 "fig11_com_orientation.png", "fig12_orientation_errors.png", "fig13_stability_margin.png",
                 "fig14_power.png", "series.npz"):
        assert (out / name).stat().st_size > 0, name
    with np.load(out / "series.npz") as s:
        assert s["stability_margin"][3] == pytest.approx(-0.1)


def test_the_report_cli_says_what_is_wrong_in_one_line(tmp_path, capsys):
    assert report.main([str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error:") and err.count("\n") == 1


def test_pictures_of_the_robot_are_rendered_headless(tmp_path):
    paths = report.render_run(report.collect(messages()), str(tmp_path), "test", n_snapshots=2, width=160, height=120)
    names = sorted(os.path.basename(p) for p in paths)
    assert "robot.gif" in names and "snapshots.png" in names and "snapshot_top.png" in names
    from PIL import Image
    with Image.open(tmp_path / "snapshots.png") as img:
        assert img.size == (320, 120)
        pixels = np.asarray(img.convert("RGB"))
    assert pixels.std() > 5  # not a blank frame
    # the support triangle (green) is drawn on the ground
    green = (pixels[:, :, 1] > 150) & (pixels[:, :, 0] < 60) & (pixels[:, :, 2] < 60)
    assert green.sum() > 5


def test_the_torque_of_a_tick_is_what_the_next_joint_states_report():
    """/joint_states k+1 carries the drives' mean torque over tick k -> k+1: the report pairs it
    with tick k (the last tick keeps its own)."""
    msgs = []
    for kind, type_name, log_ns, raw, msg in messages():
        if kind == "/joint_states":
            k = round(common.stamp_ns(msg.header.stamp) / (DT * 1e9))
            msg = joint_state_msg(msg.header.stamp, msg.position, msg.velocity, np.full(12, float(k)))
        msgs.append((kind, type_name, log_ns, raw, msg))
    data = report.collect(msgs)
    np.testing.assert_array_equal(data.tau[:, 0], [min(k + 1, data.n - 1) for k in range(data.n)])
    np.testing.assert_array_equal(data.tau_fb, data.tau - data.tau_ff)


def test_a_swing_legs_foothold_is_its_desired_foot_at_touch_down():
    contact = np.array([[True, True], [False, True], [False, True], [True, True], [False, False]])
    p_feet_d = np.arange(5 * 2 * 3, dtype=float).reshape(5, 2, 3)
    holds = report.footholds_at_touch_down(contact, p_feet_d)
    assert np.array_equal(holds[1, 0], p_feet_d[3, 0]) and np.array_equal(holds[2, 0], p_feet_d[3, 0])
    assert np.isnan(holds[0, 0]).all() and np.isnan(holds[3]).all()  # stance ticks: none
    assert np.isnan(holds[4]).all()  # a swing the recording does not see end


def walk_messages():
    """messages() with a walk instead of the trot at ticks 3-4 and a touch-down at tick 4: RH swings
    at tick 3 (its desired foot at tick 4, (-0.1, -0.1) in the world, is its foothold), RF lifts off
    next; the simulator's contact forces 24 N per foot."""
    out = []
    for item in messages():
        topic, k = item[0], round(item[2] / (DT * 1e9))
        if topic == "/gait/state" and k >= 3:
            # period 1, duty 0.75: RH at phase 0.1 swings (until 0.25), RF at 0.8 lifts off next;
            # at tick 4 every leg stands (RH at phase 0.25)
            ph = [0.55, 0.8, 0.1, 0.3] if k == 3 else [0.56, 0.81, 0.25, 0.31]
            item = item[:4] + (joint_state_msg(stamp(k), ph, [1.0] * 4, [0.75] * 4, names=LEG_NAMES),)
        if topic == "/plan/reference":
            feet = np.zeros((4, 3))
            feet[2, :2] = np.array([-0.1, -0.1]) + ODOM_OFFSET  # in odom
            item = item[:4] + (plan_msg(stamp(k), (0, 0, 0.315), (0.2, 0, 0), (0, 0, 0), YAW_D, 0.0, feet,
                                        np.zeros((4, 3)), np.zeros((4, 3))),)
        out.append(item)
    for k in range(N):
        out.append(("/ground_truth/foot_forces", "JointState", round(k * DT * 1e9), None,
                    joint_state_msg(stamp(k), effort=[24.0] * 4, names=LEG_NAMES)))
    return out


def test_the_papers_margin_is_against_the_real_feet_and_the_planned_foothold():
    data = report.collect(walk_messages())
    assert data.contact[3].tolist() == [True, True, False, True]
    assert data.feet_triangle[3] == pytest.approx(np.array(
        [data.p_feet[3, 0, :2], [-0.1, -0.1], data.p_feet[3, 3, :2]]), abs=1e-12)  # LF, RH's foothold, LH
    m = report.compute_metrics(data, settle_s=0.0)
    # by hand: the CoM (0, 0) is inside LF, (-0.1, -0.1), LH; the margin is its distance to the
    # nearest of the three edges (lines through each pair of vertices)
    tri = [data.p_feet[3, 0, :2], np.array([-0.1, -0.1]), data.p_feet[3, 3, :2]]
    margin3 = min(abs((b - a)[0] * a[1] - (b - a)[1] * a[0]) / np.linalg.norm(b - a)
                  for a, b in zip(tri, tri[1:] + tri[:1]))
    feet = m["stability_margin_feet"]
    assert feet["samples"] == N
    per_tick = report.margins_per_tick(data)[3]
    assert per_tick[3] == pytest.approx(margin3, abs=1e-9)
    assert feet["mean_m"] == pytest.approx(np.mean(per_tick), abs=1e-12)
    assert m["mean_fz_realized_N"] == pytest.approx(24.0)
    assert m["mean_fz_commanded_N"] == pytest.approx(m["mean_fz_N"])


def test_gait_messages_of_several_ticks_give_the_same_run_as_one_message_a_tick():
    """The gait scheduler sends the next ticks' schedule in one /gait/state message (tick i at the
    stamp plus i control periods; conversions.gait_names): the report reads each tick of it."""
    from quad_stability.nodes.conversions import gait_msg, gait_ticks
    per_tick = messages()
    gait = [m for m in per_tick if m[0] == "/gait/state"]
    blocks = []
    for first, last in ((0, 2), (3, 4)):  # ticks 0-2 in one message, 3-4 in another
        ticks = [gait_ticks(m[-1])[0] for m in gait[first:last + 1]]
        msg = gait_msg(stamp(first), *(np.array([t[i] for t in ticks]) for i in range(3)))
        blocks.append(("/gait/state", "JointState", round(first * DT * 1e9), None, msg))
    grouped = [m for m in per_tick if m[0] != "/gait/state"] + blocks
    a, b = report.collect(per_tick), report.collect(grouped)
    assert b.n == a.n == N
    for field in ("phase", "period", "duty", "contact"):
        np.testing.assert_array_equal(getattr(b, field), getattr(a, field))
