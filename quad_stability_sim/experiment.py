"""quad-stability-experiment: the paper's comparisons (Sec. 4.1-4.4), headless, in lockstep.

    quad-stability-experiment {omni,speeds,com-planning,eco} [--seeds N] [--duration S]
                              [--out DIR] [--jobs J] [--gaits walk,trot] [--conditions A,B]
                              [--no-render] [--domain-base ID]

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
                    ax.plot(s["t"], s["stability_margin"], color=color, lw=0.8,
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


def parse_args(argv):
    p = argparse.ArgumentParser(prog="quad-stability-experiment", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", nargs="?", choices=EXPERIMENTS)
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
    args = p.parse_args(argv)
    if args.run_one is None and args.experiment is None:
        p.error("the experiment is required")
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
