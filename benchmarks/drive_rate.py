"""The physics rate of the motor drives: stability condition, step response, closed loop, cost.

    .venv/bin/python benchmarks/drive_rate.py [--rates 1000 2000 4000 8000] [--seconds 6] [--out drive_rate.json]

The drives close tau = tau_ff + kp (q_d - q) + kd (qd_d - qd) at every physics step
(explicit: the torque is held over the step). For one leg with mass matrix M, the
damping mode v' = -M^-1 Kd v advanced by a step dt is v <- (I - dt M^-1 Kd) v: it
decays without changing sign while lambda_max(M^-1 Kd) dt < 1 and is unstable past 2.
This prints, per physics rate, for Table 2's swing gains (kp 100, kd 12/10/7) and
stance gains (kp 10, kd 5/4.5/3):

  lambda dt      lambda_max(M_leg^-1 Kd) dt at the nominal stand (pinocchio, fixed base)
  step residual  a 0.2 rad step of every joint in the air (no gravity), swing gains:
                 max |q_d - q| and |qd| over the last 0.1 s of 0.4 s
  walk, trot     the ROS-free closed loop (config/tuned.yaml, Table 2's joint gains),
                 walk 0.1 m/s and trot 0.2 m/s: fell, mean vx from ground truth
  sim cpu/tick   thread CPU of the simulator's physics per 2 ms control tick (step + read)
"""
import argparse
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from quad_stability.kinematics import nominal_joint_positions  # noqa: E402
from quad_stability.legs import JOINT_NAMES, N_JOINTS  # noqa: E402
from quad_stability.paths import default_urdf_path, share_path  # noqa: E402
from quad_stability_sim.closed_loop import ClosedLoop  # noqa: E402
from quad_stability_sim.pybullet_backend import PybulletBackend, SimConfig  # noqa: E402

SWING = (np.full(3, 100.0), np.array([12.0, 10.0, 7.0]))
STANCE = (np.full(3, 10.0), np.array([5.0, 4.5, 3.0]))


def leg_lambda_max(kd_leg):
    """lambda_max(M_leg^-1 Kd) (1/s) of the LF leg at the nominal stand, base fixed."""
    import pinocchio as pin
    model = pin.buildModelFromUrdf(default_urdf_path())
    data = model.createData()
    q = np.zeros(model.nq)
    index = [model.idx_vs[model.getJointId(n)] for n in JOINT_NAMES]
    q[index] = nominal_joint_positions()
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    M_leg = M[np.ix_(index[:3], index[:3])]
    return float(max(abs(np.linalg.eigvals(np.linalg.solve(M_leg, np.diag(kd_leg))))))


def step_residual(physics_dt, seconds=0.4):
    kp, kd = np.tile(SWING[0], 4), np.tile(SWING[1], 4)
    with PybulletBackend(SimConfig(physics_dt=physics_dt, gravity=0.0, initial_base_height=1.0)) as sim:
        q_d = nominal_joint_positions() + 0.2
        sim.set_joint_command(q_d, np.zeros(N_JOINTS), np.zeros(N_JOINTS), kp, kd)
        steps = round(seconds / physics_dt)
        err = vel = 0.0
        for k in range(steps):
            sim.step()
            if k >= steps - round(0.1 / physics_dt):
                truth = sim.ground_truth()
                err, vel = max(err, np.abs(q_d - truth.q).max()), max(vel, np.abs(truth.qd).max())
        return err, vel


def closed_loop(gait, vx, rate_hz, seconds):
    overrides = {"gait_scheduler": {"gait": gait}, "pybullet_sim": {"physics_rate_hz": float(rate_hz)},
                 "grf_controller": {"kd_swing": list(SWING[1]), "kd_stance": list(STANCE[1])}}
    loop = ClosedLoop(share_path("config", "tuned.yaml"), overrides)
    velocities, fell_at = [], None
    try:
        for _ in range(round(seconds * 500)):
            loop.command.set(loop.t, vx, 0.0, 0.0)
            loop.tick()
            R = loop.sim._R_world_from_base
            if loop.sim.fell() or math.acos(min(1.0, R[2, 2])) > 0.6:
                fell_at = loop.t
                break
            if loop.t > 1.0:
                velocities.append((R.T @ loop.sim.ground_truth().v_base_in_world)[0])
    finally:
        loop.close()
    return fell_at, float(np.mean(velocities)) if velocities else None


def sim_cpu_per_tick_us(physics_dt, ticks=500):
    with PybulletBackend(SimConfig(physics_dt=physics_dt)) as sim:
        steps = round(0.002 / physics_dt)
        q0 = nominal_joint_positions()
        sim.set_joint_command(q0, np.zeros(N_JOINTS), np.zeros(N_JOINTS), np.full(N_JOINTS, 60.0),
                              np.full(N_JOINTS, 2.0))
        c0 = time.thread_time()
        for _ in range(ticks):
            sim.step(steps)
            sim.read_sensors()
        return (time.thread_time() - c0) / ticks * 1e6


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[1000.0, 2000.0, 4000.0, 8000.0])
    parser.add_argument("--seconds", type=float, default=6.0, help="sim seconds of each closed-loop run")
    parser.add_argument("--out", help="write the rows as JSON here")
    args = parser.parse_args(argv)
    lam_swing, lam_stance = leg_lambda_max(SWING[1]), leg_lambda_max(STANCE[1])
    print(f"lambda_max(M_leg^-1 Kd): swing {lam_swing:.0f} 1/s, stance {lam_stance:.0f} 1/s")
    print("| physics Hz | lambda dt swing / stance | step residual (rad, rad/s) | walk 0.1 | trot 0.2 | sim cpu/tick (us) |")
    print("|---|---|---|---|---|---|")
    rows = []
    for rate in args.rates:
        dt = 1.0 / rate
        err, vel = step_residual(dt)
        walk = closed_loop("walk", 0.1, rate, args.seconds)
        trot = closed_loop("trot", 0.2, rate, args.seconds)
        cpu = sim_cpu_per_tick_us(dt)
        row = {"physics_rate_hz": rate, "lambda_dt_swing": lam_swing * dt, "lambda_dt_stance": lam_stance * dt,
               "step_error_rad": err, "step_velocity_rad_s": vel, "walk": walk, "trot": trot,
               "sim_cpu_us_per_tick": cpu}
        rows.append(row)

        def gait(result):
            fell_at, v = result
            return f"fell at {fell_at:.2f} s" if fell_at is not None else f"{v:.3f} m/s"
        print(f"| {rate:.0f} | {lam_swing * dt:.2f} / {lam_stance * dt:.2f} | {err:.3f}, {vel:.2f} | {gait(walk)} | "
              f"{gait(trot)} | {cpu:.0f} |", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"lambda_swing_per_s": lam_swing, "lambda_stance_per_s": lam_stance, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
