"""The fault campaign: what the running robot survives, in lockstep, deterministic.

Each test injects one fault into the in-process stack (config/tuned.yaml) and
checks the behaviour the fault table of docs/faults.md promises. Pushes are in
test_push.py, uneven ground in test_terrain.py, random core inputs in
test_properties.py.
"""
import time

import numpy as np
import pytest
import rclpy
from quad_stability_msgs.msg import JointCommand

from quad_stability_sim import experiment
from quad_stability_sim.monitor import CommandStep
from quad_stability_sim.stack import InProcessStack

TROT = [CommandStep(0.0, 0.2, 0.0, 0.0, "trot")]
WALK = [CommandStep(0.0, 0.1, 0.0, 0.0, "walk")]
# a lost controller: the first missed tick waits this long (wall), then the simulator runs on
FAST_MISS = {"lockstep_timeout_s": 0.05}


def kill(stack, name):
    """The node stops answering, as if its process had died (the stack destroys it at the end)."""
    stack.executor.remove_node(stack.nodes[name])


# Mean vx over the run as a share of the command, measured 2026-12-21 (in-process, lockstep):
# walk 0.1 m/s 1.003 (lossy and late joint states) and 1.005 (5x sensor noise); trot 0.2 m/s
# 1.003-1.006 (lossy and late, lost alone, 5x noise, 5 % of the commands lost). Bound: 3 %.
def assert_walked(summary, vx, rel=0.03):
    assert not summary["fell"], f"fell at {summary['fell_at_s']} s"
    assert summary["mean_velocity"]["vx"] == pytest.approx(vx, rel=rel), summary["mean_velocity"]


def test_controller_killed_the_simulator_runs_on_with_damped_motors():
    with InProcessStack(schedule=TROT, overrides={"pybullet_sim": FAST_MISS}) as stack:
        stack.run(1.0)
        estimator, planner, sim = (stack.nodes[n] for n in ("state_estimator", "com_planner", "pybullet_sim"))
        odom_before, plans_before = estimator.published, planner.ticks
        kill(stack, "grf_controller")
        stack.run(1.5, stop_on_fall=False)
        assert stack.monitor.sim_time_s >= 1.5  # nobody commands, the world goes on
        assert sim.damping and sim.deadline_misses > 0
        # one more tick by hand, then one physics step: the drives apply -kd qd of the step's start
        stack.executor.remove_node(sim)
        sim.advance()
        qd = sim.backend.ground_truth().qd
        sim.backend.step()
        np.testing.assert_allclose(sim.backend.read_sensors().tau_applied, -sim.p["motor_damping_kd"] * qd, atol=1e-9)
        # the estimator and the planner keep going on the sensors alone
        assert estimator.published > odom_before + 100 and planner.ticks > plans_before + 100


def test_a_controller_that_was_only_slow_brings_lockstep_back():
    # SingleThreadedExecutor: it takes what queued up for the controller while it was out
    # (EventsExecutor drops the events of a removed node, which a slow process never loses)
    with InProcessStack(schedule=TROT, overrides={"pybullet_sim": FAST_MISS}, executor="single") as stack:
        stack.run(1.0)
        controller, sim = stack.nodes["grf_controller"], stack.nodes["pybullet_sim"]
        stack.executor.remove_node(controller)  # a hiccup longer than lockstep_timeout_s
        assert stack.spin_until(lambda: sim.free_running is not None, 10.0)
        stack.executor.add_node(controller)
        assert stack.spin_until(lambda: sim.free_running is None, 10.0)
        # lockstep again, with the default patience: a 50 ms wall wait is no stall on a loaded machine
        sim.p["lockstep_timeout_s"] = 1.0
        misses = sim.deadline_misses
        summary = stack.run(3.0)
        assert sim.free_running is None and sim.deadline_misses == misses  # lockstep again
        assert not summary["fell"] and summary["sim_time_s"] >= 3.0


@pytest.mark.parametrize("dead,stale_topic", [("state_estimator", "/odom"), ("com_planner", "/plan")])
def test_estimator_or_planner_killed_the_controller_damps(dead, stale_topic):
    with InProcessStack(schedule=TROT, overrides={"pybullet_sim": FAST_MISS}) as stack:
        stack.run(1.0)
        kill(stack, dead)
        stack.run(1.4, stop_on_fall=False)
        controller, sim = stack.nodes["grf_controller"], stack.nodes["pybullet_sim"]
        assert controller.safe_mode and stale_topic in controller.safe_reason, controller.safe_reason
        assert controller.counts["safe_ticks"] > 100
        # the controller answers every tick with damping: the motors follow it, not their own
        assert not sim.damping
        tau = sim.backend.read_sensors().tau_applied
        assert np.all(np.abs(tau) <= sim.backend.torque_limits)


def test_simulator_stall_trips_the_controller_watchdog_and_the_run_goes_on():
    # SingleThreadedExecutor: the stall is the simulator taken off the executor, and rclpy's
    # EventsExecutor loses the events of messages that arrive for a node while it is off
    # (the simulator then stays one command behind); a wait set finds them when it is back
    with InProcessStack(schedule=TROT, executor="single") as stack:
        stack.run(1.0)
        controller = stack.nodes["grf_controller"]
        commands = []
        spy = rclpy.create_node("command_spy", context=stack.context)
        spy.create_subscription(JointCommand, "joint_commands", commands.append, 10)
        stack.executor.add_node(spy)
        sim = stack.nodes["pybullet_sim"]
        stack.executor.remove_node(sim)  # the simulator stops: no clock, no sensors
        # spin the rest until the queued tick is done, then stall for 2.5 timeouts
        end = time.monotonic() + 0.2
        while time.monotonic() < end:
            stack.executor.spin_once(timeout_sec=0.02)
        end = time.monotonic() + 2.5 * controller.p["stall_timeout_s"]
        commands.clear()
        while time.monotonic() < end:
            stack.executor.spin_once(timeout_sec=0.02)
        assert controller.stalled and controller.counts["watchdog_trips"] == 1
        assert len(commands) == 1, "the watchdog sends one damping command"
        damping = commands[0]
        assert np.all(np.array(damping.kp) == 0.0) and np.all(np.array(damping.effort) == 0.0)
        assert np.all(np.array(damping.kd) == controller.p["safe_mode_kd"])
        stack.executor.remove_node(spy)
        spy.destroy_node()
        stack.executor.add_node(sim)
        summary = stack.run(3.0)
        assert not controller.stalled  # cleared by the first input
        assert not summary["fell"] and summary["sim_time_s"] >= 3.0
        assert summary["mean_velocity"]["vx"] == pytest.approx(0.2, rel=0.25)


def test_the_watchdog_sends_nothing_before_the_first_command():
    # start-up under load: tick 0's sensors came, the gait scheduler is not up yet, and the
    # simulator's process then does not run for longer than the stall timeout. A damping command
    # would be stamped tick 0, and a lockstep simulator takes it as tick 0's: the run would then
    # depend on the machine's load (seen in CI as a multi-process run that differed from in-process)
    nodes = ["pybullet_sim", "state_estimator", "com_planner", "grf_controller"]  # no gait scheduler
    with InProcessStack(schedule=WALK, nodes=nodes, executor="single") as stack:
        controller, sim = stack.nodes["grf_controller"], stack.nodes["pybullet_sim"]
        commands = []
        spy = rclpy.create_node("command_spy", context=stack.context)
        spy.create_subscription(JointCommand, "joint_commands", commands.append, 10)
        stack.executor.add_node(spy)
        assert stack.spin_until(lambda: controller.last_input_wall is not None, 10.0), "tick 0 never came"
        stack.executor.remove_node(sim)  # the simulator's process stalls
        end = time.monotonic() + 2.5 * controller.p["stall_timeout_s"]
        while time.monotonic() < end:
            stack.executor.spin_once(timeout_sec=0.02)
        assert controller.counts["watchdog_trips"] == 0 and not controller.stalled
        assert commands == [], "nothing was commanded yet: the watchdog has nothing to hold"
        stack.executor.add_node(sim)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            stack.executor.spin_once(timeout_sec=0.02)
        assert sim.tick == 0, "without a command (no gait state) lockstep stays at tick 0"
        stack.executor.remove_node(spy)
        spy.destroy_node()


@pytest.mark.parametrize("schedule,vx", [(WALK, 0.1), (TROT, 0.2)], ids=["walk", "trot"])
def test_lossy_and_late_joint_states_it_still_walks(schedule, vx):
    # 6 ms (5 ms rounded up to 3 control ticks) late: the drives close the PD on their own encoders,
    # so only the controller's IK and feed-forward see the latency (Table 2's gains as they are)
    faults = {"joint_states_drop_fraction": 0.1, "joint_states_delay_s": 0.005}
    overrides = {"pybullet_sim": faults}
    with InProcessStack(schedule=schedule, overrides=overrides) as stack:
        summary = stack.run(6.0)
        sim = stack.nodes["pybullet_sim"]
        ticks = sim.tick
        assert 0.07 * ticks < sim.dropped_joint_states < 0.13 * ticks
        assert sim.deadline_misses == 0  # no tick stalls on a lost sample
        assert not stack.nodes["grf_controller"].safe_mode
    assert_walked(summary, vx)


def test_lost_joint_states_alone_need_no_retuning():
    overrides = {"pybullet_sim": {"joint_states_drop_fraction": 0.1}}
    with InProcessStack(schedule=TROT, overrides=overrides) as stack:
        summary = stack.run(6.0)
    assert_walked(summary, 0.2)


@pytest.mark.parametrize("schedule,vx", [(WALK, 0.1), (TROT, 0.2)], ids=["walk", "trot"])
def test_five_times_the_sensor_noise_it_still_walks(schedule, vx):
    noise = {name: 5.0 * std for name, std in experiment.NOISE.items()}
    with InProcessStack(schedule=schedule, overrides={"pybullet_sim": dict(noise, seed=3)}) as stack:
        summary = stack.run(6.0)
    assert_walked(summary, vx)


@pytest.mark.parametrize("faults", [{"joint_commands_drop_fraction": 0.05},
                                    {"joint_commands_stall_at_s": 2.0, "joint_commands_stall_s": 0.05}],
                         ids=["5 % of the commands lost", "controller stalled 50 ms"])
def test_late_commands_cost_little_the_drives_hold_their_targets(faults):
    """Lost commands (deterministic in lockstep: the simulator steps on at once): the drives hold the
    last command, PD included, and the trot goes on."""
    with InProcessStack(schedule=TROT, overrides={"pybullet_sim": faults}) as stack:
        summary = stack.run(6.0)
        sim = stack.nodes["pybullet_sim"]
        lost = sim.commands_lost
        assert not sim.damping and sim.deadline_misses == 0
    if "joint_commands_drop_fraction" in faults:
        assert 0.03 * 3000 < lost < 0.07 * 3000
    else:
        assert lost == 25  # 50 ms of 2 ms ticks
    # measured vx over 1-6 s: 0.201 without a fault, 0.174 after the 50 ms stall (the trot stumbles,
    # tilt 0.15 rad; before the estimator's IMU and stance-edge terms 0.193 of 0.211, tilt 0.09)
    assert_walked(summary, 0.2, rel=0.15 if "joint_commands_stall_s" in faults else 0.03)
