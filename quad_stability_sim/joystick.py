"""The joystick campaign: seeded random /cmd_vel sequences driven through the ROS-free
closed loop, as a person with a joystick would drive the robot.

A sequence is a list of `Segment`s, each a command (vx, vy, wz in the base frame)
held 0.5-3 s, with a gait (walk or trot): reversals, diagonals, turns in place,
stops and gait switches in both directions. `run_sequence` drives it through
closed_loop.ClosedLoop (config/tuned.yaml by default) and returns what it measured
from ground truth: whether and when the robot fell, the largest tilt, the lowest
height and the walk's lowest support-polygon margin.

    python -m quad_stability_sim.joystick --sequences 20 --duration 30 --json out.json

prints one row per sequence and a table per starting gait, and writes the lot as JSON.
"""
import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np
import yaml

from quad_stability.metrics import support_polygon_margin
from quad_stability.params import for_gait, load_yaml, resolve
from quad_stability.paths import share_path
from quad_stability.rotations import quat_to_rotation, rotation_to_rpy
from quad_stability_sim.closed_loop import ClosedLoop
from quad_stability_sim.monitor import FALL_HEIGHT_M, FALL_TILT_RAD

GAITS = ("walk", "trot")
HOLD_S = (0.5, 3.0)  # each command is held this long (uniform)


def gait_limits(params_file=None) -> dict:
    """{gait: (max_vx, max_vy, max_wz)}: the /cmd_vel limits each gait runs with (com_planner's,
    params.for_gait) in a params file (default config/tuned.yaml)."""
    values = resolve("com_planner", load_yaml(params_file or share_path("config", "tuned.yaml"), "com_planner"))
    return {g: tuple(for_gait(values, g)[k] for k in ("max_vx", "max_vy", "max_wz")) for g in GAITS}


# What each gait is driven with: the whole of its limits in config/tuned.yaml (the trot
# params.py's, the walk its own: docs/measured.md "Driving it like a joystick").
ENVELOPE = gait_limits()


@dataclass
class Segment:
    t_start_s: float
    vx: float
    vy: float
    wz: float
    gait: str
    kind: str  # what the generator made it (KINDS)


KINDS = ("forward", "lateral", "diagonal", "turn", "arc", "stop", "reversal", "switch")


def _mixed(rng, limits, components):
    """A command on the given components (indices into vx, vy, wz), each with a random sign,
    their shares of the limits summing to a uniform 0.3-1 (inside the limits' diamond)."""
    shares = rng.dirichlet(np.ones(len(components))) * rng.uniform(0.3, 1.0)
    cmd = [0.0, 0.0, 0.0]
    for share, i in zip(shares, components):
        cmd[i] = float(rng.choice((-1.0, 1.0)) * share * limits[i])
    return tuple(cmd)


def _within(cmd, limits):
    return tuple(float(np.clip(c, -m, m)) for c, m in zip(cmd, limits))


def random_sequence(seed: int, duration_s: float, first_gait: str, envelope=None, hold_s=HOLD_S) -> list:
    """Segments covering [0, duration_s): a seeded random draw over KINDS, equal odds.

    forward, lateral, turn: one component; diagonal (vx, vy) and arc (vx, vy, wz): a mix
    (see _mixed); stop: zero; reversal: the previous command negated; switch: the other
    gait, the previous command kept (clipped to the new gait's envelope). Magnitudes are
    0.3-1 of the current gait's `envelope` (default ENVELOPE), either sign.
    """
    if first_gait not in GAITS:
        raise ValueError(f"first_gait must be one of {GAITS}, got {first_gait!r}")
    envelope = envelope or ENVELOPE
    rng = np.random.default_rng(seed)
    out = []
    t, gait, previous = 0.0, first_gait, (0.0, 0.0, 0.0)
    while t < duration_s:
        kind = KINDS[rng.integers(len(KINDS))]
        components = {"forward": (0,), "lateral": (1,), "turn": (2,), "diagonal": (0, 1), "arc": (0, 1, 2)}
        if kind in components:
            cmd = _mixed(rng, envelope[gait], components[kind])
        elif kind == "stop":
            cmd = (0.0, 0.0, 0.0)
        elif kind == "reversal":
            cmd = tuple(-c for c in previous)
        else:  # switch
            gait = "trot" if gait == "walk" else "walk"
            cmd = _within(previous, envelope[gait])
        out.append(Segment(round(t, 3), *cmd, gait, kind))
        previous = cmd
        t = round(t + rng.uniform(*hold_s), 3)
    return out


def segment_at(segments, t):
    current = segments[0]
    for s in segments:
        if s.t_start_s <= t + 1e-9:
            current = s
    return current


def run_sequence(segments, duration_s: float, params_file=None, overrides=None, path_every_s=None) -> dict:
    """Drives the segments through the ROS-free closed loop; the figures from ground truth.

    path_every_s: also return "path", ground truth's (t, x, y, yaw) rows (world frame, yaw
    unwrapped) every this many seconds.

    Fallen: the base below monitor.FALL_HEIGHT_M or tilted more than FALL_TILT_RAD (the
    tests' and the monitor's rule). The support margin is the signed distance of the base's
    CoM from the stance feet's hull (positive inside), on ticks with three or four feet down.
    """
    params_file = params_file or share_path("config", "tuned.yaml")
    overrides = {k: dict(v) for k, v in (overrides or {}).items()}
    overrides.setdefault("gait_scheduler", {})["gait"] = segments[0].gait
    loop = ClosedLoop(params_file, overrides)
    wall_start = time.monotonic()
    fell_at, max_tilt, min_z, min_margin = None, 0.0, math.inf, math.inf
    worst = {"tilt_t_s": None, "margin_t_s": None}
    path, next_path_t, yaw_unwrapped = [], 0.0, None
    try:
        while loop.t < duration_s - 1e-9:
            seg = segment_at(segments, loop.t)
            loop.gait = seg.gait
            loop.command.set(loop.t, seg.vx, seg.vy, seg.wz)
            _, plan, _ = loop.tick()
            truth = loop.sim.ground_truth()
            R = quat_to_rotation(truth.quat_base_xyzw)
            tilt = math.acos(max(-1.0, min(1.0, R[2, 2])))
            z = float(truth.p_base_in_world[2])
            if tilt > max_tilt:
                max_tilt, worst["tilt_t_s"] = tilt, loop.t
            min_z = min(min_z, z)
            if plan.contact.sum() >= 3:
                margin = support_polygon_margin(truth.p_base_in_world, truth.p_feet_in_world, plan.contact)
                if margin < min_margin:
                    min_margin, worst["margin_t_s"] = margin, loop.t
            if path_every_s and loop.t >= next_path_t - 1e-9:
                yaw_now = float(rotation_to_rpy(R)[2])
                yaw_unwrapped = yaw_now if yaw_unwrapped is None else \
                    yaw_unwrapped + math.remainder(yaw_now - yaw_unwrapped, 2 * math.pi)
                path.append((loop.t, float(truth.p_base_in_world[0]), float(truth.p_base_in_world[1]), yaw_unwrapped))
                next_path_t += path_every_s
            if z < FALL_HEIGHT_M or tilt > FALL_TILT_RAD:
                fell_at = loop.t
                break
        yaw = float(rotation_to_rpy(R)[2])
        p_end = truth.p_base_in_world.tolist()
    finally:
        loop.close()
    result = {"fell": fell_at is not None, "fell_at_s": fell_at, "sim_time_s": loop.t,
              "wall_time_s": time.monotonic() - wall_start, "max_tilt_rad": max_tilt, "min_height_m": min_z,
              "min_support_margin_m": None if math.isinf(min_margin) else min_margin,
              "worst_tilt_at_s": worst["tilt_t_s"], "worst_margin_at_s": worst["margin_t_s"],
              "final_position_m": p_end, "final_yaw_rad": yaw}
    if path_every_s:
        result["path"] = np.array(path)
    return result


def campaign(n_sequences: int, duration_s: float, gaits=GAITS, seed0: int = 0, params_file=None,
             overrides=None, progress=None) -> list:
    """n_sequences per starting gait, seeds seed0, seed0 + 1, ...; one record each."""
    records = []
    for gait in gaits:
        for k in range(n_sequences):
            seed = seed0 + k
            segments = random_sequence(seed, duration_s, gait)
            result = run_sequence(segments, duration_s, params_file, overrides)
            record = {"first_gait": gait, "seed": seed, "duration_s": duration_s, **result,
                      "segments": [asdict(s) for s in segments]}
            records.append(record)
            if progress:
                progress(record)
    return records


def _row(r) -> str:
    kinds = sorted({s["kind"] for s in r["segments"]})
    fell = f"FELL {r['fell_at_s']:.2f}" if r["fell"] else "ok"
    margin = r["min_support_margin_m"]
    return (f"{r['first_gait']:5s} seed {r['seed']:3d}: {fell:10s} tilt max {r['max_tilt_rad']:.3f} rad, "
            f"z min {r['min_height_m']:.3f} m, margin min {'n/a' if margin is None else format(margin, '+.3f')} m, "
            f"{len(r['segments'])} segments ({','.join(kinds)}), wall {r['wall_time_s']:.1f} s")


def table(records) -> str:
    lines = ["first gait | sequences | falls | worst tilt (rad) | lowest z (m) | worst margin (m) | wall (s)",
             "---|---|---|---|---|---|---"]
    for gait in GAITS:
        rs = [r for r in records if r["first_gait"] == gait]
        if not rs:
            continue
        margins = [r["min_support_margin_m"] for r in rs if r["min_support_margin_m"] is not None]
        lines.append(f"{gait} | {len(rs)} | {sum(r['fell'] for r in rs)} | {max(r['max_tilt_rad'] for r in rs):.3f} | "
                     f"{min(r['min_height_m'] for r in rs):.3f} | {min(margins) if margins else float('nan'):+.3f} | "
                     f"{sum(r['wall_time_s'] for r in rs):.0f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m quad_stability_sim.joystick", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sequences", type=int, default=20, help="sequences per starting gait (default 20)")
    ap.add_argument("--duration", type=float, default=30.0, help="sim seconds per sequence (default 30)")
    ap.add_argument("--gaits", default="walk,trot", help="starting gaits, comma list (default walk,trot)")
    ap.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    ap.add_argument("--params-file", default=None, help="parameters (default config/tuned.yaml)")
    ap.add_argument("--param", action="append", default=[], metavar="NODE.NAME=VALUE",
                    help="override one parameter, e.g. com_planner.foothold_update=lift_off (repeatable)")
    ap.add_argument("--json", default=None, help="write every record here")
    ap.add_argument("--table", nargs="+", metavar="JSON", help="only print the table of these earlier runs' JSON")
    args = ap.parse_args(argv)
    if args.table:
        records = []
        for path in args.table:
            with open(path) as f:
                records += json.load(f)["records"]
        print(table(records))
        return 1 if any(r["fell"] for r in records) else 0
    overrides = {}
    for item in args.param:
        key, sep, value = item.partition("=")
        node, dot, name = key.partition(".")
        if not (sep and dot and node and name):
            ap.error(f"--param {item!r}: expected NODE.NAME=VALUE")
        overrides.setdefault(node, {})[name] = yaml.safe_load(value)
    gaits = tuple(g.strip() for g in args.gaits.split(","))
    bad = [g for g in gaits if g not in GAITS]
    if bad or args.sequences < 1 or not args.duration > 0:
        ap.error(f"gaits must be among {GAITS}, sequences >= 1, duration > 0")
    start = time.monotonic()
    done = []

    def progress(record):  # a row, and the JSON so far (a long campaign can be cut short)
        done.append(record)
        print(_row(record), flush=True)
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"envelope": ENVELOPE, "hold_s": HOLD_S, "overrides": overrides,
                           "records": done}, f, indent=1)

    records = campaign(args.sequences, args.duration, gaits, args.seed, args.params_file, overrides, progress)
    print()
    print(table(records))
    print(f"\ntotal wall time {time.monotonic() - start:.0f} s")
    return 1 if any(r["fell"] for r in records) else 0


if __name__ == "__main__":
    sys.exit(main())
