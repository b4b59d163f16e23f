"""Driving the robot as a joystick does: negative commands from a stand go the right way
(ground truth's world-frame path), and command sequences with reversals, turns, stops
and gait switches do not make it fall. The ROS-free closed loop (config/tuned.yaml);
two sequences through the in-process stack. The full campaign (20 x 30 s per gait) is
`python -m quad_stability_sim.joystick` (docs/measured.md, "Driving it like a joystick").
"""
import math

import numpy as np
import pytest

from quad_stability_sim.joystick import GAITS, Segment, random_sequence, run_sequence

SETTLE_S = 1.5  # the stand, the first steps and the ramp are left out of the mean velocities


def straight_run(gait, vx, vy, wz, duration_s=6.0):
    result = run_sequence([Segment(0.0, vx, vy, wz, gait, "constant")], duration_s, path_every_s=0.01)
    assert not result["fell"], result
    return result["path"]


def mean_world_velocity(path):
    """(vx, vy, wz) of ground truth, world frame, by a line fit over the settled part."""
    settled = path[path[:, 0] >= SETTLE_S]
    return [float(np.polyfit(settled[:, 0], settled[:, c], 1)[0]) for c in (1, 2, 3)]


# Measured means over 1.5-6 s, as a share of the command: walk vx 1.007, vy 1.009, wz 1.001;
# trot vx 1.000, vy 1.001, wz 1.000 (before the estimator's fixes, docs/measured.md: walk
# vx 1.07, vy 1.08; trot vx 1.32, vy 1.12: the trot ran backwards 32 % faster than told).
SHARE_OF_COMMAND = (0.97, 1.03)


@pytest.mark.parametrize("gait", GAITS)
@pytest.mark.parametrize("axis,command", [("vx", -0.1), ("vy", -0.1), ("wz", -0.2)])
def test_negative_commands_from_a_stand_go_that_way(gait, axis, command):
    """The robot starts at yaw 0, so the base frame's -x (-y) is the world's -x (-y)."""
    cmd = {"vx": 0.0, "vy": 0.0, "wz": 0.0, axis: command}
    path = straight_run(gait, cmd["vx"], cmd["vy"], cmd["wz"])
    v = dict(zip(("vx", "vy", "wz"), mean_world_velocity(path)))
    assert SHARE_OF_COMMAND[0] < v[axis] / command < SHARE_OF_COMMAND[1], v
    for other in {"vx", "vy"} - {axis}:
        assert abs(v[other]) < 0.01, v  # m/s: little drift across the path (measured at most 0.002)
    if axis != "wz":
        assert abs(v["wz"]) < 0.01, v  # rad/s: keeps its heading (measured < 0.001)
        displacement = path[-1, 1:3] - path[0, 1:3]
        expected = np.array([cmd["vx"], cmd["vy"]]) / abs(command)
        heading_error = math.acos(np.dot(displacement, expected) / np.linalg.norm(displacement))
        assert heading_error < math.radians(15), math.degrees(heading_error)  # measured at most 9.8 deg
        assert np.linalg.norm(displacement) > 0.5  # m in 6 s (measured 0.61-0.76)
        assert abs(path[-1, 3]) < 0.05  # rad: the final heading (measured < 0.01)
    else:
        assert np.linalg.norm(path[-1, 1:3] - path[0, 1:3]) < 0.15  # m: turns in place (measured 0.01, 0.095)
        # yaw: the rate over 6 s less the 0.3 s stand before the first step and half the
        # 0.1 s ramp (max_yaw_accel 2 rad/s^2): -1.13 rad (measured -1.116 in both gaits)
        assert path[-1, 3] == pytest.approx(command * (6.0 - 0.3 - 0.05), abs=0.05)


# Reversal at 4 s after walking forward: with Eq. 2 evaluated only at lift-off
# (foothold_update: lift_off) the walk fell 2.3 s later (measured, 6.33 s); the
# reversed command lands at 4.0 s, 4.1 s (lateral) ... in different phases of the gait.
REVERSALS = [
    ("walk", [Segment(0.0, 0.12, 0.0, 0.0, "walk", "forward"), Segment(4.0, -0.1, 0.0, 0.0, "walk", "reversal")]),
    ("walk", [Segment(0.0, 0.0, 0.1, 0.0, "walk", "lateral"), Segment(4.0, 0.0, -0.1, 0.0, "walk", "reversal")]),
]


@pytest.mark.parametrize("gait,segments", REVERSALS, ids=["walk-forward-back", "walk-left-right"])
def test_reversals_do_not_make_it_fall(gait, segments):
    result = run_sequence(segments, 8.0)
    assert not result["fell"], result
    assert result["max_tilt_rad"] < 0.15, result  # measured 0.018 and 0.049 (0.06 and 0.11 with the walk's d 0.01)


# Seeded joystick sequences: two of the campaign's kind, 12 s (both fell with foothold_update:
# lift_off, at 1.74 s and 3.02 s), and two of the campaign's own 30 s sequences that fell before
# the walk's CoM target followed each tick's command and footholds (walk-first seeds 4 and 12,
# sideways reversal and backward -> arc; measured now: tilt 0.109 and 0.118 rad).
@pytest.mark.parametrize("gait,seed,duration_s,max_tilt_rad", [
    ("walk", 1, 12.0, 0.35), ("walk", 3, 12.0, 0.35), ("walk", 4, 30.0, 0.25), ("walk", 12, 30.0, 0.25)])
def test_seeded_joystick_sequences_do_not_make_it_fall(gait, seed, duration_s, max_tilt_rad):
    segments = random_sequence(seed, duration_s, gait)
    result = run_sequence(segments, duration_s)
    assert not result["fell"], (result, segments)
    assert result["max_tilt_rad"] < max_tilt_rad, result


def test_random_sequences_are_seeded_and_within_the_envelope():
    from quad_stability_sim.joystick import ENVELOPE, HOLD_S, KINDS
    a, b = random_sequence(7, 60.0, "walk"), random_sequence(7, 60.0, "walk")
    assert a == b and a != random_sequence(8, 60.0, "walk")
    kinds = set()
    for seq in (random_sequence(seed, 60.0, gait) for seed in range(5) for gait in GAITS):
        holds = np.diff([s.t_start_s for s in seq])
        assert np.all(holds >= HOLD_S[0] - 1e-3) and np.all(holds <= HOLD_S[1] + 1e-3)
        for s in seq:
            assert all(abs(c) <= m + 1e-12 for c, m in zip((s.vx, s.vy, s.wz), ENVELOPE[s.gait]))
            kinds.add(s.kind)
        gaits = [s.gait for s in seq]
        assert {("walk", "trot"), ("trot", "walk")} <= set(zip(gaits, gaits[1:]))
    assert kinds == set(KINDS)


@pytest.mark.parametrize("gait,seed", [("walk", 2), ("trot", 4)])
def test_joystick_sequence_through_the_in_process_stack(gait, seed):
    """The same kind of sequence as /cmd_vel and gait switches through the ROS nodes (lockstep)."""
    from quad_stability_sim.monitor import CommandStep
    from quad_stability_sim.stack import InProcessStack

    duration_s = 10.0
    segments = random_sequence(seed, duration_s, gait)
    schedule = [CommandStep(s.t_start_s, s.vx, s.vy, s.wz, s.gait) for s in segments]
    with InProcessStack(schedule=schedule, gait=gait) as stack:
        summary = stack.run(duration_s, wall_timeout_s=900.0)  # a deadline: a loaded machine runs at RTF 0.03
    assert not summary["fell"], (summary, segments)
    assert summary["sim_time_s"] >= duration_s - 0.01
    assert summary["max_tilt_rad"] < 0.35, summary


# A sideways reversal at the walk's limit (tuned.yaml: 0.1 m/s) in five phases of its cycle
# (the walk starts at 0.3 s: 4.0 s is a quarter into LH's swing, 4.75 s the end of RH's).
# Before the CoM quintic followed each tick's command and footholds (state_machine._retarget_com)
# the reversals at 4.5 s and 4.75 s fell 1.2 s later, the planned CoM swinging 8 cm in 0.25 s;
# with the walk's margin d at 0.01 those at 4.75 s and 4.8 s fell (the sway of d each phase);
# measured now, d = 0: tilt at most 0.126 rad (4.8 s).
@pytest.mark.parametrize("t_reverse", [4.0, 4.5, 4.75, 4.8, 4.9])
def test_walk_sideways_reversal_late_in_the_cycle(t_reverse):
    segments = [Segment(0.0, 0.0, 0.1, 0.0, "walk", "lateral"),
                Segment(t_reverse, 0.0, -0.1, 0.0, "walk", "reversal")]
    result = run_sequence(segments, t_reverse + 2.5)
    assert not result["fell"], result
    assert result["max_tilt_rad"] < 0.2, result


def test_trot_to_walk_switch_while_trotting_sideways():
    """The trot leaves at a touch-down into a stand while the body moves at 0.33 m/s sideways;
    the stand brings the CoM into the walk's first support triangle of the feet where they stand
    before LF lifts off (state_machine._stand_trajectory, _commanded_path_to_the_feet). Holding the
    reference where the trot left it, the walk's first lift-off found the CoM 4 cm outside that
    triangle and it fell at 6.78 s; measured now: tilt 0.150 rad."""
    segments = [Segment(0.0, 0.0, -0.33, 0.0, "trot", "lateral"), Segment(4.0, 0.0, -0.1, 0.0, "walk", "switch")]
    result = run_sequence(segments, 8.0)
    assert not result["fell"], result
    assert result["max_tilt_rad"] < 0.2, result
