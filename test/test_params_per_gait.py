"""Per-gait parameters: `walk.<name>` / `trot.<name>` resolve with the plain value as the
fallback (params.py), the running gait is named from /gait/state alone
(gait_scheduler.gait_name), and the planner and controller nodes and the ROS-free
ClosedLoop run each gait with its own values, the stand with the plain ones."""
import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import JointTrajectory

from quad_stability.gait_scheduler import GaitScheduler, gait_name, patterns_from_params
from quad_stability.kinematics import feet_positions_in_world, nominal_joint_positions
from quad_stability.legs import LEG_NAMES, N_LEGS
from quad_stability.nodes import common
from quad_stability.nodes.com_planner import ComPlannerNode
from quad_stability.nodes.conversions import joint_state_msg, odometry_msg, plan_arrays
from quad_stability.nodes.grf_controller import GrfControllerNode, gait_at
from quad_stability.params import (GAITS, NODE_PARAMS, GaitValues, ParameterError, for_gait, load_yaml,
                                   per_gait_forms, resolve)
from quad_stability_msgs.msg import JointCommand
from test_nodes import SIM_TIME, Driver, qos_of, spin_until, stamp_of

DT = 0.002
SWITCH_AT_S = 0.4  # walking since 0.3 s: the walk ends at the touch-down at 0.55, the trot starts at 1.15
PARAMS_FILE = """
/**/com_planner:
  ros__parameters:
    raibert_k: 0.1
    step_height_m: 0.06
    walk:
      raibert_k: 0.15
      step_height_m: 0.04
      max_vy: 0.15
    trot:
      raibert_k: 0.25
      step_height_m: 0.08
/**/grf_controller:
  ros__parameters:
    kp_swing: [100.0, 100.0, 100.0]
    qp_delta: 10.0
    walk:
      kp_swing: [80.0, 80.0, 80.0]
    trot:
      kp_swing: [120.0, 120.0, 120.0]
      qp_delta: 1.0
"""
EXPECTED = {  # (raibert_k, step_height_m, kp_swing, qp_delta) each gait runs with
    "walk": (0.15, 0.04, 80.0, 10.0), "stand": (0.1, 0.06, 100.0, 10.0), "trot": (0.25, 0.08, 120.0, 1.0)}
SET_AT_S = 0.35  # walking: walk.kp_swing 85 and trot.qp_delta 2 set through the parameter services' path


@pytest.fixture
def params_file(tmp_path):
    path = tmp_path / "per_gait.yaml"
    path.write_text(PARAMS_FILE)
    return str(path)


# -- params.py --

def test_per_gait_values_resolve_with_the_plain_value_as_fallback(params_file):
    planner = resolve("com_planner", load_yaml(params_file, "com_planner"))
    controller = resolve("grf_controller", load_yaml(params_file, "grf_controller"))
    assert planner["walk.raibert_k"] == 0.15 and planner["trot.raibert_k"] == 0.25
    assert planner["walk.stability_margin_m"] is None  # not given: unset
    for gait, (k, h, kp, delta) in EXPECTED.items():
        p, c = for_gait(planner, gait), for_gait(controller, gait)
        assert (p["raibert_k"], p["step_height_m"], c["kp_swing"], c["qp_delta"]) == (k, h, [kp] * 3, delta), gait
        assert p["stability_margin_m"] == 0.05 and c["kp_stance"] == [10.0] * 3  # no per-gait value: the plain one
    # dotted names as overrides (the ClosedLoop's and the experiments' way) mean the same
    assert for_gait(resolve("com_planner", {"trot.raibert_k": 0.3}), "trot")["raibert_k"] == 0.3
    assert for_gait(resolve("com_planner", {"trot.raibert_k": 0.3}), "walk")["raibert_k"] == 0.1
    # a file without per-gait values: every gait runs with the plain ones
    plain = resolve("com_planner", {"raibert_k": 0.2})
    assert all(for_gait(plain, g) == plain for g in ("walk", "trot", "stand", ""))


def test_every_per_gait_form_has_the_plain_ones_type_range_and_live_rule():
    for node in ("com_planner", "grf_controller"):
        plain = {s.name: s for s in NODE_PARAMS[node]}
        forms = per_gait_forms(node)
        assert len(forms) == len(GAITS) * sum(s.per_gait for s in plain.values()) > 5
        for form in forms:
            spec = plain[form.name.split(".", 1)[1]]
            assert form.name == f"{form.gait}.{spec.name}" and spec.per_gait
            assert (form.default, form.low, form.high, form.choices, form.length, form.live) == \
                (spec.default, spec.low, spec.high, spec.choices, spec.length, spec.live)
    assert {s.name for s in NODE_PARAMS["com_planner"] if s.per_gait} == {
        "stability_margin_m", "raibert_k", "com_target_rule", "com_boundary_velocity", "foothold_update", "step_height_m",
        "max_vx", "max_vy", "max_wz"}
    assert {"kp_com", "kd_base", "kp_swing", "kd_stance", "qp_S", "qp_W_leg", "qp_delta", "eco", "fz_max_N"} <= {
        s.name for s in NODE_PARAMS["grf_controller"] if s.per_gait}


def test_a_bad_per_gait_value_gets_the_plain_ones_one_line_error(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("/**/grf_controller:\n  ros__parameters:\n    trot:\n      qp_delta: -1.0\n")
    with pytest.raises(ParameterError) as per_gait:
        resolve("grf_controller", load_yaml(str(path), "grf_controller"))
    with pytest.raises(ParameterError) as plain:
        resolve("grf_controller", {"qp_delta": -1.0})
    assert str(per_gait.value) == str(plain.value).replace("'qp_delta'", "'trot.qp_delta'")
    assert str(per_gait.value) == "grf_controller: parameter 'trot.qp_delta' = -1.0 is invalid: allowed in [0, 1e+06]"
    with pytest.raises(ParameterError, match="'walk.com_target_rule' = 'far' is invalid: allowed one of paper, nearest"):
        resolve("com_planner", {"walk.com_target_rule": "far"})


def test_gait_values_report_a_new_set_only_when_the_gait_s_values_differ():
    values = resolve("com_planner", {"trot.raibert_k": 0.3})
    chosen = GaitValues(values)
    assert chosen.select("stand") is None and chosen.select("walk") is None  # the same values as the plain
    assert chosen.select("trot")["raibert_k"] == 0.3 and chosen.select("trot") is None
    assert chosen.select("stand")["raibert_k"] == 0.1
    values["raibert_k"] = 0.2  # a run-time change of the plain value (the dict updated in place)
    assert chosen.refresh()["raibert_k"] == 0.2 and chosen.select("walk") is None


# -- the gait's name from /gait/state --

def scheduled(gait, until_s, switch_to=None, switch_at_s=SWITCH_AT_S, timing=None):
    """(t, scheduler's gait, wire arrays) of every tick from the initial stand."""
    scheduler = GaitScheduler(patterns_from_params(timing or resolve("gait_scheduler")), gait)
    out = []
    for k in range(round(until_s / DT)):
        t = round(k * DT, 9)
        if switch_to and t >= switch_at_s:
            scheduler.request(switch_to)
        state = scheduler.update(t)
        out.append((t, scheduler.current, scheduler.wire(state)))
    return out


@pytest.mark.parametrize("timing", [None, {"walk_period_s": 0.6, "walk_duty": 0.9, "trot_period_s": 0.25,
                                           "trot_duty": 0.6}], ids=["default", "other_timing"])
def test_the_gait_is_named_from_the_phases_for_walk_trot_stand_and_after_a_switch(timing):
    timing = resolve("gait_scheduler", timing)
    for gait, other in (("walk", "trot"), ("trot", "walk")):
        ticks = scheduled(gait, 2.5, switch_to=other, timing=timing)
        names = [gait_name(*wire) for _, _, wire in ticks]
        assert names == [running for _, running, _ in ticks]
        runs = [n for i, n in enumerate(names) if i == 0 or n != names[i - 1]]
        assert runs == ["stand", gait, "stand", other], runs
    # the controller's real-time path: a gait state carried forward keeps its name
    for t, running, (phase, period, duty) in scheduled("walk", 2.0, switch_to="trot")[::37]:
        moved = gait_at(t + 0.013, (phase, period, duty), round(t * 1e9))
        assert gait_name(moved.phase, period, duty) == running
    assert gait_name([0.1, 0.2, 0.3, 0.4], [1.0] * 4, [0.75] * 4) == ""  # neither pattern: the plain values
    assert gait_name([0.0] * 4, [1.0] * 4, [1.0] * 4) == "stand" == gait_name([0.3] * 4, [0.0] * 4, [0.75] * 4)


# -- the nodes --

def test_nodes_run_the_walk_values_while_walking_and_the_trot_values_after_a_switch(ctx, params_file):
    """The planner and the controller, fed a walk that switches to a trot (the scheduler's
    /gait/state, the robot held standing at the nominal pose): at every tick the values in effect,
    the swing legs' stiffness in /joint_commands and the swing apex in /plan/reference are the
    running gait's; the stand's are the plain ones. A per-gait value set while walking takes
    effect as a plain one does: walk.kp_swing at the next tick, trot.qp_delta when the trot runs."""
    args = ["--ros-args", "--params-file", params_file]
    planner = ComPlannerNode(context=ctx, cli_args=args, parameter_overrides=SIM_TIME)
    controller = GrfControllerNode(context=ctx, cli_args=args, parameter_overrides=SIM_TIME)
    driver = Driver(ctx)
    driver.record("/joint_commands", JointCommand)
    driver.record("/plan/reference", JointTrajectory)
    pubs = {topic: driver.create_publisher(kind, topic, qos_of(topic)) for topic, kind in (
        ("/joint_states", JointState), ("/odom", Odometry), ("/gait/state", JointState), ("/imu/data", Imu))}
    executor = SingleThreadedExecutor(context=ctx)
    for node in (planner, controller, driver):
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: all(pub.get_subscription_count() == 2 - (topic == "/imu/data")
                                                for topic, pub in pubs.items()))
        q, p_com = nominal_joint_positions(), np.array([0.0, 0.0, 0.315])
        foot_z = feet_positions_in_world(p_com, np.eye(3), q)[:, 2]
        apex = {g: [] for g in EXPECTED}
        seen = set()
        for t, running, (phase, period, duty) in scheduled("walk", 1.6, switch_to="trot"):
            stamp = stamp_of(t)
            pubs["/joint_states"].publish(joint_state_msg(stamp, q, np.zeros(12)))
            pubs["/odom"].publish(odometry_msg(stamp, p_com, [0.0, 0.0, 0.0, 1.0], np.zeros(3), np.zeros(3)))
            pubs["/gait/state"].publish(joint_state_msg(stamp, phase, period, duty, names=LEG_NAMES))
            imu = Imu()
            imu.header.stamp = stamp
            imu.orientation.w = 1.0
            pubs["/imu/data"].publish(imu)
            commands, plans = driver.received["/joint_commands"], driver.received["/plan/reference"]
            assert spin_until(executor, lambda: commands and commands[-1].header.stamp == stamp
                              and plans and plans[-1].header.stamp == stamp), t
            if t == SET_AT_S:
                for name, value in (("walk.kp_swing", [85, 85, 85]), ("trot.qp_delta", 2.0)):
                    assert controller.set_parameters([Parameter(name, value=value)])[0].successful
            k, h, kp, delta = EXPECTED[running]
            if t > SET_AT_S:
                kp, delta = {"walk": 85.0, "trot": 120.0, "stand": 100.0}[running], 2.0 if running == "trot" else delta
            assert (planner.planner.raibert_k, planner.planner.step_height) == (k, h), (t, running)
            assert planner.command.limits[1] == {"walk": 0.15}.get(running, 0.4), (t, running)  # /cmd_vel's vy
            assert controller.controller.gains["kp_swing"].tolist() == [kp] * 3, (t, running)
            assert controller.controller.qp.delta == delta, (t, running)
            swinging = np.asarray(phase) < 1.0 - np.asarray(duty)
            kp_sent = np.array(commands[-1].kp).reshape(N_LEGS, 3)
            assert np.all(kp_sent[swinging] == kp) and np.all(kp_sent[~swinging] == 10.0), (t, running)
            apex[running].append(np.max(plan_arrays(plans[-1])[4][swinging, 2] - foot_z[swinging], initial=0.0))
            seen.add(running)
        assert seen == set(EXPECTED)
        # the swing apex (H_sw above the higher end point) is the running gait's step height
        assert max(apex["walk"]) == pytest.approx(0.04, abs=1e-3)
        assert max(apex["trot"]) == pytest.approx(0.08, abs=1e-3)
        assert max(apex["stand"]) == 0.0
    finally:
        for node in (planner, controller, driver):
            node.destroy_node()


def test_a_per_gait_value_changes_at_run_time_as_the_plain_one_and_bad_ones_are_refused(ctx, params_file):
    args = ["--ros-args", "--params-file", params_file]
    node = GrfControllerNode(context=ctx, cli_args=args, parameter_overrides=SIM_TIME)
    try:
        for name in ("kp_swing", "walk.kp_swing"):
            result = node.set_parameters([Parameter(name, value=[-1.0, 100.0, 100.0])])[0]
            assert not result.successful
            assert result.reason == (f"grf_controller: parameter '{name}' = [-1.0, 100.0, 100.0] is invalid: "
                                     "allowed 3 numbers, each in [0, 1000]")
        assert node.set_parameters([Parameter("walk.kp_swing", value=[90, 90, 90])])[0].successful  # integers
        assert list(node.get_parameter("walk.kp_swing").value) == [90.0] * 3  # stored as doubles
        node.apply_parameter_changes()  # between two ticks
        assert node.p["walk.kp_swing"] == [90.0] * 3
        assert node.controller.gains["kp_swing"].tolist() == [100.0] * 3  # no gait yet: the plain values
        # across parameters, within one gait's set: refused naming the gait
        assert node.set_parameters([Parameter("trot.fz_min_N", value=90.0)])[0].successful
        result = node.set_parameters([Parameter("trot.fz_max_N", value=50.0)])[0]
        assert not result.successful and result.reason.startswith("grf_controller: invalid parameters (the trot's)")
        assert "fz_min <= fz_max" in result.reason
        assert node.get_parameter("trot.fz_max_N").type_ == Parameter.Type.NOT_SET  # nothing refused got in
        # unset: declared without a value; unsetting is refused as any invalid value is
        assert node.get_parameter("trot.kp_stance").type_ == Parameter.Type.NOT_SET
        result = node.set_parameters([Parameter("walk.kp_swing")])[0]
        assert not result.successful and "'walk.kp_swing' = None is invalid" in result.reason
    finally:
        node.destroy_node()


def test_a_bad_per_gait_set_stops_the_controller_at_start_up(ctx):
    with pytest.raises(ParameterError, match=r"grf_controller: invalid parameters \(the walk's\): need 0 <= fz_min"):
        GrfControllerNode(context=ctx, parameter_overrides=SIM_TIME + [Parameter("walk.fz_min_N", value=90.0),
                                                                       Parameter("walk.fz_max_N", value=50.0)])
    with pytest.raises(ParameterError) as info:
        GrfControllerNode(context=ctx, parameter_overrides=SIM_TIME + [Parameter("trot.qp_delta", value="abc")])
    assert str(info.value) == "grf_controller: parameter 'trot.qp_delta' = 'abc' is invalid: allowed in [0, 1e+06]"


# -- the ROS-free loop --

def test_the_closed_loop_runs_each_gait_with_its_own_values():
    from quad_stability.paths import share_path
    from quad_stability_sim.closed_loop import ClosedLoop
    overrides = {"gait_scheduler": {"gait": "walk"},
                 "com_planner": {"walk.step_height_m": 0.05, "trot.step_height_m": 0.07, "walk.max_vx": 0.08},
                 "grf_controller": {"walk.kp_swing": [90.0] * 3, "trot.kp_swing": [110.0] * 3}}
    loop = ClosedLoop(share_path("config", "tuned.yaml"), overrides=overrides)
    expected = {"walk": (0.05, 90.0), "stand": (0.06, 100.0), "trot": (0.07, 110.0)}
    seen = set()
    try:
        while loop.t < 1.5 - 1e-9:
            if loop.t >= SWITCH_AT_S:
                loop.gait = "trot"
            loop.command.set(loop.t, 0.1, 0.0, 0.0)
            est, plan, out = loop.tick()
            running = loop.scheduler.current
            h, kp = expected[running]
            assert loop.planner.step_height == h, (loop.t, running)
            assert loop.command.target[0] == (0.08 if running == "walk" else 0.1), (loop.t, running)
            swinging = ~plan.contact
            assert np.all(out.kp.reshape(N_LEGS, 3)[swinging] == kp), (loop.t, running)
            seen.add(running)
        assert seen == set(expected)
        assert loop.sim.ground_truth().p_base_in_world[2] > 0.2  # still up
    finally:
        loop.close()


def test_the_comparison_notes_cite_the_gait_s_own_value():
    from quad_stability_sim.experiment import com_planning, eco
    params = {"grf_controller": {"qp_delta": 10.0, "trot.qp_delta": 1.0, "walk.qp_delta": None},
              "com_planner": {"stability_margin_m": 0.05, "trot.stability_margin_m": 0.03}}
    for gait, delta in (("walk", "10"), ("trot", "1")):
        row = {"metric": "mean_fz_N", "gait": gait, "baseline": "b", "treatment": "t", "change_percent": -1.0,
               "paper_change_percent": -13.42}
        assert f"(delta = {delta}, paper 10)" in eco.why(row, {}, params)
    row = {"metric": "stability_margin.mean_m", "gait": "trot", "baseline": "b", "treatment": "t"}
    assert "a CoM held 0.015 m off it" in com_planning.why(row, {}, params)  # d sin 30, d the trot's 0.03
