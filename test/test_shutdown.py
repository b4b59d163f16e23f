"""Stopping on SIGINT / SIGTERM at any moment: no traceback, no FATAL line, exit code 0.

A node executable runs as a child (started the launcher's way: launcher.Children,
child_argv) in lockstep with the rest of the stack in this process, and the signal
is sent from the callback that publishes the child's last input of a tick, so it
lands while the child computes that tick (where KeyboardInterrupt used to escape:
"[FATAL] [grf_controller]: Exception in 'subscriptions' callback"). The ticks, the
signals and the second signals are drawn from a seeded generator.

Every ROS process here keeps discovery on this host, each trial in a domain of its own
(conftest.py, domains.py).
"""
import argparse
import os
import random
import signal
import subprocess
import sys
import time

import pytest

import domains
from quad_stability.nodes import stopping
from quad_stability_sim import launcher
from quad_stability_sim.stack import InProcessStack, default_params_file
from test_launcher import wait_until  # the one deadline helper of the process tests

SEED = 20261215
BAD = ("Traceback", "FATAL", "KeyboardInterrupt")


def domain_for(k: int) -> int:
    return domains.domain(f"shutdown{k}")


@pytest.fixture(autouse=True)
def default_signal_handlers():
    """Python's own SIGINT and SIGTERM handlers and no stop request, whatever an earlier test in
    this process installed (a demo or launcher called in-process installs stopping's)."""
    saved = {sig: signal.getsignal(sig) for sig in stopping.SIGNALS}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    stopping.STOP.clear()
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)
    stopping.STOP.clear()


@pytest.fixture
def ros_domain(monkeypatch, request):
    domain = domain_for(request.param)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    return domain


class SignalAfter:
    """Stands in for a node's publisher: publishes, and after the n-th message sends
    the child's process group the planned signals (back to back)."""

    def __init__(self, publisher):
        self.publisher = publisher
        self.count = 0
        self.plan = None  # (n, pid, [signals])
        self.sent_at = None

    def arm(self, n, pid, signals):
        self.count, self.plan, self.sent_at = 0, (n, pid, signals), None

    def publish(self, msg):
        self.publisher.publish(msg)
        self.count += 1
        if self.plan and self.count == self.plan[0]:
            _, pid, signals = self.plan
            self.plan = None
            self.sent_at = time.monotonic()
            for sig in signals:
                os.killpg(pid, sig)

    def __getattr__(self, name):
        return getattr(self.publisher, name)


def signals_of(rng) -> list:
    """SIGINT mostly, SIGTERM sometimes, and sometimes a second one (an impatient Ctrl-C)."""
    first = rng.choice([signal.SIGINT, signal.SIGINT, signal.SIGTERM])
    return [first] + ([signal.SIGINT] if rng.random() < 0.4 else [])


def assert_quiet(name, log_path, rc):
    text = open(log_path, errors="replace").read()
    assert rc == 0, f"{name} exit code {rc}:\n{text[-3000:]}"
    for word in BAD:
        assert word not in text, f"{name}: {word!r} in its log:\n{text[-3000:]}"


def loaded(pid, library) -> bool:
    try:
        with open(f"/proc/{pid}/maps") as f:
            return library in f.read()
    except OSError:
        return False


class Children(launcher.Children):
    """The launcher's, keeping every child it started (one name is started again and
    again here) so that teardown kills whatever a failed test left running."""

    def __init__(self, log_dir):
        super().__init__(str(log_dir))
        self.started = []

    def start(self, name, argv, env=None):
        super().start(name, argv, env or launcher.child_env(self.log_dir))
        self.started.append(self.procs[name])
        return self.procs[name], self.logs[name]

    def node(self, name):
        args = argparse.Namespace(mode="lockstep", gui=False, gait=None, namespace="/", record=None, foxglove=None)
        return self.start(name, launcher.child_argv(name, default_params_file(), args))

    def kill_all(self):
        for proc in self.started:
            if proc.poll() is None:
                self._signal(proc, signal.SIGKILL)
                proc.wait()


@pytest.fixture
def children(tmp_path):
    c = Children(tmp_path)
    yield c
    c.kill_all()


def spin_until_exit(stack, proc, timeout_s):
    stack.spin_until(lambda: proc.poll() is not None, timeout_s)
    if proc.poll() is None:
        proc.kill()
        proc.wait()
        pytest.fail(f"pid {proc.pid} did not stop within {timeout_s} s of the signal")
    return proc.returncode


@pytest.mark.parametrize("ros_domain", [0], indirect=True)
def test_grf_controller_stops_quietly_when_signalled_mid_tick(ros_domain, children):
    rng = random.Random(SEED)
    with InProcessStack(nodes=["pybullet_sim", "gait_scheduler", "state_estimator", "com_planner"],
                        gait="walk") as stack:
        planner, sim = stack.nodes["com_planner"], stack.nodes["pybullet_sim"]
        planner.pub = tap = SignalAfter(planner.pub)  # /plan/reference: the controller's last input
        # one child at a time on the same stack: the simulator steps on in real time
        # between them and goes back to lockstep with the next one's first command
        for trial in range(8):
            proc, log_path = children.node("grf_controller")
            ticks, signals = rng.randint(1, 200), signals_of(rng)
            commands = sim.commands_received
            assert stack.spin_until(lambda: sim.commands_received > commands or proc.poll() is not None, 120.0), \
                f"trial {trial}: no command from the controller"
            tap.arm(ticks, proc.pid, signals)  # counted from its first command: it ticks
            assert stack.spin_until(lambda: tap.sent_at is not None or proc.poll() is not None, 120.0), \
                f"trial {trial}: the controller did not tick {ticks} times"
            rc = spin_until_exit(stack, proc, 10.0)
            os.rename(log_path, f"{log_path}.{trial}")
            assert_quiet(f"trial {trial} (tick {ticks}, {[s.name for s in signals]})", f"{log_path}.{trial}", rc)


@pytest.mark.parametrize("ros_domain", [1], indirect=True)
def test_pybullet_sim_stops_quietly_when_signalled_mid_tick(ros_domain, children):
    rng = random.Random(SEED + 1)
    for trial in range(3):  # a new stack each time: the next simulator starts again at t = 0
        with InProcessStack(nodes=["gait_scheduler", "state_estimator", "com_planner", "grf_controller"],
                            gait="trot") as stack:
            controller = stack.nodes["grf_controller"]
            controller.pub = tap = SignalAfter(controller.pub)  # /joint_commands: the simulator's input
            proc, log_path = children.node("pybullet_sim")
            ticks, signals = rng.randint(1, 200), signals_of(rng)
            tap.arm(ticks, proc.pid, signals)
            assert stack.spin_until(lambda: tap.sent_at is not None or proc.poll() is not None, 120.0), \
                f"trial {trial}: the simulator did not tick {ticks} times"
            rc = spin_until_exit(stack, proc, 10.0)
        os.rename(log_path, f"{log_path}.{trial}")
        assert_quiet(f"trial {trial} (tick {ticks}, {[s.name for s in signals]})", f"{log_path}.{trial}", rc)


@pytest.mark.parametrize("ros_domain", [2], indirect=True)
@pytest.mark.parametrize("name", ["grf_controller", "pybullet_sim", "bag_recorder"])
def test_a_child_signalled_while_it_starts_stops_quietly(ros_domain, name, children, tmp_path):
    """The signal right after the start, while the child's interpreter is still coming
    up (blocked, then let in by run_main), and once more during its imports and
    construction (StopRequested before the spin)."""
    for k, when in enumerate(["at once", "in its imports"]):
        bag = tmp_path / f"bag{k}"
        proc, log_path = (children.start(name, launcher.recorder_argv(str(bag))) if name == "bag_recorder"
                          else children.node(name))
        if when != "at once":  # rclpy's extension is loaded: imports and construction go on
            wait_until(lambda: loaded(proc.pid, "_rclpy_pybind11") or proc.poll() is not None, 60.0, 0.005)
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=30)
        os.rename(log_path, f"{log_path}.{k}")
        assert_quiet(f"{name} signalled {when}", f"{log_path}.{k}", rc)
        if name == "bag_recorder" and bag.exists() and any(bag.iterdir()):
            from quad_stability_sim.bag.reader import BagReader
            assert not BagReader(str(bag)).truncated  # what it left is a complete bag


# -- the launcher as a whole --

class ClockWatch:
    """The sim time of a domain, from /clock, in this process."""

    def __init__(self, domain):
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock

        from quad_stability.nodes import common
        self.context = Context()
        self.context.init(domain_id=domain)
        self.node = Node("clock_watch", context=self.context)
        self.t = -1.0
        self.node.create_subscription(Clock, "/clock", self.on_clock, common.QOS_STREAM)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def on_clock(self, msg):
        self.t = msg.clock.sec + msg.clock.nanosec * 1e-9

    def spin_until(self, condition, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not condition():
            self.executor.spin_once(timeout_sec=0.05)
        return condition()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.shutdown()


@pytest.mark.parametrize("mode", ["multi-process", "in-process"])
def test_the_launcher_stops_quietly_with_a_complete_bag(mode, tmp_path):
    """Signalled at a seeded moment of the run (sim time from /clock): exit code 0,
    "stopped by SIG...", no traceback or FATAL in its output or any node's log, no
    child that had to be killed, and a complete bag."""
    rng = random.Random(f"{SEED}-{mode}")
    domain = domain_for(0 if mode == "multi-process" else 1)
    bag = tmp_path / "bag"
    signals, at_s = signals_of(rng), rng.uniform(0.2, 1.5)
    argv = [sys.executable, "-m", "quad_stability_sim.launcher", "--log-dir", str(tmp_path / "logs"),
            "--cmd", "0:0.1,0,0", "--domain-id", str(domain), "--record", str(bag)]
    argv += ["--in-process"] if mode == "in-process" else []
    out_path = tmp_path / "launcher.out"
    watch = ClockWatch(domain)
    with open(out_path, "w") as out:
        proc = subprocess.Popen(argv, env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                                               ROS_DOMAIN_ID=str(domain)),
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        assert watch.spin_until(lambda: watch.t >= at_s or proc.poll() is not None, 240.0), out_path.read_text()
        assert proc.poll() is None, out_path.read_text()
        for sig in signals:
            proc.send_signal(sig)
        rc = proc.wait(timeout=60)
    finally:
        watch.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    output = out_path.read_text()
    assert rc == 0, output
    assert f"stopped by {signals[0].name}" in output, output
    assert "SIGKILL" not in output, output  # every child stopped within the 5 s
    for word in BAD:
        assert word not in output, output
    if mode == "multi-process":
        logs = sorted((tmp_path / "logs").glob("*.log"))
        assert {log.stem for log in logs} == set(launcher.NODE_MODULES) | {"bag_recorder"}
        for log in logs:
            text = log.read_text(errors="replace")
            for word in BAD:
                assert word not in text, f"{log.name}:\n{text[-3000:]}"
    from quad_stability_sim.bag.reader import BagReader
    reader = BagReader(str(bag))
    assert reader.has_summary and not reader.truncated
    assert reader.topic_counts().get("/joint_commands", 0) > 0


def test_a_child_that_does_not_stop_is_killed_and_its_stacks_shown(children, tmp_path, capsys):
    """A child whose main ignores the stop flag (a teardown that hangs, say): its log
    gets every thread's stack before the SIGKILL, and the launcher prints them."""
    (tmp_path / "stuck_child.py").write_text(
        "import time\n"
        "from quad_stability.nodes import stopping\n"
        "def hang_in_teardown():\n"
        "    while True:\n"
        "        time.sleep(0.01)\n"
        "def main():\n"
        "    stopping.STOP.raising = False  # spinning, as common.run: a stop is only the flag\n"
        "    print('spinning', flush=True)\n"
        "    hang_in_teardown()\n")
    code = ("import sys; from quad_stability.nodes.stopping import run_main; "
            "sys.exit(run_main('stuck_child'))")
    env = dict(launcher.child_env(str(tmp_path)), PYTHONPATH=os.pathsep.join([str(tmp_path)] + sys.path))
    proc, _ = children.start("stuck", [sys.executable, "-c", code], env)
    assert wait_until(lambda: "spinning" in children.tail("stuck"), 60.0, 0.01), children.tail("stuck")
    children.stop(timeout_s=launcher.STOP_TIMEOUT_S)
    assert proc.returncode == -signal.SIGKILL
    captured = capsys.readouterr()
    assert "stuck did not stop within 5 s: SIGKILL" in captured.out, captured.out
    assert "most recent call first" in captured.err and "hang_in_teardown" in captured.err, captured.err


# -- the pieces, in this process --

def test_deferred_holds_a_signal_until_the_block_ends():
    done = []
    with pytest.raises(KeyboardInterrupt):
        with stopping.deferred() as noted:
            os.kill(os.getpid(), signal.SIGINT)
            assert wait_until(lambda: noted, 5.0, 0.001)  # noted, not raised
            done.append("the rest of the block ran")
    assert done
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


@pytest.mark.parametrize("ros_domain", [2], indirect=True)
def test_the_stack_stops_spinning_between_callbacks_and_hands_the_signal_on(ros_domain):
    """A SIGINT that arrives inside a callback does not cut it; spin_until raises
    KeyboardInterrupt after the callback returned."""
    from rclpy.node import Node

    calls = []

    def on_timer():
        calls.append("start")
        os.kill(os.getpid(), signal.SIGINT)
        wait_until(lambda: False, 0.05, 0.001)  # Python runs the signal handler in here
        calls.append("end")

    with InProcessStack(nodes=["gait_scheduler"]) as stack:
        node = Node("stop_test", context=stack.context)
        node.create_timer(0.01, on_timer)
        stack.executor.add_node(node)
        with pytest.raises(KeyboardInterrupt):
            stack.spin_until(lambda: False, 30.0)
        assert calls == ["start", "end"]
        stack.executor.remove_node(node)
        node.destroy_node()
