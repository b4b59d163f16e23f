"""quad-stability-experiment end to end on a tiny scenario: the ECO comparison for the walk,
one seed, 2 s of sim time, both runs in parallel (each in its own ROS domain)."""
import json
import math
import os
import subprocess
import sys

import pytest

import domains
from quad_stability_sim import experiment

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROW_KEYS = {"experiment", "gait", "metric", "baseline_mean", "baseline_std", "treatment_mean", "treatment_std",
            "change_percent", "paper_change_percent", "seeds", "n", "ci95_low", "ci95_high", "p_value"}


@pytest.fixture(scope="module")
def eco_walk(tmp_path_factory):
    out = tmp_path_factory.mktemp("eco")
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domains.domain("experiment")),
               PYTHONPATH=ROOT, MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, "-m", "quad_stability_sim.experiment", "eco", "--gaits", "walk", "--seeds", "1",
         "--duration", "2", "--jobs", "2", "--out", str(out), "--domain-base", str(domains.domain("experiment"))],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    return out, proc


def test_the_cli_runs_and_shows_its_progress(eco_walk):
    out, proc = eco_walk
    assert proc.returncode == 0, proc.stderr + "".join(
        open(os.path.join(out, c, "seed0", "log.txt")).read()[-3000:] for c in ("walk-eco-off", "walk-eco-on")
        if os.path.exists(os.path.join(out, c, "seed0", "log.txt")))
    assert "[1/2] eco walk-eco-off seed 0 ... done" in proc.stderr
    assert "[2/2] eco walk-eco-on seed 0 ... done" in proc.stderr
    assert "| walk | mean_fz_N |" in proc.stdout  # the comparison table


def test_every_run_writes_its_bag_run_json_metrics_plots_and_pictures(eco_walk):
    out, _ = eco_walk
    for cond, eco in (("walk-eco-off", False), ("walk-eco-on", True)):
        d = out / cond / "seed0"
        assert (d / "bag" / "metadata.yaml").is_file()
        assert any(n.endswith(".mcap") for n in os.listdir(d / "bag"))
        run = json.loads((d / "run.json").read_text())
        assert run["status"] == "done" and run["overrides"]["grf_controller"]["eco"] is eco
        assert run["overrides"]["pybullet_sim"]["seed"] == 0
        m = json.loads((d / "metrics.json").read_text())
        assert (m["gait"], m["scheme"], m["eco"]) == ("walk", "synchronous", eco)
        assert m["fell"] is False and m["duration_s"] == pytest.approx(2.0, abs=0.01)
        assert m["commanded_velocity"]["vx"] == pytest.approx(0.2)
        assert m["qp"]["solves"] > 400 and m["deadline_misses"] == 0
        assert m["mean_fz_N"] > 10 and m["average_power_W"] > 0 and m["real_time_factor"] > 0
        for name in ("fig04_com_velocity.png", "fig08_rf_grf_torques.png", "fig09_rf_joint_tracking.png",
                     "fig11_com_orientation.png", "fig12_orientation_errors.png", "fig13_stability_margin.png",
                     "fig14_power.png", "snapshots.png", "snapshot_top.png", "robot.gif", "series.npz"):
            assert (d / name).stat().st_size > 0, f"{cond}: {name}"


def test_the_comparison_files_hold_one_row_per_gait_and_metric(eco_walk):
    out, _ = eco_walk
    rows = json.loads((out / "comparison.json").read_text())
    assert [r["metric"] for r in rows] == list(experiment.COMPARED)
    for r in rows:
        assert ROW_KEYS <= set(r)
        assert (r["experiment"], r["gait"], r["seeds"]) == ("eco", "walk", 1)
        assert r["baseline_std"] == 0.0  # one seed
        assert r["n"] == 1 and r["ci95_low"] is None and r["p_value"] is None  # no statistics of one pair
    by_metric = {r["metric"]: r for r in rows}
    assert by_metric["mean_fz_N"]["paper_change_percent"] == -13.42
    # the paper's readings: the realized f_z comes from the simulator's /ground_truth/foot_forces
    assert by_metric["mean_fz_realized_N"]["paper_change_percent"] == -13.42
    for metric in ("mean_fz_realized_N", "mean_fz_commanded_N", "average_power_tau_W", "stability_margin_feet.mean_m"):
        assert by_metric[metric]["baseline_mean"] is not None and by_metric[metric]["treatment_mean"] is not None
    assert 0.5 < by_metric["mean_fz_realized_N"]["baseline_mean"] / by_metric["mean_fz_N"]["baseline_mean"] < 1.5
    assert by_metric["average_power_W"]["paper_change_percent"] == -11.25
    fz = by_metric["mean_fz_N"]
    assert fz["change_percent"] == pytest.approx(
        100 * (fz["treatment_mean"] - fz["baseline_mean"]) / fz["baseline_mean"])
    md = (out / "comparison.md").read_text()
    assert "-13.42 %" in md and "| walk | average_power_W |" in md
    assert (out / "fig14_eco_comparison.png").stat().st_size > 0
    assert (out / "summary.md").is_file() and (out / "summary.json").is_file()


def test_the_report_of_a_recorded_bag_is_the_same_later(eco_walk, tmp_path):
    out, _ = eco_walk
    from quad_stability_sim import report
    run_dir = out / "walk-eco-on" / "seed0"
    again = report.report_dir(str(run_dir), out_dir=str(tmp_path), plots=False, render=False)
    first = json.loads((run_dir / "metrics.json").read_text())
    assert json.loads(json.dumps(again)) == first


def test_the_controllers_per_tick_streams_are_consistent_with_its_command(eco_walk):
    """/joint_commands, /joint_states and /grf_controller/{forces,qp} as recorded: each leg gets
    Table 2's stance or swing gains as /gait/state says, the drives' torque over a tick is the
    command's PD at that tick's joints, swing feet get no force, the stance feet carry the weight."""
    import numpy as np
    from quad_stability_sim import report
    out, _ = eco_walk
    data = report.collect(report.read_bag(str(out / "walk-eco-on" / "seed0" / "bag")))
    assert data.n >= 990  # 2 s at 500 Hz: every tick recorded
    stance_joint = np.repeat(data.contact, 3, axis=1)
    np.testing.assert_array_equal(data.kp, np.where(stance_joint, 10.0, 100.0))
    np.testing.assert_array_equal(data.kd, np.where(stance_joint, np.tile([5.0, 4.5, 3.0], 4),
                                                    np.tile([12.0, 10.0, 7.0], 4)))
    # the drives re-evaluate the PD at every physics step; over one 2 ms tick it moves little
    pd_at_tick = data.tau_ff + data.kp * (data.q_d - data.q) + data.kd * (data.qd_d - data.qd)
    limit = np.tile([18.0, 18.0, 26.0], 4)  # the URDF's effort limits
    difference = np.abs(data.tau - np.clip(pd_at_tick, -limit, limit))[:-1]
    # measured: median 0.04 N m, 95 % 1.3 N m (the swing legs' fast joints move most within a tick)
    assert np.median(difference) < 0.1 and np.percentile(difference, 95) < 2.0, np.percentile(difference, [50, 95])
    swing = ~data.contact
    assert np.all(data.f[swing] == 0.0)
    assert np.all(data.f[data.contact][:, 2] >= 1.0 - 1e-6)  # fz_min_N
    late = data.t > 1.0
    total_fz = np.where(data.contact, data.f[:, :, 2], 0.0).sum(axis=1)[late]
    assert total_fz.mean() == pytest.approx(10.5 * 9.81, rel=0.1)
    assert np.all(data.qp_ok[late] == 1.0) and np.all(data.qp_iterations[late] >= 0)


def test_the_conditions_match_the_paper():
    cp = {c.name: c for c in experiment.conditions("com-planning")}
    assert cp["walk-none"].scheme == "none" and cp["walk-none"].role == "baseline"
    assert cp["trot-synchronous"].role == "treatment" and cp["trot-synchronous"].vx == 0.2
    asyn = cp["walk-asynchronous-duty0.85"]
    o = asyn.overrides(3)
    assert o["gait_scheduler"]["walk_duty"] == o["com_planner"]["walk_duty"] == 0.85
    assert o["com_planner"]["scheme"] == "asynchronous" and o["pybullet_sim"]["seed"] == 3
    assert [(c.gait, c.vx) for c in experiment.conditions("speeds")] == [
        ("walk", 0.1), ("walk", 0.2), ("trot", 0.2), ("trot", 0.4)]
    assert [(c.vx, c.vy, c.wz) for c in experiment.conditions("omni")] == [(0.2, 0.1, 0.1), (0.4, 0.2, 0.2)]
    eco = experiment.conditions("eco")
    assert [(c.gait, c.eco, c.role) for c in eco] == [
        ("walk", False, "baseline"), ("walk", True, "treatment"), ("trot", False, "baseline"),
        ("trot", True, "treatment")]


def _write_run(out, cond, seed, metrics, params=None):
    d = out / cond / f"seed{seed}"
    d.mkdir(parents=True)
    (d / "metrics.json").write_text(json.dumps(metrics))
    (d / "run.json").write_text(json.dumps({"params": params or {}}))


def test_the_comparison_of_hand_made_runs_has_the_hand_computed_numbers(tmp_path):
    """finish() on metrics.json files written here (no ROS, no bag): the walk's ECO comparison,
    two seeds each, one baseline seed fell. By hand: baseline f_z 30 and 32 N (mean 31, std
    sqrt(2)), treatment 27 and 27.5 (27.25, sqrt(0.125)): change -3.75 N, -12.097 %, within half
    of the paper's -13.42 %, so no note; power 20 -> 21 W, +5 % against the paper's -11.25 %: a note."""
    from quad_stability_sim.experiment import catalog, comparison
    params = {"grf_controller": {"qp_delta": 1.0}, "com_planner": {"stability_margin_m": 0.01}}
    for seed, (fz, power, fell) in enumerate(((30.0, 20.0, True), (32.0, 20.0, False))):
        _write_run(tmp_path, "walk-eco-off", seed, {"fell": fell, "mean_fz_N": fz, "average_power_W": power,
                                                   "mass_kg": 10.5}, params)
    for seed, fz in enumerate((27.0, 27.5)):
        _write_run(tmp_path, "walk-eco-on", seed, {"fell": False, "mean_fz_N": fz, "average_power_W": 21.0,
                                                  "mass_kg": 10.5}, params)
    conds = [c for c in catalog.conditions("eco") if c.gait == "walk"]
    comparison.finish(str(tmp_path), "eco", conds, 2, "CMD")
    rows = {r["metric"]: r for r in json.loads((tmp_path / "comparison.json").read_text())}
    assert list(rows) == list(experiment.COMPARED)
    fz = rows["mean_fz_N"]
    assert (fz["baseline"], fz["treatment"], fz["seeds"]) == ("walk-eco-off", "walk-eco-on", 2)
    assert fz["baseline_mean"] == pytest.approx(31.0) and fz["baseline_std"] == pytest.approx(2 ** 0.5)
    assert fz["treatment_mean"] == pytest.approx(27.25) and fz["treatment_std"] == pytest.approx(0.125 ** 0.5)
    assert fz["change"] == pytest.approx(-3.75) and fz["change_percent"] == pytest.approx(-375 / 31)
    assert fz["falls"] == {"baseline": 1, "treatment": 0}
    assert rows["average_power_W"]["change_percent"] == pytest.approx(5.0)
    assert rows["stability_margin.mean_m"]["baseline_mean"] is None  # not in these metrics
    md = (tmp_path / "comparison.md").read_text()
    # two pairs, differences -3 and -4.5: t = -3.75 / 0.75 = -5 on 1 degree of freedom (a Cauchy
    # law: p = 1 - 2 atan(5) / pi), CI -3.75 +- 12.7062 * 0.75 (t(0.975, 1) = tan(0.475 pi))
    half = math.tan(0.475 * math.pi) * 0.75
    assert fz["n"] == 2 and fz["p_value"] == pytest.approx(1 - 2 * math.atan(5) / math.pi)
    assert (fz["ci95_low"], fz["ci95_high"]) == pytest.approx((-3.75 - half, -3.75 + half))
    power = rows["average_power_W"]
    assert power["n"] == 2 and power["p_value"] is None  # the same +1 W in both pairs: no spread, no test
    assert power["ci95_low"] == power["ci95_high"] == pytest.approx(1.0)
    assert rows["stability_margin.mean_m"]["n"] == 0 and rows["stability_margin.mean_m"]["ci95_low"] is None
    assert ("| walk | mean_fz_N | 31 +- 1.4 | 27.25 +- 0.35 | -3.75 N | [-13.28, +5.78] | 0.13 | -12.10 | -13.42 % "
            "| 2 (falls 1/0) |") in md
    notes = md.split("## Where ours differ")[1]
    assert "average_power_W: In the motor model" in notes and "ECO even costs +5.0 %" in notes
    assert "mean_fz_N" not in notes
    summary = json.loads((tmp_path / "summary.json").read_text())["conditions"]
    assert summary["walk-eco-off"]["fell"] == 1 and summary["walk-eco-on"]["seeds"] == 2
    assert summary["walk-eco-on"]["mean_fz_N"]["mean"] == pytest.approx(27.25)
    assert (tmp_path / "fig14_eco_comparison.png").stat().st_size > 0


def test_the_change_is_tested_on_the_seeds_paired(tmp_path):
    """Baseline seeds 0-3, the treatment's seed 2 missing: the pairs are seeds 0, 1 and 3, with
    differences 1, 2 and 3 (mean 2, std 1, t = 2 sqrt(3) on 2 degrees of freedom). For 2 degrees
    of freedom Student's law is in closed form: P(|T| > t) = 1 - t / sqrt(2 + t^2), and
    t(0.975, 2) = 0.95 sqrt(2 / (4 * 0.975 * 0.025)). An unpaired test, or seeds paired in
    list order, gives other numbers."""
    from quad_stability_sim.experiment import catalog, comparison
    params = {"grf_controller": {"qp_delta": 1.0}}
    for seed, power in enumerate((10.0, 20.0, 99.0, 5.0)):
        _write_run(tmp_path, "walk-eco-off", seed, {"fell": False, "average_power_W": power, "mean_fz_N": 30.0,
                                                   "mass_kg": 10.5}, params)
    for seed, power in ((0, 11.0), (1, 22.0), (3, 8.0)):
        _write_run(tmp_path, "walk-eco-on", seed, {"fell": False, "average_power_W": power, "mean_fz_N": 30.0,
                                                  "mass_kg": 10.5}, params)
    conds = [c for c in catalog.conditions("eco") if c.gait == "walk"]
    comparison.finish(str(tmp_path), "eco", conds, 4, "CMD")
    row = {r["metric"]: r for r in json.loads((tmp_path / "comparison.json").read_text())}["average_power_W"]
    t = 2 * math.sqrt(3)
    half = 0.95 * math.sqrt(2 / (4 * 0.975 * 0.025)) / math.sqrt(3)
    assert row["n"] == 3
    assert row["p_value"] == pytest.approx(1 - t / math.sqrt(2 + t * t), rel=1e-9)
    assert (row["ci95_low"], row["ci95_high"]) == pytest.approx((2 - half, 2 + half), rel=1e-9)


def test_the_figures_error_bars_are_the_95_percent_ci_of_the_mean():
    """Figs. 13-14's error bars: 10, 11, 12 (mean 11, std 1) -> 11 -+ t(0.975, 2) / sqrt(3), with
    t(0.975, 2) = 0.95 sqrt(2 / (4 0.975 0.025)) in closed form; scaled like the mean (m -> mm)."""
    from quad_stability_sim.experiment import plots
    ms = [{"stability_margin": {"mean_m": v}} for v in (0.010, 0.011, 0.012)]
    half_mm = 0.95 * math.sqrt(2 / (4 * 0.975 * 0.025)) / math.sqrt(3)
    mean, (below, above) = plots.mean_and_ci95(ms, "stability_margin.mean_m", 1000)
    assert mean == pytest.approx(11.0) and (below, above) == pytest.approx((half_mm, half_mm), rel=1e-9)
    assert plots.mean_and_ci95(ms[:1], "stability_margin.mean_m") == (pytest.approx(0.01), (0.0, 0.0))
    means, yerr = plots.error_bars([(1.0, (0.1, 0.2)), (2.0, (0.3, 0.4))])
    assert means == [1.0, 2.0] and yerr.tolist() == [[0.1, 0.3], [0.2, 0.4]]


def test_the_asynchronous_table_gives_the_planned_velocity_spread_when_the_last_plan_is_missing(tmp_path):
    """The walk's asynchronous pair (Fig. 4c-d): the planned CoM vx is 0.1, 0.3, 0.1 m/s in the
    metrics' window (std sqrt(2/225) = 0.094), and the bag has no plan for the run's last tick
    (NaN, as in every recorded run): the table reads 0.094, not nan."""
    import numpy as np
    from quad_stability_sim.experiment import com_planning
    conds = [c for c in com_planning.conditions() if c.walk_duty is not None]
    t = np.arange(0.0, 2.0, 0.5)
    v = np.zeros((len(t), 3))
    v[:, 0] = [0.1, 0.3, 0.1, np.nan]
    window = {"t_start_s": 0.0, "t_end_s": 1.5}
    for c in conds:
        _write_run(tmp_path, c.name, 0, {"fell": False, "window": window,
                                          "stability_margin": {"mean_m": 0.02, "positive_fraction": 0.9}})
        np.savez(tmp_path / c.name / "seed0" / "series.npz", t=t, v_com_d=v)
    from quad_stability_sim.experiment.results import load_metrics
    lines = com_planning.async_table(str(tmp_path), conds, load_metrics(str(tmp_path), conds, 1), 1)
    rows = [line for line in lines if line.startswith("| walk-")]
    assert len(rows) == 2 and all("| planned 0.094 |" in r for r in rows), rows
