"""The benchmark suite: runs every measurement one after the other and writes
OUT/benchmarks.json, then prints a table. benchmarks/README.md says what each
figure means and how it is measured.

    python benchmarks/run.py --out DIR [--quick]
    python benchmarks/run.py --table DIR/benchmarks.json [--markdown]

--quick: shorter runs (a few minutes in all; the report's time is measured on a
10 s bag and scaled to 60 s). Every ROS process runs with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a domain of its own (91-96).
"""
import argparse
import datetime
import json
import os
import shutil
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import (DOMAIN_IDS, REPO_ROOT, load_average, machine_info, progress, ros_env,  # noqa: E402
                          run_child, tail, write_json)

HERE = os.path.dirname(os.path.abspath(__file__))

# sim seconds of each run
DURATIONS = {
    "full": {"qp_seconds_per_gait": 10.2, "node_timing": 20.0, "inprocess_rtf": 20.0, "multiprocess_lockstep": 20.0,
             "multiprocess_realtime": 20.0, "inprocess_realtime": 10.0, "bag": 60.0},
    "quick": {"qp_seconds_per_gait": 10.2, "node_timing": 4.0, "inprocess_rtf": 4.0, "multiprocess_lockstep": 4.0,
              "multiprocess_realtime": 4.0, "inprocess_realtime": 4.0, "bag": 10.0},
}
# the speed goals these figures feed (README of the benchmarks)
GOALS = {"grf_tick_us_p99": ("<", 1000.0), "lockstep_rtf_multiprocess": (">=", 1.5),
         "realtime_deadline_miss_fraction": ("<", 0.001), "stack_rss_mb": ("<", 1024.0)}
NODES = ("pybullet_sim", "gait_scheduler", "state_estimator", "com_planner", "grf_controller")


def child_timeout_s(sim_seconds: float) -> float:
    return 300.0 + 60.0 * sim_seconds  # generous: the machine may be shared


def stack_worker(kind: str, sim_seconds: float, domain_key: str, out_dir: str, extra=()) -> dict:
    """Runs benchmarks/stack_worker.py KIND in a child process; returns its result (+ its peak RSS)."""
    result_path = os.path.join(out_dir, f"{kind}.json")
    log_path = os.path.join(out_dir, "logs", f"{kind}.log")
    argv = [sys.executable, os.path.join(HERE, "stack_worker.py"), kind, "--duration", f"{sim_seconds:g}",
            "--out", result_path, *extra]
    code, wall_s, peak_mb = run_child(argv, ros_env(DOMAIN_IDS[domain_key]), log_path, child_timeout_s(sim_seconds))
    if code != 0 or not os.path.isfile(result_path):
        progress(f"  {kind} FAILED (exit {code}); last lines of {log_path}:\n{tail(log_path)}")
        return {"error": f"exit code {code}, see {log_path}", "wall_s_total": wall_s}
    with open(result_path) as f:
        result = json.load(f)
    result.update(wall_s_total=wall_s, peak_rss_mb_wait4=peak_mb, log=log_path)
    return result


def multiprocess(mode: str, sim_seconds: float, domain_key: str, out_dir: str, listen: bool) -> dict:
    run_dir = os.path.join(out_dir, f"multiprocess_{mode}")
    shutil.rmtree(run_dir, ignore_errors=True)
    log_path = os.path.join(out_dir, "logs", f"multiprocess_{mode}.log")
    argv = [sys.executable, os.path.join(HERE, "multiprocess_run.py"), "--mode", mode, "--duration",
            f"{sim_seconds:g}", "--domain-id", str(DOMAIN_IDS[domain_key]), "--out", run_dir]
    if listen:
        argv.append("--listen")
    code, wall_s, _ = run_child(argv, ros_env(DOMAIN_IDS[domain_key]), log_path, child_timeout_s(sim_seconds) + 120)
    result_path = os.path.join(run_dir, "result.json")
    if not os.path.isfile(result_path):
        progress(f"  multi-process {mode} FAILED (exit {code}); last lines of {log_path}:\n{tail(log_path)}")
        return {"error": f"exit code {code}, see {log_path}", "wall_s_total": wall_s}
    with open(result_path) as f:
        result = json.load(f)
    if result.get("stalled"):
        progress(f"  multi-process {mode}: the stack STALLED (sim time stopped; see {result['launcher_log']})")
    result["log"] = log_path
    return result


def run_report(bag_dir: str, out_dir: str) -> dict:
    """`quad-stability-report BAG --out DIR` as a user runs it; wall time and peak RSS."""
    report_dir = os.path.join(out_dir, "report")
    shutil.rmtree(report_dir, ignore_errors=True)
    tool = os.path.join(os.path.dirname(sys.executable), "quad-stability-report")
    argv = [tool] if os.path.isfile(tool) else [sys.executable, "-m", "quad_stability_sim.report"]
    log_path = os.path.join(out_dir, "logs", "report.log")
    code, wall_s, peak_mb = run_child(argv + [bag_dir, "--out", report_dir], ros_env(DOMAIN_IDS["bag_record"]),
                                      log_path, 1800.0)
    if code != 0:
        progress(f"  report FAILED (exit {code}); last lines of {log_path}:\n{tail(log_path)}")
    return {"exit_code": code, "wall_s": wall_s, "peak_rss_mb": peak_mb, "command": " ".join(argv[-1:]) +
            f" {bag_dir} --out {report_dir}", "log": log_path}


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def realtime_miss_fraction(result: dict, control_rate_hz: float):
    """(fraction from the applied commands, the simulator's own count as a fraction).

    The first: per tick, whether the simulator applied that tick's command or held an
    older one (bench_common.applied_command_check on what the listener received). The
    second: the simulator's deadline_misses from its last /diagnostics the listener got
    (counts and sim time of the same moment), else from the launcher's summary.
    """
    if not result or result.get("error") or result.get("stalled"):
        return None, None
    applied = _get(result, "listener", "applied_command_check", "miss_fraction")
    diag = _get(result, "listener", "last_sim_diagnostics")
    s = result.get("summary") or {}
    counted = None
    if diag and diag["sim_time_s"] > 0:
        counted = diag["deadline_misses"] / max(diag["sim_time_s"] * control_rate_hz - 1, 1)
    elif s.get("sim_time_s"):
        counted = s["deadline_misses"] / max(s["sim_time_s"] * control_rate_hz - 1, 1)
    return applied, counted


def collect(runs: dict, qp: dict) -> dict:
    """The figures of benchmarks.json from the raw results of every run."""
    nt, ip, mpl, mpr = runs["node_timing"], runs["inprocess_rtf"], runs["multiprocess_lockstep"], \
        runs["multiprocess_realtime"]
    ipr, bag, report = runs["inprocess_realtime"], runs["bag_record"], runs["report"]
    control_rate_hz = nt.get("control_rate_hz") or ip.get("control_rate_hz") or 500.0
    out = {"qp": qp}
    out["lockstep_rtf_inprocess"] = ip.get("real_time_factor")
    out["lockstep_rtf_multiprocess"] = _get(mpl, "summary", "real_time_factor") if not mpl.get("stalled") else None
    fraction, counted = realtime_miss_fraction(mpr, control_rate_hz)
    out["realtime_deadline_miss_fraction"] = fraction
    out["realtime"] = {"multiprocess_applied_command_check": _get(mpr, "listener", "applied_command_check"),
                       "multiprocess_miss_fraction_simulator_count": counted,
                       "multiprocess_stalled": mpr.get("stalled"),
                       "multiprocess_fell": _get(mpr, "summary", "fell"),
                       "multiprocess_deadline_misses_summary": _get(mpr, "summary", "deadline_misses"),
                       "multiprocess_sim_time_s": _get(mpr, "summary", "sim_time_s"),
                       "multiprocess_real_time_factor": _get(mpr, "summary", "real_time_factor"),
                       "inprocess_miss_fraction": ipr.get("deadline_miss_fraction"),
                       "inprocess_applied_command_check": ipr.get("applied_command_check"),
                       "inprocess_miss_fraction_simulator_count": ipr.get("deadline_miss_fraction_simulator_count"),
                       "lockstep_inprocess_applied_command_check": nt.get("applied_command_check"),
                       "inprocess_fell": ipr.get("fell"), "inprocess_ticks": ipr.get("ticks"),
                       "inprocess_deadline_misses": ipr.get("deadline_misses"),
                       "physics_rate_hz": nt.get("physics_rate_hz"), "control_rate_hz": control_rate_hz}
    grf_tick = _get(nt, "callbacks", "grf_controller tick (compute: conversions, core, publishing)") or {}
    out["grf_tick_us_p50"] = grf_tick.get("wall_us_p50")
    out["grf_tick_us_p99"] = grf_tick.get("wall_us_p99")
    out["grf_tick_cpu_us_p50"] = grf_tick.get("cpu_us_p50")
    out["grf_tick_cpu_us_p99"] = grf_tick.get("cpu_us_p99")
    per_tick = nt.get("nodes_per_tick") or {}
    rss = mpl.get("peak_rss_mb") or {}
    out["nodes"] = {n: {"tick_us_p50": _get(per_tick, n, "wall_us_p50"), "tick_us_p99": _get(per_tick, n, "wall_us_p99"),
                        "tick_cpu_us_p50": _get(per_tick, n, "cpu_us_p50"),
                        "tick_cpu_us_p99": _get(per_tick, n, "cpu_us_p99"), "peak_rss_mb": rss.get(n)}
                    for n in NODES}
    out["launcher_monitor_peak_rss_mb"] = rss.get("launcher (monitor)")
    out["callbacks"] = nt.get("callbacks")
    out["instrumented_but_never_called"] = nt.get("instrumented_but_never_called")
    out["latency_joint_states_to_commands"] = {
        "inprocess_lockstep": {k: nt.get(f"latency_us_{k}") for k in ("p50", "p99", "max")} | {"count": nt.get("latency_count")},
        "multiprocess_realtime": {k: _get(mpr, "listener", f"latency_us_{k}") for k in ("p50", "p99", "max")}
        | {"count": _get(mpr, "listener", "latency_count")}}
    out["stack_rss_mb"] = mpl.get("stack_rss_mb_sum_of_peaks")
    out["stack_rss_mb_sampled_peak"] = mpl.get("stack_rss_mb_sampled_peak")
    out["stack_pss_mb_sampled_peak"] = mpl.get("stack_pss_mb_sampled_peak")
    out["inprocess_stack_rss_mb"] = ip.get("peak_rss_mb")
    bag_seconds = bag.get("sim_time_s")
    measured = report.get("wall_s") if report.get("exit_code") == 0 else None
    out["report_bag_seconds"] = bag_seconds
    out["report_seconds_measured"] = measured
    out["report_seconds_per_60s_bag"] = measured * 60.0 / bag_seconds if measured and bag_seconds else None
    out["report_time_scaled"] = bool(bag_seconds and abs(bag_seconds - 60.0) > 1e-6)
    out["report_peak_rss_mb"] = report.get("peak_rss_mb")
    out["goals"] = {}
    for key, (op, limit) in GOALS.items():
        value = out.get(key)
        met = None if value is None else (value < limit if op == "<" else value >= limit)
        out["goals"][key] = {"goal": f"{op} {limit:g}", "value": value, "met": met}
    out["runs"] = runs
    return out


def fmt(value, spec=".1f", unit=""):
    if value is None:
        return "n/a"
    return f"{format(value, spec)}{unit}"


def table(b: dict, markdown: bool = False) -> str:
    q = b["qp"]
    rt = b["realtime"]
    lat = b["latency_joint_states_to_commands"]
    m = b["machine"]
    callbacks = b.get("callbacks") or {}
    core = callbacks.get("grf_controller core (GrfController.compute)") or {}
    qp_solve = callbacks.get("grf_controller GrfQp.solve (matrices and proxsuite)") or {}
    rows = [("machine", f"{m['cpu_model']}, {m['cpu_cores']} cores, Python {m['python']}; load "
                        f"{m['load_average_1_5_15min_at_start']} at start, {b['suite']['load_average_at_end']} at end"
                        + (" (shared: wall times include preemption)" if m.get("loaded") else "")),
            ("run", f"{'--quick' if b['suite']['quick'] else 'full'}, {b['suite']['total_wall_s']:.0f} s, "
                    f"started {b['suite'].get('started_utc')}"),
            ("QP problems", f"{q.get('problems')} (walk + trot, ROS-free closed loop)"),
            ("QP proxsuite p50 / p99", f"{fmt(q.get('proxsuite_us_p50'))} / {fmt(q.get('proxsuite_us_p99'))} us wall, "
                                       f"{fmt(q.get('proxsuite_cpu_us_p50'))} / {fmt(q.get('proxsuite_cpu_us_p99'))} us CPU"),
            ("QP quadprog p50 / p99", f"{fmt(q.get('quadprog_us_p50'))} / {fmt(q.get('quadprog_us_p99'))} us "
                                      f"(x{fmt(q.get('quadprog_over_proxsuite_p50'), '.2f')} of proxsuite at p50)"),
            ("QP OSQP p50 / p99", f"{fmt(q.get('osqp_us_p50'))} / {fmt(q.get('osqp_us_p99'))} us "
                                  f"(x{fmt(q.get('osqp_over_proxsuite_p50'), '.2f')} of proxsuite at p50)"),
            ("QP largest solution difference", f"{fmt(q.get('max_solution_diff'), '.2e')} N "
                                               f"(proxsuite-quadprog {fmt(q.get('max_diff_proxsuite_vs_quadprog_N'), '.2e')} N)"),
            ("grf_controller tick p50 / p99", f"{fmt(b['grf_tick_us_p50'])} / {fmt(b['grf_tick_us_p99'])} us wall, "
                                              f"{fmt(b['grf_tick_cpu_us_p50'])} / {fmt(b['grf_tick_cpu_us_p99'])} us CPU"),
            ("grf_controller tick's parts, p50", f"core (GrfController.compute) {fmt(core.get('wall_us_p50'))} us, of it "
                                                 f"GrfQp.solve {fmt(qp_solve.get('wall_us_p50'))} us (matrices in Python "
                                                 f"and proxsuite); the rest of the tick: conversions and publishing")]
    for n, v in b["nodes"].items():
        rows.append((f"{n} per tick p50 / p99, peak RSS",
                     f"{fmt(v['tick_us_p50'])} / {fmt(v['tick_us_p99'])} us wall "
                     f"({fmt(v['tick_cpu_us_p50'])} / {fmt(v['tick_cpu_us_p99'])} CPU), {fmt(v['peak_rss_mb'], '.0f')} MB"))
    li, lm = lat["inprocess_lockstep"], lat["multiprocess_realtime"]
    rows += [("latency /joint_states -> /joint_commands", f"in-process lockstep p50 {fmt(li['p50'], '.0f')} us, "
                                                          f"p99 {fmt(li['p99'], '.0f')} us; multi-process realtime "
                                                          f"p50 {fmt(lm['p50'], '.0f')} us, p99 {fmt(lm['p99'], '.0f')} us"),
             ("lockstep RTF in-process / multi-process", f"{fmt(b['lockstep_rtf_inprocess'], '.3f')} / "
                                                         f"{fmt(b['lockstep_rtf_multiprocess'], '.3f')}"),
             ("realtime missed deadlines", f"multi-process {fmt(_pct(b['realtime_deadline_miss_fraction']), '.1f', ' %')} "
                                           f"{'(STALLED) ' if rt['multiprocess_stalled'] else ''}"
                                           f"(fell: {rt['multiprocess_fell']}), in-process "
                                           f"{fmt(_pct(rt['inprocess_miss_fraction']), '.1f', ' %')} (fell: {rt['inprocess_fell']}); "
                                           f"the simulator's own count says "
                                           f"{fmt(_pct(rt['multiprocess_miss_fraction_simulator_count']), '.1f', ' %')} and "
                                           f"{fmt(_pct(rt['inprocess_miss_fraction_simulator_count']), '.1f', ' %')}; "
                                           f"{fmt(rt['physics_rate_hz'], '.0f')} Hz physics, "
                                           f"{fmt(rt['control_rate_hz'], '.0f')} Hz control"),
             ("report on a 60 s bag", f"{fmt(b['report_seconds_per_60s_bag'])} s"
                                      + (f" (scaled from {fmt(b['report_seconds_measured'])} s on a "
                                         f"{fmt(b['report_bag_seconds'], '.0f')} s bag)" if b["report_time_scaled"] else "")
                                      + f", peak RSS {fmt(b['report_peak_rss_mb'], '.0f')} MB"),
             ("stack peak RSS (multi-process)", f"{fmt(b['stack_rss_mb'], '.0f')} MB sum of per-process peaks "
                                                f"(sampled sum {fmt(b['stack_rss_mb_sampled_peak'], '.0f')} MB, PSS "
                                                f"{fmt(b['stack_pss_mb_sampled_peak'], '.0f')} MB); in-process stack "
                                                f"{fmt(b['inprocess_stack_rss_mb'], '.0f')} MB")]
    for key, g in b["goals"].items():
        met = {True: "met", False: "NOT met", None: "not measured"}[g["met"]]
        rows.append((f"goal {key} {g['goal']}", f"{met} ({fmt(g['value'], '.4g')})"))
    if markdown:
        return "\n".join(["| figure | value |", "|---|---|"] + [f"| {name} | {value} |" for name, value in rows])
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"  {name.ljust(width)}  {value}" for name, value in rows)


def _pct(fraction):
    return None if fraction is None else 100.0 * fraction


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", help="output directory (benchmarks.json, logs/, the runs)")
    parser.add_argument("--quick", action="store_true", help="shorter runs: a few minutes in all")
    parser.add_argument("--table", metavar="JSON", help="only print the table of an existing benchmarks.json")
    parser.add_argument("--markdown", action="store_true", help="with --table: as a Markdown table (the README's)")
    args = parser.parse_args(argv)
    if args.table:
        with open(args.table) as f:
            print(table(json.load(f), markdown=args.markdown))
        return 0
    if not args.out:
        parser.error("--out DIR is needed (or --table JSON)")
    out_dir = os.path.abspath(args.out)
    os.makedirs(os.path.join(out_dir, "logs"), exist_ok=True)
    d = DURATIONS["quick" if args.quick else "full"]
    t0 = time.monotonic()
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    machine = machine_info()
    progress(f"benchmarks ({'quick' if args.quick else 'full'}) into {out_dir}; {machine['cpu_model']}, "
             f"{machine['cpu_cores']} cores, load average {machine['load_average_1_5_15min_at_start']}")
    runs, step_load = {}, {}

    def step(name, text, function):
        progress(text)
        t = time.monotonic()
        result = function()
        step_load[name] = {"wall_s": time.monotonic() - t, "load_average_after": load_average()}
        progress(f"  done in {step_load[name]['wall_s']:.0f} s")
        return result

    # 1. the QP: captured from the ROS-free loop in this process, solved three ways
    import qp_compare
    qp_runs = qp_compare.capture_runs(d["qp_seconds_per_gait"])
    n_problems = sum(len(r.problems) for r in qp_runs)
    qp = step("qp", f"QP: solving the {n_problems} captured problems with proxsuite, quadprog and OSQP "
                    "(one after the other per problem)", lambda: qp_compare.compare(qp_runs))
    del qp_runs

    # 2. per-node callbacks and latency: in-process stack, lockstep, callbacks wrapped
    runs["node_timing"] = step("node_timing", f"in-process stack, lockstep, {d['node_timing']:g} s of sim time with "
                                              "every node's callbacks timed (walk, then trot)",
                               lambda: stack_worker("node_timing", d["node_timing"], "node_timing", out_dir))
    # 3. real-time factors and deadlines
    runs["inprocess_rtf"] = step("inprocess_rtf", f"in-process stack, lockstep, {d['inprocess_rtf']:g} s of sim "
                                                  "time, nothing wrapped: real-time factor and peak RSS",
                                 lambda: stack_worker("rtf", d["inprocess_rtf"], "inprocess_rtf", out_dir))
    runs["multiprocess_lockstep"] = step(
        "multiprocess_lockstep", f"multi-process stack (quad-stability-launch), lockstep, {d['multiprocess_lockstep']:g} s "
                                 "of sim time: real-time factor and each process's peak RSS (start-up ~8 s, then "
                                 "about 7 s of wall per sim second at the README's RTF 0.14)",
        lambda: multiprocess("lockstep", d["multiprocess_lockstep"], "multiprocess_lockstep", out_dir, listen=False))
    runs["multiprocess_realtime"] = step(
        "multiprocess_realtime", f"multi-process stack, --mode realtime, {d['multiprocess_realtime']:g} s of sim time: "
                                 "missed deadlines and /joint_states -> /joint_commands latency (listener)",
        lambda: multiprocess("realtime", d["multiprocess_realtime"], "multiprocess_realtime", out_dir, listen=True))
    runs["inprocess_realtime"] = step(
        "inprocess_realtime", f"in-process stack, realtime, {d['inprocess_realtime']:g} s of sim time: missed deadlines",
        lambda: stack_worker("realtime", d["inprocess_realtime"], "inprocess_realtime", out_dir))
    # 4. the report tool on a recorded bag
    bag_dir = os.path.join(out_dir, "bag")
    shutil.rmtree(bag_dir, ignore_errors=True)
    runs["bag_record"] = step("bag_record", f"recording a {d['bag']:g} s bag (in-process stack with the recorder, "
                                            "lockstep, walk then trot)",
                              lambda: stack_worker("record", d["bag"], "bag_record", out_dir, ("--bag", bag_dir)))
    if os.path.isdir(bag_dir) and not runs["bag_record"].get("error"):
        runs["report"] = step("report", f"quad-stability-report on the {d['bag']:g} s bag (metrics, plots, snapshots, GIF)",
                              lambda: run_report(bag_dir, out_dir))
    else:
        runs["report"] = {"error": "no bag"}

    bench = collect(runs, qp)
    bench["machine"] = machine
    end_load = load_average()
    loads = [x[0] for x in (machine["load_average_1_5_15min_at_start"], end_load) if x] + \
        [v["load_average_after"][0] for v in step_load.values() if v["load_average_after"]]
    # other processes competing for the cores: wall-time figures then include preemption
    machine["loaded"] = bool(loads) and max(loads) > 0.5 * (machine["cpu_cores"] or 1)
    bench["suite"] = {"quick": args.quick, "started_utc": started, "total_wall_s": time.monotonic() - t0,
                      "sim_seconds": d, "steps": step_load, "load_average_at_end": end_load,
                      "ros_domain_ids": DOMAIN_IDS, "command": " ".join([os.path.relpath(sys.argv[0], REPO_ROOT)]
                                                                        + (argv if argv is not None else sys.argv[1:]))}
    path = os.path.join(out_dir, "benchmarks.json")
    write_json(path, bench)
    progress(f"written {path}")
    print(table(bench), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
