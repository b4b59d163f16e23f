"""Velocity tracking in the ROS-free closed loop (config/tuned.yaml): the ground truth's mean
velocity over a steady window is within 2 % of each commanded component of at least 0.1
(m/s, rad/s), walk and trot, forward, backward, sideways and turning (issue 13, item 6);
the Eq. 27 commands, all three at once, within 5 %.

The mean is taken from pybullet's base state alone: the linear velocity in the heading frame
(world velocity turned by minus the base's yaw), the yaw rate from the unwrapped yaw's change
over the window. The window is whole gait cycles (walk 1 s, trot 0.25 s) after the command's
ramp and the first steps have settled (SETTLE_S). Measured values: docs/measured.md.
"""
import numpy as np
import pytest

from quad_stability.paths import share_path
from quad_stability.rotations import quat_to_rotation
from quad_stability_sim.closed_loop import ClosedLoop

SETTLE_S = 4.0  # the walk sideways builds up its 2 cm lateral offset from the commanded path over 4 s
WINDOW_S = 2.0
REL_TOL = 0.02  # of a commanded component >= 0.1
MAX_UNCOMMANDED = 0.015  # m/s or rad/s on a component commanded 0 (measured up to 0.006, the trot turning)


def mean_velocity(gait, cmd):
    """Ground-truth (vx, vy in the heading frame, wz) over the window; fails on a fall."""
    loop = ClosedLoop(share_path("config", "tuned.yaml"), overrides={"gait_scheduler": {"gait": gait}})
    loop.gait = gait
    v_heading, yaw = [], []
    try:
        while loop.t < SETTLE_S + WINDOW_S - 1e-9:
            loop.command.set(loop.t, *cmd)
            loop.tick()
            assert not loop.sim.fell(), f"fell at {loop.t:.2f} s"
            if loop.t > SETTLE_S + 1e-9:
                _, quat, v_world, _ = loop.sim.base_truth()
                R = quat_to_rotation(quat)
                heading = np.arctan2(R[1, 0], R[0, 0])
                c, s = np.cos(heading), np.sin(heading)
                v_heading.append([c * v_world[0] + s * v_world[1], -s * v_world[0] + c * v_world[1]])
                yaw.append(heading)
    finally:
        loop.close()
    yaw = np.unwrap(yaw)
    wz = (yaw[-1] - yaw[0]) / (loop.control_dt * (len(yaw) - 1))
    return np.array([*np.mean(v_heading, axis=0), wz])


@pytest.mark.parametrize("gait,cmd", [
    ("walk", (0.1, 0.0, 0.0)),    # the rolling feet: 6 % fast without them
    ("walk", (-0.2, 0.0, 0.0)),   # the hind feet land late: 4 % fast without the slip gate
    ("walk", (0.0, 0.1, 0.0)),
    ("walk", (0.0, -0.1, 0.0)),
    ("walk", (0.0, 0.0, 0.3)),
    ("trot", (0.4, 0.0, 0.0)),
    ("trot", (-0.2, 0.0, 0.0)),   # feet in the air at the stance edges: 19 % fast when trusted
    ("trot", (0.0, 0.1, 0.0)),
    ("trot", (0.0, 0.0, -0.5)),
])
def test_ground_truth_velocity_tracks_the_command(gait, cmd):
    measured = mean_velocity(gait, cmd)
    print(gait, cmd, "measured", measured.round(4))
    for name, commanded, got in zip(("vx", "vy", "wz"), cmd, measured):
        if abs(commanded) >= 0.1:
            assert got == pytest.approx(commanded, rel=REL_TOL), (name, measured)
        else:
            assert abs(got) < MAX_UNCOMMANDED, (name, measured)


@pytest.mark.parametrize("gait,cmd", [("walk", (0.2, 0.1, 0.1)), ("trot", (0.4, 0.2, 0.2))])
def test_the_eq27_commands_are_tracked_within_5_percent(gait, cmd):
    """All three components at once: turning while moving sideways the robot runs a few per cent
    wide (measured: walk (0.2015, 0.1033, 0.1001), trot (0.3951, 0.2087, 0.1998); 2 % with the
    former tuned.yaml's raibert_k 0.18 and quintics ending at the command)."""
    measured = mean_velocity(gait, cmd)
    print(gait, cmd, "measured", measured.round(4))
    np.testing.assert_allclose(measured, cmd, rtol=0.05)
