"""Running an experiment's conditions x seeds: each run a Ray task (a local Ray by default, or a
cluster's) that starts a child process on the ROS domain of its job slot, at most `jobs` at a
time, with a progress line as each starts and ends. The child (`--run-one RUN_DIR`) runs the
in-process stack with a bag recorder and writes the run's report."""
import json
import os
import shutil
import signal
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
        "ros_domain_id": int(os.environ.get("ROS_DOMAIN_ID", "0")),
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
    slot: int = -1
    started: float = 0.0
    code: int | None = None
    error: str = ""  # Ray's, when the task itself failed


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


def run_in_child(run_dir: str, domain_id: int, report_only: bool) -> int:
    """One run (a Ray task): `--run-one RUN_DIR` in a child process on ROS domain domain_id, its
    output in RUN_DIR/log.txt; returns its exit code.

    A child rather than the run in the Ray worker itself: Ray keeps a worker for task after task,
    while a run needs a process of its own. The ROS wheels re-exec the interpreter at start-up,
    the domain id and the discovery range are read from the environment when DDS starts,
    rclpy's logging and Fast DDS's participants are per process, and a run that hangs or
    crashes (pybullet, DDS) must take down only itself, with its output in its own log."""
    argv = [sys.executable, "-m", "quad_stability_sim.experiment", "--run-one", run_dir] + (
        ["--report-only"] if report_only else [])
    with open(os.path.join(run_dir, "report_log.txt" if report_only else "log.txt"), "w") as log:
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=child_env(domain_id),
                                cwd=source_root())
        try:
            return proc.wait()
        finally:  # cancelled (Ctrl-C in the driver: ray.cancel): our child goes too
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()


# Ray on this machine: no dashboard, a small object store (the tasks pass only paths and exit
# codes; the runs write their files themselves), node address 127.0.0.1 (its servers still listen
# on every interface, behind Ray's token authentication), no usage report.
OBJECT_STORE_BYTES = 80 * 1024 * 1024  # about Ray's minimum


def start_ray(jobs: int, address: str | None):
    """A local Ray of `jobs` CPUs, or joins the cluster at address ("auto": the one `ray start`
    left running here). Returns the seconds it took."""
    import logging

    import ray
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    t0 = time.monotonic()
    if address:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    else:
        # the local workers inherit the environment: they import this very code
        os.environ["PYTHONPATH"] = os.pathsep.join(
            [source_root()] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
        ray.init(num_cpus=jobs, include_dashboard=False, object_store_memory=OBJECT_STORE_BYTES,
                 _node_ip_address="127.0.0.1", log_to_driver=False, logging_level=logging.WARNING)
    return time.monotonic() - t0


def _outcome(run):
    """The progress line's end for a run that has finished."""
    wall = time.monotonic() - run.started
    if run.code != 0:
        why = run.error or f"exit {run.code}, see {os.path.join(run.dir, 'log.txt')}"
        return f"FAILED ({why}) {wall:.0f} s"
    with open(os.path.join(run.dir, "metrics.json")) as f:
        m = json.load(f)
    fell = f", fell at {m['fell_at_s']:.2f} s" if m["fell"] else ""
    return f"done {wall:.0f} s{fell}"


def execute(runs, jobs: int, domain_base: int, experiment: str, report_only=False, address=None):
    """Runs each Run as a Ray task (run_in_child), at most `jobs` at a time, each on the ROS
    domain of its job slot (domain_base + slot: a slot is free again when its run ends, so no two
    runs at a time share a domain); a progress line as each starts and ends. Ray is local (jobs
    CPUs) unless address names a cluster, whose nodes need this package and --out on a shared
    file system. Returns the failed runs."""
    import ray

    def stop(signum, frame):  # `kill` as Ctrl-C: cancel the tasks, which stop their children
        raise KeyboardInterrupt
    started_here = not ray.is_initialized()
    if started_here:
        took = start_ray(jobs, address)
        progress(f"ray: {'joined ' + address if address else f'local, {jobs} CPUs'}, up in {took:.1f} s")
    previous = signal.signal(signal.SIGTERM, stop)  # after ray.init, which sets a handler of its own
    task = ray.remote(num_cpus=1, max_retries=0)(run_in_child)
    pending = list(runs)
    free_slots = list(range(jobs))
    active = {}  # Ray object ref -> Run
    failed = []
    try:
        while pending or active:
            while pending and free_slots:
                run = pending.pop(0)
                run.slot, run.started = free_slots.pop(0), time.monotonic()
                active[task.remote(run.dir, domain_base + run.slot, report_only)] = run
                progress(f"{_label(run, len(runs), experiment)} started (domain {domain_base + run.slot})")
            done, _ = ray.wait(list(active), num_returns=1)
            for ref in done:
                run = active.pop(ref)
                try:
                    run.code = ray.get(ref)
                except ray.exceptions.RayError as e:
                    run.code, run.error = -1, f"{type(e).__name__}: {str(e).splitlines()[0]}"
                free_slots.append(run.slot)
                free_slots.sort()
                if run.code != 0:
                    failed.append(run)
                progress(f"{_label(run, len(runs), experiment)} {_outcome(run)}")
    except KeyboardInterrupt:
        for ref in active:  # each task then stops its child (run_in_child's finally)
            ray.cancel(ref)
        if active:
            ray.wait(list(active), num_returns=len(active), timeout=15)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        if started_here:
            ray.shutdown()
    return failed
