"""ROS messages <-> the core's arrays. The one place that knows each field's meaning.

The README's topic table documents the same meanings.
"""
from array import array

import numpy as np
from geometry_msgs.msg import Point, Quaternion, Transform, Twist, Vector3
from nav_msgs.msg import Odometry
from quad_stability_msgs.msg import JointCommand
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from quad_stability.legs import FOOT_NAMES, JOINT_NAMES, LEG_NAMES, N_LEGS
from quad_stability.rotations import quat_to_rotation, rotation_to_rpy, rpy_to_quat

WORLD_FRAME = "odom"
BASE_FRAME = "base_link"
PLAN_NAMES = (BASE_FRAME,) + FOOT_NAMES
# /grf_controller/forces: one "joint" per force component, leg-major (LF, RF, RH, LH; x, y, z).
FORCE_NAMES = tuple(f"{leg}_f{axis}" for leg in LEG_NAMES for axis in "xyz")


# quad_stability_msgs/JointCommand's per-joint arrays: q_d, qd_d, tau_ff, kp, kd
JOINT_COMMAND_FIELDS = ("position", "velocity", "effort", "kp", "kd")


class MalformedMessage(ValueError):
    """A message that cannot be used; the text says why."""


def joint_state_arrays(msg: JointState, fields=("position", "velocity"), names=JOINT_NAMES):
    """The named fields of a JointState as arrays in `names` order.

    Rejects unknown or missing joint names, wrong lengths and non-finite values.
    """
    index = {n: i for i, n in enumerate(msg.name)}
    if len(index) != len(msg.name):
        raise MalformedMessage("duplicate joint names")
    unknown = set(index) - set(names)
    missing = [n for n in names if n not in index]
    if unknown or missing:
        raise MalformedMessage(f"unknown joints {sorted(unknown)}, missing joints {missing}")
    order = [index[n] for n in names]
    out = []
    for field in fields:
        values = getattr(msg, field)
        if len(values) != len(msg.name):
            raise MalformedMessage(f"{field} has {len(values)} values for {len(msg.name)} names")
        a = np.asarray(values, float)[order]
        if not np.all(np.isfinite(a)):
            raise MalformedMessage(f"{field} is not finite")
        out.append(a)
    return out


def joint_command_arrays(msg):
    """(q_d, qd_d, tau_ff, kp, kd) of a quad_stability_msgs/JointCommand in JOINT_NAMES order; the
    same checks as joint_state_arrays (any joint order), and gains must not be negative."""
    arrays = joint_state_arrays(msg, JOINT_COMMAND_FIELDS)
    if np.any(arrays[3] < 0.0) or np.any(arrays[4] < 0.0):
        raise MalformedMessage("negative gains")
    return arrays


def joint_command_msg(stamp, q_d, qd_d, tau_ff, kp, kd, names=JOINT_NAMES):
    msg = JointCommand()
    msg.header.stamp = stamp
    msg.name = list(names)
    for field, values in zip(JOINT_COMMAND_FIELDS, (q_d, qd_d, tau_ff, kp, kd)):
        setattr(msg, field, array("d", np.asarray(values, dtype=float).tobytes()))
    return msg


def joint_state_msg(stamp, position=None, velocity=None, effort=None, names=JOINT_NAMES) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [] if position is None else [float(v) for v in position]
    msg.velocity = [] if velocity is None else [float(v) for v in velocity]
    msg.effort = [] if effort is None else [float(v) for v in effort]
    return msg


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


def imu_arrays(msg: Imu):
    """(quat_xyzw base->world, gyro in base, specific force in base); rejects non-finite data."""
    quat, gyro, accel = quat_xyzw(msg.orientation), vec(msg.angular_velocity), vec(msg.linear_acceleration)
    if not (np.all(np.isfinite(quat)) and np.all(np.isfinite(gyro)) and np.all(np.isfinite(accel))):
        raise MalformedMessage("IMU data is not finite")
    norm = np.linalg.norm(quat)
    if not 0.9 < norm < 1.1:
        raise MalformedMessage(f"IMU quaternion norm {norm:.3f} is not 1")
    return quat / norm, gyro, accel


def odometry_msg(stamp, p_in_world, quat, v_in_world, omega_in_base, child=BASE_FRAME) -> Odometry:
    """nav_msgs/Odometry: pose in odom; twist in the child frame (base_link), as the message defines."""
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = child
    msg.pose.pose.position = to_point(p_in_world)
    msg.pose.pose.orientation = to_quaternion(quat)
    R = quat_to_rotation(quat)
    msg.twist.twist.linear = to_vector3(R.T @ np.asarray(v_in_world))
    msg.twist.twist.angular = to_vector3(omega_in_base)
    return msg


def odometry_arrays(msg: Odometry):
    """(p_in_world, quat_xyzw, R_world_from_base, v_in_world, omega_in_world)."""
    p = vec(msg.pose.pose.position)
    quat = quat_xyzw(msg.pose.pose.orientation)
    R = quat_to_rotation(quat)
    v_world = R @ vec(msg.twist.twist.linear)
    omega_world = R @ vec(msg.twist.twist.angular)
    return p, quat, R, v_world, omega_world


def gait_msg(stamp, phase, period_s, duty) -> JointState:
    """/gait/state: per leg (name LF, RF, RH, LH) position = phase in [0, 1) with 0 at lift-off,
    velocity = cycle period T (s, 0 while standing), effort = duty factor (1 while standing)."""
    return joint_state_msg(stamp, phase, period_s, duty, names=LEG_NAMES)


def gait_arrays(msg: JointState):
    phase, period, duty = joint_state_arrays(msg, ("position", "velocity", "effort"), names=LEG_NAMES)
    return phase, period, duty


def plan_msg(stamp, p_com, v_com, a_com, yaw, yaw_rate, p_feet, v_feet, a_feet) -> MultiDOFJointTrajectory:
    """/plan/reference: one point; joint_names = [base_link, LF_FOOT, RF_FOOT, RH_FOOT, LH_FOOT].
    base_link: desired CoM position and heading, velocity (linear, yaw rate), acceleration; feet:
    desired foot positions, velocities, accelerations. All in odom."""
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = stamp
    msg.header.frame_id = WORLD_FRAME
    msg.joint_names = list(PLAN_NAMES)
    point = MultiDOFJointTrajectoryPoint()
    point.transforms.append(Transform(translation=to_vector3(p_com), rotation=to_quaternion(rpy_to_quat((0, 0, yaw)))))
    point.velocities.append(Twist(linear=to_vector3(v_com), angular=Vector3(z=float(yaw_rate))))
    point.accelerations.append(Twist(linear=to_vector3(a_com)))
    identity = Quaternion(w=1.0)
    for i in range(N_LEGS):
        point.transforms.append(Transform(translation=to_vector3(p_feet[i]), rotation=identity))
        point.velocities.append(Twist(linear=to_vector3(v_feet[i])))
        point.accelerations.append(Twist(linear=to_vector3(a_feet[i])))
    msg.points = [point]
    return msg


def plan_arrays(msg: MultiDOFJointTrajectory):
    """(p_com, v_com, yaw, yaw_rate, p_feet (4,3), v_feet (4,3)) from /plan/reference."""
    if list(msg.joint_names) != list(PLAN_NAMES) or len(msg.points) != 1:
        raise MalformedMessage(f"plan must name {list(PLAN_NAMES)} and hold one point")
    point = msg.points[0]
    if len(point.transforms) != len(PLAN_NAMES) or len(point.velocities) != len(PLAN_NAMES):
        raise MalformedMessage("plan point has the wrong number of transforms or velocities")
    p_com = vec(point.transforms[0].translation)
    yaw = yaw_of(point.transforms[0].rotation)
    v_com = vec(point.velocities[0].linear)
    yaw_rate = point.velocities[0].angular.z
    p_feet = np.array([vec(t.translation) for t in point.transforms[1:]])
    v_feet = np.array([vec(t.linear) for t in point.velocities[1:]])
    return p_com, v_com, yaw, yaw_rate, p_feet, v_feet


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
