"""Swing-leg planning (paper Sec. 3.2): cubic swing and Raibert foothold (Eq. 2)."""
import numpy as np
import pytest

from quad_stability.swing import CubicSwing, raibert_foothold

P_START = np.array([0.10, 0.11, 0.0])
P_END = np.array([0.25, 0.13, 0.02])
T_START, DURATION, HEIGHT = 2.0, 0.25, 0.06


@pytest.fixture
def swing():
    return CubicSwing(P_START, P_END, T_START, DURATION, HEIGHT)


def test_boundary_positions_and_zero_velocities(swing):
    p, v, _ = swing.evaluate(T_START)
    np.testing.assert_allclose(p, P_START, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    p, v, _ = swing.evaluate(T_START + DURATION)
    np.testing.assert_allclose(p, P_END, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)


def test_clamped_outside_interval(swing):
    for t, expected in [(T_START - 1.0, P_START), (T_START + DURATION + 1.0, P_END)]:
        p, v, a = swing.evaluate(t)
        np.testing.assert_allclose(p, expected)
        np.testing.assert_allclose(v, 0.0)
        np.testing.assert_allclose(a, 0.0)


def test_apex_at_mid_swing(swing):
    t_mid = T_START + DURATION / 2
    p, v, _ = swing.evaluate(t_mid)
    assert p[2] == pytest.approx(max(P_START[2], P_END[2]) + HEIGHT)
    assert v[2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(p[:2], 0.5 * (P_START[:2] + P_END[:2]))
    # The apex is the highest point.
    zs = [swing.evaluate(t)[0][2] for t in np.linspace(T_START, T_START + DURATION, 201)]
    assert max(zs) == pytest.approx(p[2])


def test_c1_at_apex_by_finite_differences(swing):
    t_mid = T_START + DURATION / 2
    h = 1e-6
    p_minus, v_minus, _ = swing.evaluate(t_mid - h)
    p_plus, v_plus, _ = swing.evaluate(t_mid + h)
    p_mid = swing.evaluate(t_mid)[0]
    # Position continuous, one-sided slopes agree (both zero vertically).
    assert np.linalg.norm(p_plus - p_minus) < 1e-5
    slope_left = (p_mid - p_minus) / h
    slope_right = (p_plus - p_mid) / h
    np.testing.assert_allclose(slope_left, slope_right, atol=1e-3)
    np.testing.assert_allclose(v_minus, v_plus, atol=1e-3)


def test_velocity_and_acceleration_match_finite_differences(swing):
    h = 1e-6
    for t in np.linspace(T_START + 0.01, T_START + DURATION - 0.01, 13):
        if abs(t - (T_START + DURATION / 2)) < 2 * h:
            continue
        p0, v0, a0 = swing.evaluate(t)
        p1, v1, _ = swing.evaluate(t + h)
        pm, vm, _ = swing.evaluate(t - h)
        np.testing.assert_allclose((p1 - pm) / (2 * h), v0, atol=1e-5)
        np.testing.assert_allclose((v1 - vm) / (2 * h), a0, atol=1e-2)


def test_apex_uses_the_higher_end():
    swing = CubicSwing([0, 0, 0.05], [0.1, 0, 0.0], 0.0, 0.2, 0.06)
    assert swing.evaluate(0.1)[0][2] == pytest.approx(0.11)


def test_invalid_duration_rejected():
    with pytest.raises(ValueError, match="duration_s"):
        CubicSwing(P_START, P_END, 0.0, 0.0, HEIGHT)


def test_raibert_straight_walk_known_numbers():
    # Hip at (0.19, 0.111); body commanded 0.2 m/s forward but moving at 0.25 m/s.
    p = raibert_foothold(
        p_hip_in_world=[0.19, 0.111, 0.3], v_com_in_world=[0.25, 0.0, 0.0],
        v_cmd_in_world=[0.2, 0.0, 0.0], yaw_rate_cmd=0.0,
        r_hip_from_com_in_world=[0.19, 0.111, 0.0], stance_duration_s=0.75,
        time_to_touchdown_s=0.25, k=0.1, ground_z=-0.01)
    # x: 0.19 + 0.2*0.25 (hip at touchdown) + 0.2*0.75/2 + 0.1*(0.25-0.2)
    np.testing.assert_allclose(p, [0.19 + 0.05 + 0.075 + 0.005, 0.111, -0.01])


def test_raibert_lateral_and_error_terms():
    p = raibert_foothold([0.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.2, 0.0], 0.0,
                         [0.0, 0.0, 0.0], 0.5, 0.0, k=0.1)
    np.testing.assert_allclose(p, [0.0, 0.2 * 0.25 + 0.1 * (0.1 - 0.2), 0.0])


def test_raibert_turn_in_place_moves_footholds_tangentially():
    wz = 0.5  # turning left (counter-clockwise) in place
    r_lf = np.array([0.19, 0.111, 0.0])
    p = raibert_foothold(r_lf, np.zeros(3), np.zeros(3), wz, r_lf, 0.5, 0.25, k=0.1)
    # v_hip = w x r = (-0.5*0.111, 0.5*0.19); displacement over 0.25 + 0.5/2 = 0.5 s.
    v_hip = np.array([-wz * 0.111, wz * 0.19])
    np.testing.assert_allclose(p[:2], r_lf[:2] + v_hip * 0.5)
    # LF moves towards -x, +y: counter-clockwise about the CoM, perpendicular to r.
    step = p[:2] - r_lf[:2]
    assert step[0] < 0 and step[1] > 0
    assert abs(np.dot(step, r_lf[:2])) < 1e-12
    assert r_lf[0] * step[1] - r_lf[1] * step[0] > 0  # z of r x step
    # RH (opposite corner) moves the opposite way.
    r_rh = -r_lf
    p_rh = raibert_foothold(r_rh, np.zeros(3), np.zeros(3), wz, r_rh, 0.5, 0.25)
    assert p_rh[0] > r_rh[0] and p_rh[1] < r_rh[1]


def test_retarget_moves_the_end_and_the_reference_by_the_blend():
    """A new touch-down point mid-swing: the end is the new point (at rest), and at the
    same instant the x-y reference moves by the cubic blend times the change."""
    swing = CubicSwing(P_START, P_END, T_START, DURATION, HEIGHT)
    t = T_START + 0.3 * DURATION
    before, _, _ = swing.evaluate(t)
    new_end = P_END + np.array([-0.08, 0.03, 0.01])
    swing.retarget(new_end)
    after, _, _ = swing.evaluate(t)
    blend = 3 * 0.3**2 - 2 * 0.3**3
    np.testing.assert_allclose(after[:2] - before[:2], blend * (new_end - P_END)[:2], atol=1e-12)
    p, v, _ = swing.evaluate(T_START + DURATION)
    np.testing.assert_allclose(p, new_end, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    p_apex, _, _ = swing.evaluate(T_START + DURATION / 2)
    assert p_apex[2] == pytest.approx(max(P_START[2], new_end[2]) + HEIGHT)
