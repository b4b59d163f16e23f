"""Smoke test of the benchmark suite (benchmarks/): the QP comparison on a few
hundred captured problems, the keys of benchmarks.json, the pass-through nodes
of the ceiling run (an in-process stack of them, on $ROS_DOMAIN_ID), the
listener's stamp parser, the /proc CPU parser and the deadline judge. A few
seconds; the suite itself is `python benchmarks/run.py --out DIR`."""
import importlib.util
import time
import sys
from pathlib import Path

import numpy as np
import pytest

from quad_stability.nodes import common

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.append(str(BENCHMARKS))  # the scripts import each other by name (bench_common, qp_compare)
import qp_compare  # noqa: E402


def _load(name, file):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bench_run = _load("benchmarks_run", "run.py")
stack_worker = _load("stack_worker", "stack_worker.py")

REQUIRED_KEYS = ("qp", "lockstep_rtf_inprocess", "lockstep_rtf_multiprocess", "realtime_deadline_miss_fraction",
                 "grf_tick_us_p99", "report_seconds_per_60s_bag", "stack_rss_mb", "nodes",
                 "latency_joint_states_to_commands", "report_bag_seconds", "goals",
                 # the real-time issue's
                 "ceiling_rtf_multiprocess", "ceiling_rtf_inprocess", "lockstep_rtf_share_of_ceiling",
                 "lockstep_rtf_inprocess_share_of_ceiling", "realtime_soak_miss_fraction", "realtime_soak_fell",
                 "realtime_soak_rtf", "realtime_soak_duration_s", "realtime_soak", "cpu_us_per_tick_all_nodes",
                 "cpu_us_per_tick", "ceiling_cpu_us_per_tick_all_nodes", "grf_tick_cpu_us_p99",
                 # what the messages alone cost
                 "message_cpu_us_per_publish", "message_cpu_us_per_delivery", "messages_per_tick",
                 "messages_cpu_us_per_tick", "cpu_us_per_tick_available")
REQUIRED_QP_KEYS = ("proxsuite_us_p50", "proxsuite_us_p99", "quadprog_us_p50", "osqp_us_p50", "max_solution_diff")


@pytest.fixture(scope="module")
def captured_trot():
    return qp_compare.capture("trot", 0.6)  # 300 ticks, two- and four-leg stances


def test_the_three_solvers_agree_on_captured_problems(captured_trot):
    assert len(captured_trot.problems) == 300
    assert captured_trot.fell_at_s is None
    figures = qp_compare.compare([captured_trot])
    for key in REQUIRED_QP_KEYS:
        assert figures[key] is not None, key
    for solver in ("proxsuite", "quadprog", "osqp"):
        assert figures[f"{solver}_failures"] == 0
        assert figures[f"{solver}_constraint_violation_max_N"] < 1e-6
    assert figures["max_diff_proxsuite_vs_quadprog_N"] < 1e-5  # both solve to 1e-9
    assert figures["max_solution_diff"] < 1e-3  # OSQP to 1e-6, polished
    # the replay reproduces what the controller solved in the run
    assert figures["proxsuite_replay_vs_in_run_max_diff_N"] < 1e-5


def test_captured_problems_are_the_controllers(captured_trot):
    p = captured_trot.problems[-1]
    assert np.allclose(p.H, p.H.T)
    assert np.all(np.linalg.eigvalsh(p.H) > 0)
    swing = np.repeat(~np.array(p.contact), 3)
    assert np.all(p.l_box[swing] == 0) and np.all(p.u_box[swing] == 0)


RUNS = ("node_timing", "inprocess_rtf", "ceiling_inprocess", "multiprocess_lockstep", "ceiling_multiprocess",
        "multiprocess_realtime", "realtime_soak", "inprocess_realtime", "bag_record", "report", "message_cost")


def test_benchmarks_json_has_its_keys_even_when_runs_failed():
    failed = {"error": "exit code 1"}
    runs = {k: dict(failed) for k in RUNS}
    bench = bench_run.collect(runs, {k: None for k in REQUIRED_QP_KEYS})
    for key in REQUIRED_KEYS:
        assert key in bench, key
    assert set(bench["nodes"]) == set(bench_run.NODES)
    assert {g["level"] for g in bench["goals"].values()} == {"floor", "target", "earlier"}
    assert all(g["met"] is None for g in bench["goals"].values())  # nothing measured
    bench["machine"] = bench_run.machine_info()
    bench["suite"] = {"quick": True, "total_wall_s": 1.0, "load_average_at_end": None}
    text = bench_run.table(bench)
    assert "goal floor: realtime_soak_miss_fraction < 0.01" in text
    assert "goal target: lockstep_rtf_share_of_ceiling >= 0.6" in text


def test_the_new_figures_come_from_their_runs():
    mpl = {"summary": {"real_time_factor": 0.3}, "cpu_per_tick": {"all_nodes_us": 4000.0,
                                                                  "per_process_us": {"grf_controller": 1500.0}}}
    ceiling = {"summary": {"real_time_factor": 0.6}, "cpu_per_tick": {"all_nodes_us": 2500.0}}
    soak = {"duration_s": 20.0, "record_dir": "/x/bag", "simulator_count": {"miss_fraction": 0.005},
            "summary": {"fell": False, "real_time_factor": 0.97, "segments": [
                {"gait": "walk", "t_start_s": 0.0, "t_end_s": 10.0, "commanded_velocity": {"vx": 0.2, "vy": 0.1, "wz": 0.1},
                 "mean_velocity": {"vx": 0.18, "vy": 0.09, "wz": 0.1}}]},
            "listener": {"arrival_order_check": {"miss_fraction": 0.006}}}
    runs = {k: {} for k in RUNS}
    runs.update(multiprocess_lockstep=mpl, ceiling_multiprocess=ceiling, realtime_soak=soak,
                inprocess_rtf={"real_time_factor": 0.4}, ceiling_inprocess={"real_time_factor": 0.8})
    bench = bench_run.collect(runs, {})
    assert bench["lockstep_rtf_share_of_ceiling"] == pytest.approx(0.5)
    assert bench["lockstep_rtf_inprocess_share_of_ceiling"] == pytest.approx(0.5)
    assert bench["cpu_us_per_tick_all_nodes"] == 4000.0
    assert bench["nodes"]["grf_controller"]["cpu_us_per_tick_multiprocess"] == 1500.0
    assert bench["realtime_soak_miss_fraction"] == 0.005 and bench["realtime_soak_fell"] is False
    assert bench["realtime_soak"]["schedule"][0]["commanded"]["vx"] == 0.2
    assert bench["realtime_soak"]["shortened_by_quick"] is True  # 20 s, not 60
    goals = bench["goals"]
    assert goals["floor: realtime_soak_miss_fraction < 0.01"]["met"] is True
    assert goals["target: realtime_soak_miss_fraction < 0.001"]["met"] is False
    assert goals["floor: realtime_soak_fell == false"]["met"] is True
    assert goals["floor: lockstep_rtf_multiprocess >= 1"]["met"] is False
    assert goals["target: cpu_us_per_tick_all_nodes <= 1500"]["met"] is False


def test_the_messages_cost_per_tick_is_counted_messages_times_their_cost():
    runs = {k: {} for k in RUNS}
    runs["message_cost"] = {"variants": {"stack": {"publish_cpu_us": 100.0, "delivery_cpu_us": 50.0},
                                         "raw": {"publish_cpu_us": 90.0, "delivery_cpu_us": 30.0}}}
    runs["node_timing"] = {"control_rate_hz": 500.0,
                           "messages": {"publishes_per_tick": 8.0, "deliveries_per_tick": 15.0}}
    bench = bench_run.collect(runs, {})
    assert bench["messages_cpu_us_per_tick"] == pytest.approx(8 * 100.0 + 15 * 50.0)
    assert bench["cpu_us_per_tick_available"] == pytest.approx(bench_run.os.cpu_count() * 2000.0)
    bench["machine"] = bench_run.machine_info()
    bench["suite"] = {"quick": True, "total_wall_s": 1.0, "load_average_at_end": None}
    assert "1550 us of the" in bench_run.table(bench)


def test_the_listener_reads_the_stamp_from_cdr_bytes():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    multiprocess_run = _load("benchmarks_multiprocess_run", "multiprocess_run.py")
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 346_000_000
    msg.name = ["LF_HAA"]
    assert common.header_stamp_ns(serialize_message(msg)) == 12_346_000_000
    assert multiprocess_run.message_class("sensor_msgs/msg/JointState") is JointState
    # the command type to come: only its header is read
    command_module = pytest.importorskip("quad_stability_msgs.msg")
    command = command_module.JointCommand()
    command.header.stamp.sec, command.header.stamp.nanosec = 3, 2_000_000
    command.name, command.kp = ["LF_HAA"], [30.0]
    assert common.header_stamp_ns(serialize_message(command)) == 3_002_000_000


def test_cpu_time_is_read_from_a_proc_stat_line():
    from bench_common import CLOCK_TICKS_PER_S, parse_proc_stat_cpu_s, proc_cpu_s

    # a command name with a space and a parenthesis; utime 1234, stime 566 clock ticks
    line = ("4242 (python3 (x) y) S 1 4242 4242 0 -1 4194304 9000 0 0 0 1234 566 0 0 20 0 7 0 12345 "
            "800000000 30000 18446744073709551615 1 1 0 0 0 0 0 16781312 17922 0 0 0 17 1 0 0 0 0 0\n")
    assert parse_proc_stat_cpu_s(line) == pytest.approx(1800 / CLOCK_TICKS_PER_S)
    import os
    assert proc_cpu_s(os.getpid()) >= 0.0
    assert proc_cpu_s(2**22 + 1) is None  # beyond pid_max: no such process


def test_deadlines_are_judged_from_the_arrival_order():
    from bench_common import arrival_order_check

    states = {k: 2.0 * k for k in range(0, 101)}  # /joint_states k at t = 2k
    commands = {k: 2.0 * k + 1.0 for k in range(0, 100)}  # on time: before the next sensors
    commands[30] = 2.0 * 31 + 0.5  # after /joint_states 31: one tick late
    commands[40] = 2.0 * 43 + 0.5  # three ticks late
    del commands[50]  # never came
    del states[61]  # tick 60 cannot be judged
    check = arrival_order_check(states, commands, skip_ticks=10)
    assert check["ticks_checked"] == 89 and check["unjudged"] == 1
    assert check["on_time"] == 86 and check["late"] == 2 and check["missing"] == 1
    assert check["miss_fraction"] == pytest.approx(3 / 89)
    assert check["late_by_ticks_max"] == 3
    assert arrival_order_check({}, {})["miss_fraction"] is None


def test_passthrough_nodes_run_the_real_message_flow_without_computing():
    import passthrough
    from quad_stability_sim.monitor import CommandStep
    from quad_stability_sim.stack import InProcessStack

    stack = InProcessStack(schedule=[CommandStep(0.0, 0.2, 0.1, 0.1, "walk")])
    try:
        for name, node in stack.nodes.items():
            passthrough.apply(name, node)
        messages = stack_worker.MessageCounter(stack, stack.nodes["pybullet_sim"].tick_ns)
        deadline_s = 60.0  # generous: the machine may be shared; a tick takes ~2 ms
        t0 = time.monotonic()
        # to tick 251: the simulator's diagnostics (backend.fell) come every 250 ticks, and tick 0's
        # before the stubs (the simulator is built ready to step, with no start-up re-offer)
        assert stack.spin_until(lambda: stack.nodes["pybullet_sim"].tick >= 251, deadline_s), \
            f"the pass-through stack did not reach tick 251 in {deadline_s:g} s"
        assert time.monotonic() - t0 < deadline_s
        assert stack.nodes["grf_controller"].counts["ticks"] >= 250  # it answered every tick, not in safe mode
        for name, node in stack.nodes.items():
            if name == "state_publisher":  # idle: /tf has no subscriber here, so it takes no /joint_states
                assert node.joints_sub is None and all(stub.calls == 0 for stub in node.passthrough.values())
                continue
            for path, stub in node.passthrough.items():
                assert stub.calls >= 1, f"{name} {path} not called through its stub"
                assert stub.how == "noop" or stub.has_answer
        # the robot does not move: the answers are constant
        assert stack.nodes["pybullet_sim"].backend.step_count == 0
        # every node's messages counted, the monitor's raw subscriptions too
        counted = messages.figures(stack.nodes["pybullet_sim"].tick)
        assert counted["delivered_per_tick"]["/joint_states"] == pytest.approx(3.0, abs=0.1)  # no state publisher
        assert counted["delivered_per_tick"]["/ground_truth/odom"] == pytest.approx(1.0, abs=0.1)
        assert counted["published_per_tick"]["/joint_commands"] == pytest.approx(1.0, abs=0.1)
    finally:
        stack.close()
    with pytest.raises(AttributeError, match="CORES"):
        passthrough.apply("grf_controller", object())
