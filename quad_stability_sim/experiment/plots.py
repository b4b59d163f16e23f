"""What the experiments' comparison figures share, and Fig. 12 (speeds and omni)."""
import math
import os

import numpy as np

from quad_stability_sim.experiment.results import get, in_window, mean_ci95, series, stats_of


def pyplot():
    from quad_stability_sim.report import _plt
    return _plt()


def save(fig, path):
    """Writes and closes the figure; returns its path."""
    plt = pyplot()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def mean_and_ci95(ms, dotted, scale=1.0):
    """(mean, (below, above)) of a metric over seeds, times scale: the error bar of its 95 % CI
    (zero length for fewer than two seeds); mean 0 where there is none."""
    mean = stats_of(ms, dotted)[0]
    _, low, high = mean_ci95([get(m, dotted) for m in ms])
    if mean is None:
        return 0.0, (0.0, 0.0)
    if low is None:
        return scale * mean, (0.0, 0.0)
    return scale * mean, (scale * (mean - low), scale * (high - mean))


def error_bars(points):
    """[(mean, (below, above))] -> (means, yerr of shape (2, n)) for bar() and errorbar()."""
    return [m for m, _ in points], np.array([e for _, e in points]).T.reshape(2, -1)


def orientation_comparison(out_dir, conds, metrics):
    """Fig. 12: the base's orientation error of seed 0 and the RMSE over seeds, per condition."""
    present = [c for c in conds if series(out_dir, c.name) is not None and metrics.get(c.name)]
    if not present:
        return []
    fig, axes = pyplot().subplots(1, 2, figsize=(12, 4))
    data, labels = [], []
    for c in present:
        s = series(out_dir, c.name)
        sel = in_window(s, metrics[c.name][0]["window"])
        zeros = np.zeros(sel.sum())
        diff = s["rpy"][sel] - np.column_stack([zeros, zeros, np.nan_to_num(s["yaw_d"][sel])])
        err = np.degrees(np.arctan2(np.sin(diff), np.cos(diff)))  # wrapped to +-180 deg
        for k, ang in enumerate(("roll", "pitch", "yaw")):
            data.append(err[:, k])
            labels.append(f"{c.name}\n{ang}")
    axes[0].boxplot(data, tick_labels=labels, showfliers=False)
    axes[0].tick_params(axis="x", labelsize=6)
    axes[0].set_ylabel("orientation error (deg)")
    axes[0].set_title("(a-b) base orientation error, seed 0")
    x = np.arange(len(present))
    for k, ang in enumerate(("roll", "pitch", "yaw")):
        st = [stats_of(metrics[c.name], f"orientation_rmse_rad.{ang}") for c in present]
        axes[1].bar(x + (k - 1) * 0.27, [math.degrees(v[0] or 0) for v in st], 0.27,
                    yerr=[math.degrees(v[1] or 0) for v in st], label=ang)
    axes[1].set_xticks(x, [c.name for c in present], fontsize=8)
    axes[1].set_ylabel("RMSE (deg)")
    axes[1].set_title("(c) orientation RMSE (mean +- std over seeds)")
    axes[1].legend()
    for ax in axes:
        ax.grid(alpha=0.3, axis="y")
    return [save(fig, os.path.join(out_dir, "fig12_orientation_comparison.png"))]
