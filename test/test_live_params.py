"""Parameters that change live: checked as at start-up, read-only ones refused, the rest applied
between ticks, seen in the simulator's ground truth; and quad-stability-param end to end.

The stack tests run InProcessStack (lockstep, sim time) with a client node on its executor that
calls the nodes' parameter services, as `ros2 param set` would.
"""
import array
import math
import subprocess
import sys

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from quad_stability.gait import GaitPattern
from quad_stability.gait_scheduler import GaitScheduler, patterns_from_params
from quad_stability.nodes.conversions import gait_ticks
from quad_stability.nodes.grf_controller import GrfControllerNode
from quad_stability.params import NODE_PARAMS, READ_ONLY, ParameterError, resolve
from quad_stability_msgs.msg import JointCommand
from quad_stability_sim.monitor import CommandStep
from quad_stability_sim.stack import InProcessStack
import domains
from test_launcher import ros_env

DT = 0.002  # the control period of config/tuned.yaml (500 Hz)


# -- the gait scheduler's new timing (ROS-free) --

def walk_schedule(patterns, until_s, change_at_s, new_patterns, switch_stand_s=0.6):
    """(t, state, wire) of every tick of a walk started from the initial stand; the timing
    changes at change_at_s."""
    scheduler = GaitScheduler(patterns, "walk", switch_stand_s=switch_stand_s)
    out = []
    for k in range(round(until_s / DT) + 1):
        t = round(k * DT, 9)
        if abs(t - change_at_s) < DT / 2:
            scheduler.set_patterns(new_patterns)
        state = scheduler.update(t)
        out.append((t, state, scheduler.wire(state)))
    return out


def test_a_new_walk_period_starts_at_the_next_cycle_boundary_without_a_phase_jump():
    timing = resolve("gait_scheduler", {"walk_period_s": 1.0, "walk_duty": 0.75})
    faster = dict(timing, walk_period_s=0.8)
    ticks = walk_schedule(patterns_from_params(timing), 3.0, 0.8, patterns_from_params(faster))
    # oracle: the walk starts after the 0.3 s stand at t = 0.3; T = 1 s until its cycle boundary
    # after the change (t = 1.3), then T = 0.8 s from there
    starts = np.array(GaitPattern.walk().swing_start)
    for t, state, (_, period, _) in ticks:
        if t < 0.3 - 1e-9:
            continue
        t0, T = (0.3, 1.0) if t < 1.3 - 1e-9 else (1.3, 0.8)
        expected = np.mod((t - t0) / T - starts, 1.0)
        expected[expected > 1.0 - 1e-9] = 0.0  # a rounding error before a lift-off is on it
        gap = np.abs(state.phase - expected)
        assert np.all(np.minimum(gap, 1.0 - gap) < 1e-9), (t, state.phase, expected)
        assert np.all(state.contact == (expected >= 0.25 - 1e-9)), t
        assert period[0] == pytest.approx(T), t


def test_a_new_duty_of_the_running_walk_waits_for_a_touch_down_then_stands():
    timing = resolve("gait_scheduler", {"walk_period_s": 1.0, "walk_duty": 0.75})
    ticks = walk_schedule(patterns_from_params(timing), 3.5, 0.9,
                          patterns_from_params(dict(timing, walk_duty=0.85)), switch_stand_s=0.45)
    duty = {t: wire[2][0] for t, _, wire in ticks}
    contact = {t: state.contact for t, state, _ in ticks}
    # oracle: the walk runs from 0.3 s, a touch-down every 0.25 s (LF at 0.55, RH 0.8, RF 1.05, ...);
    # after the change at 0.9 s the old walk goes on to RF's touch-down, then stands switch_stand_s
    # (0.45 s; the stand it started in lasted 0.3 s)
    stand_from = min(t for t in duty if t > 0.9 and duty[t] == 1.0)
    assert stand_from == pytest.approx(1.05)
    assert not contact[round(stand_from - DT, 9)].all() and contact[stand_from].all()  # a touch-down, no swing cut
    assert all(duty[t] == 0.75 for t in duty if 0.3 <= t < stand_from - 1e-9)
    assert all(duty[t] == 1.0 for t in duty if stand_from <= t < stand_from + 0.45 - 1e-9)
    assert all(duty[t] == 0.85 for t in duty if t >= stand_from + 0.45 + 1e-9)


def test_every_parameter_says_how_it_changes_and_the_core_ones_are_read_only():
    live = {(node, s.name): s.live for node, specs in NODE_PARAMS.items() for s in specs}
    for name in ("control_rate_hz", "mass_kg", "inertia_diag", "physics_rate_hz", "mode", "newest_inputs"):
        assert all(v == READ_ONLY for (node, n), v in live.items() if n == name), name
    for node, name in (("grf_controller", "kp_swing"), ("grf_controller", "qp_S"), ("grf_controller", "qp_delta"),
                       ("com_planner", "body_height_m"), ("com_planner", "stability_margin_m"),
                       ("com_planner", "raibert_k"), ("com_planner", "step_height_m"),
                       ("gait_scheduler", "walk_period_s"), ("grf_controller", "fz_max_N")):
        assert live[node, name] != READ_ONLY, name


def test_a_node_that_does_not_apply_changes_refuses_them():
    """declare_parameters on a plain rclpy Node (not a ParameterNode): every parameter is read-only."""
    from quad_stability.nodes import common
    context = Context()
    context.init()
    try:
        node = Node("gait_scheduler", context=context)
        values = common.declare_parameters(node, "gait_scheduler")
        assert node.describe_parameter("gait").read_only
        assert not node.set_parameters([Parameter("gait", value="trot")])[0].successful
        assert values["gait"] == node.get_parameter("gait").value == "walk"
        node.destroy_node()
    finally:
        context.shutdown()


# -- a running stack --

class ParamCaller(Node):
    """A client of the nodes' parameter services on the stack's executor."""

    def __init__(self, stack):
        super().__init__("param_caller", context=stack.context)
        self.stack = stack
        self.param_clients = {}
        stack.executor.add_node(self)

    def call(self, node, srv, request):
        key = (node, srv.__name__)
        if key not in self.param_clients:
            name = "set_parameters" if srv is SetParameters else "get_parameters"
            self.param_clients[key] = self.create_client(srv, f"/{node}/{name}")
        client = self.param_clients[key]
        assert self.stack.spin_until(client.service_is_ready, 30.0), f"/{node} parameter services"
        future = client.call_async(request)
        assert self.stack.spin_until(future.done, 30.0)
        return future.result()

    def set(self, node, name, value):
        """The SetParametersResult of setting one parameter."""
        msg = Parameter(name, value=value).to_parameter_msg()
        return self.call(node, SetParameters, SetParameters.Request(parameters=[msg])).results[0]

    def get(self, node, name):
        value = self.call(node, GetParameters, GetParameters.Request(names=[name])).values[0]
        value = Parameter.from_parameter_msg(ParameterMsg(name=name, value=value)).value
        return list(value) if isinstance(value, array.array) else value


def tick_of(stamp) -> int:
    return round((stamp.sec * 1_000_000_000 + stamp.nanosec) * 1e-9 / DT)


def startup_reason(name, value) -> str:
    """What the controller says when it is started with this value (the oracle of the run-time reason)."""
    context = Context()
    context.init()
    try:
        with pytest.raises(ParameterError) as info:
            GrfControllerNode(context=context, parameter_overrides=[Parameter(name, value=value)])
        return str(info.value)
    finally:
        context.shutdown()


def test_bad_values_are_refused_with_the_start_up_reason_and_a_gain_takes_effect_at_the_next_tick():
    bad = (("kp_swing", [-1.0, 100.0, 100.0]), ("kp_swing", "abc"), ("qp_delta", "abc"), ("kp_stance", [10.0, 10.0]))
    reasons = [startup_reason(name, value) for name, value in bad]  # before the stack's own grf_controller
    with InProcessStack(gait="stand") as stack:
        caller = ParamCaller(stack)
        kps = {}  # sim tick -> the stance kp the controller commanded
        caller.create_subscription(JointCommand, "/joint_commands",
                                   lambda m: kps.setdefault(tick_of(m.header.stamp), np.array(m.kp)), 100)
        stack.run(0.5)
        controller = stack.nodes["grf_controller"]

        # read-only: refused, whatever the value
        for name, value in (("mass_kg", -5.0), ("mass_kg", "abc"), ("mass_kg", 12.0), ("control_rate_hz", 7)):
            result = caller.set("grf_controller", name, value)
            assert not result.successful, (name, value)
            assert f"'{name}' is read-only" in result.reason and "restart the node" in result.reason
        # a bad value of a live parameter: the reason is the start-up one, word for word
        for (name, value), reason in zip(bad, reasons):
            result = caller.set("grf_controller", name, value)
            assert not result.successful, (name, value)
            assert result.reason == reason
        assert "'kp_swing' = [-1.0, 100.0, 100.0] is invalid: allowed 3 numbers, each in [0, 1000]" in \
            caller.set("grf_controller", "kp_swing", [-1.0, 100.0, 100.0]).reason
        # across parameters: a lower force bound above the upper one
        result = caller.set("grf_controller", "fz_min_N", 90.0)
        assert result.successful
        result = caller.set("grf_controller", "fz_max_N", 50.0)
        assert not result.successful and "fz_min <= fz_max" in result.reason
        assert caller.set("grf_controller", "fz_min_N", 1.0).successful
        # nothing refused got in
        assert caller.get("grf_controller", "mass_kg") == 10.5
        assert caller.get("grf_controller", "kp_swing") == [100.0, 100.0, 100.0]
        assert caller.get("grf_controller", "fz_max_N") == 150.0
        assert controller.controller.mass == 10.5

        # a joint gain, five times larger: from the next tick on the drives get it
        old_kp = controller.p["kp_stance"]
        sent_at = stack.nodes["pybullet_sim"].tick
        assert caller.set("grf_controller", "kp_stance", [60, 60, 60]).successful  # integers are fine
        answered_at = stack.nodes["pybullet_sim"].tick
        assert caller.get("grf_controller", "kp_stance") == [60.0, 60.0, 60.0]  # stored as doubles
        stack.run(answered_at * DT + 0.2)
        assert stack.monitor.fell_at_s is None
        # standing: every joint has the stance gains
        assert all(np.all(kps[k] == old_kp[0]) for k in kps if k < sent_at)
        assert all(np.all(kps[k] == 60.0) for k in kps if k > answered_at), {k: kp[0] for k, kp in kps.items()}
        assert max(kps) > answered_at + 50


def test_a_new_body_height_moves_the_simulated_base_there():
    with InProcessStack(gait="stand") as stack:
        caller = ParamCaller(stack)
        stack.run(1.0)
        heights = lambda t0, t1: [s[3] for s in stack.monitor.samples if t0 <= s[0] <= t1]  # noqa: E731
        before = np.mean(heights(0.7, 1.0))
        assert before == pytest.approx(0.315, abs=0.01)
        result = caller.set("com_planner", "body_height_m", 0.26)
        assert result.successful, result.reason
        t_set = stack.monitor.sim_time_s
        assert not caller.set("com_planner", "body_height_m", 0.5).successful  # out of [0.15, 0.40]
        stack.run(t_set + 1.5)
        assert stack.monitor.fell_at_s is None
        after = heights(t_set + 1.0, t_set + 1.5)  # ground truth, within 1 s of sim time
        assert np.mean(after) == pytest.approx(0.26, abs=0.01) and np.ptp(after) < 0.01, (before, after)


def test_a_new_walk_period_reaches_the_running_walk_at_a_cycle_boundary():
    with InProcessStack(gait="walk", schedule=[CommandStep(0.0, 0.1, 0.0, 0.0)]) as stack:
        caller = ParamCaller(stack)
        gait = {}  # tick -> (LF phase, period)

        def record(msg):  # a message holds the next ticks' schedule
            for i, (phase, period, _) in enumerate(gait_ticks(msg)):
                gait.setdefault(tick_of(msg.header.stamp) + i, (phase[0], period[0]))
        caller.create_subscription(JointState, "/gait/state", record, 100)
        stack.run(1.0)
        assert caller.set("gait_scheduler", "walk_period_s", 0.8).successful
        t_set = stack.monitor.sim_time_s
        stack.run(t_set + 2.5)
        assert stack.monitor.fell_at_s is None
        ticks = sorted(k for k in gait if gait[k][1] > 0)  # walking
        periods = [gait[k][1] for k in ticks]
        switch = next(k for k in ticks if gait[k][1] == pytest.approx(0.8))
        assert switch * DT > t_set and set(periods[:ticks.index(switch)]) == {1.0}
        assert all(p == pytest.approx(0.8) for p in periods[ticks.index(switch):])
        assert gait[switch][0] == pytest.approx(0.0, abs=1e-9)  # LF lifts off: a cycle boundary
        for a, b in zip(ticks, ticks[1:]):  # the phase advances by dt / T every tick (T of the cycle
            step = math.remainder(gait[b][0] - gait[a][0], 1.0)  # under way): no jump
            assert step == pytest.approx((b - a) * DT / gait[a][1], abs=1e-6), (a, b)


# -- quad-stability-param against a node process --

def param_cli(domain, *args, timeout=60):
    return subprocess.run([sys.executable, "-m", "quad_stability_sim.param_cli", "--domain-id", str(domain), *args],
                          env=ros_env(domain), capture_output=True, text=True, timeout=timeout)


def test_the_param_cli_lists_gets_sets_and_refuses_against_a_running_node():
    domain = domains.domain("live_params_cli")
    node = subprocess.Popen([sys.executable, "-c", "import sys; from quad_stability.nodes.grf_controller import main; "
                             "sys.exit(main())"], env=ros_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        listed = param_cli(domain, "--timeout", "30", "list", "grf_controller")
        assert listed.returncode == 0, listed.stderr
        assert {"kp_swing", "mass_kg", "qp_S", "use_sim_time"} <= set(listed.stdout.split())
        done = param_cli(domain, "set", "/grf_controller", "kp_swing", "[60, 60.0, 60]")
        assert done.returncode == 0 and "successful" in done.stdout, done.stderr
        got = param_cli(domain, "get", "grf_controller", "kp_swing")
        assert got.returncode == 0 and got.stdout.strip() == "Double values are: [60.0, 60.0, 60.0]"
        refused = param_cli(domain, "set", "grf_controller", "mass_kg", "-5.0")
        assert refused.returncode == 1 and "'mass_kg' is read-only" in refused.stderr
        refused = param_cli(domain, "set", "grf_controller", "kp_swing", "[-1, 60, 60]")
        assert refused.returncode == 1
        assert "'kp_swing' = [-1, 60, 60] is invalid: allowed 3 numbers, each in [0, 1000]" in refused.stderr
        # a per-gait form: unset until set, then set and refused as the plain name is
        got = param_cli(domain, "get", "grf_controller", "walk.kp_swing")
        assert got.returncode == 0 and got.stdout.strip() == "Parameter not set.", got.stderr
        done = param_cli(domain, "set", "grf_controller", "walk.kp_swing", "[70, 70, 70]")
        assert done.returncode == 0 and "successful" in done.stdout, done.stderr
        got = param_cli(domain, "get", "grf_controller", "walk.kp_swing")
        assert got.returncode == 0 and got.stdout.strip() == "Double values are: [70.0, 70.0, 70.0]"
        refused = param_cli(domain, "set", "grf_controller", "walk.kp_swing", "[-1, 60, 60]")
        assert refused.returncode == 1
        assert "'walk.kp_swing' = [-1, 60, 60] is invalid: allowed 3 numbers, each in [0, 1000]" in refused.stderr
        described = param_cli(domain, "describe", "grf_controller", "walk.kp_swing")
        assert described.returncode == 0 and "The walk's kp_swing; unset: kp_swing's value." in described.stdout
        described = param_cli(domain, "describe", "grf_controller", "control_rate_hz")
        assert described.returncode == 0 and "Read only: true" in described.stdout
        assert param_cli(domain, "get", "grf_controller", "no_such_parameter").returncode == 1
        missing = param_cli(domain, "--timeout", "1", "get", "no_such_node", "kp_swing")
        assert missing.returncode == 2 and "not found" in missing.stderr
        assert param_cli(domain, "set", "grf_controller", "kp_swing").returncode == 2  # no VALUE: usage
    finally:
        node.terminate()
        out, _ = node.communicate(timeout=30)
    assert node.returncode == 0, out
    assert "parameters changed: kp_swing = [60.0, 60.0, 60.0]" in out
    assert "parameters changed: walk.kp_swing = [70.0, 70.0, 70.0]" in out
