"""ROS messages <-> the core's arrays. The one place that knows each field's meaning.

The topic table of docs/topics.md documents the same meanings.
"""
import functools
import math
from array import array

import numpy as np
from geometry_msgs.msg import Point, Quaternion, TransformStamped, Vector3
from nav_msgs.msg import Odometry
from quad_stability_msgs.msg import JointCommand
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from quad_stability.legs import FOOT_NAMES, JOINT_NAMES, LEG_NAMES, N_LEGS
from quad_stability.nodes import validate as v
from quad_stability.nodes.validate import MalformedMessage
from quad_stability.rotations import quat_to_rotation, rotation_to_rpy

WORLD_FRAME = "odom"  # the estimate's world (REP 105)
BASE_FRAME = "base_link"
# The simulator's truth: its world (odom coincides with it at the start) and its base_link.
SIM_WORLD_FRAME = "world"
TRUTH_BASE_FRAME = "base_link_truth"
# /plan/reference's coordinates: the CoM position and heading, then each foot's position
PLAN_COORDINATES = tuple(f"{BASE_FRAME}/{c}" for c in ("x", "y", "z", "yaw")) + tuple(
    f"{foot}/{c}" for foot in FOOT_NAMES for c in "xyz")
# /grf_controller/forces: one "joint" per force component, leg-major (LF, RF, RH, LH; x, y, z).
FORCE_NAMES = tuple(f"{leg}_f{axis}" for leg in LEG_NAMES for axis in "xyz")


# quad_stability_msgs/JointCommand's per-joint arrays: q_d, qd_d, tau_ff, kp, kd
JOINT_COMMAND_FIELDS = ("position", "velocity", "effort", "kp", "kd")


# /joint_states' fields: the bound of each value (validate.py)
JOINT_STATE_BOUNDS = {"position": v.MAX_JOINT_ANGLE_RAD, "velocity": v.MAX_JOINT_RATE_RAD_S,
                      "effort": v.MAX_JOINT_TORQUE_NM}
JOINT_COMMAND_BOUNDS = {"position": v.MAX_JOINT_ANGLE_RAD, "velocity": v.MAX_JOINT_RATE_RAD_S,
                        "effort": v.MAX_JOINT_TORQUE_NM, "kp": v.MAX_JOINT_KP, "kd": v.MAX_JOINT_KD}
GAIT_BOUNDS = {"position": 1.0, "velocity": float(v.MAX_GAIT_PERIOD_S), "effort": 1.0}


def joint_state_arrays(msg: JointState, fields=("position", "velocity"), names=JOINT_NAMES,
                       bounds=JOINT_STATE_BOUNDS):
    """The named fields of a JointState as arrays in `names` order.

    Rejects unknown, duplicate or missing joint names, wrong lengths, non-finite values and
    values beyond `bounds` (field -> largest |value|).
    """
    order = _order(tuple(msg.name), tuple(names))
    out = []
    for field in fields:
        values = getattr(msg, field)
        if len(values) != len(order):
            raise MalformedMessage(f"{field} has {len(values)} values for {len(order)} names", "length")
        a = np.frombuffer(values, float)[order] if isinstance(values, array) else np.asarray(values, float)[order]
        out.append(v.check_values(field, a, bounds[field]))
    return out


@functools.lru_cache(maxsize=64)
def _order(msg_names: tuple, names: tuple) -> np.ndarray:
    """Index of each of `names` in a message's name list (the same few lists come every tick)."""
    index = {n: i for i, n in enumerate(msg_names)}
    if len(index) != len(msg_names):
        raise MalformedMessage(f"duplicate names {sorted({n for n in msg_names if msg_names.count(n) > 1})}", "names")
    unknown = set(index) - set(names)
    missing = [n for n in names if n not in index]
    if unknown or missing:
        raise MalformedMessage(f"unknown names {sorted(unknown)}, missing names {missing}", "names")
    return np.array([index[n] for n in names])


def joint_command_arrays(msg):
    """(q_d, qd_d, tau_ff, kp, kd) of a quad_stability_msgs/JointCommand in JOINT_NAMES order; the
    same checks as joint_state_arrays (any joint order), and gains must not be negative."""
    arrays = joint_state_arrays(msg, JOINT_COMMAND_FIELDS, bounds=JOINT_COMMAND_BOUNDS)
    if np.any(arrays[3] < 0.0) or np.any(arrays[4] < 0.0):
        raise MalformedMessage("negative gains", "implausible")
    return arrays


def joint_command_msg(stamp, q_d, qd_d, tau_ff, kp, kd, names=JOINT_NAMES, out=None) -> JointCommand:
    """A quad_stability_msgs/JointCommand; `out`: a message to fill again (a publisher's own,
    reused every tick: building nested messages costs more than sending them)."""
    msg = out if out is not None else JointCommand(name=list(names))
    msg.header.stamp = stamp
    for field, values in zip(JOINT_COMMAND_FIELDS, (q_d, qd_d, tau_ff, kp, kd)):
        setattr(msg, field, _flat(values))
    return msg


def joint_state_msg(stamp, position=None, velocity=None, effort=None, names=JOINT_NAMES, out=None) -> JointState:
    """A sensor_msgs/JointState (fields given as None stay empty); `out` as for joint_command_msg."""
    msg = out if out is not None else JointState(name=list(names))
    msg.header.stamp = stamp
    msg.position = _flat([] if position is None else position)
    msg.velocity = _flat([] if velocity is None else velocity)
    msg.effort = _flat([] if effort is None else effort)
    return msg


def set_vector3(target, a) -> None:
    """Fills a Vector3 or Point in place."""
    target.x, target.y, target.z = float(a[0]), float(a[1]), float(a[2])


def set_quaternion(target, q) -> None:
    target.x, target.y, target.z, target.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])


def vec(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def quat_xyzw(q) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w])


def yaw_of(q) -> float:
    """Heading (rad) of a geometry_msgs/Quaternion, ZYX convention."""
    return float(rotation_to_rpy(quat_to_rotation(quat_xyzw(q)))[2])


def to_vector3(a) -> Vector3:
    return Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2]))


def to_point(a) -> Point:
    return Point(x=float(a[0]), y=float(a[1]), z=float(a[2]))


def to_quaternion(q) -> Quaternion:
    return Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def transform_msg(parent: str, child: str, translation=(0.0, 0.0, 0.0), quat=(0.0, 0.0, 0.0, 1.0)):
    """geometry_msgs/TransformStamped: the child frame's pose in the parent's (m; x, y, z, w)."""
    t = TransformStamped(child_frame_id=child)
    t.header.frame_id = parent
    set_transform(t, translation, quat)
    return t


def set_transform(t: TransformStamped, translation, quat) -> None:
    set_vector3(t.transform.translation, translation)
    set_quaternion(t.transform.rotation, quat)


def unit_quaternion(what: str, quat: np.ndarray) -> np.ndarray:
    """quat normalised; MalformedMessage if not finite or its norm is not near 1."""
    norm = math.sqrt(quat @ quat)
    if abs(norm - 1.0) < v.MAX_QUAT_NORM_ERROR:  # False for NaN
        return quat / norm
    v.check_values(what, quat, 2.0)  # not finite?
    raise MalformedMessage(f"{what} norm {norm:.6g} is not 1", "implausible")


IMU_BOUNDS = np.array([v.MAX_ANGULAR_VELOCITY_RAD_S] * 3 + [v.MAX_SPECIFIC_FORCE_M_S2] * 3)


def imu_arrays(msg: Imu):
    """(quat_xyzw base->world, gyro in base, specific force in base); rejects non-finite data,
    a quaternion whose norm is not near 1 and values beyond validate.py's bounds."""
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    quat = unit_quaternion("orientation", np.array([o.x, o.y, o.z, o.w]))
    rates = v.check_values("angular_velocity, linear_acceleration", np.array([w.x, w.y, w.z, a.x, a.y, a.z]),
                           IMU_BOUNDS)
    return quat, rates[:3], rates[3:]


def odometry_msg(stamp, p_in_world, quat, v_in_world, omega_in_base, child=BASE_FRAME, out=None,
                 frame=WORLD_FRAME) -> Odometry:
    """nav_msgs/Odometry: pose in `frame` (odom); twist in the child frame (base_link), as the message
    defines. `out` as for joint_command_msg."""
    v_in_base = quat_to_rotation(quat).T @ np.asarray(v_in_world)
    return odometry_msg_in_base(stamp, p_in_world, quat, v_in_base, omega_in_base, child, out, frame)


def odometry_msg_in_base(stamp, p_in_world, quat, v_in_base, omega_in_base, child=BASE_FRAME, out=None,
                         frame=WORLD_FRAME) -> Odometry:
    """odometry_msg with the linear velocity given in the child frame: the numbers as they go on
    the wire (wire.FixedLayout)."""
    msg = out if out is not None else Odometry(child_frame_id=child)
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    set_vector3(msg.pose.pose.position, p_in_world)
    set_quaternion(msg.pose.pose.orientation, quat)
    set_vector3(msg.twist.twist.linear, v_in_base)
    set_vector3(msg.twist.twist.angular, omega_in_base)
    return msg


ODOM_BOUNDS = np.array([v.MAX_POSITION_M] * 3 + [v.MAX_LINEAR_VELOCITY_M_S] * 3 + [v.MAX_ANGULAR_VELOCITY_RAD_S] * 3)


def odometry_arrays(msg: Odometry):
    """(p_in_world, quat_xyzw, R_world_from_base, v_in_world, omega_in_world); rejects what
    imu_arrays does, with validate.py's bounds on position and velocities."""
    pose, twist = msg.pose.pose, msg.twist.twist
    p, q, lin, ang = pose.position, pose.orientation, twist.linear, twist.angular
    quat = unit_quaternion("orientation", np.array([q.x, q.y, q.z, q.w]))
    values = v.check_values("position, twist", np.array([p.x, p.y, p.z, lin.x, lin.y, lin.z, ang.x, ang.y, ang.z]),
                            ODOM_BOUNDS)
    R = quat_to_rotation(quat)
    return values[:3], quat, R, R @ values[3:6], R @ values[6:]


GAIT_AHEAD_S = 0.02  # a /gait/state message holds this much of the schedule (10 ticks at 500 Hz)
MAX_GAIT_TICKS = 50  # the most ticks a /gait/state message may hold (the consumers keep two messages' worth)


def gait_ahead_ticks(control_rate_hz: float) -> int:
    """The control ticks a /gait/state message holds (GAIT_AHEAD_S of them, at least one)."""
    return max(1, round(GAIT_AHEAD_S * control_rate_hz))


@functools.lru_cache(maxsize=8)
def gait_names(ticks: int) -> tuple:
    """The names of a /gait/state message of `ticks` control ticks: LF, RF, RH, LH for the tick of
    its stamp, then LF+1 ... LH+1 for the tick after it, and so on."""
    return tuple(LEG_NAMES) + tuple(f"{leg}+{i}" for i in range(1, ticks) for leg in LEG_NAMES)


def gait_msg(stamp, phase, period_s, duty) -> JointState:
    """/gait/state: the schedule of one tick ((4,) each) or of consecutive ticks ((ticks, 4) each,
    the first at `stamp`, one control period apart). Per leg and tick (names: gait_names) position =
    phase in [0, 1) with 0 at lift-off, velocity = cycle period T (s, 0 while standing), effort =
    duty factor (1 while standing)."""
    phase = np.atleast_2d(phase)
    return joint_state_msg(stamp, phase, period_s, duty, names=gait_names(len(phase)))


def gait_ticks(msg: JointState) -> list:
    """[(phase, period_s, duty) per leg] for each tick of a /gait/state message, the first at its
    stamp; rejects names other than gait_names' (in any order), more than MAX_GAIT_TICKS ticks,
    what joint_state_arrays does, and a phase outside [0, 1], a negative period or a duty outside
    [0, 1]."""
    ticks, rest = divmod(len(msg.name), N_LEGS)
    if rest or not 1 <= ticks <= MAX_GAIT_TICKS:
        raise MalformedMessage(f"{len(msg.name)} names: expected LF, RF, RH, LH for each of 1 to "
                               f"{MAX_GAIT_TICKS} ticks", "names")
    phase, period, duty = joint_state_arrays(msg, ("position", "velocity", "effort"), names=gait_names(ticks),
                                             bounds=GAIT_BOUNDS)
    if min(phase.min(), period.min(), duty.min()) < 0.0:
        raise MalformedMessage("negative phase, period or duty", "implausible")
    return [(phase[i:i + N_LEGS], period[i:i + N_LEGS], duty[i:i + N_LEGS]) for i in range(0, len(phase), N_LEGS)]


def gait_arrays(msg: JointState):
    """(phase, period_s, duty) per leg of the first tick of a /gait/state message (gait_ticks)."""
    return gait_ticks(msg)[0]


def plan_msg(stamp, p_com, v_com, a_com, yaw, yaw_rate, p_feet, v_feet, a_feet, out=None) -> JointTrajectory:
    """/plan/reference: one trajectory point over PLAN_COORDINATES, all in odom: the desired CoM
    position x, y, z (m) and heading yaw (rad), then each foot's desired x, y, z (m); positions,
    velocities (m/s, yaw rate rad/s) and accelerations (m/s^2, yaw 0). Flat arrays: a nested
    per-point message costs several times more to build and to take. `out` as for joint_command_msg."""
    msg = out if out is not None else JointTrajectory(joint_names=list(PLAN_COORDINATES),
                                                      points=[JointTrajectoryPoint()])
    msg.header.stamp = stamp
    msg.header.frame_id = WORLD_FRAME
    point = msg.points[0]
    point.positions = _flat(np.r_[p_com, yaw, np.ravel(p_feet)])
    point.velocities = _flat(np.r_[v_com, yaw_rate, np.ravel(v_feet)])
    point.accelerations = _flat(np.r_[a_com, 0.0, np.ravel(a_feet)])
    return msg


def plan_arrays(msg: JointTrajectory):
    """(p_com, v_com, yaw, yaw_rate, p_feet (4,3), v_feet (4,3)) from /plan/reference."""
    if list(msg.joint_names) != list(PLAN_COORDINATES):
        raise MalformedMessage(f"plan must name the {len(PLAN_COORDINATES)} coordinates {PLAN_COORDINATES[:4]}... "
                               "in that order", "names")
    if len(msg.points) != 1:
        raise MalformedMessage(f"plan holds {len(msg.points)} points, not one", "length")
    point = msg.points[0]
    n = len(PLAN_COORDINATES)
    if len(point.positions) != n or len(point.velocities) != n:
        raise MalformedMessage(f"plan point has {len(point.positions)} positions and {len(point.velocities)} "
                               f"velocities for {n} coordinates", "length")
    pv = np.empty(2 * n)
    pv[:n], pv[n:] = point.positions, point.velocities
    v.check_values("plan positions, velocities", pv, PLAN_BOUNDS)
    p, vel = pv[:n], pv[n:]
    return p[:3], vel[:3], float(p[3]), float(vel[3]), p[4:].reshape(N_LEGS, 3), vel[4:].reshape(N_LEGS, 3)


# /plan/reference's bounds: positions (CoM, yaw, feet), then their velocities (validate.py)
PLAN_BOUNDS = np.r_[[v.MAX_POSITION_M] * 3, v.MAX_YAW_RAD, [v.MAX_POSITION_M] * (3 * N_LEGS),
                    [v.MAX_LINEAR_VELOCITY_M_S] * 3, v.MAX_ANGULAR_VELOCITY_RAD_S,
                    [v.MAX_LINEAR_VELOCITY_M_S] * (3 * N_LEGS)]


def cmd_vel_arrays(msg) -> tuple:
    """(vx, vy, wz) of a /cmd_vel geometry_msgs/Twist: all six fields finite and within
    validate.py's bounds (the planner then clamps to its own limits), else MalformedMessage."""
    lin, ang = msg.linear, msg.angular
    v.check_values("twist", np.array([lin.x, lin.y, lin.z, ang.x, ang.y, ang.z]), CMD_VEL_BOUNDS)
    return lin.x, lin.y, ang.z


CMD_VEL_BOUNDS = np.array([v.MAX_CMD_LINEAR_M_S] * 3 + [v.MAX_CMD_ANGULAR_RAD_S] * 3)


def push_force(msg) -> np.ndarray:
    """The force (N) of a /sim/push geometry_msgs/WrenchStamped, finite and within
    validate.MAX_PUSH_FORCE_N per component, else MalformedMessage."""
    return v.check_values("force", vec(msg.wrench.force), float(v.MAX_PUSH_FORCE_N))


def _flat(a) -> array:
    return array("d", np.asarray(a, dtype=float).tobytes())


def triangle_markers(stamp, triangle_xy, target_xy, ground_z=0.0) -> MarkerArray:
    """/plan/support_triangle: marker 0 the triangle (closed LINE_STRIP on the ground), marker 1
    the CoM target (SPHERE). Both in odom."""
    tri = Marker()
    tri.header.stamp = stamp
    tri.header.frame_id = WORLD_FRAME
    tri.ns, tri.id, tri.type, tri.action = "support_triangle", 0, Marker.LINE_STRIP, Marker.ADD
    tri.pose.orientation.w = 1.0
    tri.scale.x = 0.005
    tri.color.g, tri.color.a = 1.0, 1.0
    tri.points = [to_point((x, y, ground_z)) for x, y in list(triangle_xy) + [triangle_xy[0]]]
    target = Marker()
    target.header = tri.header
    target.ns, target.id, target.type, target.action = "com_target", 1, Marker.SPHERE, Marker.ADD
    target.pose.position = to_point((target_xy[0], target_xy[1], ground_z))
    target.pose.orientation.w = 1.0
    target.scale.x = target.scale.y = target.scale.z = 0.02
    target.color.r, target.color.a = 1.0, 1.0
    return MarkerArray(markers=[tri, target])
