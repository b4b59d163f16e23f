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
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return None, None
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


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
                    result[c.name].append(json.load(f))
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
