"""Smoke test of the benchmark suite (benchmarks/): the QP comparison on a few
hundred captured problems, and the keys of benchmarks.json. No ROS graph, a few
seconds; the suite itself is `python benchmarks/run.py --out DIR`."""
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.append(str(BENCHMARKS))  # the scripts import each other by name (bench_common, qp_compare)
import qp_compare  # noqa: E402


def _load(name, file):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bench_run = _load("benchmarks_run", "run.py")

REQUIRED_KEYS = ("qp", "lockstep_rtf_inprocess", "lockstep_rtf_multiprocess", "realtime_deadline_miss_fraction",
                 "grf_tick_us_p99", "report_seconds_per_60s_bag", "stack_rss_mb", "nodes",
                 "latency_joint_states_to_commands", "report_bag_seconds", "goals")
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


def test_benchmarks_json_has_its_keys_even_when_runs_failed():
    failed = {"error": "exit code 1"}
    runs = {k: dict(failed) for k in ("node_timing", "inprocess_rtf", "multiprocess_lockstep",
                                      "multiprocess_realtime", "inprocess_realtime", "bag_record", "report")}
    bench = bench_run.collect(runs, {k: None for k in REQUIRED_QP_KEYS})
    for key in REQUIRED_KEYS:
        assert key in bench, key
    assert set(bench["nodes"]) == set(bench_run.NODES)
    bench["machine"] = bench_run.machine_info()
    bench["suite"] = {"quick": True, "total_wall_s": 1.0, "load_average_at_end": None}
    assert "goal grf_tick_us_p99" in bench_run.table(bench)


def test_the_listener_reads_the_stamp_from_cdr_bytes():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    multiprocess_run = _load("benchmarks_multiprocess_run", "multiprocess_run.py")
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 346_000_000
    msg.name = ["LF_HAA"]
    stamps = {}
    multiprocess_run.Listener._stamp(serialize_message(msg), stamps)
    assert list(stamps) == [12_346_000_000]


def test_deadlines_are_judged_from_the_applied_torque():
    from bench_common import applied_command_check

    rng = np.random.default_rng(0)
    commands = {k: [rng.normal(size=12)] for k in range(100)}
    applied = {}
    for k in range(1, 101):
        late = k % 10 == 0  # every tenth tick held the command of two ticks before
        applied[k] = commands[k - 1 - (2 if late else 0)][0].copy() if k - 3 >= 0 else np.zeros(12)
    applied[55][3] = 0.0  # a joint past its velocity limit: the motor model cuts it
    commands[70].insert(0, np.zeros(12))  # the watchdog's safe command came first
    applied[80] = rng.normal(size=12)  # the simulator's own damping: no command of any tick
    check = applied_command_check(applied, commands, skip_ticks=10)
    assert check["on_time"] == 81 and check["missed_held_older"] == 8 and check["missed_other"] == 1
    assert check["miss_fraction"] == pytest.approx(9 / 90)
    assert check["held_command_age_ticks_max"] == 2
