#!/usr/bin/env python3
"""config/paper.yaml (Table 2 as printed) with a chosen set of departures, per gait, for
20 s at 0.2 m/s forward and at the Eq. 27 command, through the ROS-free closed loop
(quad_stability_sim.closed_loop: the drives close the joint PD at the physics rate).

    PYTHONPATH=. python scripts/paper_departures.py --gait walk
    PYTHONPATH=. python scripts/paper_departures.py --gait trot --dep qp_delta=1 --dep raibert_k=0.18
    PYTHONPATH=. python scripts/paper_departures.py --gait walk --tuned --without qp_delta
    PYTHONPATH=. python scripts/paper_departures.py --gait trot --tuned --json out/runs.jsonl \
        --eliminate trot_period_s,raibert_k,com_target_rule
    PYTHONPATH=. python scripts/paper_departures.py --table out/runs.jsonl

The measured table and the minimal sets: docs/paper-notes.md ("Tuning").

A departure is NAME=VALUE (YAML value) on a parameter of params.py: it is applied to every
node that has the parameter (trot_period_s to the scheduler and the planner, say). --tuned
takes config/tuned.yaml's departures (every value it sets that differs from paper.yaml);
--without NAME drops one of them. Each run prints, from the simulator's ground truth: fell
(when: the base below monitor.FALL_HEIGHT_M or tilted more than FALL_TILT_RAD), the largest
tilt, the mean velocity in the base's heading frame (vx, vy) and yaw rate over t >= 3 s to
the end or the fall (all ticks if it fell before 3 s) against the command, and for the walk
the support margins: the CoM against the hull of the stance feet on the ground
(support_polygon_margin, ticks with three or four feet down: mean, minimum, positive share) and the paper's margin (stability_margin_feet: the
real stance feet and the swing leg's planned Eq. 2 foothold, metrics.py). And what the plan
asks of physics: the planned CoM acceleration (max, 95th percentile, the share of ticks above
friction's mu g) and, in the walk, the share of three/four-foot ticks whose planned ZMP
(CoM - h/g a_plan, flat ground) lies outside the stance feet's hull. A run passes if it
does not fall and tilts at most --tilt-limit (0.3 rad).
"""
import argparse
import json
import math
import sys
import time

import numpy as np
import yaml

from quad_stability.metrics import MetricsAccumulator, support_polygon_margin
from quad_stability.params import declared, load_yaml
from quad_stability.paths import share_path
from quad_stability.rotations import quat_to_rotation, rotation_to_rpy
from quad_stability_sim.closed_loop import ClosedLoop
from quad_stability_sim.monitor import FALL_HEIGHT_M, FALL_TILT_RAD

# The paper's commands: 0.2 m/s forward (Sec. 4.3) and Eq. 27 (vx m/s, vy m/s, wz rad/s).
COMMANDS = {
    "walk": {"fwd0.2": (0.2, 0.0, 0.0), "eq27": (0.2, 0.1, 0.1)},
    "trot": {"fwd0.2": (0.2, 0.0, 0.0), "eq27": (0.4, 0.2, 0.2)},
}
NODES = ("gait_scheduler", "com_planner", "state_estimator", "grf_controller", "pybullet_sim")
MEAN_FROM_S = 3.0  # velocities are averaged from here on (past the start-up ramp)
TILT_LIMIT_RAD = 0.3


def tuned_departures(paper_file=None, tuned_file=None) -> dict:
    """{name: value} of every parameter tuned.yaml sets to a value other than paper.yaml's
    (the gait is not a departure)."""
    paper_file = paper_file or share_path("config", "paper.yaml")
    tuned_file = tuned_file or share_path("config", "tuned.yaml")
    out = {}
    for node in NODES:
        paper, tuned = load_yaml(paper_file, node), load_yaml(tuned_file, node)
        for name, value in tuned.items():
            if name != "gait" and paper.get(name) != value:
                out[name] = value
    return out


def overrides_for(departures: dict, gait: str) -> dict:
    """Per-node overrides: each departure on every node that has the parameter (a per-gait
    form, `walk.x`, on every node that has x per gait)."""
    out = {node: {} for node in NODES}
    unknown = set(departures)
    for node in NODES:
        names = {p.name for p in declared(node)}
        for name, value in departures.items():
            if name in names:
                out[node][name] = value
                unknown.discard(name)
    if unknown:
        raise ValueError(f"no node has the parameter(s) {sorted(unknown)}")
    out["gait_scheduler"]["gait"] = gait
    return out


def run(gait: str, cmd, departures: dict, duration_s: float = 20.0, params_file=None,
        tilt_limit_rad: float = TILT_LIMIT_RAD) -> dict:
    """One run of paper.yaml + departures; the figures of the module docstring."""
    params_file = params_file or share_path("config", "paper.yaml")
    loop = ClosedLoop(params_file, overrides_for(departures, gait))
    acc = MetricsAccumulator(loop.p["grf_controller"]["mass_kg"])
    wall = time.monotonic()
    fell_at, max_tilt, max_tilt_t = None, 0.0, None
    v_sum, n_v = np.zeros(3), 0
    v_all, n_all = np.zeros(3), 0
    hull, zmp = [], []
    a_plan = []
    g = 9.81
    mu_g = loop.p["grf_controller"]["friction_mu"] * g
    h = loop.p["com_planner"]["body_height_m"]
    qp_fail = 0
    try:
        while loop.t < duration_s - 1e-9:
            loop.command.set(loop.t, *cmd)
            est, plan, out = loop.tick()
            truth = loop.sim.ground_truth()
            R = quat_to_rotation(truth.quat_base_xyzw)
            tilt = math.acos(max(-1.0, min(1.0, R[2, 2])))
            if tilt > max_tilt:
                max_tilt, max_tilt_t = tilt, loop.t
            qp_fail += 0 if out.qp.ok else 1
            a_xy = np.asarray(plan.a_com_d, float)[:2]
            a_plan.append(float(np.linalg.norm(a_xy)))
            if gait == "walk":
                loop.add_metrics(acc, est, plan, out)
                if plan.contact.sum() >= 3:
                    hull.append(acc.support_margins[-1])
                    # the ZMP the planned acceleration needs (flat ground, constant height):
                    # the CoM less h/g times it, against the stance feet's hull
                    p_zmp = truth.p_base_in_world[:2] - h / g * a_xy
                    zmp.append(support_polygon_margin(p_zmp, truth.p_feet_in_world, plan.contact))
            yaw = float(rotation_to_rpy(R)[2])
            c, s = math.cos(yaw), math.sin(yaw)
            v = truth.v_base_in_world
            v_heading = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], truth.omega_base_in_world[2]])
            v_all += v_heading
            n_all += 1
            if loop.t >= MEAN_FROM_S:
                v_sum += v_heading
                n_v += 1
            if truth.p_base_in_world[2] < FALL_HEIGHT_M or tilt > FALL_TILT_RAD:
                fell_at = loop.t
                break
    finally:
        loop.close()
    v_mean = (v_sum / n_v if n_v else v_all / max(n_all, 1)).tolist()  # a fall before MEAN_FROM_S: all ticks
    result = {"gait": gait, "cmd": list(cmd), "departures": departures, "duration_s": duration_s,
              "fell": fell_at is not None, "fell_at_s": fell_at, "sim_time_s": loop.t,
              "max_tilt_rad": max_tilt, "max_tilt_at_s": max_tilt_t, "v_mean": v_mean,
              "qp_failures": qp_fail, "wall_s": time.monotonic() - wall}
    a = np.asarray(a_plan)
    result["a_plan"] = {"max_m_s2": float(a.max()), "p95_m_s2": float(np.percentile(a, 95)),
                        "above_mu_g_fraction": float(np.mean(a > mu_g)), "mu_g_m_s2": mu_g}
    result["passed"] = (not result["fell"]) and max_tilt <= tilt_limit_rad
    if gait == "walk":
        feet = acc.summary()["stability_margin_feet"]
        h = np.asarray(hull)
        result["support_margin"] = {"mean_m": float(h.mean()) if h.size else None,
                                    "min_m": float(h.min()) if h.size else None,
                                    "positive_fraction": float(np.mean(h > 0)) if h.size else None}
        result["stability_margin_feet"] = {"mean_m": feet["mean_m"], "positive_fraction": feet["positive_fraction"]}
        z = np.asarray(zmp)
        result["zmp_plan"] = {"outside_fraction": float(np.mean(z < 0)) if z.size else None,
                              "min_margin_m": float(z.min()) if z.size else None}
    return result


def row(name: str, r: dict) -> str:
    fell = f"FELL {r['fell_at_s']:.2f} s" if r["fell"] else "20 s ok" if r["passed"] else "tilt>lim"
    c, v = r["cmd"], r["v_mean"]
    text = (f"{r['gait']} {name:7s} {fell:12s} tilt {r['max_tilt_rad']:.3f} rad | cmd {c[0]:+.2f} {c[1]:+.2f} "
            f"{c[2]:+.2f} | v {v[0]:+.3f} {v[1]:+.3f} {v[2]:+.3f} | qp fail {r['qp_failures']}")
    if "support_margin" in r and r["support_margin"]["mean_m"] is not None:
        m, f = r["support_margin"], r["stability_margin_feet"]
        text += (f" | hull margin mean {m['mean_m']:+.4f} min {m['min_m']:+.4f} pos {m['positive_fraction']:.2f}"
                 f" | paper margin mean {f['mean_m']:+.4f} pos {f['positive_fraction']:.2f}")
    a = r["a_plan"]
    text += f" | a_plan max {a['max_m_s2']:.1f} p95 {a['p95_m_s2']:.1f} m/s2 (>mu g {a['above_mu_g_fraction']:.2f})"
    if r.get("zmp_plan") and r["zmp_plan"]["outside_fraction"] is not None:
        text += f" | ZMP outside hull {r['zmp_plan']['outside_fraction']:.2f} (min {r['zmp_plan']['min_margin_m']:+.3f})"
    return text + f" | wall {r['wall_s']:.0f} s"


def table(records) -> str:
    """A markdown table of earlier runs' JSON lines (--table)."""
    lines = ["gait | set | command | result | max tilt (rad) | mean vx, vy, wz | planned a p95 (m/s^2), > mu g | "
             "walk hull margin mean / min (m), > 0 | planned ZMP outside hull",
             "---|---|---|---|---|---|---|---|---"]
    for r in records:
        res = f"fell {r['fell_at_s']:.2f} s" if r["fell"] else "20 s" if r["passed"] else "tilt > limit"
        v = r["v_mean"]
        a = r.get("a_plan") or {}
        acc = f"{a['p95_m_s2']:.1f}, {100 * a['above_mu_g_fraction']:.0f} %" if a else ""
        m = r.get("support_margin") or {}
        margin = (f"{m['mean_m']:+.3f} / {m['min_m']:+.3f}, {100 * m['positive_fraction']:.0f} %"
                  if m.get("mean_m") is not None else "")
        z = r.get("zmp_plan") or {}
        zmp = f"{100 * z['outside_fraction']:.0f} %" if z.get("outside_fraction") is not None else ""
        lines.append(f"{r['gait']} | {r.get('label', '')} | {r.get('command_name', '')} | {res} | "
                     f"{r['max_tilt_rad']:.3f} | {v[0]:.3f}, {v[1]:.3f}, {v[2]:.3f} | {acc} | {margin} | {zmp}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="scripts/paper_departures.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--gait", choices=("walk", "trot"))
    ap.add_argument("--commands", default="fwd0.2,eq27", help="comma list of fwd0.2, eq27 (default both)")
    ap.add_argument("--dep", action="append", default=[], metavar="NAME=VALUE", help="a departure (repeatable)")
    ap.add_argument("--tuned", action="store_true", help="start from config/tuned.yaml's departures")
    ap.add_argument("--without", action="append", default=[], metavar="NAME", help="drop a --tuned departure")
    ap.add_argument("--eliminate", metavar="NAMES", help="greedy backward elimination: drop these departures "
                    "(comma list) one after the other, each kept dropped if every command still passes")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--tilt-limit", type=float, default=TILT_LIMIT_RAD)
    ap.add_argument("--stop-on-fail", action="store_true", help="skip the gait's later commands after a failure")
    ap.add_argument("--label", default="", help="a name for the set, stored in the JSON")
    ap.add_argument("--json", default=None, help="append one JSON line per run to this file")
    ap.add_argument("--table", metavar="JSONL", help="only print the markdown table of earlier runs (--json's file)")
    args = ap.parse_args(argv)
    if args.table:
        with open(args.table) as f:
            print(table([json.loads(line) for line in f if line.strip()]))
        return 0
    if not args.gait:
        ap.error("--gait is required (unless --table)")
    departures = tuned_departures() if args.tuned else {}
    for name in args.without:
        if name not in departures:
            ap.error(f"--without {name}: not among the departures {sorted(departures)}")
        del departures[name]
    for item in args.dep:
        name, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--dep {item!r}: expected NAME=VALUE")
        departures[name] = yaml.safe_load(value)

    def run_all(deps, label, stop_on_fail):
        print(f"{args.gait}: paper.yaml + {deps or 'nothing'}", flush=True)
        ok = True
        for name in args.commands.split(","):
            r = run(args.gait, COMMANDS[args.gait][name], deps, args.duration, tilt_limit_rad=args.tilt_limit)
            r["command_name"], r["label"] = name, label
            print(row(name, r), flush=True)
            if args.json:
                with open(args.json, "a") as f:
                    f.write(json.dumps(r) + "\n")
            ok = ok and r["passed"]
            if not ok and stop_on_fail:
                break
        return ok

    if not args.eliminate:
        return 0 if run_all(departures, args.label, args.stop_on_fail) else 1
    dropped = []
    for name in args.eliminate.split(","):
        if name not in departures:
            ap.error(f"--eliminate {name}: not among the departures {sorted(departures)}")
        trial = {k: v for k, v in departures.items() if k != name}
        if run_all(trial, f"{args.label}-{'-'.join(dropped + [name])}", True):
            departures, dropped = trial, dropped + [name]
            print(f"  {name}: not needed (dropped)", flush=True)
        else:
            print(f"  {name}: needed (kept)", flush=True)
    print(f"{args.gait}: kept {departures}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
