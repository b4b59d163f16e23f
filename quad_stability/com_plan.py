"""Dynamic CoM planning (paper Sec. 3.3): the support triangle of the
synchronous scheme, the CoM target of Eq. 3-7, the minimum-jerk quintic CoM
trajectory and the signed distance used as the stability margin (Sec. 4.4).

Points are ground projections in the world frame (x, y), in metres.
Leg order LF, RF, RH, LH (0..3); LF and RF are the front legs.
"""
from dataclasses import dataclass
import math

import numpy as np

from quad_stability.legs import N_LEGS, SIGN_X

_FRONT_LEGS = tuple(i for i in range(N_LEGS) if SIGN_X[i] > 0)  # LF, RF
_END_TOL = 1e-9  # of a quintic's duration: times this close past its end count as the end


def support_triangle(gait_state, p_feet_in_world, p_footholds_in_world):
    """Support triangle of the synchronous scheme (Sec. 3.3.1, Fig. 5b-c).

    Returns (vertices (3, 2), legs (3,) ints, ascending). A stance leg's vertex is
    its current foot position, a swing leg's vertex its planned foothold.

    - One leg swinging (walk): the legs other than the next swing leg; the
      swinging leg's vertex is its planned foothold.
    - Two legs swinging (trot): the two stance feet and the planned foothold of
      the forward swing leg, the one that is a front leg (LF or RF). If both or
      neither swinging leg is a front leg, the lower index is taken.
    - No leg swinging (stand, or a four-support window between phases): the
      three legs other than next_swing_leg. For stand (next_swing_leg = -1),
      the three feet spanning the largest triangle.
    - Three or four legs swinging (a flight phase, not used by the gaits here):
      the stance legs, then the front swing legs, then the rest, first three.
    """
    p_feet = np.asarray(p_feet_in_world, dtype=float)
    p_holds = np.asarray(p_footholds_in_world, dtype=float)
    contact = np.asarray(gait_state.contact, dtype=bool)
    nxt = gait_state.next_swing_leg
    swinging = [i for i in range(N_LEGS) if not contact[i]]
    stance = [i for i in range(N_LEGS) if contact[i]]

    if len(swinging) == 0 and nxt < 0:
        legs = max(_triples(), key=lambda tri: abs(_area2(p_feet[list(tri), :2])))
    elif len(swinging) <= 1:
        legs = [i for i in range(N_LEGS) if i != nxt]
    elif len(swinging) == 2:
        front = [i for i in swinging if i in _FRONT_LEGS]
        forward = front[0] if len(front) == 1 else swinging[0]
        legs = stance + [forward]
    else:
        ordered = stance + [i for i in swinging if i in _FRONT_LEGS] + [i for i in swinging if i not in _FRONT_LEGS]
        legs = ordered[:3]
    legs = np.array(sorted(legs), dtype=int)
    vertices = np.array([p_feet[i, :2] if contact[i] else p_holds[i, :2] for i in legs])
    return vertices, legs


def _triples():
    return [tuple(i for i in range(N_LEGS) if i != skip) for skip in range(N_LEGS)]


def _area2(vertices):
    """Twice the signed area of a polygon (positive counter-clockwise)."""
    x, y = vertices[:, 0], vertices[:, 1]
    return float(np.dot(x, _next(y)) - np.dot(_next(x), y))


def _next(rows):
    """rows[(i + 1) % n] for each i: np.roll(rows, -1, axis=0) without its overhead."""
    return np.concatenate((rows[1:], rows[:1]))


def longest_edge_midpoint(vertices):
    """Eq. 3: midpoint P0 of the longest edge P_i P_j of a triangle.

    Returns (P0 (2,), i, j, k_opposite) with vertex indices into `vertices`;
    the first longest edge in the order (0,1), (1,2), (2,0) wins ties.
    """
    v = np.asarray(vertices, dtype=float)[:, :2]
    edges = [(0, 1, 2), (1, 2, 0), (2, 0, 1)]
    i, j, k = max(edges, key=lambda e: np.linalg.norm(v[e[1]] - v[e[0]]))
    p0 = 0.5 * (v[i] + v[j])  # Eq. 3
    return p0, i, j, k


@dataclass
class ComTarget:
    """CoM ground-projection target P_xy,d(t_m) and how it was found."""

    p_xy: np.ndarray       # (2,) target, world
    p0: np.ndarray         # (2,) midpoint of the longest edge (Eq. 3)
    direction: np.ndarray  # (2,) unit vector from P0 to the target (zeros if degenerate)
    pulled_in: bool        # True if Eq. 5 / inside-the-triangle forced the P0 -> P3 direction


def support_edge(legs):
    """Indices (into the triangle's vertices) of its diagonal edge, or None.

    Each triangle of the walk and the trot has exactly one diagonal (LF-RH or
    RF-LH): the edge it shares with the next support triangle, and at the
    nominal stance its longest edge, which Eq. 3 takes as P1 P2. Once a planned
    foothold lies a step ahead, a side edge can become the longest; taking the
    side edge then would swing the CoM target ~7 cm sideways every step
    (measured), so the planner keeps the diagonal as P1 P2.
    """
    legs = list(legs)
    for a, b in ((0, 2), (1, 3)):
        if a in legs and b in legs:
            return legs.index(a), legs.index(b)
    return None


def com_target(vertices, v_cmd_xy, margin_d, edge=None, min_inside_m=None, v_eps=1e-6, still_at_p0=False):
    """CoM target of Eq. 4-7 for a support triangle.

    P0 is the midpoint of the edge `edge` (a pair of vertex indices), or of the
    longest edge (Eq. 3) when None. Target = P0 + d (cos theta, sin theta), theta
    the direction of travel: cos theta = v_x / |v| (Eq. 7), sin theta with the
    sign of v_y, i.e. the unit vector v / |v|; then |target - P0| = d (Eq. 4, 6).
    Without a travel direction (|v| < v_eps) the raw target is P0 itself.

    The target is pulled in if it breaks Eq. 5 (|P3 - target| <= |P3 - P0|, P3
    the vertex opposite the edge) or is not inside the triangle by at least
    min_inside_m (default d / 2): it becomes the nearest point to the raw target
    that is inside by min_inside_m (the incentre if the triangle is too thin),
    so the CoM keeps as much of the travel direction as the support allows, and
    pulled_in = True. With still_at_p0 (the trot's two-foot support) a robot
    without a travel direction keeps the CoM at P0, over its support line.
    """
    if min_inside_m is None:
        min_inside_m = margin_d / 2.0
    v = np.asarray(vertices, dtype=float)[:, :2]
    if edge is None:
        p0, i, j, k = longest_edge_midpoint(v)
    else:
        i, j = edge
        k = 3 - i - j
        p0 = 0.5 * (v[i] + v[j])  # Eq. 3
    p3 = v[k]
    v_cmd = np.asarray(v_cmd_xy, dtype=float)[:2]
    speed = float(np.linalg.norm(v_cmd))
    if speed >= v_eps:
        direction = v_cmd / speed  # Eq. 6-7
        target = p0 + margin_d * direction  # Eq. 4
    else:
        direction, target = np.zeros(2), p0.copy()
        if still_at_p0:
            return ComTarget(target, p0, direction, False)
    eq5_ok = np.linalg.norm(p3 - target) <= np.linalg.norm(p3 - p0) + 1e-12  # Eq. 5
    if eq5_ok and signed_distance_to_polygon(target, v) >= min_inside_m:
        return ComTarget(target, p0, direction, False)
    pulled = _nearest_point_inside(target, v, min_inside_m)
    offset = pulled - p0
    norm = float(np.linalg.norm(offset))
    return ComTarget(pulled, p0, offset / norm if norm > 1e-12 else np.zeros(2), True)


def nearest_target(vertices, p_nominal_xy, margin_d) -> ComTarget:
    """The CoM target nearest to where the commanded path puts the CoM, `p_nominal_xy`,
    among the points at least margin_d inside the triangle (the incentre if it is
    thinner than that). A planner option beside Eq. 4-7: it keeps the margin d and
    the synchronous timing, without Eq. 4-7's jumps of a stride when the diagonal
    changes. `p0` is the nominal point; pulled_in tells whether it had to move.
    """
    v = np.asarray(vertices, dtype=float)[:, :2]
    nominal = np.asarray(p_nominal_xy, dtype=float)[:2]
    target = _nearest_point_inside(nominal, v, margin_d)
    offset = target - nominal
    norm = float(np.linalg.norm(offset))
    return ComTarget(target, nominal, offset / norm if norm > 1e-12 else np.zeros(2), norm > 1e-12)


def _nearest_point_inside(point, vertices, inset_m):
    """The point nearest to `point` that lies at least inset_m inside the triangle."""
    v = np.asarray(vertices, dtype=float)
    a, b, c = (np.linalg.norm(v[1] - v[2]), np.linalg.norm(v[2] - v[0]), np.linalg.norm(v[0] - v[1]))
    perimeter = a + b + c
    area = abs(_area2(v)) / 2.0
    if perimeter < 1e-12:
        return v[0].copy()
    incentre = (a * v[0] + b * v[1] + c * v[2]) / perimeter
    inradius = 2.0 * area / perimeter
    if inradius <= inset_m:
        return incentre
    inner = incentre + (v - incentre) * (1.0 - inset_m / inradius)  # the inset triangle
    if signed_distance_to_polygon(point, inner) >= 0.0:
        return np.asarray(point, dtype=float).copy()
    candidates = [_closest_on_segment(point, inner[m], inner[(m + 1) % 3]) for m in range(3)]
    return min(candidates, key=lambda q: float(np.linalg.norm(q - point)))


def _closest_on_segment(p, a, b):
    ab = b - a
    denom = float(np.dot(ab, ab))
    s = 0.0 if denom == 0.0 else min(max(float(np.dot(p - a, ab)) / denom, 0.0), 1.0)
    return a + s * ab


class QuinticTrajectory:
    """Quintic from (p_start, v_start) to (p_end, v_end) with zero acceleration at both
    ends (Sec. 3.3.2). With zero end velocities (the paper's choice) it is the
    minimum-jerk curve p_start + (p_end - p_start)(10 s^3 - 15 s^4 + 6 s^5),
    s = (t - t_start)/duration. Works for positions of any shape. Outside
    [t_start, t_start + duration] it holds its end point (and the end velocity
    is not extrapolated).
    """

    def __init__(self, p_start, p_end, t_start, duration_s, v_start=0.0, v_end=0.0):
        if not duration_s > 0.0:
            raise ValueError(f"duration_s must be > 0 s, got {duration_s}")
        self.p_start = np.asarray(p_start, dtype=float).copy()
        self.t_start = float(t_start)
        self.duration_s = float(duration_s)
        self._v_start = v_start
        self.retarget(p_end, v_end)

    def retarget(self, p_end, v_end=0.0):
        """A new end point and end velocity, same start and timing: the curve moves by the
        change times a smooth blend that is 0 at the start, so the position and velocity at
        the current time move by (change) x blend(s): small per tick when the change is."""
        self.p_end = np.asarray(p_end, dtype=float).copy()
        v_start = self._v_start
        T = self.duration_s
        # In s in [0, 1]: p = p0 + T v0 s + c3 s^3 + c4 s^4 + c5 s^5 (zero end accelerations).
        v0 = np.full(self.p_start.shape, v_start, dtype=float) * T
        v1 = np.full(self.p_start.shape, v_end, dtype=float) * T
        h = self.p_end - self.p_start
        self._v0 = v0
        self._c3 = 10 * h - 6 * v0 - 4 * v1
        self._c4 = -15 * h + 8 * v0 + 7 * v1
        self._c5 = 6 * h - 3 * v0 - 3 * v1
        # the derivatives' coefficients, built once
        self._dc3, self._dc4, self._dc5 = 3 * self._c3, 4 * self._c4, 5 * self._c5
        self._ddc3, self._ddc4, self._ddc5 = 6 * self._c3, 12 * self._c4, 20 * self._c5

    @property
    def t_end(self) -> float:
        return self.t_start + self.duration_s

    def evaluate(self, t):
        """(p, v, a) at time t, each of p_start's shape."""
        T = self.duration_s
        s = (t - self.t_start) / T
        # Past the end it holds. A tick at the end, up to rounding, gets the end itself
        # (p_end, v_end): the state machine starts the next quintic from it.
        if s > 1.0 + _END_TOL:
            return self.p_end.copy(), np.zeros_like(self.p_end), np.zeros_like(self.p_end)
        s = min(max(s, 0.0), 1.0)
        s2, s3 = s**2, s**3
        p = self.p_start + self._v0 * s + self._c3 * s3 + self._c4 * s**4 + self._c5 * s**5
        dp = self._v0 + self._dc3 * s2 + self._dc4 * s3 + self._dc5 * s**4
        ddp = self._ddc3 * s + self._ddc4 * s2 + self._ddc5 * s3
        return p, dp / T, ddp / T**2


def _convex_hull(points):
    """Counter-clockwise convex hull (Andrew's monotone chain), collinear points dropped."""
    pts = sorted(set(map(tuple, points)))
    if len(pts) <= 2:
        return np.array(pts, dtype=float).reshape(-1, 2)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1], dtype=float)


def _distance_to_segment(p, a, b):
    return float(np.linalg.norm(p - _closest_on_segment(p, a, b)))


def signed_distance_to_polygon(point, vertices):
    """Stability margin of a ground point against a convex support polygon (Sec. 4.4).

    Positive inside: the distance to the nearest edge. Negative outside: minus
    the distance to the polygon. Vertices may come in any order (the convex
    hull is taken). With two distinct vertices (a line segment, e.g. the two
    stance feet of a trot) the result is minus the distance to the segment
    (zero on it); with fewer than two vertices it is float('-inf') (no support).
    """
    p = np.asarray(point, dtype=float)[:2]
    v = np.asarray(vertices, dtype=float)
    if v.size == 0:
        return float("-inf")
    hull = _convex_hull(v.reshape(-1, v.shape[-1])[:, :2])
    n = len(hull)
    if n < 2:
        return float("-inf")
    if n == 2:
        return -_distance_to_segment(p, hull[0], hull[1])
    inside = True
    nearest = math.inf
    for a, b in zip(hull, _next(hull)):
        edge = b - a
        # Counter-clockwise hull: the interior is to the left of each edge.
        if edge[0] * (p[1] - a[1]) - edge[1] * (p[0] - a[0]) < 0.0:
            inside = False
        nearest = min(nearest, _distance_to_segment(p, a, b))
    return nearest if inside else -nearest
