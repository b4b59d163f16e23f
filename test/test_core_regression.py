"""The core's numbers do not move under refactoring: the ROS-free closed loop
(config/tuned.yaml) is run for a walk and a trot and its per-tick outputs are
compared with a trace, test/data/core_trace.npz. It was recorded with the motor
drives and the one-tick-late estimate and plan, once the batched kinematics and QP
matrices had been checked against the per-leg code they replaced (within 4e-10 N m
of its torques on these runs; the per-leg code's own trace before the drives:
commit 6eb34e5). Re-recorded when the estimator's Eq. 13 took the rolling foot
spheres into account (a change of the numbers by design: docs/measured.md), and when
the walk's CoM target came to follow each tick's footholds (state_machine._retarget_com,
the stand's CoM shift: docs/measured.md, "Why the walk fell in the campaign"), and
when config/tuned.yaml became the per-gait minimal set and ProxQP's tolerance went from
1e-9 to 1e-7 (grf_qp.EPS_ABS; docs/paper-notes.md).

Re-record (only when a change of the numbers is intended):
    python test/test_core_regression.py --record
"""
import os
import sys

import numpy as np
import pytest

TRACE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "core_trace.npz")
RUNS = {"walk": (1.0, (0.2, 0.1, 0.1)), "trot": (0.5, (0.4, 0.2, 0.2))}  # sim s, Eq. 27 command
TAU_TOL_NM = 1e-9


def trace(gait):
    """Per tick: torque (12,) N m, GRFs (12,) N, q_d, qd_d (12,), estimated CoM (3,) m, planned CoM (3,) m."""
    from quad_stability.paths import share_path
    from quad_stability_sim.closed_loop import ClosedLoop

    seconds, command = RUNS[gait]
    loop = ClosedLoop(share_path("config", "tuned.yaml"), overrides={"gait_scheduler": {"gait": gait}})
    loop.gait = gait
    rows = {k: [] for k in ("tau", "f_world", "q_d", "qd_d", "p_com_est", "p_com_d")}
    try:
        while loop.t < seconds - 1e-9:
            loop.command.set(loop.t, *command)
            est, plan, out = loop.tick()
            for key, value in (("tau", out.tau), ("f_world", out.f_world), ("q_d", out.q_d), ("qd_d", out.qd_d),
                               ("p_com_est", est.p_com_in_world), ("p_com_d", plan.p_com_d)):
                rows[key].append(np.array(value, float).reshape(-1))
    finally:
        loop.close()
    return {f"{gait}_{k}": np.array(v) for k, v in rows.items()}


@pytest.mark.parametrize("gait", sorted(RUNS))
def test_closed_loop_outputs_equal_the_recorded_trace(gait):
    recorded = np.load(TRACE)
    now = trace(gait)
    n_ticks = round(RUNS[gait][0] * 500)
    assert now[f"{gait}_tau"].shape == (n_ticks, 12)
    np.testing.assert_allclose(now[f"{gait}_tau"], recorded[f"{gait}_tau"], rtol=0.0, atol=TAU_TOL_NM)
    for key in ("f_world", "q_d", "qd_d", "p_com_est", "p_com_d"):
        np.testing.assert_allclose(now[f"{gait}_{key}"], recorded[f"{gait}_{key}"], rtol=0.0, atol=1e-9,
                                   err_msg=key)


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit(__doc__)
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    os.makedirs(os.path.dirname(TRACE), exist_ok=True)
    data = {}
    for name in sorted(RUNS):
        data.update(trace(name))
    np.savez_compressed(TRACE, **data)
    print(f"wrote {TRACE}: " + ", ".join(f"{k} {v.shape}" for k, v in data.items()))
