"""One run of the multi-process stack: `quad-stability-launch` as a subprocess
(one process per node), watched from outside.

    python benchmarks/multiprocess_run.py --mode lockstep|realtime --duration S --domain-id N --out DIR
                                          [--listen] [--passthrough] [--record BAG_DIR]

While it runs, every 0.5 s: VmHWM and VmRSS of the launcher (it runs the
monitor) and of each node (pids from the launcher's pids.json), and every 2 s
their PSS. VmHWM is the kernel's per-process peak, so the last value read
before a process ends is its peak up to then (the read is at most 0.5 s old).

A watcher node in this process, on the run's domain, takes /diagnostics: the
simulator's deadline_misses (and ticks, where it sends them) with the
sim_time_s it counted them at. At each of the simulator's diagnostics it reads
every process's CPU time (utime + stime, /proc/<pid>/stat), so the CPU time of
a steady window (from the first diagnostics after --cpu-skip s of sim time to
the last one) divided by the ticks simulated in it is each process's CPU per
tick. /diagnostics is a few messages a second: the watcher costs the stack
next to nothing.

--listen adds the deadline cross-check: raw /joint_states and /joint_commands
(subscribed with the types the graph shows once the topics appear, so any
command message type works; only each message's header stamp is read from the
CDR bytes) and their DDS reception times (rmw's received_timestamp, not this
executor's: its lag does not count). Tick k met its deadline when the command
stamped k arrived before the /joint_states stamped k+1
(bench_common.arrival_order_check); also the latency from /joint_states k to
/joint_commands k. It is one more subscriber of two 500 Hz topics, so it costs
the stack a little; the lockstep real-time factor is measured without it.

--passthrough runs the pass-through nodes (benchmarks/passthrough.py) instead of
the real ones; --record BAG_DIR the launcher's bag recorder.

Writes DIR/result.json; the launcher's own summary is DIR/summary.json.
"""
import argparse
import importlib
import json
import os
import signal
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import (REPO_ROOT, arrival_order_check, own_peak_rss_mb, percentiles_us, proc_cpu_s,  # noqa: E402
                          proc_pss_kb, proc_status_kb, write_json)
from quad_stability.nodes.common import header_stamp_ns  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
POLL_S = 0.5
PSS_POLL_S = 2.0
STALL_LINE = "warning: sim time stuck"  # the launcher says so after 30 s without a sim step
STALL_GRACE_S = 10.0  # then give it this long to move again before ending the run
LAUNCHER = "launcher (monitor)"
RECORDER = "bag_recorder"
STREAMS = ("/joint_states", "/joint_commands")


def launcher_argv(mode: str, duration_s: float, domain_id: int, out_dir: str, passthrough: bool = False,
                  record_dir=None) -> list:
    """The launcher (or the pass-through starter) with the demo's schedule: walk (Eq. 27), then trot."""
    program = [os.path.join(HERE, "passthrough.py")] if passthrough else ["-m", "quad_stability_sim.launcher"]
    argv = [sys.executable, *program, "--mode", mode, "--duration", f"{duration_s:g}",
            "--domain-id", str(domain_id), "--out", out_dir,
            "--cmd", "0:0.2,0.1,0.1,walk", "--cmd", f"{duration_s / 2:g}:0.4,0.2,0.2,trot"]
    if record_dir:
        argv += ["--record", record_dir]
    return argv


def message_class(type_name: str):
    """'pkg/msg/Name' -> the Python message class."""
    package, _, name = type_name.rpartition("/")
    return getattr(importlib.import_module(package.replace("/", ".")), name)


class Watcher:
    """The simulator's diagnostics with each process's CPU time at their arrival; with
    listen, the arrival times of /joint_states and /joint_commands by stamp."""

    def __init__(self, pids: dict, listen: bool):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile

        from quad_stability.nodes import common

        self.context = Context()
        self.context.init()
        self.node = Node("benchmark_watcher", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.pids = pids  # name -> pid, filled in by run() from pids.json
        self.listen = listen
        self.arrivals = {topic: {} for topic in STREAMS}  # stamp ns -> received_timestamp ns (first arrival)
        self.received = {topic: 0 for topic in STREAMS}
        self.topic_types = {}
        self.sim_diagnostics = []  # {sim_time_s, deadline_misses, commands_received[, ticks]}
        self.cpu_samples = []  # (sim diagnostics, monotonic, {name: cpu s})
        # the streams' QoS with a deep reader history: this process may be late to take them
        # (depth is no part of QoS matching), and a command it missed would count as missing
        self.stream_qos = QoSProfile(history=common.QOS_STREAM.history, depth=4000,
                                     reliability=common.QOS_STREAM.reliability,
                                     durability=common.QOS_STREAM.durability)
        self.node.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, common.QOS_DIAGNOSTICS)

    def subscribe_streams(self) -> None:
        """Subscribes (raw) to each stream once the graph shows it, with its type there."""
        if not self.listen or len(self.topic_types) == len(STREAMS):
            return
        types = dict(self.node.get_topic_names_and_types())
        for topic in STREAMS:
            if topic in self.topic_types or not types.get(topic):
                continue
            self.topic_types[topic] = types[topic][0]
            arrivals = self.arrivals[topic]

            def on_raw(raw, info, topic=topic, arrivals=arrivals):
                self.received[topic] += 1
                arrivals.setdefault(header_stamp_ns(raw), info["received_timestamp"])
            self.node.create_subscription(message_class(types[topic][0]), topic, on_raw, self.stream_qos, raw=True)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name != "pybullet_sim":
                continue
            values = {kv.key: kv.value for kv in status.values}
            try:
                diag = {"sim_time_s": float(values["sim_time_s"]), "deadline_misses": int(values["deadline_misses"]),
                        "commands_received": int(values["commands_received"])}
                if "ticks" in values:
                    diag["ticks"] = int(values["ticks"])
            except (KeyError, ValueError):
                continue
            self.sim_diagnostics.append(diag)
            if self.pids:
                self.cpu_samples.append((diag, time.monotonic(), {n: proc_cpu_s(p) for n, p in self.pids.items()}))

    def spin_for(self, seconds: float):
        self.subscribe_streams()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.05, end - time.monotonic())))

    def close(self):
        self.node.destroy_node()
        self.executor.shutdown()
        if self.context.ok():
            self.context.shutdown()

    # -- figures --

    def last_sim_diagnostics(self):
        return max(self.sim_diagnostics, key=lambda d: d["sim_time_s"]) if self.sim_diagnostics else None

    def first_command_tick(self, tick_ns: int):
        stamps = [ns for ns in self.arrivals["/joint_commands"] if ns % tick_ns == 0]
        return min(stamps) // tick_ns if stamps else None

    def stream_figures(self, tick_ns: int, skip_s: float = 0.1) -> dict:
        states = {ns // tick_ns: t for ns, t in self.arrivals["/joint_states"].items() if ns % tick_ns == 0}
        commands = {ns // tick_ns: t for ns, t in self.arrivals["/joint_commands"].items() if ns % tick_ns == 0}
        skip_tick = int(skip_s * 1e9) // tick_ns
        lat = [(commands[k] - t) * 1e-9 for k, t in states.items() if k in commands and k >= skip_tick]
        out = percentiles_us(lat, "latency")
        out["topic_types"] = dict(self.topic_types)
        out["joint_states_received"] = self.received["/joint_states"]
        out["joint_commands_received"] = self.received["/joint_commands"]
        out["arrival_order_check"] = arrival_order_check(states, commands)
        return out

    def cpu_per_tick(self, control_rate_hz: float, skip_s: float, stack_nodes) -> dict:
        """Each process's CPU time per simulated tick over the steady window (µs)."""
        samples = [s for s in self.cpu_samples if s[0]["sim_time_s"] >= skip_s - 1e-9
                   and all(s[2].get(n) is not None for n in stack_nodes)]
        if len(samples) < 2:
            return {"error": f"{len(samples)} CPU samples after {skip_s:g} s of sim time: no window"}
        (d0, w0, c0), (d1, w1, c1) = samples[0], samples[-1]
        if "ticks" in d0 and "ticks" in d1:
            ticks, counted = d1["ticks"] - d0["ticks"], "the simulator's ticks"
        else:
            ticks, counted = round((d1["sim_time_s"] - d0["sim_time_s"]) * control_rate_hz), "sim_time_s x control rate"
        if ticks <= 0:
            return {"error": "no tick in the window"}
        per_process = {n: (c1[n] - c0[n]) * 1e6 / ticks for n in c0 if c0[n] is not None and c1.get(n) is not None}
        all_nodes = sum(per_process[n] for n in stack_nodes)
        wall_s = w1 - w0
        return {"all_nodes_us": all_nodes, "per_process_us": per_process, "stack_nodes": list(stack_nodes),
                "window_sim_s": [d0["sim_time_s"], d1["sim_time_s"]], "window_ticks": ticks, "ticks_from": counted,
                "window_wall_s": wall_s, "samples": len(samples),
                "all_nodes_cores_used": all_nodes * ticks * 1e-6 / wall_s if wall_s > 0 else None}


def simulator_count(diag, summary: dict, control_rate_hz: float, first_command_tick=None) -> dict:
    """The simulator's own deadline_misses as a share of the ticks it judged: from its newest
    /diagnostics (both counts from one message), else from the launcher's summary.

    The simulator judges a tick only once a first command has come. Where it sends its
    `ticks`, that is the denominator; until then the ticks from the first command the
    listener saw (its stamp) to the diagnostics' sim time, else the sim time x the control
    rate - 1 (right in lockstep, where the simulator waits for the first command; too many
    in realtime when the nodes start late).
    """
    source = "watcher's last /diagnostics" if diag else "launcher summary.json"
    diag = diag or ({"sim_time_s": summary.get("sim_time_s"), "deadline_misses": summary.get("deadline_misses")}
                    if summary.get("sim_time_s") else None)
    if not diag or diag.get("deadline_misses") is None:
        return {"miss_fraction": None, "source": None}
    at_tick = round(diag["sim_time_s"] * control_rate_hz)
    if diag.get("ticks"):
        ticks, denominator = diag["ticks"], "the simulator's ticks"
    elif first_command_tick is not None and first_command_tick < at_tick:
        ticks, denominator = at_tick - first_command_tick, "ticks since the first command the listener saw"
    else:
        ticks, denominator = max(at_tick - 1, 1), "sim_time_s x rate - 1"
    return {"miss_fraction": diag["deadline_misses"] / ticks, "deadline_misses": diag["deadline_misses"],
            "ticks": ticks, "denominator": denominator, "at_sim_time_s": diag["sim_time_s"], "source": source,
            "first_command_tick_listener": first_command_tick, "summary_deadline_misses": summary.get("deadline_misses")}


def control_rate_hz() -> float:
    """The simulator's control rate in the launcher's params file (config/tuned.yaml): the stamp grid."""
    from quad_stability.params import load_yaml, resolve
    from quad_stability_sim.stack import default_params_file
    return resolve("pybullet_sim", load_yaml(default_params_file(), "pybullet_sim"))["control_rate_hz"]


def _log_has(path: str, text: str) -> bool:
    try:
        with open(path, errors="replace") as f:
            return text in f.read()
    except OSError:
        return False


def run(mode: str, duration_s: float, domain_id: int, out_dir: str, listen: bool, passthrough: bool = False,
        record_dir=None, cpu_skip_s=None) -> dict:
    os.makedirs(out_dir, exist_ok=True)
    pids_path = os.path.join(out_dir, "logs", "pids.json")
    log_path = os.path.join(out_dir, "launcher.log")
    rate_hz = control_rate_hz()
    t0 = time.monotonic()
    argv = launcher_argv(mode, duration_s, domain_id, out_dir, passthrough, record_dir)
    with open(log_path, "wb") as log:
        launcher = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                    env=dict(os.environ), cwd=REPO_ROOT)
    pids = {LAUNCHER: launcher.pid}
    watcher = Watcher(pids, listen)
    peak_kb = {}  # name -> last VmHWM read
    rss_sum_peak_kb, pss_sum_peak_kb, next_pss = 0, 0, 0.0
    timeout_s = 240.0 + 20.0 * duration_s
    stalled_since = None
    stop_reason = None
    try:
        while launcher.poll() is None:
            if stalled_since is None and _log_has(log_path, STALL_LINE):
                stalled_since = time.monotonic()
            too_long = time.monotonic() - t0 > timeout_s
            stalled = stalled_since is not None and time.monotonic() - stalled_since > STALL_GRACE_S
            if too_long or stalled:
                stop_reason = "stalled: sim time stopped advancing" if stalled else f"timeout after {timeout_s:.0f} s"
                launcher.terminate()  # SIGTERM: it stops its children itself
                launcher.wait(60)
                break
            if len(pids) == 1 and os.path.isfile(pids_path):
                try:
                    with open(pids_path) as f:
                        pids.update(json.load(f))
                except (OSError, ValueError):
                    pass  # written just now: next time
            rss_sum = 0
            for name, pid in pids.items():
                status = proc_status_kb(pid)
                if status:
                    peak_kb[name] = status["VmHWM"]
                    rss_sum += status["VmRSS"]
            rss_sum_peak_kb = max(rss_sum_peak_kb, rss_sum)
            if time.monotonic() >= next_pss and len(pids) > 1:
                next_pss = time.monotonic() + PSS_POLL_S
                pss = [proc_pss_kb(pid) for pid in pids.values()]
                pss_sum_peak_kb = max(pss_sum_peak_kb, sum(p for p in pss if p))
            watcher.spin_for(POLL_S)
    finally:
        if launcher.poll() is None:  # only on an error here: the launcher normally stops its children
            launcher.kill()
            launcher.wait()
            for name, pid in pids.items():
                if name != LAUNCHER:
                    try:
                        os.killpg(pid, signal.SIGKILL)  # each child leads its own process group
                    except (ProcessLookupError, PermissionError):
                        pass
        watcher.close()
    wall_s = time.monotonic() - t0
    summary = {}
    try:
        with open(os.path.join(out_dir, "summary.json")) as f:
            summary = json.load(f)
    except (OSError, ValueError):
        pass
    stack_nodes = [n for n in pids if n not in (LAUNCHER, RECORDER)]
    skip_s = min(1.0, 0.2 * duration_s) if cpu_skip_s is None else cpu_skip_s
    out = {"mode": mode, "duration_s": duration_s, "domain_id": domain_id, "passthrough": passthrough,
           "record_dir": record_dir, "launcher_argv": argv, "exit_code": launcher.returncode,
           "stalled": stop_reason is not None and stop_reason.startswith("stalled"), "watcher_stop_reason": stop_reason,
           "wall_s_total": wall_s, "launcher_log": log_path, "summary": summary, "control_rate_hz": rate_hz,
           "peak_rss_mb": {name: kb / 1024.0 for name, kb in peak_kb.items()},
           "stack_rss_mb_sum_of_peaks": sum(peak_kb.values()) / 1024.0,
           "stack_rss_mb_sampled_peak": rss_sum_peak_kb / 1024.0,
           "stack_pss_mb_sampled_peak": pss_sum_peak_kb / 1024.0,
           "processes_seen": sorted(peak_kb), "watcher_peak_rss_mb": own_peak_rss_mb(),
           "last_sim_diagnostics": watcher.last_sim_diagnostics(),
           "simulator_count": simulator_count(watcher.last_sim_diagnostics(), summary, rate_hz,
                                              watcher.first_command_tick(round(1e9 / rate_hz))),
           "cpu_per_tick": watcher.cpu_per_tick(rate_hz, skip_s, stack_nodes)}
    if listen:
        out["listener"] = watcher.stream_figures(tick_ns=round(1e9 / rate_hz))
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), required=True)
    parser.add_argument("--duration", type=float, required=True, help="sim seconds")
    parser.add_argument("--domain-id", type=int, required=True)
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--listen", action="store_true", help="deadline cross-check and latency listener (see above)")
    parser.add_argument("--passthrough", action="store_true", help="the pass-through nodes (benchmarks/passthrough.py)")
    parser.add_argument("--record", metavar="BAG_DIR", help="the launcher's bag recorder into BAG_DIR (new or empty)")
    parser.add_argument("--cpu-skip", type=float, help="sim seconds before the CPU window (default min(1, duration/5))")
    args = parser.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)  # the watcher's domain (the launcher gets --domain-id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    record_dir = os.path.abspath(args.record) if args.record else None
    result = run(args.mode, args.duration, args.domain_id, args.out, args.listen, args.passthrough, record_dir,
                 args.cpu_skip)
    write_json(os.path.join(args.out, "result.json"), result)
    s = result["summary"]
    cpu = result["cpu_per_tick"].get("all_nodes_us")
    print(f"{args.mode}{' (pass-through)' if args.passthrough else ''}: exit {result['exit_code']}, "
          f"RTF {s.get('real_time_factor')}, simulator's miss fraction {result['simulator_count']['miss_fraction']}, "
          f"CPU per tick {cpu if cpu is None else round(cpu)} us, stack RSS {result['stack_rss_mb_sum_of_peaks']:.0f} MB",
          flush=True)
    return 0 if result["exit_code"] == 0 and not result["stalled"] else 1


if __name__ == "__main__":
    sys.exit(main())
