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

# Every ROS process of the suite gets a domain of its own from this range, so that
# two measurements (or other people's runs) never see each other's topics.
DOMAIN_IDS = {"node_timing": 91, "inprocess_rtf": 92, "multiprocess_lockstep": 93,
              "multiprocess_realtime": 94, "bag_record": 95, "inprocess_realtime": 96}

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


# -- which command the simulator applied --

def effort_by_name(names, effort) -> np.ndarray:
    """Effort in name order, so that two messages compare whatever their joint order."""
    return np.array([e for _, e in sorted(zip(names, effort))], float)


def applied_command_check(applied_by_tick: dict, commands_by_tick: dict, skip_ticks: int = 10,
                          search_ticks: int = 100, atol_nm: float = 1e-9) -> dict:
    """Deadlines judged from what the simulator reports it applied, not from its counter.

    applied_by_tick: tick k -> the effort of /joint_states stamped k, i.e. the torque applied
    in the physics steps from tick k-1 to k (with the default motor model: the command it
    held, clipped to the limits, and 0 on a joint past its velocity limit).
    commands_by_tick: tick k -> [efforts of the /joint_commands stamped k] (the controller
    may send two for a tick: its watchdog's safe command, then the real one).
    Tick k's deadline was met when the effort reported at k+1 equals one of tick k's
    commands, and missed otherwise: then the simulator held an older tick's command
    (missed_held_older), or applied something else (missed_other: its motor damping after
    command_timeout_s without commands, or a command this observer did not receive). An
    applied 0 is not compared (the velocity cut). Counting starts skip_ticks after the
    first command.
    """
    if not commands_by_tick:
        return {"ticks_checked": 0, "on_time": 0, "missed_held_older": 0, "missed_other": 0, "miss_fraction": None}
    first = min(commands_by_tick) + skip_ticks

    def same(applied, commands):
        compared = applied != 0.0
        return any(c.shape == applied.shape and np.allclose(applied[compared], c[compared], atol=atol_nm)
                   for c in commands or ())

    on_time = held = other = 0
    held_age = []
    for k in sorted(applied_by_tick):
        if k - 1 < first:
            continue
        applied = applied_by_tick[k]
        if same(applied, commands_by_tick.get(k - 1)):
            on_time += 1
            continue
        for j in range(k - 2, k - 2 - search_ticks, -1):
            if same(applied, commands_by_tick.get(j)):
                held += 1
                held_age.append(k - 1 - j)
                break
        else:
            other += 1
    checked = on_time + held + other
    return {"ticks_checked": checked, "on_time": on_time, "missed_held_older": held, "missed_other": other,
            "miss_fraction": (held + other) / checked if checked else None,
            "held_command_age_ticks_p50": float(np.percentile(held_age, 50)) if held_age else None,
            "held_command_age_ticks_max": int(max(held_age)) if held_age else None}
