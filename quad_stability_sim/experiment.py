"""quad-stability-experiment: the paper's comparisons (Sec. 4.1-4.4), headless, in lockstep.

    quad-stability-experiment {omni,speeds,com-planning,eco} [--seeds N] [--duration S]
                              [--out DIR] [--jobs J] [--gaits walk,trot] [--conditions A,B]
                              [--no-render] [--domain-base ID]
    quad-stability-experiment push --gait walk|trot --direction lateral|longitudinal [--out DIR]
                              [--step NS] [--max-impulse NS] [--refine N] [--domain-base ID]

Experiments (base parameters config/tuned.yaml; the command starts at t = 0):
  omni          Eq. 27: walk (0.2, 0.1, 0.1), trot (0.4, 0.2, 0.2)  (vx m/s, vy m/s, wz rad/s)
  speeds        Sec. 4.3: walk 0.1 and 0.2 m/s, trot 0.2 and 0.4 m/s along x
  com-planning  Sec. 4.4, Fig. 13: vx 0.2 m/s, walk and trot, CoM scheme synchronous against
                none; and, for the walk at duty 0.85 (the asynchronous scheme needs four-leg
                support windows), asynchronous against synchronous (Fig. 4c-d)
  eco           Fig. 14: vx 0.2 m/s, walk and trot, the QP's energy term (ECO) on against off

Every condition x seed is one run in its own subprocess, with its own ROS_DOMAIN_ID
(--domain-base + the job slot, so parallel runs never hear each other) and
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: the in-process stack and a bag recorder on
one executor, lockstep, sensor noise seeded with the seed (NOISE below). It writes

  DIR/<condition>/seed<k>/bag/          the MCAP bag of every topic but /clock
  DIR/<condition>/seed<k>/run.json      the condition, parameters, monitor summary, wall time
  DIR/<condition>/seed<k>/metrics.json  quad-stability-report's metrics of that bag, its plots
                                        (and, for seed 0, snapshots and a GIF of the robot)
  DIR/log.txt per run: DIR/<condition>/seed<k>/log.txt

then, in DIR: summary.json and summary.md (every condition's metrics, mean and std over
seeds), the experiment's comparison plots, and for com-planning and eco comparison.json
and comparison.md (our change from the baseline next to the paper's).

push: push recovery. Walk (vx 0.1 m/s) or trot (0.2 m/s); after 2 s one push along world
+y (lateral) or +x (longitudinal) of push_duration_s (0.1 s), centred on mid-stance (trot:
the LF+RH stance; walk: the RF, RH, LH support while LF swings), then 4 s more. Impulses
rise by --step up to --max-impulse and stop at the first fall (the monitor's: base below
0.20 m or tilted over 0.6 rad); --refine bisects between the last survived and that one.
Each trial is a fresh in-process stack (lockstep, waiting up to 30 s wall for each command;
no sensor noise: repeatable), one after another in this process on domain --domain-base. It
writes DIR/push.json (gait, direction, max_survived_impulse_Ns and every trial) and
DIR/push.png (impulse against max tilt), default DIR out/experiments/push/<gait>-<direction>.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

DEFAULT_OUT = os.path.join("out", "experiments")
DEFAULT_DOMAIN_BASE = 171
# Sensor noise of every run (pybullet_sim parameters), drawn from the run's seed: about a
# 14-bit encoder, a differentiated encoder velocity and a MEMS gyro's white noise.
NOISE = {"encoder_noise_rad": 1e-4, "encoder_velocity_noise_rad_s": 0.01, "gyro_noise_rad_s": 0.002}
NOT_RECORDED = ("/clock",)  # 500 Hz and carried by every stamp anyway
ASYNC_WALK_DUTY = 0.85

# The paper's changes (Sec. 4.4): treatment against baseline, per gait.
PAPER = {
    ("com-planning", "walk", "stability_margin.mean_m"): {"paper_change": 0.0153, "paper_change_percent": None},
    ("com-planning", "trot", "stability_margin.mean_m"): {"paper_change": 0.0378, "paper_change_percent": None},
    ("com-planning", "walk", "stability_margin.positive_fraction"): {"paper_change_percent": 27.25},
    ("com-planning", "trot", "stability_margin.positive_fraction"): {"paper_change_percent": 37.25},
    ("eco", "walk", "mean_fz_N"): {"paper_change_percent": -13.42},
    ("eco", "trot", "mean_fz_N"): {"paper_change_percent": -24.45},
    ("eco", "walk", "average_power_W"): {"paper_change_percent": -11.25},
    ("eco", "trot", "average_power_W"): {"paper_change_percent": -13.83},
}
COMPARED = ("stability_margin.mean_m", "stability_margin.positive_fraction", "mean_fz_N", "average_power_W")
UNITS = {"stability_margin.mean_m": "m", "stability_margin.positive_fraction": "", "mean_fz_N": "N",
         "average_power_W": "W"}


@dataclass
class Condition:
    name: str
    gait: str
    vx: float
    vy: float = 0.0
    wz: float = 0.0
    scheme: str = "synchronous"
    eco: bool = True
    walk_duty: float | None = None  # None: the params file's
    role: str = ""  # "baseline" / "treatment" in a comparison

    def overrides(self, seed: int) -> dict:
        o = {"pybullet_sim": dict(NOISE, seed=int(seed)), "com_planner": {"scheme": self.scheme},
             "grf_controller": {"eco": bool(self.eco)}, "gait_scheduler": {}}
        if self.walk_duty is not None:
            o["com_planner"]["walk_duty"] = o["gait_scheduler"]["walk_duty"] = float(self.walk_duty)
        return o


def conditions(experiment: str) -> list:
    if experiment == "omni":
        return [Condition("walk-omni", "walk", 0.2, 0.1, 0.1), Condition("trot-omni", "trot", 0.4, 0.2, 0.2)]
    if experiment == "speeds":
        return [Condition("walk-0.1", "walk", 0.1), Condition("walk-0.2", "walk", 0.2),
                Condition("trot-0.2", "trot", 0.2), Condition("trot-0.4", "trot", 0.4)]
    if experiment == "com-planning":
        out = []
        for gait in ("walk", "trot"):
            out += [Condition(f"{gait}-none", gait, 0.2, scheme="none", role="baseline"),
                    Condition(f"{gait}-synchronous", gait, 0.2, scheme="synchronous", role="treatment")]
        out += [Condition("walk-asynchronous-duty0.85", "walk", 0.2, scheme="asynchronous", walk_duty=ASYNC_WALK_DUTY),
                Condition("walk-synchronous-duty0.85", "walk", 0.2, scheme="synchronous", walk_duty=ASYNC_WALK_DUTY)]
        return out
    if experiment == "eco":
        out = []
        for gait in ("walk", "trot"):
            out += [Condition(f"{gait}-eco-off", gait, 0.2, eco=False, role="baseline"),
                    Condition(f"{gait}-eco-on", gait, 0.2, eco=True, role="treatment")]
        return out
    raise ValueError(f"unknown experiment {experiment!r}")


EXPERIMENTS = ("omni", "speeds", "com-planning", "eco")


# ---------------------------------------------------------------- one run (child process)

def report_one(run_dir: str) -> int:
    """The report of a recorded run again (its bag and run.json), as quad-stability-report does."""
    from quad_stability_sim import report
    with open(os.path.join(run_dir, "run.json")) as f:
        info = json.load(f)
    metrics = report.report_dir(run_dir, render=bool(info.get("render")))
    print(report.format_metrics(metrics))
    return 0


def run_one(run_dir: str) -> int:
    """Runs the condition in run_dir/run.json, records it and writes its report."""
    from rclpy.parameter import Parameter

    from quad_stability_sim import report
    from quad_stability_sim.bag.recorder import BagRecorderNode
    from quad_stability_sim.monitor import CommandStep
    from quad_stability_sim.stack import InProcessStack

    with open(os.path.join(run_dir, "run.json")) as f:
        info = json.load(f)
    cond = Condition(**info["condition"])
    duration = float(info["duration_s"])
    overrides = cond.overrides(info["seed"])
    wall0 = time.monotonic()
    schedule = [CommandStep(0.0, cond.vx, cond.vy, cond.wz)]
    sim_params = [Parameter("use_sim_time", value=True)]
    with InProcessStack(info["params_file"], overrides=overrides, gait=cond.gait, schedule=schedule) as stack:
        rec = BagRecorderNode(os.path.join(run_dir, "bag"), exclude=NOT_RECORDED, context=stack.context,
                              parameter_overrides=sim_params)
        stack.executor.add_node(rec)
        wall_start = time.monotonic()
        summary = stack.run(duration)
        wall_run = time.monotonic() - wall_start
        rec.close()
        mass = stack.nodes["grf_controller"].p["mass_kg"]
        params_used = {name: dict(node.p) for name, node in stack.nodes.items()}
    info.update({
        "status": "done", "fell": summary["fell"], "fell_at_s": summary["fell_at_s"],
        "sim_time_s": summary["sim_time_s"], "wall_time_s": wall_run,
        "real_time_factor": summary["sim_time_s"] / wall_run if wall_run > 0 else None,
        "deadline_misses": summary["deadline_misses"], "mass_kg": mass, "params": params_used,
        "monitor_summary": summary})
    report.write_json(os.path.join(run_dir, "run.json"), info)
    metrics = report.report_dir(run_dir, render=bool(info.get("render")))
    print(report.format_metrics(metrics))
    print(f"run + report: {time.monotonic() - wall0:.1f} s wall")
    return 0


# ---------------------------------------------------------------- the experiment (parent)

def _source_root():
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _child_env(domain_id: int) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    # the children import this very code (a checkout need not be reinstalled)
    env["PYTHONPATH"] = os.pathsep.join([_source_root()] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env.setdefault("MPLBACKEND", "Agg")
    return env


@dataclass
class Run:
    index: int
    condition: Condition
    seed: int
    dir: str
    proc: subprocess.Popen | None = None
    slot: int = -1
    started: float = 0.0
    code: int | None = None
    log: object = None
    extra: dict = field(default_factory=dict)


def _progress(text):
    print(text, file=sys.stderr, flush=True)


def execute(runs, jobs: int, domain_base: int, experiment: str, report_only=False):
    """Runs each Run in a child process, at most `jobs` at a time; returns the failed ones."""
    pending = list(runs)
    active = []
    free_slots = list(range(jobs))
    total = len(runs)
    failed = []
    try:
        while pending or active:
            while pending and free_slots:
                run = pending.pop(0)
                run.slot = free_slots.pop(0)
                run.log = open(os.path.join(run.dir, "report_log.txt" if report_only else "log.txt"), "w")
                argv = [sys.executable, "-m", "quad_stability_sim.experiment", "--run-one", run.dir] + (
                    ["--report-only"] if report_only else [])
                run.proc = subprocess.Popen(argv, stdout=run.log, stderr=subprocess.STDOUT,
                                            env=_child_env(domain_base + run.slot), cwd=_source_root())
                run.started = time.monotonic()
                _progress(f"[{run.index}/{total}] {experiment} {run.condition.name} seed {run.seed} ... "
                          f"started (domain {domain_base + run.slot})")
                active.append(run)
            time.sleep(0.2)
            for run in list(active):
                code = run.proc.poll()
                if code is None:
                    continue
                run.code = code
                run.log.close()
                active.remove(run)
                free_slots.append(run.slot)
                free_slots.sort()
                wall = time.monotonic() - run.started
                status = "done" if code == 0 else f"FAILED (exit {code}, see {os.path.join(run.dir, 'log.txt')})"
                fell = ""
                if code == 0:
                    with open(os.path.join(run.dir, "metrics.json")) as f:
                        m = json.load(f)
                    fell = f", fell at {m['fell_at_s']:.2f} s" if m["fell"] else ""
                else:
                    failed.append(run)
                _progress(f"[{run.index}/{total}] {experiment} {run.condition.name} seed {run.seed} ... "
                          f"{status} {wall:.0f} s{fell}")
    except KeyboardInterrupt:
        for run in active:  # our own children, by their process
            run.proc.terminate()
        for run in active:
            try:
                run.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                run.proc.kill()
        raise
    return failed


def _get(m, dotted):
    for key in dotted.split("."):
        if m is None:
            return None
        m = m.get(key)
    return m


def _stats(values):
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return None, None
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def load_metrics(out_dir, conds, seeds):
    """{condition name: [metrics of each seed that finished]}."""
    result = {}
    for c in conds:
        result[c.name] = []
        for k in range(seeds):
            path = os.path.join(out_dir, c.name, f"seed{k}", "metrics.json")
            if os.path.isfile(path):
                with open(path) as f:
                    result[c.name].append(json.load(f))
    return result


def comparison_rows(experiment, conds, metrics):
    """comparison.json's rows: per gait and metric, treatment against baseline."""
    rows = []
    for gait in ("walk", "trot"):
        base = next((c for c in conds if c.gait == gait and c.role == "baseline"), None)
        treat = next((c for c in conds if c.gait == gait and c.role == "treatment"), None)
        if base is None or treat is None or not metrics.get(base.name) or not metrics.get(treat.name):
            continue
        for metric in COMPARED:
            bm, bs = _stats([_get(m, metric) for m in metrics[base.name]])
            tm, ts = _stats([_get(m, metric) for m in metrics[treat.name]])
            change = tm - bm if bm is not None and tm is not None else None
            pct = 100.0 * change / abs(bm) if change is not None and bm else None
            paper = PAPER.get((experiment, gait, metric), {})
            rows.append({
                "experiment": experiment, "gait": gait, "metric": metric, "unit": UNITS[metric],
                "baseline": base.name, "treatment": treat.name,
                "baseline_mean": bm, "baseline_std": bs, "treatment_mean": tm, "treatment_std": ts,
                "change": change, "change_percent": pct,
                "paper_change": paper.get("paper_change"),
                "paper_change_percent": paper.get("paper_change_percent"),
                "seeds": min(len(metrics[base.name]), len(metrics[treat.name])),
                "falls": {"baseline": sum(bool(m["fell"]) for m in metrics[base.name]),
                          "treatment": sum(bool(m["fell"]) for m in metrics[treat.name])},
            })
    return rows


def _f(x, spec=".4g"):
    return "n/a" if x is None else format(x, spec)


def _mean_of(metrics, name, dotted):
    return _stats([_get(m, dotted) for m in metrics.get(name, [])])[0]


def _why(row, metrics, params):
    """A sentence on why ours differs from the paper's, from the measured runs (None where ours
    agrees within half the paper's change, or the paper gives no number)."""
    gait, metric = row["gait"], row["metric"]
    base, treat = row["baseline"], row["treatment"]
    ours, paper = row["change_percent"], row["paper_change_percent"]
    paper_abs = row["paper_change"]
    if paper is None and paper_abs is None:
        return None
    if paper_abs is not None and row["change"] is not None and row["change"] * paper_abs > 0 \
            and abs(row["change"] - paper_abs) < 0.5 * abs(paper_abs):
        return None
    points = 100 * row["change"] if metric.endswith("positive_fraction") and row["change"] is not None else None
    close = (paper is not None and paper_abs is None and ours is not None and ours * paper > 0
             and abs(ours - paper) < 0.5 * abs(paper))
    if close and points is not None and not abs(points - paper) < 0.5 * abs(paper):
        return (f"Ours agrees as a relative change ({ours:+.1f} %), not as percentage points ({points:+.1f}); "
                "the paper does not say which its figure is.")
    if close:
        return None
    com = params.get("com_planner", {})
    d = com.get("stability_margin_m")
    drift = _mean_of(metrics, base, "estimation_drift_m.end")
    if metric == "stability_margin.positive_fraction" and gait == "trot":
        pb = _mean_of(metrics, base, "stability_margin.positive_fraction")
        pt = _mean_of(metrics, treat, "stability_margin.positive_fraction")
        return (f"As for the mean: the CoM rides on the triangle's stance edge, so it is about as often just "
                f"outside as just inside ({_f(100 * pb if pb is not None else None, '.0f')} % and "
                f"{_f(100 * pt if pt is not None else None, '.0f')} % positive).")
    if metric.startswith("stability_margin") and gait == "trot":
        line_b = _mean_of(metrics, base, "support_polygon_margin.mean_m")
        line_t = _mean_of(metrics, treat, "support_polygon_margin.mean_m")
        raw_b = _mean_of(metrics, base, "stability_margin_odom.mean_m")
        raw_pf = _mean_of(metrics, base, "stability_margin_odom.positive_fraction")
        return (f"In a trot two feet carry the robot, so the CoM can only be held over the line between them "
                f"(measured: {_f(line_b, '+.4f')} m from it without and {_f(line_t, '+.4f')} m with CoM planning), "
                f"and that line is an edge of the planner's triangle, whose third vertex is a foothold not yet on "
                f"the ground: the CoM sits on that edge and the margin is about zero in both schemes. Two point "
                f"contacts give no moment about the line through them, so a CoM held {_f(d, '.2f')} m off it "
                f"(inside the triangle) would tip the robot about the diagonal. (Against the triangle as "
                f"published, in the leg odometry's frame, the baseline reads {_f(raw_b, '+.4f')} m and "
                f"{_f(100 * raw_pf if raw_pf is not None else None, '.0f')} % positive, only because the odometry "
                f"under-reads the speed and the true CoM runs ahead into the triangle: {_f(drift, '.2f')} m of "
                f"drift by the end of the run.)")
    if metric == "stability_margin.mean_m":
        return (f"The CoM target is the point at least d = {_f(d, '.2f')} m inside the triangle nearest to the "
                f"commanded path (config/tuned.yaml's 'nearest' rule; with the paper's d = 0.05 m and Eq. 4-7 "
                f"target the walk fell here), so CoM planning moves the CoM off the baseline's straight path only "
                f"where that path runs less than d inside, and then only to d inside; the paper's five times "
                f"larger d likely explains most of its larger gain.")
    if metric == "stability_margin.positive_fraction":
        return (f"Ours is {_f(ours, '+.1f')} % relative, {_f(100 * row['change'], '+.1f')} percentage points (the "
                f"paper does not say which its figure is). With d = {_f(d, '.2f')} m the planned CoM reaches a "
                f"new triangle only just inside it, and after each support switch the CoM is briefly outside the "
                f"new triangle in both schemes (the dips in fig13, as in the paper's Fig. 13).")
    if metric == "mean_fz_N":
        mg = 9.81 * (next((m["mass_kg"] for m in metrics.get(base, [])), 10.5))
        tb = _mean_of(metrics, base, "mean_total_fz_N")
        tt = _mean_of(metrics, treat, "mean_total_fz_N")
        ratio = (lambda x: None if x is None else x / mg)
        delta = params.get("grf_controller", {}).get("qp_delta")
        return (f"The stance feet together must carry the weight (m g = {mg:.0f} N) plus the small commanded "
                f"vertical acceleration, whatever the objective: the summed f_z is {_f(ratio(tb), '.3f')} m g "
                f"without ECO and {_f(ratio(tt), '.3f')} m g with it, and the mean per stance foot follows. ECO "
                f"(delta = {_f(delta, 'g')}, paper 10) can lower it only by giving up part of the wrench; a "
                f"{abs(paper):.0f} % drop as in the paper would need the QP without ECO to push "
                f"{100 / (1 - abs(paper) / 100) - 100:.0f} % more than the weight on average, which ours, "
                f"matching the wrench, does not.")
    if metric == "average_power_W":
        jb = _mean_of(metrics, base, "power_split_W.joule")
        mb = _mean_of(metrics, base, "power_split_W.mechanical")
        rb = _mean_of(metrics, base, "orientation_rmse_rad.roll")
        rt = _mean_of(metrics, treat, "orientation_rmse_rad.roll")
        share = jb / (jb + mb) if jb is not None and mb else None
        jt = _mean_of(metrics, treat, "power_split_W.joule")
        rise = (f" Here ECO even costs {ours:+.1f} %: it gives up part of the roll moment (roll RMSE "
                f"{_f(rb, '.3f')} rad without, {_f(rt, '.3f')} rad with ECO) and the Joule term grows "
                f"({_f(jb, '.1f')} -> {_f(jt, '.1f')} W)."
                if ours is not None and ours > 0 else
                f" (Roll RMSE {_f(rb, '.3f')} rad without, {_f(rt, '.3f')} rad with ECO.)")
        return (f"In the motor model {_f(100 * share if share is not None else None, '.0f')} % of the power is "
                f"Joule heating (i^2 R, so tau^2) of the joint torques, mostly those holding the weight, which "
                f"ECO cannot lower since the summed f_z stays m g; it only shifts force between the legs and "
                f"trims fx, fy.{rise} The paper's drop follows its f_z drop, with an energy model it does not "
                f"give.")
    return None


def write_comparison(out_dir, experiment, rows, metrics, params):
    from quad_stability_sim.report import write_json
    write_json(os.path.join(out_dir, "comparison.json"), rows)
    title = {"com-planning": "CoM planning: synchronous scheme against none (Sec. 4.4, Fig. 13)",
             "eco": "Energy-consumption optimisation: ECO on against off (Sec. 4.4, Fig. 14)"}[experiment]
    lines = [f"# {title}", "",
             "Change = treatment - baseline (mean over seeds); percent relative to the baseline's mean. "
             "Paper: Han et al. 2023, Sec. 4.4.", "",
             "| gait | metric | baseline mean +- std | treatment mean +- std | change | change % | paper | seeds |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        unit = f" {r['unit']}" if r["unit"] else ""
        paper = ("-" if r["paper_change"] is None and r["paper_change_percent"] is None else
                 (f"{r['paper_change']:+.4f}{unit}" if r["paper_change"] is not None else
                  f"{r['paper_change_percent']:+.2f} %"))
        falls = r["falls"]
        fall_note = f" (falls {falls['baseline']}/{falls['treatment']})" if falls["baseline"] or falls["treatment"] else ""
        lines.append(f"| {r['gait']} | {r['metric']} | {_f(r['baseline_mean'])} +- {_f(r['baseline_std'], '.2g')} | "
                     f"{_f(r['treatment_mean'])} +- {_f(r['treatment_std'], '.2g')} | {_f(r['change'], '+.4g')}{unit} | "
                     f"{_f(r['change_percent'], '+.2f')} | {paper} | {r['seeds']}{fall_note} |")
    notes = [(r, _why(r, metrics, params)) for r in rows]
    notes = [(r, w) for r, w in notes if w]
    if notes:
        lines += ["", "## Where ours differ", ""]
        for r, w in notes:
            lines.append(f"- {r['gait']}, {r['metric']}: {w}")
    return lines


def summary_table(conds, metrics):
    keys = [("fell", None), ("mean_velocity.vx", ".3f"), ("mean_velocity.vy", ".3f"), ("mean_velocity.wz", ".3f"),
            ("stability_margin.mean_m", ".4f"), ("stability_margin.positive_fraction", ".3f"),
            ("support_polygon_margin.mean_m", ".4f"), ("mean_fz_N", ".2f"), ("average_power_W", ".2f"),
            ("cost_of_transport", ".3f"), ("orientation_rmse_rad.roll", ".4f"), ("orientation_rmse_rad.pitch", ".4f"),
            ("orientation_rmse_rad.yaw", ".4f"), ("qp.solve_us_p50", ".0f"), ("real_time_factor", ".2f")]
    table = {}
    lines = ["| condition | " + " | ".join(k for k, _ in keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for c in conds:
        ms = metrics.get(c.name, [])
        row = {}
        cells = []
        for k, spec in keys:
            if k == "fell":
                falls = sum(bool(m["fell"]) for m in ms)
                row[k] = falls
                cells.append(f"{falls}/{len(ms)}")
                continue
            mean, std = _stats([_get(m, k) for m in ms])
            row[k] = {"mean": mean, "std": std}
            cells.append("n/a" if mean is None else f"{mean:{spec}} +- {std:.2g}")
        table[c.name] = dict(row, condition=asdict(c), seeds=len(ms))
        lines.append(f"| {c.name} | " + " | ".join(cells) + " |")
    return table, lines


def _series(out_dir, cond_name, seed=0):
    path = os.path.join(out_dir, cond_name, f"seed{seed}", "series.npz")
    if not os.path.isfile(path):
        return None
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _params_used(out_dir, conds):
    """The parameters of the first run that recorded them (run.json "params"), else the params file's."""
    for c in conds:
        path = os.path.join(out_dir, c.name, "seed0", "run.json")
        if os.path.isfile(path):
            with open(path) as f:
                info = json.load(f)
            if info.get("params"):
                return info["params"]
            from quad_stability.params import load_yaml
            return {n: load_yaml(info["params_file"], n) for n in ("com_planner", "grf_controller")}
    return {}


def experiment_plots(out_dir, experiment, conds, metrics):
    """The experiment's comparison figures; returns their paths."""
    from quad_stability_sim.report import _plt
    plt = _plt()
    paths = []

    def save(fig, name):
        fig.tight_layout()
        path = os.path.join(out_dir, name)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    def pair(gait):
        b = next((c for c in conds if c.gait == gait and c.role == "baseline"), None)
        t = next((c for c in conds if c.gait == gait and c.role == "treatment"), None)
        return b, t

    gaits = [g for g in ("walk", "trot") if all(pair(g)) and all(metrics.get(c.name) for c in pair(g))]
    if experiment == "com-planning" and gaits:
        fig, axes = plt.subplots(1, len(gaits) + 1, figsize=(5 * (len(gaits) + 1), 4))
        for ax, gait in zip(axes, gaits):
            for c, color in zip(pair(gait), ("C3", "C0")):
                s = _series(out_dir, c.name)
                if s is not None:
                    has = np.isfinite(s["stability_margin"])  # the triangle comes at marker_rate_hz
                    ax.plot(s["t"][has], s["stability_margin"][has], color=color, lw=0.8,
                            label=f"{'without' if c.scheme == 'none' else 'with'} CoM planning ({c.scheme})")
            ax.axhline(0, color="k", lw=0.8)
            ax.set_title(f"({'ab'[gaits.index(gait)]}) {gait}, seed 0")
            ax.set_xlabel("t (s)")
            ax.set_ylabel("stability margin (m)")
            ax.legend(loc="lower right", fontsize=8)
            ax.grid(alpha=0.3)
        ax = axes[-1]
        x = np.arange(len(gaits))
        ax2 = ax.twinx()
        for k, (role, color) in enumerate((("baseline", "C3"), ("treatment", "C0"))):
            cs = [pair(g)[k] for g in gaits]
            pf = [_stats([_get(m, "stability_margin.positive_fraction") for m in metrics[c.name]]) for c in cs]
            mm = [_stats([_get(m, "stability_margin.mean_m") for m in metrics[c.name]]) for c in cs]
            ax.bar(x + (k - 0.5) * 0.35, [100 * (p[0] or 0) for p in pf], 0.35, yerr=[100 * (p[1] or 0) for p in pf],
                   color=color, alpha=0.8, label=f"positive share, {cs[0].scheme}")
            ax2.plot(x + (k - 0.5) * 0.35, [1000 * (v[0] or 0) for v in mm], "o", color="k" if k else "0.5",
                     label=f"mean margin, {cs[0].scheme}")
        ax.set_xticks(x, gaits)
        ax.set_ylabel("positive margin share (%)")
        ax2.set_ylabel("mean margin (mm)")
        ax.legend(loc="upper right", fontsize=8)
        ax2.legend(loc="center right", fontsize=8)
        ax.set_title("(c) proportions and averages (mean +- std over seeds)")
        save(fig, "fig13_stability_margin_comparison.png")
    if experiment == "com-planning":
        a = next((c for c in conds if c.scheme == "asynchronous"), None)
        s_ = next((c for c in conds if c.name == "walk-synchronous-duty0.85"), None)
        if a and s_ and _series(out_dir, a.name) is not None and _series(out_dir, s_.name) is not None:
            fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
            for ax, c, tag in zip(axes, (a, s_), ("(c) asynchronous", "(d) synchronous")):
                s = _series(out_dir, c.name)
                ax.plot(s["t"], s["v_com_d"][:, 0], "k", label="planned vx")
                ax.plot(s["t"], s["v_world"][:, 0], "C0", lw=0.8, label="simulated vx")
                ax.plot(s["t"], s["v_com_d"][:, 1], "0.5", label="planned vy")
                ax.set_ylabel("CoM velocity (m/s)")
                ax.set_title(f"Fig. 4{tag} scheme, walk duty {c.walk_duty}, vx 0.2 m/s")
                ax.grid(alpha=0.3)
                ax.legend(loc="upper right", fontsize=8)
            axes[-1].set_xlabel("t (s)")
            save(fig, "fig04_com_velocity_sync_vs_async.png")
    if experiment == "eco" and gaits:
        fig, axes = plt.subplots(1, len(gaits) + 1, figsize=(5 * (len(gaits) + 1), 4))
        ax = axes[0]
        x = np.arange(len(gaits))
        for k, (label, color) in enumerate((("without ECO", "C3"), ("with ECO", "C0"))):
            fz = [_stats([m["mean_fz_N"] for m in metrics[pair(g)[k].name]]) for g in gaits]
            ax.bar(x + (k - 0.5) * 0.35, [v[0] or 0 for v in fz], 0.35, yerr=[v[1] or 0 for v in fz], color=color,
                   label=label)
        ax.set_xticks(x, gaits)
        ax.set_ylabel("mean f_z (N)")
        ax.set_title("(a) mean f_z (mean +- std over seeds)")
        ax.legend(fontsize=8)
        for ax, gait in zip(axes[1:], gaits):
            for c, color in zip(pair(gait), ("C3", "C0")):
                s = _series(out_dir, c.name)
                ap = _stats([m["average_power_W"] for m in metrics[c.name]])[0]
                if s is not None:
                    ax.plot(s["t"], s["power_W"], color=color, lw=0.6, alpha=0.8,
                            label=f"IP, ECO {'on' if c.eco else 'off'}")
                if ap is not None:
                    ax.axhline(ap, color=color, ls="--", label=f"AP {ap:.1f} W")
            ax.set_title(f"({'bc'[gaits.index(gait)]}) power during {dict(walk='walking', trot='trotting')[gait]}")
            ax.set_xlabel("t (s)")
            ax.set_ylabel("power (W)")
            ax.legend(loc="upper right", fontsize=8)
            ax.grid(alpha=0.3)
        save(fig, "fig14_eco_comparison.png")
    if experiment in ("speeds", "omni"):
        present = [c for c in conds if _series(out_dir, c.name) is not None and metrics.get(c.name)]
        if present:
            fig, axes = plt.subplots(1, 2, figsize=(12, 4))
            data, labels = [], []
            for c in present:
                s = _series(out_dir, c.name)
                m = metrics[c.name][0]["window"]
                sel = (s["t"] >= m["t_start_s"]) & (s["t"] <= m["t_end_s"])
                err = np.degrees(np.arctan2(np.sin(s["rpy"][sel] - np.column_stack(
                    [np.zeros(sel.sum()), np.zeros(sel.sum()), np.nan_to_num(s["yaw_d"][sel])])),
                    np.cos(s["rpy"][sel] - np.column_stack(
                        [np.zeros(sel.sum()), np.zeros(sel.sum()), np.nan_to_num(s["yaw_d"][sel])]))))
                for k, ang in enumerate(("roll", "pitch", "yaw")):
                    data.append(err[:, k])
                    labels.append(f"{c.name}\n{ang}")
            axes[0].boxplot(data, tick_labels=labels, showfliers=False)
            axes[0].tick_params(axis="x", labelsize=6)
            axes[0].set_ylabel("orientation error (deg)")
            axes[0].set_title("(a-b) base orientation error, seed 0")
            x = np.arange(len(present))
            for k, ang in enumerate(("roll", "pitch", "yaw")):
                st = [_stats([_get(m, f"orientation_rmse_rad.{ang}") for m in metrics[c.name]]) for c in present]
                axes[1].bar(x + (k - 1) * 0.27, [math.degrees(v[0] or 0) for v in st], 0.27,
                            yerr=[math.degrees(v[1] or 0) for v in st], label=ang)
            axes[1].set_xticks(x, [c.name for c in present], fontsize=8)
            axes[1].set_ylabel("RMSE (deg)")
            axes[1].set_title("(c) orientation RMSE (mean +- std over seeds)")
            axes[1].legend()
            for ax in axes:
                ax.grid(alpha=0.3, axis="y")
            save(fig, "fig12_orientation_comparison.png")
    return paths


def finish(out_dir, experiment, conds, seeds, command_line):
    """summary.{json,md}, comparison.{json,md} and the experiment's plots from the runs' outputs."""
    from quad_stability_sim.report import write_json
    metrics = load_metrics(out_dir, conds, seeds)
    table, lines = summary_table(conds, metrics)
    write_json(os.path.join(out_dir, "summary.json"), {"experiment": experiment, "seeds": seeds,
                                                        "command": command_line, "conditions": table})
    md = [f"# quad-stability-experiment {experiment}", "", f"    {command_line}", "",
          "Mean +- std over seeds (std with ddof 1); fell = falls/seeds.", ""] + lines
    if experiment in ("com-planning", "eco"):
        rows = comparison_rows(experiment, conds, metrics)
        comp = write_comparison(out_dir, experiment, rows, metrics, _params_used(out_dir, conds))
        comp[1:1] = ["", f"    {command_line}"]
        if experiment == "com-planning":
            comp += ["", "## The same run against other supports", "",
                     "stability_margin is the ground-truth CoM against the planner's triangle carried from the "
                     "estimator's frame into the world (see quad_stability_sim/report.py); "
                     "stability_margin_odom takes the triangle as published, in the drifting odom frame; "
                     "support_polygon_margin is against the stance feet actually down (in a trot only two: "
                     "never positive).", "",
                     "| gait | margin | baseline mean / positive | treatment mean / positive | change (m) |",
                     "|---|---|---|---|---|"]
            for gait in ("walk", "trot"):
                base = next((c for c in conds if c.gait == gait and c.role == "baseline"), None)
                treat = next((c for c in conds if c.gait == gait and c.role == "treatment"), None)
                if not (base and treat and metrics.get(base.name) and metrics.get(treat.name)):
                    continue
                for key in ("stability_margin", "stability_margin_odom", "support_polygon_margin"):
                    cells = []
                    means = []
                    for c in (base, treat):
                        mm = _stats([_get(m, f"{key}.mean_m") for m in metrics[c.name]])[0]
                        pf = _stats([_get(m, f"{key}.positive_fraction") for m in metrics[c.name]])[0]
                        means.append(mm)
                        cells.append(f"{_f(mm, '.4f')} m / {_f(pf, '.3f')}")
                    ch = means[1] - means[0] if None not in means else None
                    comp.append(f"| {gait} | {key} | {cells[0]} | {cells[1]} | {_f(ch, '+.4f')} |")
            a = [c for c in conds if c.walk_duty is not None]
            comp += ["", "## Asynchronous against synchronous (walk, duty 0.85)", "",
                     "| condition | stability margin mean (m) | positive share | CoM vx std (m/s) | seeds |",
                     "|---|---|---|---|---|"]
            for c in a:
                ms = metrics.get(c.name, [])
                mm = _stats([_get(m, "stability_margin.mean_m") for m in ms])
                pf = _stats([_get(m, "stability_margin.positive_fraction") for m in ms])
                vstd = []
                for k in range(seeds):
                    s = _series(out_dir, c.name, k)
                    if s is not None and ms:
                        w = ms[0]["window"]
                        sel = (s["t"] >= w["t_start_s"]) & (s["t"] <= w["t_end_s"])
                        vstd.append(float(np.std(s["v_com_d"][sel, 0])))
                comp.append(f"| {c.name} | {_f(mm[0])} +- {_f(mm[1], '.2g')} | {_f(pf[0], '.3f')} +- "
                            f"{_f(pf[1], '.2g')} | planned {_f(np.mean(vstd) if vstd else None, '.3f')} | {len(ms)} |")
        with open(os.path.join(out_dir, "comparison.md"), "w") as f:
            f.write("\n".join(comp) + "\n")
        md += [""] + comp
    plots = experiment_plots(out_dir, experiment, conds, metrics)
    if plots:
        md += ["", "Plots: " + ", ".join(os.path.basename(p) for p in plots)]
    with open(os.path.join(out_dir, "summary.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    return metrics


# ---------------------------------------------------------------- push recovery (one process)

PUSH_SPEED_M_S = {"walk": 0.1, "trot": 0.2}  # commanded vx: the slower speeds of Sec. 4.3
# The robot heads along world +x (yaw stays near 0 on a straight command), so base +y is world +y.
PUSH_DIRECTION_IN_WORLD = {"lateral": (0.0, 1.0, 0.0), "longitudinal": (1.0, 0.0, 0.0)}
PUSH_SETTLE_S = 2.0  # walking this long before the push (the command ramp and first steps are over)
# and this long after the push's end: the walk fell up to 2.3 s after a push (at 2.0 N s lateral,
# 6.25 N s longitudinal), while those that survived 8 s had their largest tilt within 2 s
PUSH_AFTER_S = 4.0
PUSH_STEP_NS = 0.5
# The simulator waits this long (wall time) for each command before it steps without one: on a
# loaded machine the default (1 s) was once exceeded and the trial fell for it, not for the push.
PUSH_OVERRIDES = {"pybullet_sim": {"lockstep_timeout_s": 30.0}}
PUSH_MAX_IMPULSE_NS = 20.0  # trot lateral first fell at 12 N s (tuned.yaml)


def push_start_s(pattern, t_gait_start_s, push_duration_s, not_before_s, tick_s) -> float:
    """Start (s, on the control tick grid) of the first push at or after not_before_s whose middle is
    the middle of a support phase of the gait started at t_gait_start_s. Trot: the stance of the
    diagonal LF+RH; walk: the three-leg support RF, RH, LH while LF swings. Phases count from
    LF's lift-off."""
    T = pattern.period_s
    sw = pattern.swing_fraction
    mid_phase = pattern.swing_start[0] + (sw / 2.0 if pattern.name == "walk" else sw + pattern.duty / 2.0)
    k = math.ceil((not_before_s + push_duration_s / 2.0 - t_gait_start_s) / T - mid_phase - 1e-9)
    t_mid_s = t_gait_start_s + (k + mid_phase) * T
    return round(round((t_mid_s - push_duration_s / 2.0) / tick_s) * tick_s, 9)


class LockstepBroken(RuntimeError):
    """The simulator stepped without a command (a missed deadline): the trial depends on the
    machine's load and says nothing about the controller."""


def _push_node_class():
    from geometry_msgs.msg import WrenchStamped
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from quad_stability.gait_scheduler import gait_state_from_phases
    from quad_stability.nodes import common
    from quad_stability.nodes.conversions import gait_arrays, to_vector3

    class PushNode(Node):
        """Sends one push on /sim/push at the /clock tick of t_push_s, and notes which legs
        /gait/state has in stance during it."""

        def __init__(self, t_push_s, force_in_world_N, duration_s, **kwargs):
            super().__init__("push_trial", **kwargs)
            self.t_push_s, self.t_end_s = t_push_s, t_push_s + duration_s
            self.force = np.asarray(force_in_world_N, float)
            self.pub = self.create_publisher(WrenchStamped, "sim/push", common.QOS_COMMAND)
            self.create_subscription(Clock, "/clock", self.on_clock, common.QOS_STREAM)
            self.create_subscription(JointState, "gait/state", self.on_gait, common.QOS_STREAM)
            self.sent_at_s = None
            self.stance_during_push = np.ones(4, bool)  # AND over the push's ticks
            self.gait_ticks_in_push = 0

        def on_clock(self, msg):
            t = common.stamp_s(msg.clock)
            if self.sent_at_s is None and t >= self.t_push_s - 1e-9:
                push = WrenchStamped()
                push.header.stamp = msg.clock
                push.header.frame_id = "odom"
                push.wrench.force = to_vector3(self.force)
                self.pub.publish(push)
                self.sent_at_s = t

        def on_gait(self, msg):
            t = common.stamp_s(msg.header.stamp)
            if self.t_push_s - 1e-9 <= t < self.t_end_s - 1e-9:
                state = gait_state_from_phases(t, *gait_arrays(msg))
                self.stance_during_push &= state.contact
                self.gait_ticks_in_push += 1

    return PushNode


def push_trial(gait: str, direction: str, impulse_Ns: float, params_file=None, speed_m_s=None,
               settle_s=PUSH_SETTLE_S, after_s=PUSH_AFTER_S) -> dict:
    """One push on a fresh in-process stack: walk or trot forward, one push of impulse_Ns at
    mid-stance after settle_s, after_s more. survived: the monitor's fall test (base height and
    tilt, monitor.FALL_HEIGHT_M / FALL_TILT_RAD) never fired."""
    from rclpy.parameter import Parameter

    from quad_stability.legs import LEG_NAMES
    from quad_stability_sim.monitor import CommandStep
    from quad_stability_sim.stack import InProcessStack

    vx = PUSH_SPEED_M_S[gait] if speed_m_s is None else float(speed_m_s)
    wall0 = time.monotonic()
    with InProcessStack(params_file, overrides=PUSH_OVERRIDES, gait=gait,
                        schedule=[CommandStep(0.0, vx, 0.0, 0.0)]) as stack:
        sim_p = stack.nodes["pybullet_sim"].p
        duration_s = float(sim_p["push_duration_s"])
        scheduler = stack.nodes["gait_scheduler"].scheduler
        # the scheduler stands from t = 0 and starts the gait settle_s later (the command is there from t = 0)
        t_push = push_start_s(scheduler.patterns[gait], scheduler.settle_s, duration_s, settle_s,
                              1.0 / sim_p["control_rate_hz"])
        force_N = impulse_Ns / duration_s
        force_in_world = force_N * np.array(PUSH_DIRECTION_IN_WORLD[direction])
        pusher = _push_node_class()(t_push, force_in_world, duration_s, context=stack.context,
                                    parameter_overrides=[Parameter("use_sim_time", value=True)])
        stack.executor.add_node(pusher)
        t_end = t_push + duration_s + after_s
        try:
            summary = stack.run(t_end)
        finally:
            stack.executor.remove_node(pusher)
            pusher.destroy_node()
        misses = stack.nodes["pybullet_sim"].deadline_misses
        if misses:
            raise LockstepBroken(f"{misses} missed deadline(s) in the {gait} {direction} {impulse_Ns:g} N s trial")
        if not summary["fell"] and stack.monitor.sim_time_s < t_end - 1e-6:
            raise RuntimeError(f"push trial stopped at {stack.monitor.sim_time_s:.2f} s of {t_end:.2f} s (wall timeout)")
        if pusher.sent_at_s is None:
            raise RuntimeError(f"the {gait} fell at {summary['fell_at_s']:.2f} s, before the push")
        # columns: t, x, y, z, yaw, vx_base, vy_base, wz, tilt
        s = np.array(stack.monitor.samples)
    before = s[s[:, 0] < t_push]
    after = s[s[:, 0] >= t_push]
    p0 = before[-1, 1:3]  # world x, y at the push
    dx = after[:, 1] - p0[0] - vx * (after[:, 0] - t_push)  # from the commanded forward motion
    dy = after[:, 2] - p0[1]

    def v_world_xy(row):  # base-frame velocity turned by yaw (roll and pitch are small)
        c, sn = math.cos(row[4]), math.sin(row[4])
        return np.array([c * row[5] - sn * row[6], sn * row[5] + c * row[6]])

    in_push = after[after[:, 0] <= t_push + duration_s + 1e-9]
    dv = v_world_xy(in_push[-1]) - v_world_xy(before[-1])
    return {
        "impulse_Ns": float(impulse_Ns), "force_N": float(force_N), "push_time_s": float(t_push),
        "push_duration_s": duration_s, "force_in_world_N": force_in_world.tolist(),
        "survived": not summary["fell"], "fell_at_s": summary["fell_at_s"],
        "max_tilt_rad": float(after[:, 8].max()), "max_tilt_before_push_rad": float(before[:, 8].max()),
        "min_height_m": float(after[:, 3].min()),
        "max_lateral_displacement_m": float(np.abs(dy).max()),
        "max_longitudinal_displacement_m": float(np.abs(dx).max()),
        "velocity_change_along_push_m_s": float(dv @ np.array(PUSH_DIRECTION_IN_WORLD[direction])[:2]),
        "stance_legs_during_push": [LEG_NAMES[i] for i in np.flatnonzero(pusher.stance_during_push)],
        "sim_time_s": summary["sim_time_s"], "wall_time_s": time.monotonic() - wall0,
    }


def push_impulses(step_Ns, max_impulse_Ns):
    """step, 2 step, ... up to the cap (rounded: 0.1 + 0.2 is not 0.3 in floats)."""
    n = int(math.floor(max_impulse_Ns / step_Ns + 1e-9))
    return [round(k * step_Ns, 9) for k in range(1, n + 1)]


def push_campaign(gait, direction, step_Ns=PUSH_STEP_NS, max_impulse_Ns=PUSH_MAX_IMPULSE_NS, refine=0,
                  params_file=None, progress=_progress) -> dict:
    """Rising impulses until the first fall (or the cap), then `refine` bisections between the
    last impulse survived and the first that was not. push.json's content."""
    impulses = push_impulses(step_Ns, max_impulse_Ns)
    trials = []
    t0 = time.monotonic()

    def run(impulse, label):
        for attempt in range(3):
            try:
                r = push_trial(gait, direction, impulse, params_file=params_file)
                break
            except LockstepBroken as e:
                progress(f"[{label}] {e}: the machine is too loaded; again")
        else:
            raise LockstepBroken(f"{gait} {direction} {impulse:g} N s: three trials missed deadlines")
        trials.append(r)
        status = "survived" if r["survived"] else f"FELL at {r['fell_at_s']:.2f} s"
        progress(f"[{label}] push {gait} {direction} {impulse:.3g} N s ({r['force_N']:.4g} N for "
                 f"{r['push_duration_s']:g} s from t = {r['push_time_s']:.3f} s) ... {status}, "
                 f"max tilt {r['max_tilt_rad']:.3f} rad, {r['wall_time_s']:.0f} s")
        return r["survived"]

    survived_Ns, failed_Ns = 0.0, None
    for k, impulse in enumerate(impulses, 1):
        if not run(impulse, f"{k}/{len(impulses)}"):
            failed_Ns = impulse
            break
        survived_Ns = impulse
    for k in range(refine if failed_Ns is not None else 0):
        mid = round((survived_Ns + failed_Ns) / 2.0, 9)
        if run(mid, f"refine {k + 1}/{refine}"):
            survived_Ns = mid
        else:
            failed_Ns = mid
    from quad_stability_sim.monitor import FALL_HEIGHT_M, FALL_TILT_RAD
    return {
        "gait": gait, "direction": direction, "max_survived_impulse_Ns": survived_Ns,
        "first_failed_impulse_Ns": failed_Ns, "capped": failed_Ns is None,
        "commanded_vx_m_s": PUSH_SPEED_M_S[gait], "direction_in_world": list(PUSH_DIRECTION_IN_WORLD[direction]),
        "settle_s": PUSH_SETTLE_S, "after_push_s": PUSH_AFTER_S, "step_Ns": step_Ns,
        "max_impulse_Ns": max_impulse_Ns, "refine": refine,
        "timing": ("push centred on mid-stance: trot, the stance of LF+RH; walk, the three-leg support "
                   "RF, RH, LH while LF swings"),
        "survival_criterion": (f"the monitor's fall test never fires until {PUSH_AFTER_S:g} s after the push: "
                               f"base height >= {FALL_HEIGHT_M} m and tilt <= {FALL_TILT_RAD} rad"),
        "params_file": params_file, "wall_time_s": time.monotonic() - t0, "trials": trials,
    }


def push_plot(result, path):
    from quad_stability_sim.monitor import FALL_TILT_RAD
    from quad_stability_sim.report import _plt
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for ok, marker, color, label in ((True, "o", "C2", "survived"), (False, "x", "C3", "fell")):
        sel = [t for t in result["trials"] if t["survived"] is ok]
        ax.plot([t["impulse_Ns"] for t in sel], [t["max_tilt_rad"] for t in sel], marker, color=color,
                ls="none", ms=8, label=label)
    ax.axhline(FALL_TILT_RAD, color="k", ls="--", lw=0.8, label="fall tilt")
    ax.axvline(result["max_survived_impulse_Ns"], color="C0", ls=":", label="max survived")
    ax.set_xlabel("impulse (N s), 0.1 s push")
    ax.set_ylabel("max tilt after the push (rad)")
    ax.set_title(f"push recovery: {result['gait']}, {result['direction']} push at mid-stance")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def push_main(args, argv) -> int:
    from quad_stability_sim.report import write_json
    from quad_stability_sim.stack import default_params_file
    # the trials run here, one after another: this process takes the domain of job slot 0
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_base)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)
    out_dir = os.path.abspath(args.out or os.path.join(DEFAULT_OUT, "push", f"{args.gait}-{args.direction}"))
    os.makedirs(out_dir, exist_ok=True)
    params_file = os.path.abspath(args.params or default_params_file())
    n = len(push_impulses(args.step, args.max_impulse))
    _progress(f"push: {args.gait}, {args.direction}, up to {n} impulses of {args.step:g} N s steps to "
              f"{args.max_impulse:g} N s (+ {args.refine} refinements), domain {args.domain_base}, into {out_dir}")
    try:
        result = push_campaign(args.gait, args.direction, args.step, args.max_impulse, args.refine, params_file)
    except LockstepBroken as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    result["command"] = "quad-stability-experiment " + " ".join(argv)
    write_json(os.path.join(out_dir, "push.json"), result)
    push_plot(result, os.path.join(out_dir, "push.png"))
    capped = " (the cap: none fell)" if result["capped"] else f", first failure {result['first_failed_impulse_Ns']:g} N s"
    _progress(f"push: {len(result['trials'])} trials in {result['wall_time_s']:.0f} s; "
              f"see {os.path.join(out_dir, 'push.json')}")
    print(f"{args.gait} {args.direction}: max survived impulse {result['max_survived_impulse_Ns']:g} N s{capped}")
    return 0


def parse_args(argv):
    p = argparse.ArgumentParser(prog="quad-stability-experiment", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", nargs="?", choices=EXPERIMENTS + ("push",))
    p.add_argument("--seeds", type=int, default=3, help="seeds per condition (default 3)")
    p.add_argument("--duration", type=float, default=10.0, help="sim seconds per run (default 10)")
    p.add_argument("--out", help=f"output directory (default {DEFAULT_OUT}/<experiment>)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel runs (default: the cores)")
    p.add_argument("--gaits", default="walk,trot", help="only these gaits (default walk,trot)")
    p.add_argument("--conditions", default=None, help="only these condition names (comma-separated)")
    p.add_argument("--params", default=None, help="base parameters (default config/tuned.yaml)")
    p.add_argument("--no-render", action="store_true", help="no robot snapshots or GIF (else seed 0 of each)")
    p.add_argument("--domain-base", type=int, default=DEFAULT_DOMAIN_BASE,
                   help=f"ROS_DOMAIN_ID of job slot 0; slot j uses base + j (default {DEFAULT_DOMAIN_BASE})")
    p.add_argument("--report-only", action="store_true",
                   help="no new runs: the reports and comparisons again from the bags already in --out")
    p.add_argument("--run-one", metavar="RUN_DIR", help=argparse.SUPPRESS)  # the child process
    push = p.add_argument_group("push")
    push.add_argument("--gait", choices=("walk", "trot"), help="push: the gait")
    push.add_argument("--direction", choices=tuple(PUSH_DIRECTION_IN_WORLD), help="push: along world +y or +x")
    push.add_argument("--step", type=float, default=PUSH_STEP_NS,
                      help=f"push: impulse step and first impulse, N s (default {PUSH_STEP_NS:g})")
    push.add_argument("--max-impulse", type=float, default=PUSH_MAX_IMPULSE_NS,
                      help=f"push: the largest impulse tried, N s (default {PUSH_MAX_IMPULSE_NS:g})")
    push.add_argument("--refine", type=int, default=0,
                      help="push: bisections between the last survived and the first failed impulse (default 0)")
    args = p.parse_args(argv)
    if args.run_one is None and args.experiment is None:
        p.error("the experiment is required")
    if args.experiment == "push":
        if args.gait is None or args.direction is None:
            p.error("push needs --gait walk|trot and --direction lateral|longitudinal")
        if not (math.isfinite(args.step) and math.isfinite(args.max_impulse) and 0 < args.step <= args.max_impulse):
            p.error("push: --step must be > 0 and at most --max-impulse")
        if args.refine < 0:
            p.error("push: --refine must be >= 0")
    elif args.gait is not None or args.direction is not None:
        p.error("--gait and --direction are the push experiment's (the others take --gaits)")
    if args.seeds < 1 or args.jobs < 1 or args.duration <= 0:
        p.error("--seeds and --jobs must be >= 1 and --duration > 0")
    if not 0 <= args.domain_base or args.domain_base + args.jobs - 1 > 232:
        p.error("--domain-base + --jobs - 1 must be a ROS domain id in [0, 232]")
    return args


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    if args.run_one:
        return report_one(args.run_one) if args.report_only else run_one(args.run_one)
    if args.experiment == "push":
        return push_main(args, argv)
    from quad_stability_sim.stack import default_params_file
    out_dir = os.path.abspath(args.out or os.path.join(DEFAULT_OUT, args.experiment))
    gaits = set(args.gaits.split(","))
    names = set(args.conditions.split(",")) if args.conditions else None
    conds = [c for c in conditions(args.experiment) if c.gait in gaits and (names is None or c.name in names)]
    if not conds:
        print("error: no condition left after --gaits/--conditions", file=sys.stderr)
        return 2
    params_file = os.path.abspath(args.params or default_params_file())
    runs = []
    for c in conds:
        for k in range(args.seeds):
            d = os.path.join(out_dir, c.name, f"seed{k}")
            if args.report_only:
                if os.path.isdir(os.path.join(d, "bag")) and os.path.isfile(os.path.join(d, "run.json")):
                    runs.append(Run(len(runs) + 1, c, k, d))
                continue
            if os.path.exists(os.path.join(d, "bag")):
                import shutil
                shutil.rmtree(d)  # a new run replaces the old one: the recorder wants an empty bag dir
            os.makedirs(d, exist_ok=True)
            from quad_stability_sim.report import write_json
            write_json(os.path.join(d, "run.json"), {
                "experiment": args.experiment, "condition": asdict(c), "seed": k, "gait": c.gait,
                "scheme": c.scheme, "eco": c.eco, "command": {"vx": c.vx, "vy": c.vy, "wz": c.wz},
                "duration_s": args.duration, "params_file": params_file, "overrides": c.overrides(k),
                "render": (k == 0 and not args.no_render), "status": "pending"})
            runs.append(Run(len(runs) + 1, c, k, d))
    jobs = min(args.jobs, len(runs))
    command_line = "quad-stability-experiment " + " ".join(argv)
    _progress(f"{args.experiment}: {len(conds)} conditions x {args.seeds} seeds = {len(runs)} runs of "
              f"{args.duration:g} s, {jobs} at a time, into {out_dir}")
    t0 = time.monotonic()
    if not runs:
        print(f"error: no recorded run in {out_dir}", file=sys.stderr)
        return 2
    failed = execute(runs, jobs, args.domain_base, args.experiment, args.report_only)
    finish(out_dir, args.experiment, conds, args.seeds, command_line)
    _progress(f"{args.experiment}: {len(runs) - len(failed)}/{len(runs)} runs done in "
              f"{time.monotonic() - t0:.0f} s; see {os.path.join(out_dir, 'summary.md')}")
    if args.experiment in ("com-planning", "eco"):
        with open(os.path.join(out_dir, "comparison.md")) as f:
            print(f.read())
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
