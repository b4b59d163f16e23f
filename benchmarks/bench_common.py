"""Helpers the benchmark scripts share: statistics, memory from /proc, machine
information, progress lines and child processes with their own ROS domain."""
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import time

import numpy as np

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO_ROOT not in sys.path:  # the scripts run as `python benchmarks/x.py` from anywhere
    sys.path.insert(0, REPO_ROOT)

# Every ROS process of the suite gets a domain of its own, DOMAIN_BASE + an offset
# per run, so that two measurements (or other people's runs) never see each other's
# topics; run.py --domain-base moves the whole block.
DOMAIN_BASE = 91
DOMAIN_OFFSETS = {"node_timing": 0, "inprocess_rtf": 1, "multiprocess_lockstep": 2, "multiprocess_realtime": 3,
                  "bag_record": 4, "inprocess_realtime": 5, "ceiling_multiprocess": 6, "ceiling_inprocess": 7,
                  "realtime_soak": 8, "message_cost": 9}
MAX_DOMAIN_ID = 232  # ROS 2 on Linux


def domain_ids(base: int = DOMAIN_BASE) -> dict:
    """run name -> ROS_DOMAIN_ID, base .. base + 9."""
    if not 0 <= base <= MAX_DOMAIN_ID - max(DOMAIN_OFFSETS.values()):
        raise ValueError(f"domain base {base}: base .. base + {max(DOMAIN_OFFSETS.values())} must be in "
                         f"[0, {MAX_DOMAIN_ID}]")
    return {name: base + offset for name, offset in DOMAIN_OFFSETS.items()}


DOMAIN_IDS = domain_ids()  # the default block, 91-100

_T0 = time.monotonic()


def progress(text: str) -> None:
    """One progress line with the wall time since the suite started."""
    print(f"[{time.monotonic() - _T0:6.1f} s] {text}", flush=True)


def percentiles_us(samples_s, prefix: str) -> dict:
    """{prefix_us_p50, prefix_us_p99, prefix_us_max, prefix_count} from samples in seconds."""
    a = np.asarray(samples_s, float) * 1e6
    if a.size == 0:
        return {f"{prefix}_us_p50": None, f"{prefix}_us_p99": None, f"{prefix}_us_max": None, f"{prefix}_count": 0}
    return {f"{prefix}_us_p50": float(np.percentile(a, 50)), f"{prefix}_us_p99": float(np.percentile(a, 99)),
            f"{prefix}_us_max": float(a.max()), f"{prefix}_count": int(a.size)}


# -- memory --

def proc_status_kb(pid: int, keys=("VmHWM", "VmRSS")) -> dict:
    """Fields of /proc/<pid>/status in kB ({} when the process is gone)."""
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                name, _, rest = line.partition(":")
                if name in keys:
                    out[name] = int(rest.split()[0])
    except (OSError, ValueError, IndexError):
        return {}
    return out


def proc_pss_kb(pid: int):
    """Proportional set size (kB): shared library pages split between the processes
    that map them, so PSS values of several processes add up to real memory."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def own_peak_rss_mb() -> float:
    return proc_status_kb(os.getpid()).get("VmHWM", 0) / 1024.0


# -- CPU time --

CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def parse_proc_stat_cpu_s(line: str) -> float:
    """utime + stime (s) of one /proc/<pid>/stat line: the process's CPU time so far, all its threads.

    The second field (the command name, in parentheses) may itself hold spaces and
    parentheses, so the fields are counted from the last ')': then the state is field
    3, utime field 14 and stime field 15 (proc(5)), in clock ticks.
    """
    fields = line[line.rindex(")") + 1:].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_PER_S


def proc_cpu_s(pid: int):
    """CPU time (s) of a running process, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return parse_proc_stat_cpu_s(f.read())
    except (OSError, ValueError, IndexError):
        return None


# -- machine --

def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def package_version(name: str):
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def load_average():
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def machine_info() -> dict:
    mem_total_kb = None
    try:
        with open("/proc/meminfo") as f:
            mem_total_kb = int(f.readline().split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return {"cpu_model": cpu_model(), "cpu_cores": os.cpu_count(),
            "memory_gb": round(mem_total_kb / 2**20, 1) if mem_total_kb else None,
            "kernel": platform.release(), "python": platform.python_version(),
            "versions": {p: package_version(p) for p in ("proxsuite", "quadprog", "osqp", "pybullet", "numpy", "scipy",
                                                         "rclpy", "mcap")},
            "rmw_implementation": os.environ.get("RMW_IMPLEMENTATION", "(default)"),
            "load_average_1_5_15min_at_start": load_average()}


# -- child processes --

def ros_env(domain_id: int) -> dict:
    """This environment with the suite's ROS settings: own domain, discovery on this host."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONPATH"] = os.pathsep.join([REPO_ROOT] + [p for p in [env.get("PYTHONPATH")] if p])
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    return env


def run_child(argv, env, log_path, timeout_s):
    """Runs argv to its end with stdout and stderr into log_path.

    Returns (exit code, wall seconds, peak RSS in MB). The peak comes from wait4's
    rusage: the child's own high-water mark, measured by the kernel to the end.
    """
    t0 = time.monotonic()
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
                                cwd=REPO_ROOT)
    deadline = t0 + timeout_s
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if time.monotonic() > deadline:
            proc.kill()
            pid, status, usage = os.wait4(proc.pid, 0)
            break
        time.sleep(0.05)
    proc.returncode = os.waitstatus_to_exitcode(status)  # so that Popen does not wait again
    return proc.returncode, time.monotonic() - t0, usage.ru_maxrss / 1024.0


def tail(path: str, lines: int = 15) -> str:
    try:
        with open(path, errors="replace") as f:
            return "".join(f.readlines()[-lines:])
    except OSError as e:
        return f"(cannot read {path}: {e})"


def write_json(path: str, obj) -> None:
    with open(path, "w") as f:
        json.dump(json_safe(obj), f, indent=2, allow_nan=False)
        f.write("\n")


def json_safe(o):
    """numpy scalars and arrays as plain values, NaN and infinities as null."""
    if isinstance(o, np.ndarray):
        o = o.tolist()
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, dict):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    return o


# -- deadlines, judged by an observer --

def arrival_order_check(states_at: dict, commands_at: dict, skip_ticks: int = 10) -> dict:
    """Realtime deadlines judged from arrival times at one observer.

    states_at: tick k -> when /joint_states stamped k arrived (or was published);
    commands_at: tick k -> when the first /joint_commands stamped k arrived; the same clock.
    Tick k met its deadline when its command came before the /joint_states of k+1 (the
    simulator sends those when it steps on: it then applies whatever command it holds).
    A command that came later is `late` (late_by_ticks: how many later sensor ticks came
    first), one that never came (here) `missing`. Only the stamps matter, so this works
    for any command message type. Ticks are judged from skip_ticks after the first command
    to the last tick whose next /joint_states came; a tick without its next /joint_states
    is not judged (`unjudged`).
    """
    empty = {"ticks_checked": 0, "on_time": 0, "late": 0, "missing": 0, "unjudged": 0, "miss_fraction": None,
             "late_by_ticks_p50": None, "late_by_ticks_max": None}
    if not commands_at or not states_at:
        return empty
    first = min(commands_at) + skip_ticks
    last = max(states_at) - 1
    state_ticks = np.array(sorted(states_at))
    state_times = np.array([states_at[k] for k in state_ticks])
    on_time = late = missing = unjudged = 0
    late_by = []
    for k in range(first, last + 1):
        if k + 1 not in states_at:
            unjudged += 1
            continue
        t_cmd = commands_at.get(k)
        if t_cmd is None:
            missing += 1
        elif t_cmd < states_at[k + 1]:
            on_time += 1
        else:
            late += 1
            # sensor ticks after k that came before the command
            late_by.append(int(np.count_nonzero((state_ticks > k) & (state_times <= t_cmd))))
    checked = on_time + late + missing
    return {"ticks_checked": checked, "on_time": on_time, "late": late, "missing": missing, "unjudged": unjudged,
            "miss_fraction": (late + missing) / checked if checked else None,
            "late_by_ticks_p50": float(np.percentile(late_by, 50)) if late_by else None,
            "late_by_ticks_max": int(max(late_by)) if late_by else None}
