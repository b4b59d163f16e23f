"""Swing-leg planning (paper Sec. 3.2): the Raibert foothold (Eq. 2) and the
cubic swing trajectory from lift-off to touch-down.

All positions and velocities are in the world frame (x forward, y left, z up),
in metres and metres per second; times in seconds.
"""
import numpy as np


def raibert_foothold(p_hip_in_world, v_com_in_world, v_cmd_in_world, yaw_rate_cmd,
                     r_hip_from_com_in_world, stance_duration_s, time_to_touchdown_s,
                     k=0.1, ground_z=0.0):
    """Desired touch-down point of a swing foot, Eq. 2:

        p_d = p_hip(touch-down) + v_hip * stance_duration / 2 + k (v_com - v_cmd)

    p_hip(touch-down) is the hip (shoulder) position predicted at touch-down,
    with the hip moving with the commanded twist: v_hip = v_cmd + w_z x r_hip,
    where r_hip is the hip's offset from the CoM. The w_z x r_hip term moves
    each hip tangentially along its circle about the CoM: turning left in place
    (v_cmd = 0, w_z > 0) the LF hip at (+x, +y) moves towards (-x, +y), so the
    footholds rotate with the body. Without it a turn in place (or the outer
    and inner legs of an arc) would put every foot back under the hip's old
    position and the feet would drag behind the rotation. Eq. 2's p_i,r is read as this hip
    position projected onto the ground, and v_com,d as the hip's velocity.
    Only x and y are computed; z is ground_z.
    """
    p_hip = np.asarray(p_hip_in_world, dtype=float)
    v_com = np.asarray(v_com_in_world, dtype=float)
    v_cmd = np.asarray(v_cmd_in_world, dtype=float)
    r_hip = np.asarray(r_hip_from_com_in_world, dtype=float)
    # w_z x r for w = (0, 0, w_z): (-w_z r_y, w_z r_x)
    v_hip_xy = v_cmd[:2] + yaw_rate_cmd * np.array([-r_hip[1], r_hip[0]])
    p_hip_at_touchdown_xy = p_hip[:2] + v_hip_xy * time_to_touchdown_s
    # Eq. 2: hip + Raibert heuristic + tracking-error correction.
    p_xy = p_hip_at_touchdown_xy + v_hip_xy * stance_duration_s / 2.0 + k * (v_com[:2] - v_cmd[:2])
    return np.array([p_xy[0], p_xy[1], ground_z])


def ground_plane_through_feet(p_feet_on_ground_in_world):
    """The plane z = c0 + c1 x + c2 y (least squares) through the feet standing on the
    ground, (n, 3) foot-sphere centres in the world: returns (c0, c1, c2). The plane is
    the centres', so a foothold on it is a centre too. With fewer than three feet it is
    level at their mean height (two feet give no sideways slope).
    """
    p = np.asarray(p_feet_on_ground_in_world, dtype=float).reshape(-1, 3)
    if len(p) < 3:
        return np.array([float(np.mean(p[:, 2])), 0.0, 0.0])
    A = np.column_stack([np.ones(len(p)), p[:, 0], p[:, 1]])
    coefficients, *_ = np.linalg.lstsq(A, p[:, 2], rcond=None)
    return coefficients


def height_on_plane(coefficients, xy):
    """z of the plane (c0, c1, c2) at the world x-y."""
    return float(coefficients[0] + coefficients[1] * xy[0] + coefficients[2] * xy[1])


def _smoothstep(s):
    """Cubic blend 3s^2 - 2s^3 and its first two derivatives with respect to s."""
    return 3 * s**2 - 2 * s**3, 6 * s - 6 * s**2, 6 - 12 * s


class CubicSwing:
    """Cubic swing-foot trajectory from lift-off to touch-down (Sec. 3.2).

    x-y: one cubic, p_start + (p_end - p_start)(3s^2 - 2s^3), s = (t - t_start)/duration.
    z: two cubics, lift-off to the apex max(z_start, z_end) + height at mid-swing
    and apex to touch-down, each with zero vertical velocity at its ends, so the
    velocity is continuous at the apex (the acceleration jumps there).
    Velocity is zero at lift-off and touch-down. Outside [t_start,
    t_start + duration] the trajectory is held at its end point.
    """

    def __init__(self, p_start, p_end, t_start, duration_s, height):
        if not duration_s > 0.0:
            raise ValueError(f"duration_s must be > 0 s, got {duration_s}")
        self.p_start = np.asarray(p_start, dtype=float).copy()
        self.p_end = np.asarray(p_end, dtype=float).copy()
        self.t_start = float(t_start)
        self.duration_s = float(duration_s)
        self.height = float(height)
        self.z_apex = max(self.p_start[2], self.p_end[2]) + self.height

    @property
    def t_end(self) -> float:
        return self.t_start + self.duration_s

    def retarget(self, p_end):
        """A new touch-down point, same start and timing: the reference moves by the blend
        times the change, so small changes per tick move it smoothly."""
        self.p_end = np.asarray(p_end, dtype=float).copy()
        self.z_apex = max(self.p_start[2], self.p_end[2]) + self.height

    def evaluate(self, t):
        """(p, v, a) at time t, each (3,), in the world frame."""
        T = self.duration_s
        s = (t - self.t_start) / T
        if s <= 0.0:
            return self.p_start.copy(), np.zeros(3), np.zeros(3)
        if s >= 1.0:
            return self.p_end.copy(), np.zeros(3), np.zeros(3)
        p = np.empty(3)
        v = np.empty(3)
        a = np.empty(3)
        b, db, ddb = _smoothstep(s)
        delta_xy = self.p_end[:2] - self.p_start[:2]
        p[:2] = self.p_start[:2] + delta_xy * b
        v[:2] = delta_xy * db / T
        a[:2] = delta_xy * ddb / T**2
        # z: each half has duration T/2, so u = 2s on the way up and 2s - 1 down.
        if s < 0.5:
            z0, z1, u = self.p_start[2], self.z_apex, 2 * s
        else:
            z0, z1, u = self.z_apex, self.p_end[2], 2 * s - 1
        b, db, ddb = _smoothstep(u)
        p[2] = z0 + (z1 - z0) * b
        v[2] = (z1 - z0) * db * 2 / T
        a[2] = (z1 - z0) * ddb * 4 / T**2
        return p, v, a
