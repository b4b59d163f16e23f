"""quad-stability-experiment sweep: the grid from the command line, the statistics of its points,
and a two-run sweep end to end on a local Ray (1 s of sim each, both runs at once, each in a
ROS domain of its own)."""
import json
import math
import os
import subprocess
import sys

import pytest

import domains
from quad_stability_sim.experiment import cli, sweep

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_the_grid_is_the_product_of_its_axes_with_the_papers_symbols():
    conds = sweep.conditions(["com_planner.d=0,0.02", "gait=walk,trot", "T=0.8"])
    assert [c.name for c in conds] == ["d_0.0__gait_walk__T_0.8", "d_0.0__gait_trot__T_0.8",
                                       "d_0.02__gait_walk__T_0.8", "d_0.02__gait_trot__T_0.8"]
    c = conds[3]
    assert (c.gait, c.vx) == ("trot", 0.2)
    o = c.overrides(4)
    assert o["com_planner"]["stability_margin_m"] == 0.02
    # the walk period is the gait scheduler's and the CoM planner's (a shared parameter)
    assert o["gait_scheduler"]["walk_period_s"] == o["com_planner"]["walk_period_s"] == 0.8
    assert o["pybullet_sim"]["seed"] == 4 and o["pybullet_sim"]["initial_position_offset_m"] > 0
    assert c.sweep == {"com_planner.d": 0.02, "gait": "trot", "T": 0.8}
    delta = sweep.conditions(["grf_controller.delta=0,10,20"])
    assert [c.overrides(0)["grf_controller"]["qp_delta"] for c in delta] == [0.0, 10.0, 20.0]
    assert [c.vx for c in sweep.conditions(["vx=0.1,0.4"])] == [0.1, 0.4]
    # a per-gait value: that gait's form only, with or without the node
    per_gait = sweep.conditions(["com_planner.trot.d=0.01,0.05", "walk.delta=1"])
    assert [c.name for c in per_gait] == ["trot.d_0.01__walk.delta_1.0", "trot.d_0.05__walk.delta_1.0"]
    o = per_gait[1].overrides(0)
    assert o["com_planner"]["trot.stability_margin_m"] == 0.05 and "stability_margin_m" not in o["com_planner"]
    assert o["grf_controller"]["walk.qp_delta"] == 1.0


@pytest.mark.parametrize("grid, message", [
    (["com_planner.d=0,0.5"], "stability_margin_m"),  # past its range (0-0.2 m)
    (["gait=walk,gallop"], "gallop"),
    (["com_planner.nonsense=1"], "no parameter"),
    (["nobody.d=1"], "no node"),
    (["trot.d=0.5"], "'trot.stability_margin_m' = 0.5 is invalid"),
    (["com_planner.walk.body_height_m=0.3"], "no parameter 'walk.body_height_m'"),  # not per gait
    (["d"], "KEY=V1,V2"),
    (["vx=fast"], "not a number"),
    (["d=0", "d=0.01"], "given twice"),
])
def test_a_bad_grid_is_a_clear_error(grid, message, capsys):
    with pytest.raises(SystemExit) as e:
        cli.parse_args(["sweep"] + [a for g in grid for a in ("--grid", g)])
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_an_axis_a_gait_s_own_value_shadows_is_refused_before_any_run(tmp_path):
    """A file that gives the walk its own d (as tuned.yaml does) and a plain d axis: the walk's
    points would all run the same d. Named for the walk and for nothing else; the walk's own
    form, or a gait the file leaves alone, passes."""
    params = tmp_path / "p.yaml"
    params.write_text("/**/com_planner:\n  ros__parameters:\n    walk:\n      stability_margin_m: 0.0\n")
    problems = sweep.shadowed(sweep.conditions(["com_planner.d=0,0.02", "gait=walk,trot"]), str(params))
    assert problems == ["the walk runs with p.yaml's com_planner walk.stability_margin_m = 0.0, which the plain "
                        "stability_margin_m does not change: sweep com_planner.walk.stability_margin_m instead"]
    assert sweep.shadowed(sweep.conditions(["com_planner.walk.d=0,0.02"]), str(params)) == []
    assert sweep.shadowed(sweep.conditions(["gait=trot", "d=0,0.02"]), str(params)) == []
    with pytest.raises(SystemExit, match="walk.stability_margin_m = 0.0"):
        cli.main(["sweep", "--grid", "d=0,0.02", "--params", str(params), "--out", str(tmp_path / "out")])
    assert not (tmp_path / "out").exists()  # nothing ran


def _write_run(out, cond, seed, metrics):
    d = out / cond / f"seed{seed}"
    d.mkdir(parents=True)
    (d / "metrics.json").write_text(json.dumps(dict(metrics, fell=False)))


def test_each_point_has_the_mean_and_the_95_percent_ci_over_its_seeds(tmp_path):
    """Three seeds per point, power 10, 11, 12 W at d = 0 and 20, 22, 24 at d = 0.02: means 11 and
    22, std 1 and 2; Student's t(0.975, 2) = 0.95 sqrt(2 / (4 0.975 0.025)) in closed form."""
    conds = sweep.conditions(["d=0,0.02"])
    for c, powers in zip(conds, ((10.0, 11.0, 12.0), (20.0, 22.0, 24.0))):
        for seed, power in enumerate(powers):
            _write_run(tmp_path, c.name, seed, {"average_power_W": power, "velocity_rmse": {"vx": 0.05}})
    sweep.finish(str(tmp_path), conds, 3, "CMD")
    doc = json.loads((tmp_path / "sweep.json").read_text())
    t = 0.95 * math.sqrt(2 / (4 * 0.975 * 0.025))
    for point, mean, std in zip(doc["points"], (11.0, 22.0), (1.0, 2.0)):
        p = point["metrics"]["average_power_W"]
        assert (p["n"], p["mean"], p["std"]) == (3, pytest.approx(mean), pytest.approx(std))
        half = t * std / math.sqrt(3)
        assert (p["ci95_low"], p["ci95_high"]) == pytest.approx((mean - half, mean + half), rel=1e-9)
        assert point["metrics"]["stability_margin.mean_m"]["mean"] is None  # not in these metrics
    assert [p["values"] for p in doc["points"]] == [{"d": 0.0}, {"d": 0.02}]
    md = (tmp_path / "sweep.md").read_text()
    assert f"| 0.0 | 3 | 0 |" in md and f"22 [{22 - t * 2 / math.sqrt(3):.4g}, {22 + t * 2 / math.sqrt(3):.4g}]" in md
    assert (tmp_path / "sweep_d.png").stat().st_size > 0


def test_a_two_run_sweep_on_a_local_ray(tmp_path):
    base = domains.domain("sweep")
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(base),
               PYTHONPATH=ROOT, MPLBACKEND="Agg", RAY_USAGE_STATS_ENABLED="0")
    proc = subprocess.run(
        [sys.executable, "-m", "quad_stability_sim.experiment", "sweep", "--grid", "com_planner.walk.d=0,0.02",
         "--seeds", "1", "--duration", "1", "--jobs", "2", "--no-render", "--out", str(tmp_path),
         "--domain-base", str(base)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    logs = "".join(p.read_text()[-2000:] for p in tmp_path.glob("*/seed0/log.txt"))
    assert proc.returncode == 0, proc.stderr[-3000:] + logs
    assert "ray: local, 2 CPUs, up in" in proc.stderr
    for k, name in enumerate(("walk.d_0.0", "walk.d_0.02")):
        assert f"sweep {name} seed 0 ... started (domain {base + k})" in proc.stderr
        assert f"sweep {name} seed 0 ... done" in proc.stderr
    runs = {name: json.loads((tmp_path / name / "seed0" / "run.json").read_text()) for name in ("walk.d_0.0", "walk.d_0.02")}
    # each run really ran in its own domain, with the swept value
    assert sorted(r["ros_domain_id"] for r in runs.values()) == [base, base + 1]
    assert [runs[n]["params"]["com_planner"]["walk.stability_margin_m"] for n in ("walk.d_0.0", "walk.d_0.02")] == [0.0, 0.02]
    assert all(r["status"] == "done" and r["sim_time_s"] == pytest.approx(1.0, abs=0.01) for r in runs.values())
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert [p["values"] for p in doc["points"]] == [{"com_planner.walk.d": 0.0}, {"com_planner.walk.d": 0.02}]
    for p in doc["points"]:
        assert p["seeds"] == 1 and p["falls"] == 0
        assert p["metrics"]["average_power_W"]["n"] == 1 and p["metrics"]["average_power_W"]["mean"] > 0
    assert (tmp_path / "sweep_com_planner_walk_d.png").stat().st_size > 0
    assert "| com_planner.walk.d | seeds | falls |" in proc.stdout
