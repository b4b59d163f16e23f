"""Per-call CPU time of the ROS-free core's per-tick functions.

Runs the ROS-free closed loop (quad_stability_sim.closed_loop, config/tuned.yaml):
a walk, then a trot (the paper's Eq. 27 commands, as in qp_compare.py), and
times every call of the functions below with the thread's CPU time
(time.thread_time_ns), so that other jobs on the machine do not show in the
figures. Printed: p50 and p99 per call in microseconds, and the number of calls.

Two passes over the same run: the first times only the per-tick entry points
(controller, estimator, planner); the second times what they call (the QP,
the kinematics), so a wrapper never counts in an enclosing figure.
No file of the package is changed: the functions are wrapped from outside.

    python benchmarks/core_timing.py [--walk-s 4] [--trot-s 4] [--json out.json]
"""
import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from quad_stability import kinematics  # noqa: E402
from quad_stability.controller import GrfController  # noqa: E402
from quad_stability.estimator import LegOdometry  # noqa: E402
from quad_stability.grf_qp import GrfQp  # noqa: E402
from quad_stability.paths import share_path  # noqa: E402
from quad_stability.state_machine import LocomotionPlanner  # noqa: E402
from quad_stability_sim.closed_loop import ClosedLoop  # noqa: E402

GAIT_COMMANDS = {"walk": (0.2, 0.1, 0.1), "trot": (0.4, 0.2, 0.2)}  # Eq. 27 (vx, vy m/s, wz rad/s)

OUTER = {"GrfController.compute": (GrfController, "compute"),
         "LegOdometry.update": (LegOdometry, "update"),
         "LocomotionPlanner.update": (LocomotionPlanner, "update")}
INNER_METHODS = {"GrfQp.solve": (GrfQp, "solve"),
                 "GrfController._joint_targets": (GrfController, "_joint_targets")}
KINEMATICS = ("feet_positions_in_base", "feet_jacobians_in_base", "feet_positions_and_jacobians_in_base",
              "inverse_kinematics")


def _timed(fn, samples):
    def wrapper(*args, **kwargs):
        t0 = time.thread_time_ns()
        out = fn(*args, **kwargs)
        samples.append(time.thread_time_ns() - t0)
        return out
    return wrapper


def _patch_method(cls, name, samples, undo):
    fn = cls.__dict__[name]
    setattr(cls, name, _timed(fn, samples))
    undo.append(lambda: setattr(cls, name, fn))


def _patch_module_function(name, samples, undo):
    """Wraps kinematics.<name> in every quad_stability module that holds it (some import it by name)."""
    fn = getattr(kinematics, name)
    wrapped = _timed(fn, samples)
    for module in [m for key, m in sys.modules.items() if key.startswith("quad_stability") and m is not None]:
        if getattr(module, name, None) is fn:
            setattr(module, name, wrapped)
            undo.append(lambda module=module: setattr(module, name, fn))


def run_loop(walk_s, trot_s):
    """Walk for walk_s, then trot for trot_s (the scheduler switches through a stand)."""
    loop = ClosedLoop(share_path("config", "tuned.yaml"), overrides={"gait_scheduler": {"gait": "walk"}})
    tick_cpu_ns = []
    try:
        for gait, seconds in (("walk", walk_s), ("trot", trot_s)):
            loop.gait = gait
            t_end = loop.t + seconds
            while loop.t < t_end - 1e-9:
                loop.command.set(loop.t, *GAIT_COMMANDS[gait])
                t0 = time.thread_time_ns()
                loop.tick()
                tick_cpu_ns.append(time.thread_time_ns() - t0)
                if loop.sim.fell():
                    raise RuntimeError(f"the robot fell at t = {loop.t:.3f} s ({gait})")
    finally:
        loop.close()
    return tick_cpu_ns


def measure(walk_s, trot_s):
    samples = {}
    for names in ("outer", "inner"):
        undo = []
        try:
            if names == "outer":
                for key, (cls, name) in OUTER.items():
                    samples[key] = []
                    _patch_method(cls, name, samples[key], undo)
            else:
                for key, (cls, name) in INNER_METHODS.items():
                    samples[key] = []
                    _patch_method(cls, name, samples[key], undo)
                for name in KINEMATICS:
                    if hasattr(kinematics, name):  # (so that older versions of the code can be timed too)
                        samples[f"kinematics.{name}"] = []
                        _patch_module_function(name, samples[f"kinematics.{name}"], undo)
            tick = run_loop(walk_s, trot_s)
            if names == "outer":
                samples["ClosedLoop.tick (incl. 2 sim steps)"] = tick
        finally:
            for fn in reversed(undo):
                fn()
    return samples


def summary(samples):
    out = {}
    for key, ns in samples.items():
        us = np.asarray(ns, float) / 1e3
        out[key] = {"p50_us": float(np.percentile(us, 50)) if us.size else None,
                    "p99_us": float(np.percentile(us, 99)) if us.size else None,
                    "calls": int(us.size)}
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--walk-s", type=float, default=4.0, help="sim seconds of walk")
    parser.add_argument("--trot-s", type=float, default=4.0, help="sim seconds of trot")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args()
    result = summary(measure(args.walk_s, args.trot_s))
    width = max(len(k) for k in result)
    print(f"{'thread CPU per call':<{width}}  {'p50 us':>8}  {'p99 us':>8}  {'calls':>6}")
    for key, r in result.items():
        print(f"{key:<{width}}  {r['p50_us']:8.1f}  {r['p99_us']:8.1f}  {r['calls']:6d}")
    print(f"(walk {args.walk_s:g} s then trot {args.trot_s:g} s of sim time, config/tuned.yaml; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
