"""com-planning: Sec. 4.4, Fig. 13, vx 0.2 m/s, walk and trot, the CoM scheme synchronous
against none; and, for the walk at duty 0.85 (the asynchronous scheme needs four-leg support
windows), asynchronous against synchronous (Fig. 4c-d)."""
import os
import string

import numpy as np

from quad_stability.params import for_gait
from quad_stability_sim.experiment.condition import Condition
from quad_stability_sim.experiment.plots import error_bars, mean_and_ci95, pyplot, save
from quad_stability_sim.experiment.results import (compared_pairs, fmt, in_window, mean_of, series,
                                                   stats_of)

ASYNC_WALK_DUTY = 0.85
TITLE = "CoM planning: synchronous scheme against none (Sec. 4.4, Fig. 13)"
# The paper's changes (Sec. 4.4), treatment against baseline, per gait and metric.
PAPER = {
    ("walk", "stability_margin.mean_m"): {"paper_change": 0.0153, "paper_change_percent": None},
    ("trot", "stability_margin.mean_m"): {"paper_change": 0.0378, "paper_change_percent": None},
    ("walk", "stability_margin.positive_fraction"): {"paper_change_percent": 27.25},
    ("trot", "stability_margin.positive_fraction"): {"paper_change_percent": 37.25},
    # against the paper's own triangle (the real feet and the swing leg's planned foothold), and
    # the share of positive margins read three ways: relative, percentage points, the ratio
    ("walk", "stability_margin_feet.mean_m"): {"paper_change": 0.0153, "paper_change_percent": None},
    ("trot", "stability_margin_feet.mean_m"): {"paper_change": 0.0378, "paper_change_percent": None},
    ("walk", "stability_margin_feet.positive_fraction"): {"paper_change_percent": 27.25},
    ("trot", "stability_margin_feet.positive_fraction"): {"paper_change_percent": 37.25},
    ("walk", "stability_margin_feet.positive_points"): {"paper_change": 27.25},
    ("trot", "stability_margin_feet.positive_points"): {"paper_change": 37.25},
    ("walk", "stability_margin_feet.positive_negative_ratio"): {"paper_change_percent": 27.25},
    ("trot", "stability_margin_feet.positive_negative_ratio"): {"paper_change_percent": 37.25},
}
MARGINS = ("stability_margin", "stability_margin_feet", "stability_margin_odom", "support_polygon_margin")
MARGINS_TEXT = (
    "stability_margin is the ground-truth CoM against the planner's triangle carried from the "
    "estimator's frame into the world (see quad_stability_sim/report.py); "
    "stability_margin_feet against the paper's: the real stance feet and the swing leg's planned foothold; "
    "stability_margin_odom takes the triangle as published, in the drifting odom frame; "
    "support_polygon_margin is against the stance feet actually down (in a trot only two: "
    "never positive).")


def conditions() -> list:
    out = []
    for gait in ("walk", "trot"):
        out += [Condition(f"{gait}-none", gait, 0.2, scheme="none", role="baseline"),
                Condition(f"{gait}-synchronous", gait, 0.2, scheme="synchronous", role="treatment")]
    out += [Condition("walk-asynchronous-duty0.85", "walk", 0.2, scheme="asynchronous", walk_duty=ASYNC_WALK_DUTY),
            Condition("walk-synchronous-duty0.85", "walk", 0.2, scheme="synchronous", walk_duty=ASYNC_WALK_DUTY)]
    return out


# Eq. 4's target lies d along the travel direction from the midpoint of the stance diagonal,
# which runs at 30 degrees to x (Table 1's feet): d sin 30 off the two-foot line in a forward trot
DIAGONAL_TO_X_RAD = np.radians(30.0)


def why(row, metrics, params):
    """Why our change in the stability margin differs from the paper's, from the measured runs
    and the parameters they ran with (None for another metric)."""
    gait, metric = row["gait"], row["metric"]
    if not metric.endswith(("mean_m", "positive_fraction")):
        return None  # the positive share's other readings: its positive_fraction row says it
    base, treat = row["baseline"], row["treatment"]
    planner = for_gait(params.get("com_planner", {}), gait)  # the gait's own values
    d = planner.get("stability_margin_m")
    nearest = planner.get("com_target_rule") == "nearest"
    triangle = "paper's" if metric.startswith("stability_margin_feet") else "planner's"
    if gait == "trot":
        line_b = mean_of(metrics, base, "support_polygon_margin.mean_m")
        line_t = mean_of(metrics, treat, "support_polygon_margin.mean_m")
        off_per_d = 1.0 if nearest else np.sin(DIAGONAL_TO_X_RAD)  # the target's distance from the line per d
        return (f"Two point feet carry a trot, and they give no moment about the line through them: the CoM "
                f"rides on that line (measured: {fmt(line_b, '+.4f')} m from it without and {fmt(line_t, '+.4f')} "
                f"m with CoM planning), an edge of the {triangle} triangle, so the margin stays about zero in both "
                f"schemes. The target ({'the nearest rule' if nearest else 'Eq. 4-7'}, d = {fmt(d, '.2f')} m) asks "
                f"for a CoM held {fmt(None if d is None else d * off_per_d, '.3f')} m off it; the paper's d = 0.05 m "
                f"asks for {fmt(0.05 * off_per_d, '.3f')} m, with which the trot failed backward and sideways "
                f"commands here (docs/paper-notes.md, Tuning).")
    vx_b = mean_of(metrics, base, "velocity_rmse.vx")
    vx_t = mean_of(metrics, treat, "velocity_rmse.vx")
    target = (f"the point d = {fmt(d, '.2f')} m inside the next triangle nearest to the commanded path (the "
              f"'nearest' rule: Eq. 4-7's target jumps a stride at each diagonal change, more acceleration than "
              f"friction allows, and the walk fell)" if nearest else f"Eq. 4-7's, d = {fmt(d, '.2f')} m")
    if planner.get("com_boundary_velocity") == "command":
        how = ("its quintics end at the commanded velocity, so the planned CoM leaves the baseline's path only "
               "where that path runs less than d inside")
    else:
        how = (f"its quintics end each phase at zero velocity (Sec. 3.3.2), so the CoM stops inside each "
               f"triangle and starts again (vx RMSE against the command {fmt(vx_b, '.3f')} m/s without and "
               f"{fmt(vx_t, '.3f')} m/s with CoM planning)")
    return (f"The walk's CoM target is {target}, and {how}. The paper's d = 0.05 m against our "
            f"{fmt(d, '.2f')} m likely explains most of its larger gain.")


def sections(out_dir, conds, metrics, seeds) -> list:
    """comparison.md's lines after the table: the margin against other supports, and the
    asynchronous scheme against the synchronous."""
    return margins_table(conds, metrics) + async_table(out_dir, conds, metrics, seeds)


def margins_table(conds, metrics) -> list:
    lines = ["", "## The same run against other supports", "", MARGINS_TEXT, "",
             "| gait | margin | baseline mean / positive | treatment mean / positive | change (m) |",
             "|---|---|---|---|---|"]
    for gait, base, treat in compared_pairs(conds, metrics):
        for key in MARGINS:
            cells = []
            means = []
            for c in (base, treat):
                mm = stats_of(metrics[c.name], f"{key}.mean_m")[0]
                pf = stats_of(metrics[c.name], f"{key}.positive_fraction")[0]
                means.append(mm)
                cells.append(f"{fmt(mm, '.4f')} m / {fmt(pf, '.3f')}")
            ch = means[1] - means[0] if None not in means else None
            lines.append(f"| {gait} | {key} | {cells[0]} | {cells[1]} | {fmt(ch, '+.4f')} |")
    return lines


def async_table(out_dir, conds, metrics, seeds) -> list:
    lines = ["", "## Asynchronous against synchronous (walk, duty 0.85)", "",
             "| condition | stability margin mean (m) | positive share | CoM vx std (m/s) | seeds |",
             "|---|---|---|---|---|"]
    for c in (c for c in conds if c.walk_duty is not None):
        ms = metrics.get(c.name, [])
        mm = stats_of(ms, "stability_margin.mean_m")
        pf = stats_of(ms, "stability_margin.positive_fraction")
        vstd = []
        for k in range(seeds):
            s = series(out_dir, c.name, k)
            if s is not None and ms:
                # nanstd: the plan of the run's last tick is not in the bag
                vstd.append(float(np.nanstd(s["v_com_d"][in_window(s, ms[0]["window"]), 0])))
        lines.append(f"| {c.name} | {fmt(mm[0])} +- {fmt(mm[1], '.2g')} | {fmt(pf[0], '.3f')} +- "
                     f"{fmt(pf[1], '.2g')} | planned {fmt(np.mean(vstd) if vstd else None, '.3f')} | {len(ms)} |")
    return lines


def plots(out_dir, conds, metrics) -> list:
    return margin_plot(out_dir, conds, metrics) + velocity_plot(out_dir, conds)


# Fig. 13's rows: the paper's triangle (the real stance feet and the swing leg's planned
# foothold), then the project's (the planner's triangle); quad_stability/metrics.py defines both
MARGIN_ROWS = (("stability_margin_feet", "paper's triangle"), ("stability_margin", "planner's triangle"))


def margin_plot(out_dir, conds, metrics) -> list:
    """Fig. 13, one row per margin definition: seed 0's stability margin with and without CoM
    planning per gait, and the positive share and mean over seeds with their 95 % CIs."""
    pairs = compared_pairs(conds, metrics)
    if not pairs:
        return []
    fig, grid = pyplot().subplots(len(MARGIN_ROWS), len(pairs) + 1, figsize=(5 * (len(pairs) + 1), 8),
                                  squeeze=False)
    for row, (axes, (key, label)) in enumerate(zip(grid, MARGIN_ROWS)):
        letters = string.ascii_lowercase[row * len(axes):(row + 1) * len(axes)]  # (a)-(c), then (d)-(f)
        for letter, ax, (gait, base, treat) in zip(letters, axes, pairs):
            for c, color in ((base, "C3"), (treat, "C0")):
                s = series(out_dir, c.name)
                if s is not None:
                    has = np.isfinite(s[key])  # the planner's triangle comes at marker_rate_hz
                    ax.plot(s["t"][has], s[key][has], color=color, lw=0.8,
                            label=f"{'without' if c.scheme == 'none' else 'with'} CoM planning ({c.scheme})")
            ax.axhline(0, color="k", lw=0.8)
            ax.set_title(f"({letter}) {gait}, seed 0, {label}")
            ax.set_xlabel("t (s)")
            ax.set_ylabel("stability margin (m)")
            ax.legend(loc="lower right", fontsize=8)
            ax.grid(alpha=0.3)
        ax = axes[-1]
        x = np.arange(len(pairs))
        ax2 = ax.twinx()
        for k, color in enumerate(("C3", "C0")):
            cs = [p[1 + k] for p in pairs]
            pf, pf_err = error_bars([mean_and_ci95(metrics[c.name], f"{key}.positive_fraction", 100) for c in cs])
            mm, mm_err = error_bars([mean_and_ci95(metrics[c.name], f"{key}.mean_m", 1000) for c in cs])
            ax.bar(x + (k - 0.5) * 0.35, pf, 0.35, yerr=pf_err, capsize=3, color=color, alpha=0.8,
                   label=f"positive share, {cs[0].scheme}")
            ax2.errorbar(x + (k - 0.5) * 0.35 + 0.07, mm, yerr=mm_err, fmt="o", capsize=3,
                         color="k" if k else "0.5", label=f"mean margin, {cs[0].scheme}")
        ax.set_xticks(x, [gait for gait, _, _ in pairs])
        ax.set_ylabel("positive margin share (%)")
        ax2.set_ylabel("mean margin (mm)")
        ax.legend(loc="upper right", fontsize=8)
        ax2.legend(loc="center right", fontsize=8)
        ax.set_title(f"({letters[len(pairs)]}) {label}: mean, 95 % CI over seeds")
    return [save(fig, os.path.join(out_dir, "fig13_stability_margin_comparison.png"))]


def velocity_plot(out_dir, conds) -> list:
    """Fig. 4c-d: the planned and simulated CoM velocity of seed 0, asynchronous and synchronous."""
    a = next((c for c in conds if c.scheme == "asynchronous"), None)
    s_ = next((c for c in conds if c.name == "walk-synchronous-duty0.85"), None)
    if not (a and s_ and series(out_dir, a.name) is not None and series(out_dir, s_.name) is not None):
        return []
    fig, axes = pyplot().subplots(2, 1, figsize=(10, 6), sharex=True)
    for ax, c, tag in zip(axes, (a, s_), ("(c) asynchronous", "(d) synchronous")):
        s = series(out_dir, c.name)
        ax.plot(s["t"], s["v_com_d"][:, 0], "k", label="planned vx")
        ax.plot(s["t"], s["v_world"][:, 0], "C0", lw=0.8, label="simulated vx")
        ax.plot(s["t"], s["v_com_d"][:, 1], "0.5", label="planned vy")
        ax.set_ylabel("CoM velocity (m/s)")
        ax.set_title(f"Fig. 4{tag} scheme, walk duty {c.walk_duty}, vx 0.2 m/s")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    return [save(fig, os.path.join(out_dir, "fig04_com_velocity_sync_vs_async.png"))]
