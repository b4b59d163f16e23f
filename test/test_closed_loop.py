"""The whole robot closed loop through the ROS nodes: the simulator and the four
controller nodes in this process on one executor, lockstep, sim time.

Every run uses config/tuned.yaml (the paper's parameters with the changes the
simulation needs, each explained there).
"""
import math

import numpy as np
import pytest

from quad_stability_sim.monitor import CommandStep
from quad_stability_sim.stack import InProcessStack

HEIGHT_M = 0.315
HEIGHT_BOUNDS_M = (0.25, 0.37)  # "no fall": the base stays in this band ...
MAX_TILT_RAD = 0.35  # ... and tilts less than this, the whole run


def run(schedule, duration_s, **kwargs):
    with InProcessStack(schedule=schedule, **kwargs) as stack:
        summary = stack.run(duration_s)
        samples = np.array(stack.monitor.samples)
        diagnostics = dict(stack.monitor.diagnostics)
    return summary, samples, diagnostics


def assert_upright(summary, samples):
    assert not summary["fell"], f"fell at {summary['fell_at_s']} s"
    assert summary["sim_time_s"] >= 0.0
    z, tilt = samples[:, 3], samples[:, 8]
    assert HEIGHT_BOUNDS_M[0] < z.min() and z.max() < HEIGHT_BOUNDS_M[1], (z.min(), z.max())
    assert tilt.max() < MAX_TILT_RAD, tilt.max()


def test_stands_at_the_paper_height():
    summary, samples, _ = run([], 5.0)
    assert summary["sim_time_s"] == pytest.approx(5.0, abs=0.01)
    assert_upright(summary, samples)
    settled = samples[samples[:, 0] > 0.5]
    assert np.all(np.abs(settled[:, 3] - HEIGHT_M) < 0.01), (settled[:, 3].min(), settled[:, 3].max())
    assert summary["distance_m"] < 0.02


# Through the nodes, two commands per gait; every direction alone, and tracking to 2 %, are
# test_tracking's (the ROS-free loop, the same core objects), command changes test_joystick's.
RUN_S = 6.0  # the mean velocity is taken from 1 s on: five walk cycles, twenty trot cycles


@pytest.mark.parametrize("gait,vx", [("walk", 0.2), ("trot", 0.4)])
def test_walks_and_trots_forward(gait, vx):
    summary, samples, _ = run([CommandStep(0.0, vx, 0.0, 0.0, gait)], RUN_S)
    assert_upright(summary, samples)
    measured = summary["mean_velocity"]
    assert measured["vx"] == pytest.approx(vx, rel=0.03)  # measured within 1 % (docs/measured.md)
    assert abs(measured["vy"]) < 0.03  # small lateral drift
    assert abs(samples[-1, 2]) < 0.1  # m sideways after 6 s


@pytest.mark.parametrize("gait,cmd", [("walk", (0.2, 0.1, 0.1)), ("trot", (0.4, 0.2, 0.2))])
def test_the_eq27_command_is_tracked(gait, cmd):
    summary, samples, _ = run([CommandStep(0.0, *cmd, gait)], RUN_S)
    assert_upright(summary, samples)
    measured = summary["mean_velocity"]
    for name, commanded in zip(("vx", "vy", "wz"), cmd):
        # the walk's vy settles over 4 s (test_tracking), and the mean starts at 1 s
        assert measured[name] == pytest.approx(commanded, rel=0.08), (name, measured)


def test_command_timeout_brings_it_to_a_stand():
    # walk for 3 s, then nothing: after cmd_timeout_s (0.5 s) it ramps down and stands
    schedule = [CommandStep(0.0, 0.2, 0.0, 0.0, "walk")]
    with InProcessStack(schedule=schedule) as stack:
        stack.run(3.0)
        stack.monitor.schedule = []  # the commander falls silent
        summary = stack.run(6.0)
        samples = np.array(stack.monitor.samples)
        gait_diag = stack.monitor.diagnostics["gait_scheduler"]
    assert_upright(summary, samples)
    assert gait_diag["gait"] == "stand" and gait_diag["cmd_vel_timeout"] == "True"
    late = samples[samples[:, 0] > 5.0]
    assert np.all(np.hypot(late[:, 5], late[:, 6]) < 0.05)  # standing still, balanced


def test_nan_command_is_ignored():
    schedule = [CommandStep(0.0, 0.2, 0.0, 0.0, "walk"), CommandStep(2.0, math.nan, 0.0, 0.0)]
    summary, samples, _ = run(schedule, 4.0)
    assert_upright(summary, samples)
    # the last valid command goes on until cmd_timeout_s, then the robot stops: it never
    # took the NaN; it moved forward in the NaN phase only while the timeout ran
    assert samples[-1, 1] > 0.2


def test_gait_switch_from_walk_to_trot_while_walking():
    schedule = [CommandStep(0.0, 0.2, 0.0, 0.0, "walk"), CommandStep(4.0, 0.2, 0.0, 0.0, "trot")]
    with InProcessStack(schedule=schedule) as stack:
        summary = stack.run(9.0)
        samples = np.array(stack.monitor.samples)
        gait = stack.nodes["gait_scheduler"].scheduler.current
    assert_upright(summary, samples)
    assert samples[:, 8].max() < 0.2  # rad: it stops, stands and starts again (0.51 before it did)
    assert gait == "trot"
    assert summary["segments"][1]["mean_velocity"]["vx"] == pytest.approx(0.2, rel=0.25)


def test_gait_switch_from_trot_to_walk_while_trotting():
    schedule = [CommandStep(0.0, 0.2, 0.0, 0.0, "trot"), CommandStep(4.0, 0.1, 0.0, 0.0, "walk")]
    with InProcessStack(schedule=schedule) as stack:
        summary = stack.run(9.0)
        samples = np.array(stack.monitor.samples)
        gait = stack.nodes["gait_scheduler"].scheduler.current
    print("trot -> walk:", [seg["mean_velocity"] for seg in summary["segments"]], "max tilt", samples[:, 8].max())
    assert_upright(summary, samples)
    assert gait == "walk"
    assert samples[:, 8].max() < 0.1  # rad (measured 0.038)
    # measured 0.201 and 0.0989 (0.210 and 0.1085 before the estimator's fixes, docs/measured.md)
    assert summary["segments"][0]["mean_velocity"]["vx"] == pytest.approx(0.2, rel=0.05)
    assert summary["segments"][1]["mean_velocity"]["vx"] == pytest.approx(0.1, rel=0.05)


def test_stale_state_puts_the_controller_in_safe_mode():
    # without the estimator there is no /odom: the controller must say so and damp
    nodes = ["pybullet_sim", "gait_scheduler", "com_planner", "grf_controller"]
    # nothing answers the first ticks (no state, no command): a short lockstep timeout
    # lets the simulator go on until the controller's watchdog takes over
    overrides = {"pybullet_sim": {"lockstep_timeout_s": 0.01, "startup_timeout_s": 0.0}}
    with InProcessStack(schedule=[CommandStep(0.0, 0.2, 0.0, 0.0, "walk")], nodes=nodes,
                        overrides=overrides) as stack:
        stack.run(1.0, stop_on_fall=False)
        controller = stack.nodes["grf_controller"]
        assert controller.safe_mode and "/odom" in controller.safe_reason
        assert controller.counts["safe_ticks"] > 0
        sim = stack.nodes["pybullet_sim"]
        tau = sim.backend.read_sensors().tau_applied
        assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= sim.backend.torque_limits)
        assert stack.monitor.sim_time_s >= 1.0
        # once safe, the controller answers every tick: the simulator no longer waits
        misses = sim.deadline_misses
        stack.run(1.5, stop_on_fall=False)
        assert sim.deadline_misses == misses


def test_the_ros_free_closed_loop_trots_like_the_nodes():
    """quad_stability_sim.closed_loop runs the same core objects without ROS (the tuning tool)."""
    from quad_stability.paths import share_path
    from quad_stability.rotations import quat_to_rotation
    from quad_stability_sim.closed_loop import ClosedLoop

    loop = ClosedLoop(share_path("config", "tuned.yaml"), overrides={"gait_scheduler": {"gait": "trot"}})
    loop.gait = "trot"
    try:
        v_base = []
        while loop.t < 4.0:
            loop.command.set(loop.t, 0.4, 0.0, 0.0)
            loop.tick()
            assert not loop.sim.fell()
            truth = loop.sim.ground_truth()
            if loop.t > 1.0:
                v_base.append(quat_to_rotation(truth.quat_base_xyzw).T @ truth.v_base_in_world)
    finally:
        loop.close()
    assert np.mean(v_base, axis=0)[0] == pytest.approx(0.4, rel=0.2)


def test_the_eco_off_baseline_at_the_smallest_regularisation_solves_every_tick_of_a_walk():
    """The QP without ECO (delta = 0) is singular but for its regulariser; warm-started tick after
    tick in a walk, ProxQP hits the controller's iteration bound unless the regulariser is large
    enough and the tolerance not too tight (docs/paper-notes.md: at eps_abs 1e-9 the walk missed
    10-11 of 5000 ticks at 1e-4 with the experiments' noise; at 1e-7 none, at most 13 inner
    iterations). params.py's lower bound is that smallest value: every tick solves."""
    from quad_stability.metrics import MetricsAccumulator
    from quad_stability.params import GRF_CONTROLLER
    from quad_stability.paths import share_path
    from quad_stability_sim.closed_loop import ClosedLoop

    reg = next(p for p in GRF_CONTROLLER if p.name == "qp_regularization").low
    loop = ClosedLoop(share_path("config", "tuned.yaml"),
                      overrides={"gait_scheduler": {"gait": "walk"},
                                 "grf_controller": {"eco": False, "qp_regularization": reg}})
    acc = MetricsAccumulator(loop.p["grf_controller"]["mass_kg"])
    statuses = []
    try:
        while loop.t < 5.0:
            loop.command.set(loop.t, 0.2, 0.0, 0.0)
            est, plan, out = loop.tick()
            statuses.append(out.qp.status)
            assert not loop.sim.fell()
            if loop.t > 1.0:
                loop.add_metrics(acc, est, plan, out)
    finally:
        loop.close()
    assert statuses.count("PROXQP_SOLVED") == len(statuses), {s: statuses.count(s) for s in set(statuses)}
    # The paper's metrics from the ROS-free loop: three feet stand at every tick (duty 0.75, one
    # swings), so the simulator's contact forces per stance foot average m g / 3, as the QP's do
    m = acc.summary()
    weight_per_foot = loop.p["grf_controller"]["mass_kg"] * 9.81 / 3
    assert m["mean_fz_realized_N"] == pytest.approx(weight_per_foot, rel=0.05)
    assert m["mean_fz_commanded_N"] == pytest.approx(weight_per_foot, rel=0.05)
    assert m["stability_margin_feet"]["samples"] == m["ticks"]  # every tick has its triangle
    assert 0.0 <= m["internal_force_mean_N"] < 2.0
