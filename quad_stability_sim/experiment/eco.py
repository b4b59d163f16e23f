"""eco: Fig. 14, vx 0.2 m/s, walk and trot, the QP's energy term (ECO) on against off."""
import os

import numpy as np

from quad_stability.params import for_gait
from quad_stability_sim.experiment.condition import Condition
from quad_stability_sim.experiment.plots import error_bars, mean_and_ci95, pyplot, save
from quad_stability_sim.experiment.results import compared_pairs, fmt, mean_of, series, stats_of

TITLE = "Energy-consumption optimisation: ECO on against off (Sec. 4.4, Fig. 14)"
# The paper's changes (Sec. 4.4), treatment against baseline, per gait: its f_z drop (read also as
# the QP's f_d, the contact force and the RF leg's, Fig. 8) and its power drop (read also as
# proportional to the joint torque)
PAPER_FZ_CHANGE_PERCENT = {"walk": -13.42, "trot": -24.45}
PAPER_POWER_CHANGE_PERCENT = {"walk": -11.25, "trot": -13.83}
PAPER = {(gait, metric): {"paper_change_percent": figures[gait]}
         for metrics, figures in (
             (("mean_fz_N", "mean_fz_commanded_N", "mean_fz_realized_N", "mean_fz_rf_N"), PAPER_FZ_CHANGE_PERCENT),
             (("average_power_W", "average_power_tau_W"), PAPER_POWER_CHANGE_PERCENT))
         for metric in metrics for gait in figures}


def conditions() -> list:
    out = []
    for gait in ("walk", "trot"):
        out += [Condition(f"{gait}-eco-off", gait, 0.2, eco=False, role="baseline"),
                Condition(f"{gait}-eco-on", gait, 0.2, eco=True, role="treatment")]
    return out


def why(row, metrics, params):
    """Why our change in f_z or power differs from the paper's, from the measured runs (None
    for another metric)."""
    base, treat = row["baseline"], row["treatment"]
    ours, paper = row["change_percent"], row["paper_change_percent"]
    if row["metric"] == "mean_fz_N":
        mg = 9.81 * (next((m["mass_kg"] for m in metrics.get(base, [])), 10.5))
        tb = mean_of(metrics, base, "mean_total_fz_N")
        tt = mean_of(metrics, treat, "mean_total_fz_N")
        ratio = (lambda x: None if x is None else x / mg)
        delta = for_gait(params.get("grf_controller", {}), row["gait"]).get("qp_delta")  # the gait's own
        return (f"The stance feet together must carry the weight (m g = {mg:.0f} N) plus the small commanded "
                f"vertical acceleration, whatever the objective: the summed f_z is {fmt(ratio(tb), '.3f')} m g "
                f"without ECO and {fmt(ratio(tt), '.3f')} m g with it, and the mean per stance foot follows. ECO "
                f"(delta = {fmt(delta, 'g')}, paper 10) can lower it only by giving up part of the wrench; a "
                f"{abs(paper):.0f} % drop as in the paper would need the QP without ECO to push "
                f"{100 / (1 - abs(paper) / 100) - 100:.0f} % more than the weight on average, which ours, "
                f"matching the wrench, does not.")
    if row["metric"] == "average_power_W":
        jb = mean_of(metrics, base, "power_split_W.joule")
        mb = mean_of(metrics, base, "power_split_W.mechanical")
        rb = mean_of(metrics, base, "orientation_rmse_rad.roll")
        rt = mean_of(metrics, treat, "orientation_rmse_rad.roll")
        share = jb / (jb + mb) if jb is not None and mb else None
        jt = mean_of(metrics, treat, "power_split_W.joule")
        rise = (f" Here ECO even costs {ours:+.1f} %: it gives up part of the roll moment (roll RMSE "
                f"{fmt(rb, '.3f')} rad without, {fmt(rt, '.3f')} rad with ECO) and the Joule term grows "
                f"({fmt(jb, '.1f')} -> {fmt(jt, '.1f')} W)."
                if ours is not None and ours > 0 else
                f" (Roll RMSE {fmt(rb, '.3f')} rad without, {fmt(rt, '.3f')} rad with ECO.)")
        return (f"In the motor model {fmt(100 * share if share is not None else None, '.0f')} % of the power is "
                f"Joule heating (i^2 R, so tau^2) of the joint torques, mostly those holding the weight, which "
                f"ECO cannot lower since the summed f_z stays m g; it only shifts force between the legs and "
                f"trims fx, fy.{rise} The paper's drop follows its f_z drop, with an energy model it does not "
                f"give.")
    return None


def sections(out_dir, conds, metrics, seeds) -> list:
    """comparison.md's lines after the table: none here."""
    return []


def plots(out_dir, conds, metrics) -> list:
    """Fig. 14: the mean f_z with and without ECO (95 % CI over seeds), and each gait's power over
    seed 0's run with the average power's mean and 95 % CI over seeds."""
    pairs = compared_pairs(conds, metrics)
    if not pairs:
        return []
    fig, axes = pyplot().subplots(1, len(pairs) + 1, figsize=(5 * (len(pairs) + 1), 4))
    ax = axes[0]
    x = np.arange(len(pairs))
    for k, (label, color) in enumerate((("without ECO", "C3"), ("with ECO", "C0"))):
        fz, fz_err = error_bars([mean_and_ci95(metrics[p[1 + k].name], "mean_fz_N") for p in pairs])
        ax.bar(x + (k - 0.5) * 0.35, fz, 0.35, yerr=fz_err, capsize=3, color=color, label=label)
    ax.set_xticks(x, [gait for gait, _, _ in pairs])
    ax.set_ylabel("mean f_z (N)")
    ax.set_title("(a) mean f_z (mean, 95 % CI over seeds)")
    ax.legend(fontsize=8)
    for letter, ax, (gait, base, treat) in zip("bc", axes[1:], pairs):
        for c, color in ((base, "C3"), (treat, "C0")):
            s = series(out_dir, c.name)
            ap = stats_of(metrics[c.name], "average_power_W")[0]
            _, (below, above) = mean_and_ci95(metrics[c.name], "average_power_W")
            if s is not None:
                ax.plot(s["t"], s["power_W"], color=color, lw=0.6, alpha=0.8,
                        label=f"IP, ECO {'on' if c.eco else 'off'}, seed 0")
            if ap is not None:
                ax.axhline(ap, color=color, ls="--", label=f"AP {ap:.1f} W (mean over seeds)")
                ax.axhspan(ap - below, ap + above, color=color, alpha=0.2, lw=0)  # its 95 % CI
        ax.set_title(f"({letter}) power during {dict(walk='walking', trot='trotting')[gait]}")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("power (W)")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    return [save(fig, os.path.join(out_dir, "fig14_eco_comparison.png"))]
