"""Reading an experiment's finished runs back: metrics, time series, parameters, statistics."""
import json
import math
import os

import numpy as np


def run_dir(out_dir, cond_name, seed):
    return os.path.join(out_dir, cond_name, f"seed{seed}")


def get(m, dotted):
    """m["a"]["b"] for "a.b"; None where a level is missing."""
    for key in dotted.split("."):
        if m is None:
            return None
        m = m.get(key)
    return m


def stats(values):
    """(mean, std with ddof 1) of the finite values; (None, None) if there is none."""
    v = _finite(values)
    if v.size == 0:
        return None, None
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def _finite(values):
    return np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)


def mean_ci95(values):
    """(n, low, high): the 95 % confidence interval of the mean of the finite values, Student's t
    (mean +- t(0.975, n-1) s / sqrt(n)); low = high = None for fewer than two values."""
    from scipy import stats as st
    v = _finite(values)
    if v.size < 2:
        return int(v.size), None, None
    half = float(st.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return int(v.size), float(v.mean()) - half, float(v.mean()) + half


def paired_change(base_ms, treat_ms, dotted):
    """The change of a metric from baseline to treatment over the seeds both have (seed k of one
    against seed k of the other: they start alike and hear the same noise): {"n", "ci95_low",
    "ci95_high" (of the mean change, Student's t on the differences), "p_value" (two-sided paired
    t-test, scipy.stats.ttest_rel)}; None where n < 2 or the differences do not vary."""
    from scipy import stats as st
    base = {m.get("seed"): get(m, dotted) for m in base_ms}
    treat = {m.get("seed"): get(m, dotted) for m in treat_ms}
    pairs = [(base[k], treat[k]) for k in sorted(set(base) & set(treat), key=str)
             if None not in (base[k], treat[k]) and math.isfinite(base[k]) and math.isfinite(treat[k])]
    n, low, high = mean_ci95([t - b for b, t in pairs])
    p = None
    if n >= 2 and np.std([t - b for b, t in pairs]) > 0:
        p = float(st.ttest_rel([t for _, t in pairs], [b for b, _ in pairs]).pvalue)
    return {"n": n, "ci95_low": low, "ci95_high": high, "p_value": p}


def stats_of(ms, dotted):
    """stats() of one metric over a list of metrics.json contents."""
    return stats([get(m, dotted) for m in ms])


def mean_of(metrics, name, dotted):
    return stats_of(metrics.get(name, []), dotted)[0]


def fmt(x, spec=".4g"):
    return "n/a" if x is None else format(x, spec)


def falls(ms):
    return sum(bool(m["fell"]) for m in ms)


def load_metrics(out_dir, conds, seeds):
    """{condition name: [metrics of each seed that finished]}."""
    result = {}
    for c in conds:
        result[c.name] = []
        for k in range(seeds):
            path = os.path.join(run_dir(out_dir, c.name, k), "metrics.json")
            if os.path.isfile(path):
                with open(path) as f:
                    m = json.load(f)
                m.setdefault("seed", k)  # pairs seed k of two conditions (paired_change)
                result[c.name].append(m)
    return result


def series(out_dir, cond_name, seed=0):
    """The run's series.npz as a dict of arrays, or None if it has none."""
    path = os.path.join(run_dir(out_dir, cond_name, seed), "series.npz")
    if not os.path.isfile(path):
        return None
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def in_window(s, window):
    """The samples of series s inside the metrics' window (metrics.json "window")."""
    return (s["t"] >= window["t_start_s"]) & (s["t"] <= window["t_end_s"])


def params_used(out_dir, conds):
    """The parameters of the first run that recorded them (run.json "params"), else the params file's."""
    for c in conds:
        path = os.path.join(run_dir(out_dir, c.name, 0), "run.json")
        if os.path.isfile(path):
            with open(path) as f:
                info = json.load(f)
            if info.get("params"):
                return info["params"]
            from quad_stability.params import load_yaml
            return {n: load_yaml(info["params_file"], n) for n in ("com_planner", "grf_controller")}
    return {}


def pair(conds, gait):
    """(baseline, treatment) conditions of the gait; None for one not there."""
    def role(r):
        return next((c for c in conds if c.gait == gait and c.role == r), None)
    return role("baseline"), role("treatment")


def compared_pairs(conds, metrics):
    """[(gait, baseline, treatment)] for each gait whose baseline and treatment both have runs."""
    out = []
    for gait in ("walk", "trot"):
        base, treat = pair(conds, gait)
        if base is not None and treat is not None and metrics.get(base.name) and metrics.get(treat.name):
            out.append((gait, base, treat))
    return out
