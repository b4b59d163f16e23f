"""Running an experiment's conditions x seeds: each run in a child process of its own ROS
domain, at most `jobs` at a time, with a progress line as each starts and ends. The child
(`--run-one RUN_DIR`) runs the in-process stack with a bag recorder and writes the run's report."""
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass

from quad_stability_sim.experiment.condition import Condition
from quad_stability_sim.experiment.results import run_dir as run_dir_of

NOT_RECORDED = ("/clock",)  # 500 Hz and carried by every stamp anyway


def progress(text):
    print(text, file=sys.stderr, flush=True)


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

def source_root():
    import quad_stability_sim
    return os.path.dirname(os.path.dirname(os.path.abspath(quad_stability_sim.__file__)))


def use_ros_domain(env, domain_id: int):
    """Sets env (a dict or os.environ) to ROS domain domain_id, on this host only."""
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)


def child_env(domain_id: int) -> dict:
    env = dict(os.environ)
    use_ros_domain(env, domain_id)
    # the children import this very code (a checkout need not be reinstalled)
    env["PYTHONPATH"] = os.pathsep.join([source_root()] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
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


def plan_runs(experiment, conds, seeds, out_dir, duration_s, params_file, render=True, report_only=False):
    """One Run per condition and seed. A new run gets an empty directory and its run.json (an
    old one there is replaced); report_only takes the recorded runs already in out_dir."""
    from quad_stability_sim.report import write_json
    runs = []
    for c in conds:
        for k in range(seeds):
            d = run_dir_of(out_dir, c.name, k)
            if report_only:
                if os.path.isdir(os.path.join(d, "bag")) and os.path.isfile(os.path.join(d, "run.json")):
                    runs.append(Run(len(runs) + 1, c, k, d))
                continue
            if os.path.exists(os.path.join(d, "bag")):
                shutil.rmtree(d)  # the recorder wants an empty bag dir
            os.makedirs(d, exist_ok=True)
            write_json(os.path.join(d, "run.json"), {
                "experiment": experiment, "condition": asdict(c), "seed": k, "gait": c.gait,
                "scheme": c.scheme, "eco": c.eco, "command": {"vx": c.vx, "vy": c.vy, "wz": c.wz},
                "duration_s": duration_s, "params_file": params_file, "overrides": c.overrides(k),
                "render": (k == 0 and render), "status": "pending"})
            runs.append(Run(len(runs) + 1, c, k, d))
    return runs


def _label(run, total, experiment):
    return f"[{run.index}/{total}] {experiment} {run.condition.name} seed {run.seed} ..."


def _start(run, slot, domain_base, report_only):
    run.slot = slot
    run.log = open(os.path.join(run.dir, "report_log.txt" if report_only else "log.txt"), "w")
    argv = [sys.executable, "-m", "quad_stability_sim.experiment", "--run-one", run.dir] + (
        ["--report-only"] if report_only else [])
    run.proc = subprocess.Popen(argv, stdout=run.log, stderr=subprocess.STDOUT,
                                env=child_env(domain_base + slot), cwd=source_root())
    run.started = time.monotonic()


def _outcome(run):
    """The progress line's end for a run that has exited."""
    wall = time.monotonic() - run.started
    if run.code != 0:
        return f"FAILED (exit {run.code}, see {os.path.join(run.dir, 'log.txt')}) {wall:.0f} s"
    with open(os.path.join(run.dir, "metrics.json")) as f:
        m = json.load(f)
    fell = f", fell at {m['fell_at_s']:.2f} s" if m["fell"] else ""
    return f"done {wall:.0f} s{fell}"


def _stop(active):
    for run in active:  # our own children, by their process
        run.proc.terminate()
    for run in active:
        try:
            run.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            run.proc.kill()


def execute(runs, jobs: int, domain_base: int, experiment: str, report_only=False):
    """Runs each Run in a child process, at most `jobs` at a time; returns the failed ones."""
    pending = list(runs)
    active = []
    free_slots = list(range(jobs))
    failed = []
    try:
        while pending or active:
            while pending and free_slots:
                run = pending.pop(0)
                _start(run, free_slots.pop(0), domain_base, report_only)
                progress(f"{_label(run, len(runs), experiment)} started (domain {domain_base + run.slot})")
                active.append(run)
            time.sleep(0.2)
            for run in [r for r in active if r.proc.poll() is not None]:
                run.code = run.proc.returncode
                run.log.close()
                active.remove(run)
                free_slots.append(run.slot)
                free_slots.sort()
                if run.code != 0:
                    failed.append(run)
                progress(f"{_label(run, len(runs), experiment)} {_outcome(run)}")
    except KeyboardInterrupt:
        _stop(active)
        raise
    return failed
