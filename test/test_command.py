"""The /cmd_vel filter: limits, NaN, ramp, timeout."""
import math

import numpy as np

from quad_stability.command import CommandFilter


def make():
    return CommandFilter(max_vx=0.6, max_vy=0.4, max_wz=0.8, max_linear_accel=1.0, max_yaw_accel=2.0, timeout_s=0.5)


def test_commands_beyond_the_limits_are_clamped():
    f = make()
    assert f.set(0.0, 2.0, -1.0, 5.0) == "clamped to the limits"
    np.testing.assert_array_equal(f.target, [0.6, -0.4, 0.8])
    assert f.set(0.0, 0.1, 0.0, 0.0) == ""


def test_non_finite_commands_are_dropped_and_the_last_one_kept():
    f = make()
    f.set(0.0, 0.2, 0.0, 0.0)
    for bad in (math.nan, math.inf, -math.inf):
        assert f.set(0.1, bad, 0.0, 0.0) == "non-finite command dropped"
    np.testing.assert_array_equal(f.target, [0.2, 0.0, 0.0])
    assert f.t_last_command == 0.0  # a dropped command does not refresh the timeout


def test_the_command_ramps_at_the_acceleration_limits():
    f = make()
    f.update(0.0)
    v = []
    for k in range(1, 501):
        f.set(k * 0.002, 0.6, 0.0, 0.8)  # refreshed: no timeout
        v.append(f.update(k * 0.002))
    np.testing.assert_allclose(v[99], [0.2, 0.0, 0.4], atol=1e-9)  # after 0.2 s: 1 m/s^2, 2 rad/s^2
    np.testing.assert_allclose(v[-1], [0.6, 0.0, 0.8], atol=1e-9)


def test_after_the_timeout_the_command_ramps_to_zero():
    f = make()
    f.update(0.0)
    f.set(0.0, 0.2, 0.0, 0.0)
    for k in range(1, 251):
        f.update(k * 0.002)
    assert not f.timed_out(0.5) and f.timed_out(0.502)
    np.testing.assert_allclose(f.current, [0.2, 0.0, 0.0])
    for k in range(251, 400):
        f.update(k * 0.002)
    assert f.is_zero


def test_negative_commands_are_kept_ramped_to_and_clamped_at_the_negative_limits():
    f = make()
    f.update(0.0)
    assert f.set(0.0, -0.3, -0.2, -0.5) == ""  # backwards, to the right, clockwise: all within the limits
    np.testing.assert_array_equal(f.target, [-0.3, -0.2, -0.5])
    v = []
    for k in range(1, 501):
        f.set(k * 0.002, -0.3, -0.2, -0.5)  # refreshed: no timeout
        v.append(f.update(k * 0.002))
    np.testing.assert_allclose(v[49], [-0.1, -0.1, -0.2], atol=1e-9)  # after 0.1 s: 1 m/s^2, 2 rad/s^2
    np.testing.assert_array_equal(v[-1], [-0.3, -0.2, -0.5])
    assert f.set(1.0, -2.0, -1.0, -5.0) == "clamped to the limits"
    np.testing.assert_array_equal(f.target, [-0.6, -0.4, -0.8])
    np.testing.assert_array_equal(f.update(1.4), [-0.6, -0.4, -0.8])


def test_the_limit_holds_exactly_after_a_reversal():
    """From -0.5 to the +0.6 limit in one step (20 m/s^2, 0.1 s): -0.5 + (0.6 - -0.5) is
    0.6000000000000001 in floating point; the filter gives the target itself."""
    f = CommandFilter(max_vx=0.6, max_vy=0.4, max_wz=0.8, max_linear_accel=20.0, max_yaw_accel=2.0, timeout_s=0.5)
    f.update(0.0)
    f.set(0.0, -0.5, 0.0, 0.0)
    assert f.update(0.1)[0] == -0.5
    assert -0.5 + (0.6 - -0.5) > 0.6  # the rounding this is about
    f.set(0.1, 0.6, 0.0, 0.0)
    assert f.update(0.2)[0] == 0.6


def test_a_gaits_smaller_limits_clamp_the_command_and_larger_ones_release_it():
    """The walk's limits (tuned.yaml: 0.2, 0.1, 0.6) clamp a held trot command; back to the
    trot's, the command as sent holds again without a new /cmd_vel."""
    f = make()
    f.set(0.0, -0.5, 0.3, 0.7)
    f.configure({"max_vx": 0.2, "max_vy": 0.1, "max_wz": 0.6, "max_linear_accel": 1.0, "max_yaw_accel": 2.0,
                 "cmd_timeout_s": 0.5})
    np.testing.assert_array_equal(f.target, [-0.2, 0.1, 0.6])
    for k in range(1, 901):
        used = f.update(k * 0.5e-3)  # 0.45 s of 0.5 ms steps: the ramp's 0.3 s, within the timeout
    np.testing.assert_allclose(used, [-0.2, 0.1, 0.6])
    f.set_limits(0.6, 0.4, 0.8, 1.0, 2.0, 0.5)
    np.testing.assert_array_equal(f.target, [-0.5, 0.3, 0.7])
