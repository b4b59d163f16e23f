"""The experiment's results from its runs: summary.{json,md}, and for an experiment with a
baseline and a treatment (com-planning, eco) comparison.{json,md}, our change next to the
paper's."""
import os
from dataclasses import asdict

from quad_stability_sim.experiment.catalog import EXPERIMENTS, compares
from quad_stability_sim.experiment.results import (compared_pairs, falls, fmt, load_metrics, paired_change,
                                                   params_used, stats_of)

# today's metrics, then the paper's readings of them (quad_stability/metrics.py, report.py)
COMPARED = ("stability_margin.mean_m", "stability_margin.positive_fraction", "mean_fz_N", "average_power_W",
            "stability_margin_feet.mean_m", "stability_margin_feet.positive_fraction",
            "stability_margin_feet.positive_points", "stability_margin_feet.positive_negative_ratio",
            "mean_fz_commanded_N", "mean_fz_realized_N", "mean_fz_rf_N", "average_power_tau_W",
            "internal_force_mean_N")
UNITS = {"stability_margin.mean_m": "m", "stability_margin.positive_fraction": "", "mean_fz_N": "N",
         "average_power_W": "W", "stability_margin_feet.mean_m": "m", "stability_margin_feet.positive_fraction": "",
         "stability_margin_feet.positive_points": "points", "stability_margin_feet.positive_negative_ratio": "",
         "mean_fz_commanded_N": "N", "mean_fz_realized_N": "N", "mean_fz_rf_N": "N", "average_power_tau_W": "W",
         "internal_force_mean_N": "N"}
SUMMARY_KEYS = [("fell", None), ("mean_velocity.vx", ".3f"), ("mean_velocity.vy", ".3f"), ("mean_velocity.wz", ".3f"),
                ("stability_margin.mean_m", ".4f"), ("stability_margin.positive_fraction", ".3f"),
                ("support_polygon_margin.mean_m", ".4f"), ("mean_fz_N", ".2f"), ("average_power_W", ".2f"),
                ("cost_of_transport", ".3f"), ("orientation_rmse_rad.roll", ".4f"),
                ("orientation_rmse_rad.pitch", ".4f"), ("orientation_rmse_rad.yaw", ".4f"),
                ("qp.solve_us_p50", ".0f"), ("real_time_factor", ".2f")]


def comparison_rows(experiment, module, conds, metrics):
    """comparison.json's rows: per gait and metric, treatment against baseline, with the
    statistics of the change over the paired seeds (n, ci95_low, ci95_high, p_value:
    results.paired_change). module: the experiment's (its PAPER holds the paper's changes)."""
    rows = []
    for gait, base, treat in compared_pairs(conds, metrics):
        for metric in COMPARED:
            bm, bs = stats_of(metrics[base.name], metric)
            tm, ts = stats_of(metrics[treat.name], metric)
            change = tm - bm if bm is not None and tm is not None else None
            pct = 100.0 * change / abs(bm) if change is not None and bm else None
            paper = module.PAPER.get((gait, metric), {})
            rows.append({
                "experiment": experiment, "gait": gait, "metric": metric, "unit": UNITS[metric],
                "baseline": base.name, "treatment": treat.name,
                "baseline_mean": bm, "baseline_std": bs, "treatment_mean": tm, "treatment_std": ts,
                "change": change, "change_percent": pct,
                "paper_change": paper.get("paper_change"),
                "paper_change_percent": paper.get("paper_change_percent"),
                "seeds": min(len(metrics[base.name]), len(metrics[treat.name])),
                "falls": {"baseline": falls(metrics[base.name]), "treatment": falls(metrics[treat.name])},
                **paired_change(metrics[base.name], metrics[treat.name], metric),
            })
    return rows


def why_ours_differs(module, row, metrics, params):
    """A sentence on why ours differs from the paper's (the experiment module's why()), or None
    where ours agrees within half the paper's change, or the paper gives no number."""
    ours, paper, paper_abs = row["change_percent"], row["paper_change_percent"], row["paper_change"]
    if paper is None and paper_abs is None:
        return None
    if paper_abs is not None and row["change"] is not None and row["change"] * paper_abs > 0 \
            and abs(row["change"] - paper_abs) < 0.5 * abs(paper_abs):
        return None
    points = 100 * row["change"] if row["metric"].endswith("positive_fraction") and row["change"] is not None else None
    close = (paper is not None and paper_abs is None and ours is not None and ours * paper > 0
             and abs(ours - paper) < 0.5 * abs(paper))
    if close and points is not None and not abs(points - paper) < 0.5 * abs(paper):
        return (f"Ours agrees as a relative change ({ours:+.1f} %), not as percentage points ({points:+.1f}); "
                "the paper does not say which its figure is.")
    if close:
        return None
    return module.why(row, metrics, params)


def ci95(row):
    """A row's 95 % CI of the change, as text."""
    if row["ci95_low"] is None:
        return "n/a"
    return f"[{row['ci95_low']:+.4g}, {row['ci95_high']:+.4g}]"


def comparison_lines(module, rows, metrics, params, command_line):
    """comparison.md's title, table and notes on where ours differ."""
    lines = [f"# {module.TITLE}", "", f"    {command_line}", "",
             "Change = treatment - baseline (mean over seeds); percent relative to the baseline's mean; "
             "95 % CI of the change and p of a two-sided paired t-test over the n seeds both conditions "
             "ran (seed k of each starts from the same pose offset and hears the same noise). "
             "Paper: Han et al. 2023, Sec. 4.4.", "",
             "| gait | metric | baseline mean +- std | treatment mean +- std | change | 95 % CI | p | change % "
             "| paper | seeds |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        unit = f" {r['unit']}" if r["unit"] else ""
        paper = ("-" if r["paper_change"] is None and r["paper_change_percent"] is None else
                 (f"{r['paper_change']:+.4f}{unit}" if r["paper_change"] is not None else
                  f"{r['paper_change_percent']:+.2f} %"))
        n = r["falls"]
        fall_note = f" (falls {n['baseline']}/{n['treatment']})" if n["baseline"] or n["treatment"] else ""
        lines.append(f"| {r['gait']} | {r['metric']} | {fmt(r['baseline_mean'])} +- {fmt(r['baseline_std'], '.2g')} | "
                     f"{fmt(r['treatment_mean'])} +- {fmt(r['treatment_std'], '.2g')} | "
                     f"{fmt(r['change'], '+.4g')}{unit} | {ci95(r)} | {fmt(r['p_value'], '.2g')} | "
                     f"{fmt(r['change_percent'], '+.2f')} | {paper} | "
                     f"{r['seeds']}{fall_note} |")
    notes = [(r, why_ours_differs(module, r, metrics, params)) for r in rows]
    notes = [(r, w) for r, w in notes if w]
    if notes:
        lines += ["", "## Where ours differ", ""]
        said = {}  # a sentence given once, then referred to
        for r, w in notes:
            label = f"{r['gait']}, {r['metric']}"
            first = said.setdefault(w, label)
            lines.append(f"- {label}: {w if first == label else f'As for {first}.'}")
    return lines


def summary_table(conds, metrics):
    """summary.json's conditions and summary.md's table: each metric's mean and std over seeds."""
    table = {}
    lines = ["| condition | " + " | ".join(k for k, _ in SUMMARY_KEYS) + " |", "|---" * (len(SUMMARY_KEYS) + 1) + "|"]
    for c in conds:
        ms = metrics.get(c.name, [])
        row = {"fell": falls(ms)}
        cells = [f"{row['fell']}/{len(ms)}"]
        for k, spec in SUMMARY_KEYS[1:]:
            mean, std = stats_of(ms, k)
            row[k] = {"mean": mean, "std": std}
            cells.append("n/a" if mean is None else f"{mean:{spec}} +- {std:.2g}")
        table[c.name] = dict(row, condition=asdict(c), seeds=len(ms))
        lines.append(f"| {c.name} | " + " | ".join(cells) + " |")
    return table, lines


def finish(out_dir, experiment, conds, seeds, command_line):
    """summary.{json,md}, comparison.{json,md} and the experiment's plots from the runs' outputs."""
    from quad_stability_sim.report import write_json
    module = EXPERIMENTS[experiment]
    metrics = load_metrics(out_dir, conds, seeds)
    table, lines = summary_table(conds, metrics)
    write_json(os.path.join(out_dir, "summary.json"), {"experiment": experiment, "seeds": seeds,
                                                        "command": command_line, "conditions": table})
    md = [f"# quad-stability-experiment {experiment}", "", f"    {command_line}", "",
          "Mean +- std over seeds (std with ddof 1); fell = falls/seeds.", ""] + lines
    if compares(experiment):
        rows = comparison_rows(experiment, module, conds, metrics)
        write_json(os.path.join(out_dir, "comparison.json"), rows)
        comp = comparison_lines(module, rows, metrics, params_used(out_dir, conds), command_line)
        comp += module.sections(out_dir, conds, metrics, seeds)
        with open(os.path.join(out_dir, "comparison.md"), "w") as f:
            f.write("\n".join(comp) + "\n")
        md += [""] + comp
    plots = module.plots(out_dir, conds, metrics)
    if plots:
        md += ["", "Plots: " + ", ".join(os.path.basename(p) for p in plots)]
    with open(os.path.join(out_dir, "summary.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    return metrics
