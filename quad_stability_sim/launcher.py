"""quad-stability-launch: the simulator, the four controller nodes and the state publisher (tf), without ROS launch.

    quad-stability-launch [--params FILE] [--gait walk|trot|stand] [--mode lockstep|realtime]
                          [--in-process] [--domain-id N] [--allow-remote] [--duration S]
                          [--out DIR] [--cmd T:VX,VY,WZ[,GAIT] ...] [--log-dir DIR] [--gui]
                          [--progress S] [--record DIR] [--foxglove [PORT]]
                          [--namespace NS]

Multi-process (default): every node runs in a child process of its own
(`python -c "from <module> import main; ..."` with this interpreter, so a venv
works without activation), in its own process group, with stdout and stderr
in <log-dir>/<node>.log; <log-dir>/pids.json maps node -> pid. This process
runs a Monitor node (sim time) that sends the --cmd schedule and computes the
summary. The run ends when --duration seconds of sim time have passed, on
Ctrl-C / SIGTERM, or when a child dies: then the launcher names it, leaves the
others running for --grace seconds of wall time (they go to their safe
behaviour: the controller to damping, the simulator's motors to damping; a
recording keeps it) and exits with code 1. Children are stopped with SIGINT to
their process group, then SIGKILL after 5 s.

Stopping: SIGINT and SIGTERM only set a flag (quad_stability/nodes/stopping.py),
here and in every child, and each spin loop looks at it between callbacks, so a
tick in progress finishes and nothing prints a traceback; a requested stop is exit
code 0. The children start with both signals blocked until their handler is in
place, so a stop that comes while one is still starting is neither lost nor a
KeyboardInterrupt.

--in-process: the same nodes in this one process on one executor (InProcessStack).

--namespace NS: every node (and the monitor and the recorder) in /NS, so that
several robots, each with its own launcher and simulator, share one domain:
children get `--ros-args -r __ns:=/NS -r /clock:=/NS/clock` (nodes/namespace.py);
each robot's nodes run on its own simulator's /NS/clock.

Progress: every --progress seconds of wall time (5 by default, 0: never) a line
such as `launcher: t_sim 12.0 s, wall 10.1 s, RTF 1.19, misses 3`: sim time,
wall time and real-time factor since the first simulated step, and the
simulator's deadline misses so far (its last /diagnostics). A run shorter than
the interval prints none.

ROS traffic stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)
unless --allow-remote; ROS_DOMAIN_ID is --domain-id (default: $ROS_DOMAIN_ID, else 42).
"""
from __future__ import annotations

import argparse
import atexit
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from typing import TYPE_CHECKING

import quad_stability_sim
from quad_stability.nodes import namespace as ros_namespace, stopping

if TYPE_CHECKING:
    from quad_stability_sim.monitor import Monitor

# rclpy and the monitor are imported when needed: main() puts the signal handler in
# place first, so that a stop during those imports is a flag too

DEFAULT_DOMAIN_ID = 42
STOP_TIMEOUT_S = 5.0  # SIGINT, then SIGKILL after this long
LOG_TAIL_LINES = 20
STUCK_TAIL_LINES = 60  # a child that did not stop: enough for the stacks of its threads
NODE_WAIT_S = 60.0  # bounded wait for the controller nodes before the simulator starts
NODE_SETTLE_S = 0.5
STALL_WARN_S = 30.0
DEATH_GRACE_S = 3.0
PROGRESS_S = 5.0

# node name -> module with main() ("module:function" for another entry point: the
# benchmarks' pass-through nodes use that); started in this order (the simulator
# last: in lockstep it waits for the first command anyway).
NODE_MODULES = {
    "gait_scheduler": "quad_stability.nodes.gait_scheduler",
    "state_estimator": "quad_stability.nodes.state_estimator",
    "com_planner": "quad_stability.nodes.com_planner",
    "grf_controller": "quad_stability.nodes.grf_controller",
    "state_publisher": "quad_stability.nodes.state_publisher",
    "pybullet_sim": "quad_stability_sim.sim_node",
}

_stop = stopping.STOP  # set by SIGINT / SIGTERM once main() has installed the handler


# real time: these take only the newest inputs (params.NEWEST_INPUTS); lockstep: every tick
NEWEST_INPUTS_NODES = ("state_estimator", "com_planner", "grf_controller")


def log(text: str) -> None:
    print(f"launcher: {text}", flush=True)


# -- command line --

def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def _command_step(text: str):
    from quad_stability_sim.monitor import CommandStep
    try:
        step = CommandStep.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    if not all(math.isfinite(v) for v in (step.t_start_s, step.vx, step.vy, step.wz)) or step.t_start_s < 0:
        raise argparse.ArgumentTypeError(f"bad command step {text!r}: T >= 0 and finite velocities expected")
    return step


def _domain_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f"ROS domain id must be in [0, 232], got {value}")
    return value


def _namespace(text: str) -> str:
    try:
        return ros_namespace.normalize(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def parse_args(argv):
    p = argparse.ArgumentParser(prog="quad-stability-launch", description=__doc__.split("\n\n")[0])
    p.add_argument("--params", help="ROS params file (default: config/tuned.yaml of the package)")
    p.add_argument("--gait", choices=("walk", "trot", "stand"), help="initial gait (default: the params file's)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="simulator mode")
    p.add_argument("--in-process", action="store_true", help="all nodes in this process (InProcessStack)")
    p.add_argument("--domain-id", type=_domain_id, default=_domain_id(os.environ.get("ROS_DOMAIN_ID", DEFAULT_DOMAIN_ID)),
                   help=f"ROS_DOMAIN_ID for every node (default: $ROS_DOMAIN_ID, else {DEFAULT_DOMAIN_ID})")
    p.add_argument("--allow-remote", action="store_true",
                   help="do not set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (by default discovery stays on this host)")
    p.add_argument("--duration", type=_positive_float, help="sim seconds to run (default: until Ctrl-C)")
    p.add_argument("--out", help="write OUT/summary.json at the end")
    p.add_argument("--cmd", type=_command_step, action="append", default=[], metavar="T:VX,VY,WZ[,GAIT]",
                   help="timed /cmd_vel step at sim time T (repeatable); without any, nothing is sent")
    p.add_argument("--log-dir", help="node logs (default: OUT/logs with --out, else a new temp dir)")
    p.add_argument("--record", metavar="DIR", help="record every topic into the MCAP bag directory DIR (new or empty)")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, metavar="PORT",
                   help="serve every topic to Foxglove on ws://127.0.0.1:PORT (default 8765; quad-stability-foxglove)")
    p.add_argument("--gui", action="store_true", help="open the pybullet GUI")
    p.add_argument("--grace", type=float, default=DEATH_GRACE_S, metavar="S",
                   help=f"when a node dies, keep the others running this long (wall s, default {DEATH_GRACE_S:g})")
    p.add_argument("--progress", type=_non_negative_float, default=PROGRESS_S, metavar="S",
                   help=f"a progress line every S s of wall time (default {PROGRESS_S:g}; 0: none)")
    p.add_argument("--namespace", type=_namespace, default="/", metavar="NS",
                   help="put every node in namespace NS, with its own NS/clock (default: the root)")
    return p.parse_args(argv)


def configure_ros_env(domain_id: int, allow_remote: bool) -> None:
    """Sets the ROS environment of this process and so of every child."""
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    if not allow_remote:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    log(f"ROS_DOMAIN_ID={domain_id}, ROS_AUTOMATIC_DISCOVERY_RANGE="
        f"{os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '(unset: rmw default)')}")


# -- child processes --

class Children:
    """The node processes: start, watch, stop. `kill_all` is also registered with atexit."""

    def __init__(self, log_dir: str):
        self.log_dir = log_dir
        self.procs = {}  # name -> Popen
        self.logs = {}  # name -> log path
        self.stopping = False
        atexit.register(self.kill_all)

    def start(self, name: str, argv: list, env: dict) -> None:
        path = os.path.join(self.log_dir, f"{name}.log")
        with open(path, "wb") as out, stopping.blocked():
            # own session = own process group: a terminal's Ctrl-C reaches only the
            # launcher, which then stops the children itself. Signals blocked: the child
            # lets them in once its handler is installed (stopping.run_main)
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                    env=env, cwd=self.log_dir, start_new_session=True)
        self.procs[name] = proc
        self.logs[name] = path
        log(f"{name}: pid {proc.pid}, logs: {path}")

    def write_pids(self) -> None:
        with open(os.path.join(self.log_dir, "pids.json"), "w") as f:
            json.dump({name: proc.pid for name, proc in self.procs.items()}, f, indent=2)

    def dead(self):
        """(name, exit code) of the first child that has exited, or None."""
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                return name, proc.returncode
        return None

    def tail(self, name: str, lines: int = LOG_TAIL_LINES) -> str:
        try:
            with open(self.logs[name], errors="replace") as f:
                return "".join(f.readlines()[-lines:]) or "(the log is empty)\n"
        except OSError as e:
            return f"(cannot read {self.logs[name]}: {e})\n"

    def _signal(self, proc, sig) -> None:
        try:
            os.killpg(proc.pid, sig)  # pgid == pid (start_new_session)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """SIGINT to every child's group, wait up to timeout_s, then SIGKILL; reaps all."""
        self.stopping = True
        running = [p for p in self.procs.values() if p.poll() is None]
        for proc in running:
            self._signal(proc, signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        while any(p.poll() is None for p in running) and time.monotonic() < deadline:
            time.sleep(0.05)
        for name, proc in self.procs.items():
            if proc.poll() is None:
                # its log ends with its threads' stacks (stopping.STACKS_AFTER_STOP_S)
                log(f"{name} did not stop within {timeout_s:.0f} s: SIGKILL; the end of its log:")
                print(self.tail(name, STUCK_TAIL_LINES), end="", file=sys.stderr, flush=True)
            self._signal(proc, signal.SIGKILL)  # also whatever else is left in its group
            proc.wait()

    def kill_all(self) -> None:
        """Last resort (atexit): SIGKILL to every group still running."""
        for proc in self.procs.values():
            if proc.poll() is None:
                self._signal(proc, signal.SIGKILL)
                proc.wait()


def monitor_truth_rate_hz() -> float:
    """What the launcher's monitor samples of ground truth (Hz)."""
    from quad_stability_sim.monitor import SAMPLE_PERIOD_NS
    return 1e9 / SAMPLE_PERIOD_NS


def gait_clock_rate_hz() -> float:
    """/clock once per gait scheduler message (its only subscriber in the stack)."""
    from quad_stability.nodes.conversions import GAIT_AHEAD_S
    return 1.0 / GAIT_AHEAD_S


def watched_in_full(args) -> bool:
    """Whether something besides the stack takes every tick's ground truth and /clock (a bag,
    Foxglove); if not, the simulator sends ground truth at the monitor's rate and /clock at the gait
    scheduler's: two publishes and two deliveries a tick less."""
    return bool(args.record) or args.foxglove is not None


def child_argv(name: str, params_file: str, args, sensor_subscribers=(0, 0)) -> list:
    """This interpreter running the node's main() with its ROS arguments. sensor_subscribers: the
    subscriptions on /joint_states and /clock the simulator waits for at tick 0."""
    code = f"import sys; from quad_stability.nodes.stopping import run_main; sys.exit(run_main({NODE_MODULES[name]!r}))"
    ros = ["--ros-args", "--params-file", params_file] + ros_namespace.ros_arguments(args.namespace)
    if name == "pybullet_sim":
        ros += ["-p", "use_sim_time:=false", "-p", f"mode:={args.mode}",
                "-p", f"startup_joint_states_subscribers:={sensor_subscribers[0]}",
                "-p", f"startup_clock_subscribers:={sensor_subscribers[1]}"]
        if args.gui:
            ros += ["-p", "gui:=true"]
        if not watched_in_full(args):
            ros += ["-p", f"ground_truth_rate_hz:={monitor_truth_rate_hz()}",
                    "-p", f"clock_rate_hz:={gait_clock_rate_hz()}"]
    else:
        ros += ["-p", "use_sim_time:=true"]
    if name in NEWEST_INPUTS_NODES:
        ros += ["-p", f"newest_inputs:={'true' if args.mode == 'realtime' else 'false'}"]
    if name == "gait_scheduler" and args.gait:
        ros += ["-p", f"gait:={args.gait}"]
    return [sys.executable, "-c", code] + ros


def recorder_argv(bag_dir: str, namespace: str = "/") -> list:
    """The bag recorder (quad-stability-bag record) as one more child, on sim time."""
    # raising=False: a stop is only ever the flag, so the recorder always finishes its file
    code = ("import sys; from quad_stability.nodes.stopping import run_main; "
            "sys.exit(run_main('quad_stability_sim.bag.cli', raising=False))")
    return [sys.executable, "-c", code, "record", "-o", os.path.abspath(bag_dir), "--use-sim-time",
            "--namespace", namespace]


def foxglove_argv(port: int, allow_remote: bool) -> list:
    """quad-stability-foxglove as one more child, on sim time (the domain is in its environment)."""
    code = ("import sys; from quad_stability.nodes.stopping import run_main; "
            "sys.exit(run_main('quad_stability_sim.foxglove_bridge', raising=False))")
    return [sys.executable, "-c", code, "--port", str(port), "--use-sim-time",
            "--domain-id", os.environ["ROS_DOMAIN_ID"]] + (["--allow-remote"] if allow_remote else [])


def child_env(log_dir: str) -> dict:
    env = dict(os.environ)
    # the children import the very package this launcher runs from (source tree or installed)
    package_root = os.path.dirname(os.path.dirname(os.path.abspath(quad_stability_sim.__file__)))
    env["PYTHONPATH"] = os.pathsep.join([package_root] + [p for p in [env.get("PYTHONPATH")] if p])
    env["PYTHONUNBUFFERED"] = "1"  # the log is up to date when a child dies
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    env.setdefault("ROS_LOG_DIR", os.path.join(log_dir, "ros"))
    return env


# -- summary --

def finish(monitor: Monitor, summary: dict, out_dir) -> None:
    from quad_stability_sim.monitor import format_summary
    if out_dir:
        path = os.path.join(out_dir, "summary.json")
        monitor.write_summary(path, summary)
        log(f"summary written to {path}")
    print(format_summary(summary), flush=True)


class _RunClock:
    """Moves the monitor's wall-clock start to the first simulated step, so that
    wall_time_s and real_time_factor measure the run and not the start-up."""

    def __init__(self, monitor: Monitor):
        self.monitor = monitor
        self.t0 = time.monotonic()
        self.startup_wall_s = None

    def update(self) -> None:
        if self.startup_wall_s is None and self.monitor.sim_time_s > 0:
            self.monitor.wall_start = time.monotonic()
            self.startup_wall_s = self.monitor.wall_start - self.t0
            log(f"sim time advancing (start-up took {self.startup_wall_s:.1f} s wall)")


def format_progress(sim_s: float, wall_s: float, misses: int) -> str:
    rtf = sim_s / wall_s if wall_s > 0 else 0.0
    return f"t_sim {sim_s:.1f} s, wall {wall_s:.1f} s, RTF {rtf:.2f}, misses {misses}"


class Progress:
    """The progress line's timing: one when wall time since the run's start has passed
    the next multiple of interval_s (intervals that a slow spin skipped are not made
    up), none before the first, none at all with interval_s 0."""

    def __init__(self, interval_s: float):
        self.interval_s = interval_s
        self.next_s = interval_s

    def line(self, sim_s: float, wall_s: float, misses: int) -> str | None:
        if self.interval_s <= 0 or wall_s < self.next_s:
            return None
        self.next_s = (math.floor(wall_s / self.interval_s) + 1) * self.interval_s
        return format_progress(sim_s, wall_s, misses)


class _ProgressLog:
    """Progress of a run from its monitor, logged; quiet until the first simulated step."""

    def __init__(self, monitor: Monitor, clock: _RunClock, interval_s: float):
        self.monitor, self.clock, self.progress = monitor, clock, Progress(interval_s)

    def update(self) -> None:
        if self.clock.startup_wall_s is None:
            return
        misses = int(self.monitor.diagnostics.get("pybullet_sim", {}).get("deadline_misses", 0))
        text = self.progress.line(self.monitor.sim_time_s, time.monotonic() - self.monitor.wall_start, misses)
        if text:
            log(text)


class _StallWatch:
    """Warns once when sim time has not moved for STALL_WARN_S of wall time."""

    def __init__(self, monitor: Monitor):
        self.monitor = monitor
        self.last = (monitor.sim_time_s, time.monotonic())
        self.warned = False

    def update(self) -> None:
        now = time.monotonic()
        if self.monitor.sim_time_s != self.last[0]:
            self.last = (self.monitor.sim_time_s, now)
        elif not self.warned and now - self.last[1] > STALL_WARN_S:
            self.warned = True
            log(f"warning: sim time stuck at {self.monitor.sim_time_s:.3f} s for {STALL_WARN_S:.0f} s of wall time "
                "(a node not answering in lockstep?); see the node logs")


def wait_for_nodes(monitor: Monitor, executor, children: Children, names, timeout_s: float = NODE_WAIT_S,
                   min_subscriptions=None, namespace: str = "/") -> None:
    """Waits (bounded) until `names` are in the ROS graph with their subscriptions (at least
    min_subscriptions[name] topics, else one).

    In lockstep the gait scheduler publishes the gait state of a tick once; a
    node that subscribes after the simulator's first tick would wait for it
    forever. So the simulator is started only when the other nodes are up.
    """
    min_subscriptions = min_subscriptions or {}

    def subscribed(name):
        try:
            topics = monitor.get_subscriber_names_and_types_by_node(name, namespace)
        except Exception:  # NodeNameNonExistentError: not (or no longer) in the graph
            return False
        return len(topics) >= min_subscriptions.get(name, 1)

    def spin_for(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=max(0.0, min(0.05, end - time.monotonic())))

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not _stop and not children.dead():
        up = {n for n, ns in monitor.get_node_names_and_namespaces() if ns == namespace}
        if all(n in up and subscribed(n) for n in names):
            spin_for(NODE_SETTLE_S)  # time for them to match each other, too
            return
        spin_for(0.1)
    if not _stop and not children.dead():
        log(f"warning: not all of {', '.join(names)} visible after {timeout_s:.0f} s; starting the simulator anyway")


def _done(monitor: Monitor, duration):
    return duration is not None and monitor.sim_time_s >= duration - 1e-9


# -- the two modes --

def run_multi_process(args, params_file: str) -> int:
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from quad_stability_sim.monitor import Monitor

    if args.log_dir:
        log_dir = os.path.abspath(args.log_dir)
    elif args.out:
        log_dir = os.path.join(os.path.abspath(args.out), "logs")
    else:
        log_dir = tempfile.mkdtemp(prefix="quad_stability_logs_")
    os.makedirs(log_dir, exist_ok=True)

    context = Context()
    context.init()
    children = Children(log_dir)
    monitor = None
    code = 0
    reason = "duration reached"
    dead_node = None
    try:
        monitor = Monitor(args.cmd, context=context, parameter_overrides=[Parameter("use_sim_time", value=True)],
                          cli_args=["--ros-args"] + ros_namespace.ros_arguments(args.namespace))
        # EventsExecutor: with SingleThreadedExecutor this loop lost 20-80 of 750 ground-truth
        # samples in runs under CPU load (never repaired, queue not full): another summary
        executor = EventsExecutor(context=context)
        executor.add_node(monitor)
        clock = _RunClock(monitor)
        env = child_env(log_dir)
        # the recorder first: subscribed up front to the stack's topics, and waited for with the
        # other nodes until it has all those subscriptions, so that it hears the simulator's first tick
        waited = [n for n in NODE_MODULES if n != "pybullet_sim"]
        # the state publisher takes /joint_states only while /tf has a subscriber: with a bag, the
        # recorder's from the start (Foxglove's bridge subscribes when a client asks for /tf)
        min_subscriptions = {"state_publisher": 1 if args.record else 0}
        if args.record:
            from quad_stability_sim.bag.recorder import installed_topics
            children.start("bag_recorder", recorder_argv(args.record, args.namespace), env)
            log(f"recording every topic into {os.path.abspath(args.record)}")
            waited.append("bag_recorder")
            min_subscriptions["bag_recorder"] = len(installed_topics())
        if args.foxglove is not None:
            children.start("foxglove_bridge", foxglove_argv(args.foxglove, args.allow_remote), env)
            log(f"Foxglove: ws://127.0.0.1:{args.foxglove} (layout config/foxglove_layout.json)")
        sensor_subscribers = (0, 0)
        for name in NODE_MODULES:
            if name == "pybullet_sim":
                wait_for_nodes(monitor, executor, children, waited, min_subscriptions=min_subscriptions,
                               namespace=args.namespace)
                # what this process sees subscribed (itself included): the simulator, a new process,
                # waits at tick 0 until as many have matched, for its view of the graph may lag
                sensor_subscribers = (monitor.count_subscribers("joint_states"),
                                      monitor.count_subscribers(ros_namespace.clock_topic(args.namespace)))
                if not (_stop or children.dead() or monitor.send_first_step(lambda: executor.spin_once(timeout_sec=0.05))):
                    log("warning: the schedule's first step was not acknowledged; starting the simulator anyway")
            if _stop or children.dead():
                break  # the main loop below reports it
            children.start(name, child_argv(name, params_file, args, sensor_subscribers), env)
        children.write_pids()
        log(f"pids in {os.path.join(log_dir, 'pids.json')}; "
            + (f"running {args.duration:g} s of sim time" if args.duration else "running until Ctrl-C"))
        stall = _StallWatch(monitor)
        progress = _ProgressLog(monitor, clock, args.progress)
        while True:
            executor.spin_once(timeout_sec=0.05)
            clock.update()
            stall.update()
            progress.update()
            if _stop:
                reason = f"stopped by {_stop.name}"
                break
            if _done(monitor, args.duration):
                break
            dead = children.dead()
            if dead:
                name, rc = dead
                reason = f"{name} died"
                code = 1
                log(f"node {name} died unexpectedly (exit code {rc}); last lines of {children.logs[name]}:")
                print(children.tail(name), end="", file=sys.stderr, flush=True)
                log(f"the other nodes go on for {args.grace:g} s (safe behaviour), then stop")
                end = time.monotonic() + max(0.0, args.grace)
                while time.monotonic() < end and not _stop:
                    executor.spin_once(timeout_sec=0.05)
                dead_node = name
                break
        summary = monitor.summary()  # before the stop, so the wall time is the run's
        log(f"{reason}: stopping the nodes")
        children.stop()
        summary.update(stop_reason=reason, dead_node=dead_node, mode=args.mode, params_file=params_file,
                       startup_wall_s=clock.startup_wall_s, log_dir=log_dir)
        finish(monitor, summary, args.out)
        return code
    finally:  # also on an exception: no child outlives the launcher
        if not children.stopping:
            children.stop()
        if monitor is not None:
            monitor.destroy_node()
        if context.ok():
            context.shutdown()


def run_in_process(args, params_file: str) -> int:
    from quad_stability_sim.stack import InProcessStack

    overrides = {"pybullet_sim": {"gui": True}} if args.gui else {}
    if not watched_in_full(args):
        overrides.setdefault("pybullet_sim", {}).update(ground_truth_rate_hz=monitor_truth_rate_hz(),
                                                        clock_rate_hz=gait_clock_rate_hz())
    with InProcessStack(params_file, overrides=overrides, gait=args.gait, mode=args.mode, schedule=args.cmd,
                        record_dir=args.record, namespace=args.namespace) as stack:
        if args.record:
            log(f"recording every topic into {os.path.abspath(args.record)}")
        if args.foxglove is not None:
            from rclpy.parameter import Parameter

            from quad_stability_sim.foxglove_bridge import FoxgloveBridgeNode
            bridge = FoxgloveBridgeNode(port=args.foxglove, context=stack.context,
                                        parameter_overrides=[Parameter("use_sim_time", value=True)])
            stack.executor.add_node(bridge)
            stack.extra_nodes.append(bridge)  # closed with the stack
            log(f"Foxglove: ws://127.0.0.1:{bridge.port} (layout config/foxglove_layout.json)")
        clock = _RunClock(stack.monitor)
        progress = _ProgressLog(stack.monitor, clock, args.progress)
        log("all nodes in this process; " + (f"running {args.duration:g} s of sim time" if args.duration
                                             else "running until Ctrl-C"))
        reason = "duration reached"
        while not _done(stack.monitor, args.duration):
            stack.executor.spin_once(timeout_sec=0.05)
            clock.update()
            progress.update()
            if _stop:
                reason = f"stopped by {_stop.name}"
                break
        summary = stack.monitor.summary()
        summary.update(stop_reason=reason, mode=args.mode, params_file=params_file,
                       startup_wall_s=clock.startup_wall_s)
        log(reason)
        finish(stack.monitor, summary, args.out)
    return 0


def main(argv=None) -> int:
    stopping.install()  # first: from here on SIGINT / SIGTERM only set the flag
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if args.params:
        params_file = os.path.abspath(args.params)
    else:
        from quad_stability_sim.stack import default_params_file
        params_file = os.path.abspath(default_params_file())
    if not os.path.isfile(params_file):
        print(f"quad-stability-launch: error: params file not found: {params_file}", file=sys.stderr)
        return 2
    if args.out:
        os.makedirs(args.out, exist_ok=True)
    log(f"params {params_file}, mode {args.mode}" + (f", gait {args.gait}" if args.gait else "")
        + (f", namespace {args.namespace}" if args.namespace != "/" else ""))
    configure_ros_env(args.domain_id, args.allow_remote)
    if args.in_process:
        return run_in_process(args, params_file)
    return run_multi_process(args, params_file)


if __name__ == "__main__":
    sys.exit(main())
