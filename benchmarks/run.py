"""The benchmark suite: runs every measurement one after the other and writes
OUT/benchmarks.json, then prints a table. benchmarks/README.md says what each
figure means and how it is measured.

    python benchmarks/run.py --out DIR [--quick] [--domain-base N]
    python benchmarks/run.py --table DIR/benchmarks.json [--markdown]

--quick: shorter runs (a few minutes in all; the realtime soak is 20 s instead
of 60, the report's time is measured on a 10 s bag and scaled to 60 s). Every
ROS process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a domain of
its own: --domain-base N .. N + 9 (default 91-100).
"""
import argparse
import datetime
import json
import os
import shutil
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_common import (DOMAIN_BASE, REPO_ROOT, domain_ids, load_average, machine_info, progress,  # noqa: E402
                          ros_env, run_child, tail, write_json)

HERE = os.path.dirname(os.path.abspath(__file__))

# sim seconds of each run
DURATIONS = {
    "full": {"qp_seconds_per_gait": 10.2, "node_timing": 20.0, "inprocess_rtf": 20.0, "ceiling_inprocess": 20.0,
             "multiprocess_lockstep": 20.0, "ceiling_multiprocess": 20.0, "multiprocess_realtime": 20.0,
             "realtime_soak": 60.0, "inprocess_realtime": 10.0, "bag": 60.0, "message_cost_wall_s": 15.0},
    "quick": {"qp_seconds_per_gait": 10.2, "node_timing": 4.0, "inprocess_rtf": 4.0, "ceiling_inprocess": 4.0,
              "multiprocess_lockstep": 4.0, "ceiling_multiprocess": 4.0, "multiprocess_realtime": 4.0,
              "realtime_soak": 20.0, "inprocess_realtime": 4.0, "bag": 10.0, "message_cost_wall_s": 10.0},
}
# the speed goals these figures feed (README of the benchmarks): (level, key, op, limit).
# floor and target: the real-time issue's; earlier: the first benchmark issue's, still checked
GOALS = (("floor", "realtime_soak_miss_fraction", "<", 0.01),
         ("floor", "realtime_soak_fell", "==", False),
         ("floor", "lockstep_rtf_multiprocess", ">=", 1.0),
         ("target", "lockstep_rtf_multiprocess", ">=", 1.5),
         ("target", "lockstep_rtf_share_of_ceiling", ">=", 0.6),
         ("target", "lockstep_rtf_inprocess", ">=", 2.0),
         ("target", "realtime_soak_miss_fraction", "<", 0.001),
         ("target", "grf_tick_cpu_us_p99", "<", 1000.0),
         ("target", "cpu_us_per_tick_all_nodes", "<=", 1500.0),
         ("earlier", "grf_tick_us_p99", "<", 1000.0),
         ("earlier", "stack_rss_mb", "<", 1024.0))
NODES = ("pybullet_sim", "gait_scheduler", "state_estimator", "com_planner", "grf_controller")


def child_timeout_s(sim_seconds: float) -> float:
    return 300.0 + 60.0 * sim_seconds  # generous: the machine may be shared


def stack_worker(kind: str, sim_seconds: float, domain_id: int, out_dir: str, extra=()) -> dict:
    """Runs benchmarks/stack_worker.py KIND in a child process; returns its result (+ its peak RSS)."""
    result_path = os.path.join(out_dir, f"{kind}.json")
    log_path = os.path.join(out_dir, "logs", f"{kind}.log")
    argv = [sys.executable, os.path.join(HERE, "stack_worker.py"), kind, "--duration", f"{sim_seconds:g}",
            "--out", result_path, *extra]
    code, wall_s, peak_mb = run_child(argv, ros_env(domain_id), log_path, child_timeout_s(sim_seconds))
    if code != 0 or not os.path.isfile(result_path):
        progress(f"  {kind} FAILED (exit {code}); last lines of {log_path}:\n{tail(log_path)}")
        return {"error": f"exit code {code}, see {log_path}", "wall_s_total": wall_s}
    with open(result_path) as f:
        result = json.load(f)
    result.update(wall_s_total=wall_s, peak_rss_mb_wait4=peak_mb, log=log_path)
    return result


def multiprocess(name: str, mode: str, sim_seconds: float, domain_id: int, out_dir: str, listen: bool,
                 passthrough: bool = False, record: bool = False) -> dict:
    """benchmarks/multiprocess_run.py into OUT/<name>/ (with record: its bag in OUT/<name>/bag)."""
    run_dir = os.path.join(out_dir, name)
    shutil.rmtree(run_dir, ignore_errors=True)
    log_path = os.path.join(out_dir, "logs", f"{name}.log")
    argv = [sys.executable, os.path.join(HERE, "multiprocess_run.py"), "--mode", mode, "--duration",
            f"{sim_seconds:g}", "--domain-id", str(domain_id), "--out", run_dir]
    if listen:
        argv.append("--listen")
    if passthrough:
        argv.append("--passthrough")
    if record:
        argv += ["--record", os.path.join(run_dir, "bag")]
    code, wall_s, _ = run_child(argv, ros_env(domain_id), log_path, child_timeout_s(sim_seconds) + 120)
    result_path = os.path.join(run_dir, "result.json")
    if not os.path.isfile(result_path):
        progress(f"  {name} FAILED (exit {code}); last lines of {log_path}:\n{tail(log_path)}")
        return {"error": f"exit code {code}, see {log_path}", "wall_s_total": wall_s}
    with open(result_path) as f:
        result = json.load(f)
    if result.get("stalled"):
        progress(f"  {name}: the stack STALLED (sim time stopped; see {result['launcher_log']})")
    result["log"] = log_path
    return result


def message_cost(wall_s: float, domain_id: int, out_dir: str) -> dict:
    """Runs benchmarks/message_cost.py (a do-nothing publisher and two subscribers per variant)."""
    result_path = os.path.join(out_dir, "message_cost.json")
    argv = [sys.executable, os.path.join(HERE, "message_cost.py"), "--seconds", f"{wall_s:g}", "--out", result_path]
    code, _, _ = run_child(argv, ros_env(domain_id), os.path.join(out_dir, "logs", "message_cost.log"),
                           300.0 + 10 * wall_s)
    if code != 0 or not os.path.exists(result_path):
        return {"error": f"exit code {code}"}
    with open(result_path) as f:
        return json.load(f)


def run_report(bag_dir: str, out_dir: str, domain_id: int) -> dict:
    """`quad-stability-report BAG --out DIR` as a user runs it; wall time and peak RSS."""
    report_dir = os.path.join(out_dir, "report")
    shutil.rmtree(report_dir, ignore_errors=True)
    tool = os.path.join(os.path.dirname(sys.executable), "quad-stability-report")
    argv = [tool] if os.path.isfile(tool) else [sys.executable, "-m", "quad_stability_sim.report"]
    log_path = os.path.join(out_dir, "logs", "report.log")
    code, wall_s, peak_mb = run_child(argv + [bag_dir, "--out", report_dir], ros_env(domain_id),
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


def _usable(result: dict) -> bool:
    return bool(result) and not result.get("error") and not result.get("stalled")


def _share(value, ceiling):
    return value / ceiling if value is not None and ceiling else None


def soak_schedule(summary: dict) -> list:
    """The schedule the soak commanded and what the robot did: per segment of the launcher's
    summary, the commanded velocity and the mean ground-truth velocity (after its first second)."""
    return [{"gait": seg.get("gait"), "t_start_s": seg.get("t_start_s"), "t_end_s": seg.get("t_end_s"),
             "commanded": seg.get("commanded_velocity"), "mean": seg.get("mean_velocity")}
            for seg in (summary or {}).get("segments") or []]


def goal_met(value, op: str, limit):
    if value is None:
        return None
    return {"<": value < limit, "<=": value <= limit, ">=": value >= limit, "==": value == limit}[op]


def collect(runs: dict, qp: dict) -> dict:
    """The figures of benchmarks.json from the raw results of every run."""
    nt, ip, mpl, mpr = runs["node_timing"], runs["inprocess_rtf"], runs["multiprocess_lockstep"], \
        runs["multiprocess_realtime"]
    ipr, bag, report = runs["inprocess_realtime"], runs["bag_record"], runs["report"]
    cip, cmp_, soak = runs.get("ceiling_inprocess") or {}, runs.get("ceiling_multiprocess") or {}, \
        runs.get("realtime_soak") or {}
    control_rate_hz = nt.get("control_rate_hz") or ip.get("control_rate_hz") or 500.0
    out = {"qp": qp}
    # real-time factors, and the ceiling: the same processes and topics without computation
    out["lockstep_rtf_inprocess"] = ip.get("real_time_factor")
    out["lockstep_rtf_multiprocess"] = _get(mpl, "summary", "real_time_factor") if _usable(mpl) else None
    out["ceiling_rtf_multiprocess"] = _get(cmp_, "summary", "real_time_factor") if _usable(cmp_) else None
    out["ceiling_rtf_inprocess"] = cip.get("real_time_factor")
    out["lockstep_rtf_share_of_ceiling"] = _share(out["lockstep_rtf_multiprocess"], out["ceiling_rtf_multiprocess"])
    out["lockstep_rtf_inprocess_share_of_ceiling"] = _share(out["lockstep_rtf_inprocess"], out["ceiling_rtf_inprocess"])
    # CPU time per simulated tick, multi-process lockstep (steady window), and the same for the ceiling
    cpu = mpl.get("cpu_per_tick") or {}
    ccpu = cmp_.get("cpu_per_tick") or {}
    out["cpu_us_per_tick_all_nodes"] = cpu.get("all_nodes_us")
    out["cpu_us_per_tick"] = cpu.get("per_process_us")
    out["cpu_per_tick_window"] = {k: v for k, v in cpu.items() if k not in ("all_nodes_us", "per_process_us")}
    out["ceiling_cpu_us_per_tick_all_nodes"] = ccpu.get("all_nodes_us")
    out["ceiling_cpu_us_per_tick"] = ccpu.get("per_process_us")
    out["inprocess_cpu_us_per_tick"] = ip.get("cpu_us_per_tick")
    out["ceiling_inprocess_cpu_us_per_tick"] = cip.get("cpu_us_per_tick")
    # what the messages alone cost a tick: each publish and delivery of a do-nothing pair of processes
    # times the messages a tick publishes and delivers (counted in the node-timing run)
    stack_qos = _get(runs.get("message_cost") or {}, "variants", "stack") or {}
    counted = nt.get("messages") or {}
    out["message_cpu_us_per_publish"] = stack_qos.get("publish_cpu_us")
    out["message_cpu_us_per_delivery"] = stack_qos.get("delivery_cpu_us")
    out["message_cost_variants"] = {v: {k: f.get(k) for k in ("publish_cpu_us", "delivery_cpu_us")}
                                    for v, f in (_get(runs.get("message_cost") or {}, "variants") or {}).items()}
    out["messages_per_tick"] = counted
    out["messages_cpu_us_per_tick"] = (
        counted["publishes_per_tick"] * out["message_cpu_us_per_publish"]
        + counted["deliveries_per_tick"] * out["message_cpu_us_per_delivery"]
        if counted and out["message_cpu_us_per_publish"] and out["message_cpu_us_per_delivery"] else None)
    out["cpu_us_per_tick_available"] = (os.cpu_count() or 1) * 1e6 / control_rate_hz
    # the realtime soak: one process per node, the recorder on, the demo's schedule
    soak_count = soak.get("simulator_count") or {}
    soak_summary = soak.get("summary") or {}
    out["realtime_soak_miss_fraction"] = soak_count.get("miss_fraction") if _usable(soak) else None
    out["realtime_soak_fell"] = soak_summary.get("fell") if _usable(soak) else None
    out["realtime_soak_rtf"] = soak_summary.get("real_time_factor") if _usable(soak) else None
    out["realtime_soak_duration_s"] = soak.get("duration_s")
    full_soak_s = DURATIONS["full"]["realtime_soak"]
    out["realtime_soak"] = {
        "duration_s": soak.get("duration_s"), "full_duration_s": full_soak_s,
        "shortened_by_quick": soak.get("duration_s") is not None and soak["duration_s"] < full_soak_s,
        "recorder": bool(soak.get("record_dir")), "bag": soak.get("record_dir"),
        "sim_time_s": soak_summary.get("sim_time_s"), "stalled": soak.get("stalled"),
        "simulator_count": soak_count,
        "miss_fraction_arrival_order": _get(soak, "listener", "arrival_order_check", "miss_fraction"),
        "arrival_order_check": _get(soak, "listener", "arrival_order_check"),
        "command_topic_type": _get(soak, "listener", "topic_types", "/joint_commands"),
        "latency_joint_states_to_commands_us": {k: _get(soak, "listener", f"latency_us_{k}") for k in ("p50", "p99")},
        "schedule": soak_schedule(soak_summary),
        "mean_velocity": soak_summary.get("mean_velocity"), "commanded_velocity": soak_summary.get("commanded_velocity"),
        "cpu_us_per_tick_all_nodes": _get(soak, "cpu_per_tick", "all_nodes_us"),
        "cpu_us_per_tick": _get(soak, "cpu_per_tick", "per_process_us")}
    # realtime without the recorder (shorter), multi-process and in-process
    mpr_count = mpr.get("simulator_count") or {}
    out["realtime_deadline_miss_fraction"] = mpr_count.get("miss_fraction") if _usable(mpr) else None
    out["realtime"] = {"multiprocess_simulator_count": mpr_count,
                       "multiprocess_miss_fraction_arrival_order": _get(mpr, "listener", "arrival_order_check",
                                                                        "miss_fraction"),
                       "multiprocess_arrival_order_check": _get(mpr, "listener", "arrival_order_check"),
                       "multiprocess_stalled": mpr.get("stalled"),
                       "multiprocess_fell": _get(mpr, "summary", "fell"),
                       "multiprocess_deadline_misses_summary": _get(mpr, "summary", "deadline_misses"),
                       "multiprocess_sim_time_s": _get(mpr, "summary", "sim_time_s"),
                       "multiprocess_real_time_factor": _get(mpr, "summary", "real_time_factor"),
                       "inprocess_miss_fraction": ipr.get("deadline_miss_fraction_simulator_count"),
                       "inprocess_miss_fraction_arrival_order": _get(ipr, "arrival_order_check", "miss_fraction"),
                       "inprocess_arrival_order_check": ipr.get("arrival_order_check"),
                       "lockstep_inprocess_arrival_order_check": nt.get("arrival_order_check"),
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
                        "tick_cpu_us_p99": _get(per_tick, n, "cpu_us_p99"), "peak_rss_mb": rss.get(n),
                        "cpu_us_per_tick_multiprocess": (out["cpu_us_per_tick"] or {}).get(n),
                        "ceiling_cpu_us_per_tick_multiprocess": (out["ceiling_cpu_us_per_tick"] or {}).get(n)}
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
    for level, key, op, limit in GOALS:
        value = out.get(key)
        text = f"{op} {str(limit).lower() if isinstance(limit, bool) else format(limit, 'g')}"
        out["goals"][f"{level}: {key} {text}"] = {"level": level, "key": key, "goal": text, "value": value,
                                                   "met": goal_met(value, op, limit)}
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
             ("ceiling RTF (pass-through nodes) in-process / multi-process",
              f"{fmt(b.get('ceiling_rtf_inprocess'), '.3f')} / {fmt(b.get('ceiling_rtf_multiprocess'), '.3f')}; "
              f"the stack's share of it {fmt(b.get('lockstep_rtf_inprocess_share_of_ceiling'), '.2f')} / "
              f"{fmt(b.get('lockstep_rtf_share_of_ceiling'), '.2f')}"),
             ("CPU per tick, all nodes (multi-process lockstep)",
              f"{fmt(b.get('cpu_us_per_tick_all_nodes'), '.0f')} us ("
              + ", ".join(f"{n} {fmt(v, '.0f')}" for n, v in (b.get('cpu_us_per_tick') or {}).items())
              + f"); pass-through {fmt(b.get('ceiling_cpu_us_per_tick_all_nodes'), '.0f')} us; in-process stack "
              f"{fmt(b.get('inprocess_cpu_us_per_tick'), '.0f')} us (pass-through "
              f"{fmt(b.get('ceiling_inprocess_cpu_us_per_tick'), '.0f')} us)"),
             ("messages alone, CPU per tick", messages_text(b)),
             ("realtime soak (multi-process, recorder on)", soak_text(b)),
             ("realtime missed deadlines", f"multi-process {fmt(_pct(b['realtime_deadline_miss_fraction']), '.1f', ' %')} "
                                           f"{'(STALLED) ' if rt['multiprocess_stalled'] else ''}"
                                           f"(fell: {rt['multiprocess_fell']}), in-process "
                                           f"{fmt(_pct(rt['inprocess_miss_fraction']), '.1f', ' %')} (fell: {rt['inprocess_fell']}), "
                                           f"the simulator's count; by arrival order "
                                           f"{fmt(_pct(rt.get('multiprocess_miss_fraction_arrival_order')), '.1f', ' %')} and "
                                           f"{fmt(_pct(rt.get('inprocess_miss_fraction_arrival_order')), '.1f', ' %')}; "
                                           f"{fmt(rt['physics_rate_hz'], '.0f')} Hz physics, "
                                           f"{fmt(rt['control_rate_hz'], '.0f')} Hz control, no recorder"),
             ("report on a 60 s bag", f"{fmt(b['report_seconds_per_60s_bag'])} s"
                                      + (f" (scaled from {fmt(b['report_seconds_measured'])} s on a "
                                         f"{fmt(b['report_bag_seconds'], '.0f')} s bag)" if b["report_time_scaled"] else "")
                                      + f", peak RSS {fmt(b['report_peak_rss_mb'], '.0f')} MB"),
             ("stack peak RSS (multi-process)", f"{fmt(b['stack_rss_mb'], '.0f')} MB sum of per-process peaks "
                                                f"(sampled sum {fmt(b['stack_rss_mb_sampled_peak'], '.0f')} MB, PSS "
                                                f"{fmt(b['stack_pss_mb_sampled_peak'], '.0f')} MB); in-process stack "
                                                f"{fmt(b['inprocess_stack_rss_mb'], '.0f')} MB")]
    for name, g in b["goals"].items():
        met = {True: "met", False: "NOT met", None: "not measured"}[g["met"]]
        value = g["value"] if isinstance(g["value"], bool) else fmt(g["value"], ".4g")
        rows.append((f"goal {name}", f"{met} ({value})"))
    if markdown:
        return "\n".join(["| figure | value |", "|---|---|"] + [f"| {name} | {value} |" for name, value in rows])
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"  {name.ljust(width)}  {value}" for name, value in rows)


def messages_text(b: dict) -> str:
    counted = b.get("messages_per_tick") or {}
    if not counted or b.get("messages_cpu_us_per_tick") is None:
        return "n/a"
    variants = ", ".join(f"{v} {fmt(f.get('publish_cpu_us'), '.0f')} / {fmt(f.get('delivery_cpu_us'), '.0f')}"
                         for v, f in (b.get("message_cost_variants") or {}).items())
    return (f"{fmt(b['messages_cpu_us_per_tick'], '.0f')} us of the {fmt(b['cpu_us_per_tick_available'], '.0f')} us "
            f"the cores have: a tick publishes {fmt(counted['publishes_per_tick'], '.1f')} and delivers "
            f"{fmt(counted['deliveries_per_tick'], '.1f')} messages; a do-nothing publisher / subscriber process pays "
            f"{fmt(b['message_cpu_us_per_publish'], '.0f')} / {fmt(b['message_cpu_us_per_delivery'], '.0f')} us CPU "
            f"a message (publish / delivery; {variants})")


def soak_text(b: dict) -> str:
    soak = b.get("realtime_soak") or {}
    if soak.get("duration_s") is None:
        return "n/a"
    parts = [f"{fmt(soak['duration_s'], 'g')} s of sim time{' (--quick)' if soak.get('shortened_by_quick') else ''}, RTF {fmt(b.get('realtime_soak_rtf'), '.2f')}: missed "
             f"{fmt(_pct(b.get('realtime_soak_miss_fraction')), '.2f', ' %')} (simulator's count; arrival order "
             f"{fmt(_pct(soak.get('miss_fraction_arrival_order')), '.2f', ' %')}), fell: {b.get('realtime_soak_fell')}"]
    for seg in soak.get("schedule") or []:
        c, m = seg.get("commanded") or {}, seg.get("mean") or {}
        parts.append(f"{seg.get('gait') or ''} commanded {', '.join(fmt(c.get(k), '.2f') for k in ('vx', 'vy', 'wz'))}"
                     f" mean {', '.join(fmt(m.get(k), '.2f') for k in ('vx', 'vy', 'wz'))}")
    parts.append(f"CPU per tick {fmt(soak.get('cpu_us_per_tick_all_nodes'), '.0f')} us")
    return "; ".join(parts)


def _pct(fraction):
    return None if fraction is None else 100.0 * fraction


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", help="output directory (benchmarks.json, logs/, the runs)")
    parser.add_argument("--quick", action="store_true", help="shorter runs: a few minutes in all")
    parser.add_argument("--table", metavar="JSON", help="only print the table of an existing benchmarks.json")
    parser.add_argument("--markdown", action="store_true", help="with --table: as a Markdown table (docs/speed.md's)")
    parser.add_argument("--domain-base", type=int, default=DOMAIN_BASE,
                        help=f"ROS domains of the runs: N .. N + 9 (default {DOMAIN_BASE})")
    args = parser.parse_args(argv)
    if args.table:
        with open(args.table) as f:
            print(table(json.load(f), markdown=args.markdown))
        return 0
    if not args.out:
        parser.error("--out DIR is needed (or --table JSON)")
    try:
        domains = domain_ids(args.domain_base)
    except ValueError as e:
        parser.error(str(e))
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

    runs["message_cost"] = step("message_cost", f"messages alone: a do-nothing publisher and two subscriber "
                                                f"processes, {d['message_cost_wall_s']:g} s per QoS variant",
                                lambda: message_cost(d["message_cost_wall_s"], domains["message_cost"], out_dir))

    # 2. per-node callbacks and latency: in-process stack, lockstep, callbacks wrapped
    runs["node_timing"] = step("node_timing", f"in-process stack, lockstep, {d['node_timing']:g} s of sim time with "
                                              "every node's callbacks timed (walk, then trot)",
                               lambda: stack_worker("node_timing", d["node_timing"], domains["node_timing"], out_dir))
    # 3. real-time factors, each beside its ceiling (the same nodes with no computation), and deadlines
    runs["inprocess_rtf"] = step("inprocess_rtf", f"in-process stack, lockstep, {d['inprocess_rtf']:g} s of sim "
                                                  "time, nothing wrapped: real-time factor and peak RSS",
                                 lambda: stack_worker("rtf", d["inprocess_rtf"], domains["inprocess_rtf"], out_dir))
    runs["ceiling_inprocess"] = step(
        "ceiling_inprocess", f"in-process stack of pass-through nodes (core computation cached), lockstep, "
                             f"{d['ceiling_inprocess']:g} s of sim time: the in-process ceiling",
        lambda: stack_worker("ceiling", d["ceiling_inprocess"], domains["ceiling_inprocess"], out_dir))
    runs["multiprocess_lockstep"] = step(
        "multiprocess_lockstep", f"multi-process stack (quad-stability-launch), lockstep, {d['multiprocess_lockstep']:g} s "
                                 "of sim time: real-time factor, CPU per tick and each process's peak RSS (start-up "
                                 "~8 s, then about 4 s of wall per sim second at docs/speed.md's RTF 0.23)",
        lambda: multiprocess("multiprocess_lockstep", "lockstep", d["multiprocess_lockstep"],
                             domains["multiprocess_lockstep"], out_dir, listen=False))
    runs["ceiling_multiprocess"] = step(
        "ceiling_multiprocess", f"multi-process stack of pass-through nodes, lockstep, {d['ceiling_multiprocess']:g} s "
                                "of sim time: the multi-process ceiling and its CPU per tick",
        lambda: multiprocess("ceiling_multiprocess", "lockstep", d["ceiling_multiprocess"],
                             domains["ceiling_multiprocess"], out_dir, listen=False, passthrough=True))
    runs["multiprocess_realtime"] = step(
        "multiprocess_realtime", f"multi-process stack, --mode realtime, {d['multiprocess_realtime']:g} s of sim time: "
                                 "missed deadlines and /joint_states -> /joint_commands latency (listener)",
        lambda: multiprocess("multiprocess_realtime", "realtime", d["multiprocess_realtime"],
                             domains["multiprocess_realtime"], out_dir, listen=True))
    runs["realtime_soak"] = step(
        "realtime_soak", f"realtime soak{' (--quick: shortened)' if args.quick else ''}: multi-process, --mode "
                         f"realtime, the recorder on, {d['realtime_soak']:g} s of sim time, walk then trot",
        lambda: multiprocess("realtime_soak", "realtime", d["realtime_soak"], domains["realtime_soak"], out_dir,
                             listen=True, record=True))
    runs["inprocess_realtime"] = step(
        "inprocess_realtime", f"in-process stack, realtime, {d['inprocess_realtime']:g} s of sim time: missed deadlines",
        lambda: stack_worker("realtime", d["inprocess_realtime"], domains["inprocess_realtime"], out_dir))
    # 4. the report tool on a recorded bag
    bag_dir = os.path.join(out_dir, "bag")
    shutil.rmtree(bag_dir, ignore_errors=True)
    runs["bag_record"] = step("bag_record", f"recording a {d['bag']:g} s bag (in-process stack with the recorder, "
                                            "lockstep, walk then trot)",
                              lambda: stack_worker("record", d["bag"], domains["bag_record"], out_dir,
                                                   ("--bag", bag_dir)))
    if os.path.isdir(bag_dir) and not runs["bag_record"].get("error"):
        runs["report"] = step("report", f"quad-stability-report on the {d['bag']:g} s bag (metrics, plots, snapshots, GIF)",
                              lambda: run_report(bag_dir, out_dir, domains["bag_record"]))
    else:
        runs["report"] = {"error": "no bag"}

    bench = collect(runs, qp)
    bench["machine"] = machine
    end_load = load_average()
    loads = [x[0] for x in (machine["load_average_1_5_15min_at_start"], end_load) if x] + \
        [v["load_average_after"][0] for v in step_load.values() if v["load_average_after"]]
    # other processes competing for the cores: wall-time figures then include preemption
    machine["loaded"] = bool(loads) and max(loads) > 0.5 * (machine["cpu_cores"] or 1)
    bench["suite"] = {"quick": args.quick, "domain_base": args.domain_base, "started_utc": started, "total_wall_s": time.monotonic() - t0,
                      "sim_seconds": d, "steps": step_load, "load_average_at_end": end_load,
                      "ros_domain_ids": domains, "command": " ".join([os.path.relpath(sys.argv[0], REPO_ROOT)]
                                                                        + (argv if argv is not None else sys.argv[1:]))}
    path = os.path.join(out_dir, "benchmarks.json")
    write_json(path, bench)
    progress(f"written {path}")
    print(table(bench), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
