"""The executables: `ros2 run` wrappers, quad-stability-launch (separate processes,
a child dying, Ctrl-C) and quad-stability-cmd-vel.

Every ROS process here keeps discovery on this host and gets a domain id of its
own, from the run's reserved block (conftest.py, domains.py).
"""
import ast
import importlib.metadata
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import domains

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "quad_stability"
REQUIRED_SUMMARY_KEYS = ("fell", "distance_m", "mean_velocity", "commanded_velocity", "sim_time_s",
                         "wall_time_s", "real_time_factor")


def domain_id(k: int) -> int:
    """A domain of its own for test k (0-4): conftest.py reserves them."""
    return domains.domain(f"launcher{k}")


def ros_env(domain: int) -> dict:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    return env


def wait_until(condition, timeout_s: float, interval_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(interval_s)
    return condition()


def alive(pid: int) -> bool:
    """True if `pid` runs (a zombie counts as dead)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def setup_py_executables() -> dict:
    """EXECUTABLES of setup.py, read without running setup()."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "EXECUTABLES" for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py has no EXECUTABLES dict")


# -- (a) ros2 run lookup --

@pytest.fixture
def package_prefix(monkeypatch):
    monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        return get_package_prefix(PACKAGE)
    except PackageNotFoundError:
        pytest.skip(f"{PACKAGE} is not installed in {sys.prefix} (scripts/bootstrap.sh or scripts/test.sh installs it)")


def installed_executables() -> dict:
    return {ep.name: ep.value for ep in importlib.metadata.entry_points(group="console_scripts")
            if ep.value.startswith(PACKAGE)}


def test_ros2_run_finds_every_executable(package_prefix):
    installed = installed_executables()
    assert installed == setup_py_executables(), "the installed package is stale: reinstall it (scripts/bootstrap.sh)"
    for exe in installed:
        path = os.path.join(package_prefix, "lib", PACKAGE, exe)
        assert os.path.isfile(path), f"{path} missing"
        assert os.access(path, os.X_OK), f"{path} not executable"


def test_ros2_run_wrapper_runs_the_node_and_rejects_a_bad_parameter(package_prefix):
    wrapper = os.path.join(package_prefix, "lib", PACKAGE, "gait_scheduler")
    if not os.path.isfile(wrapper):
        pytest.skip(f"{wrapper} not installed")
    result = subprocess.run([wrapper, "--ros-args", "-p", "walk_duty:=2.0"], env=ros_env(domain_id(0)),
                            capture_output=True, text=True, timeout=120)
    output = result.stdout + result.stderr
    assert result.returncode == 2, output
    assert "walk_duty" in output and "0.5" in output and "0.95" in output, output


# -- (b)-(d) the launcher --

def node_warnings(log_dir) -> str:
    """The WARN, ERROR and stepping lines of a run's node logs."""
    lines = []
    for log in sorted(log_dir.glob("*.log")):
        lines += [f"{log.stem}: {line}" for line in log.read_text(errors="replace").splitlines()
                  if "[WARN]" in line or "[ERROR]" in line or "stand" in line]
    return "\n".join(lines[:40])


def launcher_argv(*args) -> list:
    return [sys.executable, "-m", "quad_stability_sim.launcher", *args]


def test_launcher_separate_processes_short_run(tmp_path):
    out = tmp_path / "out"
    start = time.monotonic()
    bag = tmp_path / "bag"
    result = subprocess.run(launcher_argv("--duration", "2", "--out", str(out), "--cmd", "0:0.1,0,0,walk",
                                          "--domain-id", str(domain_id(1)), "--record", str(bag), "--progress", "0.2"),
                            env=ros_env(domain_id(1)), cwd=REPO, capture_output=True, text=True, timeout=240)
    wall = time.monotonic() - start
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((out / "summary.json").read_text())
    for key in REQUIRED_SUMMARY_KEYS:
        assert key in summary, f"summary.json lacks {key}"
    assert summary["fell"] is False
    assert summary["sim_time_s"] >= 2.0 - 1e-6
    assert set(summary["mean_velocity"]) == {"vx", "vy", "wz"}
    assert summary["commanded_velocity"] == {"vx": 0.1, "vy": 0.0, "wz": 0.0}
    # lockstep is deterministic: one process per node walks exactly as the in-process stack does,
    # so the multi-process run tracks the command as well as the in-process runs' tests assert
    from quad_stability_sim.monitor import CommandStep
    from quad_stability_sim.stack import InProcessStack
    with InProcessStack(schedule=[CommandStep(0.0, 0.1, 0.0, 0.0, "walk")]) as stack:
        in_process = stack.run(2.0)
    # what breaks lockstep's determinism, said when it does: a missed deadline, a late /cmd_vel
    why = (f"deadline misses {summary['deadline_misses']}, ground-truth samples missed "
           f"{summary['ground_truth_samples_missed']}; node warnings:\n" + node_warnings(out / "logs"))
    for key in ("vx", "vy", "wz"):
        assert summary["mean_velocity"][key] == pytest.approx(in_process["mean_velocity"][key], abs=1e-9), (key, why)
    assert summary["distance_m"] == pytest.approx(in_process["distance_m"], abs=1e-9), why
    assert summary["mean_velocity"]["vx"] > 0.05  # it walked
    assert (out / "logs" / "pybullet_sim.log").exists()
    # --progress 0.2: progress lines, their sim time rising
    progress = re.findall(r"^launcher: t_sim (\d+\.\d) s, wall (\d+\.\d) s, RTF \d+\.\d\d, misses (\d+)$",
                          result.stdout, re.M)
    assert progress, result.stdout
    assert [float(t) for t, _, _ in progress] == sorted(float(t) for t, _, _ in progress)
    # --record: a complete bag of the run, sim-time stamped
    from quad_stability_sim.bag.reader import BagReader
    reader = BagReader(str(bag))
    assert reader.has_summary and not reader.truncated
    counts = reader.topic_counts()
    for topic in ("/joint_states", "/joint_commands", "/odom", "/ground_truth/odom", "/cmd_vel"):
        assert counts.get(topic, 0) > 0, (topic, counts)
    from test_bag import assert_every_tick
    assert assert_every_tick(str(bag)) >= 950  # every tick from the first, of about 1000 (2 s at 500 Hz)
    print(f"2 s launcher run: {wall:.1f} s wall, real-time factor {summary['real_time_factor']:.2f}")


class RunningLauncher:
    """The launcher without --duration, its stdout in a file; always cleaned up."""

    def __init__(self, tmp_path, domain):
        self.log_dir = tmp_path / "logs"
        self.out_path = tmp_path / "launcher.out"
        self.out = open(self.out_path, "w")
        self.proc = subprocess.Popen(launcher_argv("--log-dir", str(self.log_dir), "--cmd", "0:0.1,0,0",
                                                   "--domain-id", str(domain)),
                                     env=ros_env(domain), cwd=REPO, stdout=self.out, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def output(self) -> str:
        return self.out_path.read_text()

    def wait_running(self, timeout_s=180.0):
        assert wait_until(lambda: "sim time advancing" in self.output() or self.proc.poll() is not None,
                          timeout_s), "the simulation did not start:\n" + self.output()
        assert self.proc.poll() is None, self.output()

    def pids(self) -> dict:
        return json.loads((self.log_dir / "pids.json").read_text())

    def close(self):
        pids = self.pids() if (self.log_dir / "pids.json").exists() else {}
        for pid in [self.proc.pid] + list(pids.values()):
            if alive(pid):
                try:
                    os.killpg(pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
        self.proc.wait(timeout=30)
        self.out.close()


@pytest.fixture
def running_launcher(tmp_path, request):
    launcher = RunningLauncher(tmp_path, domain_id(request.param))
    yield launcher
    launcher.close()


@pytest.mark.parametrize("running_launcher", [2], indirect=True)
def test_launcher_stops_everything_when_a_child_dies(running_launcher):
    launcher = running_launcher
    launcher.wait_running()
    pids = launcher.pids()
    assert set(pids) == {"pybullet_sim", "gait_scheduler", "state_estimator", "com_planner", "grf_controller",
                         "state_publisher"}
    os.kill(pids["grf_controller"], signal.SIGKILL)
    rc = launcher.proc.wait(timeout=40)
    output = launcher.output()
    assert rc != 0, output
    assert "grf_controller died" in output, output
    # in the grace time the others went to their safe behaviour: the simulator, without
    # commands, stepped on in real time and its motors went to damping
    sim_log = (launcher.log_dir / "pybullet_sim.log").read_text()
    assert "deadline missed" in sim_log and "MOTORS DAMPING" in sim_log, sim_log[-2000:]
    assert wait_until(lambda: not any(alive(pid) for pid in pids.values()), 5.0), \
        {name: pid for name, pid in pids.items() if alive(pid)}


@pytest.mark.parametrize("running_launcher", [3], indirect=True)
def test_launcher_ctrl_c_stops_everything(running_launcher):
    launcher = running_launcher
    launcher.wait_running()
    pids = launcher.pids()
    launcher.proc.send_signal(signal.SIGINT)
    rc = launcher.proc.wait(timeout=30)
    output = launcher.output()
    assert rc == 0, output
    assert "stopped by SIGINT" in output, output
    assert wait_until(lambda: not any(alive(pid) for pid in pids.values()), 5.0), \
        {name: pid for name, pid in pids.items() if alive(pid)}


# -- (e) quad-stability-cmd-vel --

def cmd_vel_argv(*args) -> list:
    return [sys.executable, "-m", "quad_stability_sim.cmd_vel", *args]


def test_cmd_vel_publishes_once(monkeypatch):
    from geometry_msgs.msg import Twist
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from quad_stability.nodes.common import QOS_COMMAND

    domain = domain_id(4)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    context = Context()
    context.init(domain_id=domain)
    node = Node("cmd_vel_test", context=context)
    received = []
    node.create_subscription(Twist, "cmd_vel", received.append, QOS_COMMAND)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    proc = subprocess.Popen(cmd_vel_argv("0.25", "-0.1", "0.3", "--duration", "0", "--wait", "30",
                                         "--domain-id", str(domain)),
                            env=ros_env(domain), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while not received and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        rc = proc.wait(timeout=30)
        output = proc.stdout.read()
        assert rc == 0, output
        assert len(received) == 1, output
        msg = received[0]
        assert (msg.linear.x, msg.linear.y, msg.angular.z) == (0.25, -0.1, 0.3)
        assert (msg.linear.z, msg.angular.x, msg.angular.y) == (0.0, 0.0, 0.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.shutdown()
        node.destroy_node()
        context.shutdown()


@pytest.mark.parametrize("args", [("nan", "0", "0"), ("0.1", "0", "inf"), ("--sequence", "0:0.1,0,0;1:nan,0,0")])
def test_cmd_vel_rejects_non_finite_numbers(args):
    result = subprocess.run(cmd_vel_argv(*args, "--domain-id", str(domain_id(4))), env=ros_env(domain_id(4)),
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "finite" in lines[0], result.stderr


# -- (f) the demo: its mode, the deadline misses, a stop --

@pytest.fixture
def own_signal_handlers():
    """The demo installs the stop handler in this process: put pytest's back after."""
    from quad_stability.nodes import stopping
    saved = {sig: signal.getsignal(sig) for sig in stopping.SIGNALS}
    stopping.STOP.clear()
    yield stopping
    for sig, handler in saved.items():
        signal.signal(sig, handler)
    stopping.STOP.clear()


def test_demo_runs_in_lockstep_unless_realtime_and_prints_the_deadline_miss_share():
    from quad_stability_sim import demo
    assert demo.launch_args(demo.parse_args([]))[:2] == ["--mode", "lockstep"]
    assert demo.launch_args(demo.parse_args(["--realtime"]))[:2] == ["--mode", "realtime"]
    assert demo.control_rate_hz(str(REPO / "config" / "tuned.yaml")) == 500.0
    line = demo.format_deadline_misses({"sim_time_s": 20.0, "deadline_misses": 250}, 500.0)
    assert line == "deadline misses: 250 of 10000 control ticks (2.5 %)"
    assert "(n/a)" in demo.format_deadline_misses({"sim_time_s": 0.0, "deadline_misses": 0}, 500.0)


def fake_launcher(stop_signal=None):
    """launcher.main's part the demo sees: summary.json, exit code 0; the stop handler called
    as a signal would call it."""
    def main(argv):
        out = argv[argv.index("--out") + 1]
        with open(os.path.join(out, "summary.json"), "w") as f:
            json.dump({"sim_time_s": 1.0, "deadline_misses": 0, "params_file": str(REPO / "config" / "tuned.yaml")}, f)
        if stop_signal is not None:
            signal.raise_signal(stop_signal)
        return 0
    return main


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=lambda s: s.name)
def test_demo_stopped_during_the_run_exits_0_without_a_report(own_signal_handlers, monkeypatch, tmp_path, capsys, sig):
    from quad_stability_sim import demo, report
    monkeypatch.setattr(demo.launcher, "main", fake_launcher(sig))
    monkeypatch.setattr(report, "main", lambda argv: pytest.fail("the report was started"))
    assert demo.main(["--out", str(tmp_path)]) == 0
    assert f"stopped by {sig.name}: no report" in capsys.readouterr().out


def test_demo_stopped_during_the_report_exits_0(own_signal_handlers, monkeypatch, tmp_path, capsys):
    from quad_stability_sim import demo, report
    monkeypatch.setattr(demo.launcher, "main", fake_launcher())
    steps = []

    def slow_report(argv):
        steps.append("started")
        signal.raise_signal(signal.SIGINT)  # the handler raises StopRequested right here
        steps.append("went on")
        return 0

    monkeypatch.setattr(report, "main", slow_report)
    assert demo.main(["--out", str(tmp_path)]) == 0
    assert steps == ["started"]
    assert "stopped by SIGINT: the report" in capsys.readouterr().out


# -- (g) the progress line --

def test_progress_line_format_and_timing():
    from quad_stability_sim.launcher import Progress, format_progress
    assert format_progress(12.0, 10.1, 3) == "t_sim 12.0 s, wall 10.1 s, RTF 1.19, misses 3"
    assert format_progress(0.0, 0.0, 0) == "t_sim 0.0 s, wall 0.0 s, RTF 0.00, misses 0"
    p = Progress(5.0)
    assert p.line(1.0, 4.99, 0) is None  # a run shorter than the interval prints none
    assert p.line(2.0, 5.0, 0) == "t_sim 2.0 s, wall 5.0 s, RTF 0.40, misses 0"
    assert p.line(2.1, 5.2, 0) is None and p.line(3.0, 9.9, 0) is None
    assert p.line(7.0, 17.5, 1) is not None  # a slow spin: the skipped lines are not made up
    assert p.line(7.5, 19.0, 1) is None and p.line(8.0, 20.0, 1) is not None
    assert all(Progress(0.0).line(1.0, wall, 0) is None for wall in (0.0, 5.0, 1e6))  # 0: never


def test_progress_option():
    from quad_stability_sim.launcher import PROGRESS_S, parse_args
    assert parse_args([]).progress == PROGRESS_S
    assert parse_args(["--progress", "0"]).progress == 0.0
    with pytest.raises(SystemExit):
        parse_args(["--progress", "-1"])


def test_the_simulator_sends_ground_truth_and_clock_at_the_stacks_rates_unless_a_bag_or_foxglove_takes_them():
    from quad_stability_sim import launcher
    from quad_stability_sim.monitor import SAMPLE_PERIOD_NS

    def rate(argv, name="ground_truth_rate_hz"):
        args = launcher.parse_args(argv)
        ros = launcher.child_argv("pybullet_sim", "/p.yaml", args)
        rates = [a for a in ros if a.startswith(f"{name}:=")]
        return float(rates[0].split(":=")[1]) if rates else None

    assert rate([]) == 1e9 / SAMPLE_PERIOD_NS == 100.0
    assert rate([], "clock_rate_hz") == 50.0  # once per gait scheduler message
    for watched in (["--record", "/tmp/bag"], ["--foxglove"]):  # every tick: the report reads them at 500 Hz
        assert rate(watched) is None and rate(watched, "clock_rate_hz") is None
    args = launcher.parse_args([])
    assert not any(a.startswith("ground_truth_rate_hz") for a in launcher.child_argv("grf_controller", "/p.yaml", args))
