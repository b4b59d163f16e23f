"""sweep: the trade-offs the paper asserts but does not show, on a grid given on the command line.

    quad-stability-experiment sweep --grid com_planner.walk.d=0,0.01,0.02,0.04 --grid T=0.8,1.0 \
        --seeds 3 --duration 6

A --grid KEY=V1,V2,... is one axis; the conditions are every point of the product of the axes
(the walk at vx 0.2 m/s where no axis says otherwise), each run for every seed. KEY is
  gait, vx, vy, wz, scheme, eco   the condition's own (gait walk|trot, the command in m/s and
                                  rad/s, the CoM scheme, the QP's energy term true|false)
  NODE.PARAM                      that node's parameter (quad_stability/params.py), e.g.
                                  grf_controller.qp_delta
  PARAM                           the parameter on every node that has it, e.g. walk_period_s
                                  (the gait scheduler and the CoM planner)
  [NODE.]walk.PARAM, trot.PARAM   a per-gait parameter's value for that gait only, e.g.
                                  com_planner.trot.d (docs/parameters.md, "Per gait")
with the paper's symbols for PARAM: d (stability_margin_m, Eq. 4), T (walk_period_s) and delta
(qp_delta, Eq. 17). Values are checked against the parameter's type and range.

The trade-offs (docs/comparisons.md): margin and tracking against d (0-6 cm) and the walk
period T; energy and margin against delta (0-20); both gaits over the speeds of Sec. 4.3.

Writes sweep.json (every point: its values, and per metric n, mean, std and the 95 % CI of the
mean over seeds), sweep.md (the same as a table) and one figure per numeric axis,
sweep_<KEY>.png: each metric against that axis, one line per value of the other axes, error
bars the 95 % CI over seeds.
"""
import itertools
import os
from dataclasses import asdict

import numpy as np
import yaml

from quad_stability import params as qparams
from quad_stability_sim.experiment.condition import Condition
from quad_stability_sim.experiment.plots import pyplot, save
from quad_stability_sim.experiment.results import falls, fmt, get, load_metrics, mean_ci95, stats_of

ALIASES = {"d": "stability_margin_m", "T": "walk_period_s", "delta": "qp_delta"}
CONDITION_KEYS = {"gait": ("walk", "trot"), "vx": float, "vy": float, "wz": float,
                  "scheme": ("synchronous", "asynchronous", "none"), "eco": bool}
BASE = {"gait": "walk", "vx": 0.2}  # where no axis says otherwise: the walk of Sec. 4.4
# (metric, unit, label) of each point; the figures have one panel each
# (the margins by both definitions, the powers by both models: docs/comparisons.md)
METRICS = (("stability_margin.mean_m", "m", "mean margin, planner's triangle"),
           ("stability_margin_feet.mean_m", "m", "mean margin, paper's triangle"),
           ("stability_margin_feet.positive_fraction", "", "positive share, paper's triangle"),
           ("velocity_rmse.vx", "m/s", "vx tracking RMSE"),
           ("average_power_W", "W", "average power, motor model"),
           ("average_power_tau_W", "W", "average power, from the torques"),
           ("mean_fz_commanded_N", "N", "mean commanded f_z per stance foot"),
           ("cost_of_transport", "", "cost of transport"))


class GridError(ValueError):
    pass


def _value(token: str):
    """A value as YAML reads it (0.02 a float, true a bool, walk a string)."""
    try:
        return yaml.safe_load(token)
    except yaml.YAMLError:
        return token


def _check_condition_value(key, token):
    kind = CONDITION_KEYS[key]
    v = _value(token)
    if isinstance(kind, tuple):
        if v not in kind:
            raise GridError(f"--grid {key}: {token!r} is not one of {', '.join(kind)}")
        return v
    if kind is bool:
        if not isinstance(v, bool):
            raise GridError(f"--grid {key}: {token!r} is not true or false")
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise GridError(f"--grid {key}: {token!r} is not a number")
    return float(v)


def parse_axis(spec: str):
    """'KEY=V1,V2' -> (key as given, {node: param name} or None for a condition key, [values])."""
    key, sep, tokens = spec.partition("=")
    key = key.strip()
    values = [t.strip() for t in tokens.split(",") if t.strip()]
    if not sep or not key or not values:
        raise GridError(f"--grid {spec!r}: expected KEY=V1,V2,...")
    if key in CONDITION_KEYS:
        return key, None, [_check_condition_value(key, t) for t in values]
    node, _, name = key.partition(".")
    if not name or node in qparams.GAITS:  # PARAM, gait.PARAM: no node named
        node, name = "", key
    gait, _, name = name.rpartition(".")  # a per-gait form: walk.PARAM
    name = (gait + "." if gait else "") + ALIASES.get(name, name)
    nodes = [node] if node else [n for n in qparams.NODE_PARAMS if any(s.name == name for s in qparams.declared(n))]
    if node and node not in qparams.NODE_PARAMS:
        raise GridError(f"--grid {key}: no node {node!r} (one of {', '.join(qparams.NODE_PARAMS)})")
    targets = {}
    for n in nodes:
        spec_ = next((s for s in qparams.declared(n) if s.name == name), None)
        if spec_ is None:
            raise GridError(f"--grid {key}: {n} has no parameter {name!r}")
        targets[n] = spec_
    if not targets:
        raise GridError(f"--grid {key}: no node has a parameter {name!r}")
    checked = []
    for t in values:
        try:
            checked.append(next(iter(targets.values())).check(_value(t), next(iter(targets))))
        except qparams.ParameterError as e:
            raise GridError(f"--grid {key}: {e}") from None
    return key, {n: name for n in targets}, checked


def _label(key, value):
    node, _, name = key.partition(".")
    return f"{name if node in qparams.NODE_PARAMS else key}_{value}"


def conditions(grid_specs) -> list:
    """One Condition per point of the grid (its axes in the order given)."""
    axes = [parse_axis(s) for s in grid_specs]
    if not axes:
        raise GridError("sweep needs at least one --grid KEY=V1,V2,...")
    keys = [a[0] for a in axes]
    if len(set(keys)) != len(keys):
        raise GridError(f"--grid: an axis given twice ({', '.join(keys)})")
    out = []
    for point in itertools.product(*(a[2] for a in axes)):
        fields, params = dict(BASE), {}
        for (key, targets, _), value in zip(axes, point):
            if targets is None:
                fields[key] = value
            else:
                for node, name in targets.items():
                    params.setdefault(node, {})[name] = value
        name = "__".join(_label(k, v) for k, v in zip(keys, point))
        c = Condition(name, params=params, **fields)
        c.sweep = dict(zip(keys, point))  # not a field: run.json keeps the condition's fields
        out.append(c)
    return out


def shadowed(conds, params_file) -> list:
    """Why an axis would change nothing: a plain value set on a point whose gait has its own in
    params_file (tuned.yaml's walk.stability_margin_m, say), one sentence per axis and gait."""
    problems, files = {}, {}
    for c in conds:
        for node, values in c.params.items():
            if node not in files:  # the file once per node, not once per point
                files[node] = qparams.load_yaml(params_file, node)
            base = files[node]
            for name in values:
                own = f"{c.gait}.{name}"
                if own not in values and base.get(own) is not None:
                    problems.setdefault((node, name, c.gait), (
                        f"the {c.gait} runs with {os.path.basename(params_file)}'s {node} {own} = {base[own]}, "
                        f"which the plain {name} does not change: sweep {node}.{own} instead"))
    return list(problems.values())


def point_rows(conds, metrics):
    """sweep.json's points: the axes' values, falls, and per metric n, mean, std, CI95 of the mean."""
    rows = []
    for c in conds:
        ms = metrics.get(c.name, [])
        row = {"condition": c.name, "values": c.sweep, "seeds": len(ms), "falls": falls(ms), "metrics": {}}
        for metric, unit, _ in METRICS:
            mean, std = stats_of(ms, metric)
            n, low, high = mean_ci95([get(m, metric) for m in ms])
            row["metrics"][metric] = {"unit": unit, "n": n, "mean": mean, "std": std, "ci95_low": low, "ci95_high": high}
        rows.append(row)
    return rows


def _numeric(values):
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def plot_axis(out_dir, rows, key, keys):
    """sweep_<key>.png: every metric against axis key, a line per value of the other axes."""
    others = [k for k in keys if k != key]
    xs = sorted({r["values"][key] for r in rows}, key=lambda v: (str(type(v)), v))
    numeric = _numeric(xs)
    groups = sorted({tuple(r["values"][k] for k in others) for r in rows}, key=str)
    fig, axes = pyplot().subplots(2, 4, figsize=(18, 7))
    for ax, (metric, unit, label) in zip(axes.flat, METRICS):
        for gi, group in enumerate(groups):
            pts = [r for r in rows if tuple(r["values"][k] for k in others) == group
                   and r["metrics"][metric]["mean"] is not None]
            pts.sort(key=lambda r: xs.index(r["values"][key]))
            if not pts:
                continue
            x = [r["values"][key] if numeric else xs.index(r["values"][key]) for r in pts]
            x = np.asarray(x, dtype=float) + (0 if numeric else (gi - (len(groups) - 1) / 2) * 0.08)
            mean = np.array([r["metrics"][metric]["mean"] for r in pts])
            low = np.array([r["metrics"][metric]["ci95_low"] if r["metrics"][metric]["ci95_low"] is not None
                            else r["metrics"][metric]["mean"] for r in pts])
            high = np.array([r["metrics"][metric]["ci95_high"] if r["metrics"][metric]["ci95_high"] is not None
                             else r["metrics"][metric]["mean"] for r in pts])
            name = ", ".join(f"{k}={v}" for k, v in zip(others, group)) or None
            line = ax.errorbar(x, mean, yerr=[mean - low, high - mean], marker="o", capsize=3, label=name)
            fell = np.array([r["falls"] > 0 for r in pts])
            if fell.any():  # a point where a seed fell is no operating point: marked, not hidden
                ax.plot(x[fell], mean[fell], "x", ms=12, mew=2, color="red", zorder=5,
                        label="a seed fell" if gi == 0 else None)
                if ax is axes.flat[0]:
                    for xi, yi, r in zip(x[fell], mean[fell], (r for r, f in zip(pts, fell) if f)):
                        ax.annotate(f"fell {r['falls']}/{r['seeds']}", (xi, yi), textcoords="offset points",
                                    xytext=(6, 6), fontsize=8, color=line[0].get_color())
        if not numeric:
            ax.set_xticks(range(len(xs)), [str(v) for v in xs])
        ax.set_xlabel(key)
        ax.set_ylabel(f"{label} ({unit})" if unit else label)
        ax.grid(alpha=0.3)
        if ax is axes.flat[0] and ax.get_legend_handles_labels()[1]:
            ax.legend(fontsize=8)
    fig.suptitle(f"sweep over {key}: mean and 95 % CI over seeds")
    return save(fig, os.path.join(out_dir, f"sweep_{key.replace('.', '_')}.png"))


def markdown(rows, keys, command_line, seeds):
    head = " | ".join(keys) + " | seeds | falls | " + " | ".join(
        f"{m} ({u})" if u else m for m, u, _ in METRICS)
    lines = ["# quad-stability-experiment sweep", "", f"    {command_line}", "",
             f"Mean [95 % CI of the mean, Student's t] over the {seeds} seeds of each point.", "",
             f"| {head} |", "|---" * (len(keys) + 2 + len(METRICS)) + "|"]
    for r in rows:
        cells = [str(r["values"][k]) for k in keys] + [str(r["seeds"]), str(r["falls"])]
        for m, _, _ in METRICS:
            s = r["metrics"][m]
            ci = "" if s["ci95_low"] is None else f" [{s['ci95_low']:.4g}, {s['ci95_high']:.4g}]"
            cells.append(f"{fmt(s['mean'])}{ci}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def finish(out_dir, conds, seeds, command_line):
    """sweep.json, sweep.md and the figures from the runs' metrics."""
    from quad_stability_sim.report import write_json
    metrics = load_metrics(out_dir, conds, seeds)
    rows = point_rows(conds, metrics)
    keys = list(conds[0].sweep)
    write_json(os.path.join(out_dir, "sweep.json"), {
        "command": command_line, "seeds": seeds, "axes": keys, "base": BASE,
        "points": [dict(r, condition_fields=asdict(c)) for r, c in zip(rows, conds)]})
    plots = [plot_axis(out_dir, rows, k, keys) for k in keys
             if len({r["values"][k] for r in rows}) > 1 and _numeric([r["values"][k] for r in rows])]
    if not plots:  # no numeric axis: the first against its categories
        plots = [plot_axis(out_dir, rows, keys[0], keys)]
    lines = markdown(rows, keys, command_line, seeds) + ["", "Plots: " + ", ".join(os.path.basename(p) for p in plots)]
    with open(os.path.join(out_dir, "sweep.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    return rows
