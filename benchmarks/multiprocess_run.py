"""One run of the multi-process stack: `quad-stability-launch` as a subprocess
(one process per node), watched from outside.

    python benchmarks/multiprocess_run.py --mode lockstep|realtime --duration S --domain-id N --out DIR
                                          [--listen]

While it runs, every 0.5 s: VmHWM and VmRSS of the launcher (it runs the
monitor) and of each node (pids from the launcher's pids.json), and every 2 s
their PSS. VmHWM is the kernel's per-process peak, so the last value read
before a process ends is its peak up to then (the read is at most 0.5 s old).

--listen adds a small rclpy node in this process on the run's domain:
/diagnostics (the simulator's deadline_misses with the sim_time_s it counted
them at), and raw /joint_states and /joint_commands: during the run only each
message's stamp is read from the CDR bytes (for the latency from one to the
other with the same stamp, both received here) and the bytes are kept; after
the run they are decoded to see which command the simulator applied in each
tick (the effort of /joint_states k+1 against the /joint_commands of tick k).
It is one more subscriber of two 500 Hz topics, so it costs the stack a
little; the lockstep real-time factor is measured without it.

Writes DIR/result.json; the launcher's own summary is DIR/summary.json.
"""
import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import (REPO_ROOT, applied_command_check, effort_by_name, own_peak_rss_mb,  # noqa: E402
                          percentiles_us, proc_pss_kb, proc_status_kb, write_json)

POLL_S = 0.5
PSS_POLL_S = 2.0
STALL_LINE = "warning: sim time stuck"  # the launcher says so after 30 s without a sim step
STALL_GRACE_S = 10.0  # then give it this long to move again before ending the run


def launcher_argv(mode: str, duration_s: float, domain_id: int, out_dir: str) -> list:
    """The launcher with the demo's schedule: walk (Eq. 27) for the first half, then trot."""
    return [sys.executable, "-m", "quad_stability_sim.launcher", "--mode", mode, "--duration", f"{duration_s:g}",
            "--domain-id", str(domain_id), "--out", out_dir,
            "--cmd", "0:0.2,0.1,0.1,walk", "--cmd", f"{duration_s / 2:g}:0.4,0.2,0.2,trot"]


class Listener:
    """Stamps of /joint_states and /joint_commands as they arrive here, and the simulator's diagnostics."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState

        from quad_stability.nodes import common

        self.context = Context()
        self.context.init()
        self.node = Node("benchmark_listener", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.joint_states = {}  # stamp ns -> perf_counter at the first arrival
        self.joint_commands = {}
        self.raw_states = {}  # stamp ns -> CDR bytes, decoded after the run
        self.raw_commands = {}  # stamp ns -> [CDR bytes] (a tick may get a safe command, then the real one)
        self.sim_diagnostics = []  # (sim_time_s, deadline_misses, commands_received)
        # the streams' QoS with a deep reader history: this process may be late to take them
        # (depth is no part of QoS matching), and a command it missed could not be judged
        qos = QoSProfile(history=common.QOS_STREAM.history, depth=4000, reliability=common.QOS_STREAM.reliability,
                         durability=common.QOS_STREAM.durability)
        self.node.create_subscription(JointState, "/joint_states", self._on_joint_states, qos, raw=True)
        self.node.create_subscription(JointState, "/joint_commands", self._on_joint_commands, qos, raw=True)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, common.QOS_DIAGNOSTICS)
        self._rclpy = rclpy

    @staticmethod
    def _stamp(raw: bytes, into: dict) -> int:
        # CDR: 4 bytes of encapsulation header, then header.stamp (int32 sec, uint32 nanosec)
        sec, nanosec = struct.unpack_from("<iI", raw, 4)
        ns = sec * 1_000_000_000 + nanosec
        into.setdefault(ns, time.perf_counter())
        return ns

    def _on_joint_states(self, raw: bytes):
        self.raw_states[self._stamp(raw, self.joint_states)] = raw  # the last offer of a tick

    def _on_joint_commands(self, raw: bytes):
        self.raw_commands.setdefault(self._stamp(raw, self.joint_commands), []).append(raw)

    def applied_commands(self, tick_ns: int) -> dict:
        """Which command the simulator applied in each tick (bench_common.applied_command_check)."""
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState

        def effort(raw):
            msg = deserialize_message(raw, JointState)
            return effort_by_name(msg.name, msg.effort)
        applied = {ns // tick_ns: effort(raw) for ns, raw in self.raw_states.items() if ns % tick_ns == 0}
        commanded = {ns // tick_ns: [effort(raw) for raw in raws] for ns, raws in self.raw_commands.items()
                     if ns % tick_ns == 0}
        return applied_command_check(applied, commanded)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name == "pybullet_sim":
                values = {kv.key: kv.value for kv in status.values}
                try:
                    self.sim_diagnostics.append((float(values["sim_time_s"]), int(values["deadline_misses"]),
                                                 int(values["commands_received"])))
                except (KeyError, ValueError):
                    pass

    def spin_for(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.05, end - time.monotonic())))

    def figures(self, tick_ns: int, skip_s: float = 0.1) -> dict:
        skip_ns = int(skip_s * 1e9)
        lat = [self.joint_commands[k] - t for k, t in self.joint_states.items()
               if k in self.joint_commands and k >= skip_ns]
        out = percentiles_us(lat, "latency")
        out["joint_states_received"] = len(self.joint_states)
        out["joint_commands_received"] = len(self.joint_commands)
        out["applied_command_check"] = self.applied_commands(tick_ns)
        if self.sim_diagnostics:
            sim_time_s, misses, commands = self.sim_diagnostics[-1]
            out["last_sim_diagnostics"] = {"sim_time_s": sim_time_s, "deadline_misses": misses,
                                           "commands_received": commands}
        return out

    def close(self):
        self.node.destroy_node()
        self.executor.shutdown()
        if self.context.ok():
            self.context.shutdown()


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


def run(mode: str, duration_s: float, domain_id: int, out_dir: str, listen: bool) -> dict:
    os.makedirs(out_dir, exist_ok=True)
    pids_path = os.path.join(out_dir, "logs", "pids.json")
    log_path = os.path.join(out_dir, "launcher.log")
    listener = Listener() if listen else None
    t0 = time.monotonic()
    with open(log_path, "wb") as log:
        launcher = subprocess.Popen(launcher_argv(mode, duration_s, domain_id, out_dir), stdin=subprocess.DEVNULL,
                                    stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ), cwd=REPO_ROOT)
    pids = {"launcher (monitor)": launcher.pid}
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
            if listener:
                listener.spin_for(POLL_S)
            else:
                time.sleep(POLL_S)
    finally:
        if launcher.poll() is None:  # only on an error here: the launcher normally stops its children
            launcher.kill()
            launcher.wait()
            for name, pid in pids.items():
                if name != "launcher (monitor)":
                    try:
                        os.killpg(pid, signal.SIGKILL)  # each child leads its own process group
                    except (ProcessLookupError, PermissionError):
                        pass
        if listener:
            listener_figures = listener.figures(tick_ns=round(1e9 / control_rate_hz()))
            listener.close()
    wall_s = time.monotonic() - t0
    summary = {}
    try:
        with open(os.path.join(out_dir, "summary.json")) as f:
            summary = json.load(f)
    except (OSError, ValueError):
        pass
    out = {"mode": mode, "duration_s": duration_s, "domain_id": domain_id, "exit_code": launcher.returncode,
           "stalled": stop_reason is not None and stop_reason.startswith("stalled"), "watcher_stop_reason": stop_reason,
           "wall_s_total": wall_s, "launcher_log": log_path, "summary": summary,
           "peak_rss_mb": {name: kb / 1024.0 for name, kb in peak_kb.items()},
           "stack_rss_mb_sum_of_peaks": sum(peak_kb.values()) / 1024.0,
           "stack_rss_mb_sampled_peak": rss_sum_peak_kb / 1024.0,
           "stack_pss_mb_sampled_peak": pss_sum_peak_kb / 1024.0,
           "processes_seen": sorted(peak_kb), "watcher_peak_rss_mb": own_peak_rss_mb()}
    if listen:
        out["listener"] = listener_figures
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mode", choices=("lockstep", "realtime"), required=True)
    parser.add_argument("--duration", type=float, required=True, help="sim seconds")
    parser.add_argument("--domain-id", type=int, required=True)
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--listen", action="store_true", help="latency and diagnostics listener (see above)")
    args = parser.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)  # the listener's domain (the launcher gets --domain-id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    result = run(args.mode, args.duration, args.domain_id, args.out, args.listen)
    write_json(os.path.join(args.out, "result.json"), result)
    s = result["summary"]
    print(f"{args.mode}: exit {result['exit_code']}, RTF {s.get('real_time_factor')}, "
          f"deadline misses {s.get('deadline_misses')}, stack RSS {result['stack_rss_mb_sum_of_peaks']:.0f} MB",
          flush=True)
    return 0 if result["exit_code"] == 0 and not result["stalled"] else 1


if __name__ == "__main__":
    sys.exit(main())
