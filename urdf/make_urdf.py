#!/usr/bin/env python3
"""Writes quad_stability.urdf beside this file: the paper's robot (Table 1).

Run it after changing a number below; test_urdf checks that the committed URDF
is what this script writes, so the two cannot drift apart.

Frames: base_link at the base centre, a massless root (KDL, used by
robot_state_publisher and RViz, drops a root link's inertia), with the trunk (the
body's mass, box and collision) and imu_link (where the simulator's IMU is, at
base_link's origin) fixed to it at its origin. Each leg: HAA about +x at
(+-L2, +-L1, 0); HFE about -y at L3 further out; KFE about -y at L4 below the
HFE; {LEG}_FOOT at L5 below the KFE, at the centre of the foot sphere. The -y
axes make Eq. 9 hold as printed (x = L4 s2 + L5 s23 ...). Every body has a
coloured visual.
"""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from quad_stability.legs import FOOT_RADIUS, LEG_NAMES, SIGN_X, SIGN_Y, LegGeometry  # noqa: E402

G = LegGeometry()
TOTAL_MASS = 10.5  # kg, Table 1
HIP_MASS, THIGH_MASS, SHANK_MASS, FOOT_MASS = 0.25, 0.30, 0.06, 0.015  # kg
BASE_MASS = TOTAL_MASS - 4 * (HIP_MASS + THIGH_MASS + SHANK_MASS + FOOT_MASS)  # 8.0 kg, 76 %
BASE_SIZE = (0.40, 0.20, 0.10)  # m, box
# Reflected rotor inertia of a geared actuator (rotor ~6e-5 kg m^2 x gear^2), added
# isotropically to each child link: pybullet has no armature, and without it the
# light links make a 500 Hz joint PD with Table 2's damping unstable.
ROTOR_INERTIA = 0.004  # kg m^2
# Actuator limits of a Mini-Cheetah-class motor (N m, rad/s).
EFFORT = {"HAA": 18.0, "HFE": 18.0, "KFE": 26.0}
VELOCITY = {"HAA": 30.0, "HFE": 30.0, "KFE": 20.0}
# Position limits (rad). The knee stays bent one way (KFE > 0: knee behind the foot)
# so the analytic IK has one branch.
LIMITS = {"HAA": (-0.8, 0.8), "HFE": (-2.0, 1.6), "KFE": (0.3, 2.7)}
FOOT_FRICTION = 1.0
IMU_SIZE = (0.03, 0.03, 0.01)  # m, the visual of the IMU board
# material name -> rgba of the visuals
COLOURS = {"trunk": (0.25, 0.28, 0.32, 1.0), "hip": (0.85, 0.45, 0.10, 1.0), "thigh": (0.20, 0.45, 0.80, 1.0),
           "shank": (0.70, 0.72, 0.75, 1.0), "foot": (0.10, 0.10, 0.10, 1.0), "imu": (0.10, 0.70, 0.30, 1.0)}


def box_inertia(m, a, b, c):
    return (m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12)


def rod_inertia(m, length, radius):
    """Solid cylinder along z."""
    ixx = m * (3 * radius * radius + length * length) / 12
    return (ixx, ixx, m * radius * radius / 2)


def inertial(m, xyz, diag, extra=0.0):
    ixx, iyy, izz = (d + extra for d in diag)
    return (
        f'    <inertial>\n      <origin xyz="{xyz[0]:g} {xyz[1]:g} {xyz[2]:g}"/>\n'
        f'      <mass value="{m:g}"/>\n'
        f'      <inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>\n'
        "    </inertial>\n"
    )


def visual(geometry, colour, xyz=(0, 0, 0), rpy=(0, 0, 0)):
    origin = f'xyz="{xyz[0]:g} {xyz[1]:g} {xyz[2]:g}"'
    if any(rpy):
        origin += f' rpy="{rpy[0]:g} {rpy[1]:g} {rpy[2]:g}"'
    return (
        f'    <visual>\n      <origin {origin}/>\n'
        f'      <geometry>{geometry}</geometry>\n'
        f'      <material name="{colour}"/>\n'
        "    </visual>\n"
    )


def cylinder_visual(length, radius, z_center, colour):
    return visual(f'<cylinder length="{length:g}" radius="{radius:g}"/>', colour, (0, 0, z_center))


def fixed_joint(name, parent, child, xyz=(0, 0, 0)):
    return (
        f'  <joint name="{name}" type="fixed">\n'
        f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{xyz[0]:g} {xyz[1]:g} {xyz[2]:g}"/>\n  </joint>\n'
    )


def materials():
    return "".join(f'  <material name="{name}"><color rgba="{" ".join(f"{c:g}" for c in rgba)}"/></material>\n'
                   for name, rgba in COLOURS.items())


def joint(name, parent, child, xyz, axis, suffix):
    lo, hi = LIMITS[suffix]
    return (
        f'  <joint name="{name}" type="revolute">\n'
        f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{xyz[0]:g} {xyz[1]:g} {xyz[2]:g}"/>\n'
        f'    <axis xyz="{axis}"/>\n'
        f'    <limit lower="{lo:g}" upper="{hi:g}" effort="{EFFORT[suffix]:g}" '
        f'velocity="{VELOCITY[suffix]:g}"/>\n'
        "  </joint>\n"
    )


def leg(i):
    name, sx, sy = LEG_NAMES[i], SIGN_X[i], SIGN_Y[i]
    out = []
    # hip: the HAA motor housing, between the HAA axis and the HFE axis
    out.append(f'  <link name="{name}_hip">\n')
    out.append(inertial(HIP_MASS, (0, sy * G.l3 / 2, 0), rod_inertia(HIP_MASS, 0.06, 0.04), ROTOR_INERTIA))
    # the housing as a cylinder along y, from the HAA axis to the HFE axis
    out.append(visual(f'<cylinder length="{G.l3:g}" radius="0.04"/>', "hip", (0, sy * G.l3 / 2, 0), (1.5708, 0, 0)))
    out.append("  </link>\n")
    out.append(joint(f"{name}_HAA", "base_link", f"{name}_hip", (sx * G.l2, sy * G.l1, 0), "1 0 0", "HAA"))
    out.append(f'  <link name="{name}_thigh">\n')
    out.append(inertial(THIGH_MASS, (0, 0, -G.l4 / 2), rod_inertia(THIGH_MASS, G.l4, 0.02), ROTOR_INERTIA))
    out.append(cylinder_visual(G.l4, 0.02, -G.l4 / 2, "thigh"))
    out.append("  </link>\n")
    out.append(joint(f"{name}_HFE", f"{name}_hip", f"{name}_thigh", (0, sy * G.l3, 0), "0 -1 0", "HFE"))
    out.append(f'  <link name="{name}_shank">\n')
    out.append(inertial(SHANK_MASS, (0, 0, -G.l5 / 2), rod_inertia(SHANK_MASS, G.l5, 0.01), ROTOR_INERTIA))
    out.append(cylinder_visual(G.l5, 0.01, -G.l5 / 2, "shank"))
    out.append("  </link>\n")
    out.append(joint(f"{name}_KFE", f"{name}_thigh", f"{name}_shank", (0, 0, -G.l4), "0 -1 0", "KFE"))
    r = FOOT_RADIUS
    sphere_i = 2 * FOOT_MASS * r * r / 5
    out.append(f'  <link name="{name}_FOOT">\n')
    out.append(inertial(FOOT_MASS, (0, 0, 0), (sphere_i, sphere_i, sphere_i)))
    out.append(
        visual(f'<sphere radius="{r:g}"/>', "foot")
        + f'    <collision>\n'
        f'      <geometry><sphere radius="{r:g}"/></geometry>\n    </collision>\n'
        f'    <contact>\n      <lateral_friction value="{FOOT_FRICTION:g}"/>\n'
        '      <rolling_friction value="0"/>\n      <spinning_friction value="0"/>\n'
        "    </contact>\n"
    )
    out.append("  </link>\n")
    out.append(fixed_joint(f"{name}_FOOT_FIXED", f"{name}_shank", f"{name}_FOOT", (0, 0, -G.l5)))
    return "".join(out)


def base_com_offset():
    """Where the base's own CoM sits so that the whole robot's CoM is the base origin at the
    nominal stand, as the paper's single-rigid-body model assumes (Sec. 3.5.1). Without it
    the knees-behind legs put the CoM 9 mm behind the hips, and in a trot the diagonal
    support line then has a constant gravity moment about it."""
    import numpy as np
    from quad_stability.kinematics import nominal_joint_positions

    q = nominal_joint_positions()
    moment = np.zeros(3)
    for i in range(4):
        q2, q3 = q[3 * i + 1], q[3 * i + 2]
        hip = np.array([SIGN_X[i] * G.l2, SIGN_Y[i] * G.l1, 0.0])
        hfe = hip + [0.0, SIGN_Y[i] * G.l3, 0.0]
        knee = hfe + [G.l4 * np.sin(q2), 0.0, -G.l4 * np.cos(q2)]
        foot = knee + [G.l5 * np.sin(q2 + q3), 0.0, -G.l5 * np.cos(q2 + q3)]
        moment += HIP_MASS * (hip + [0.0, SIGN_Y[i] * G.l3 / 2, 0.0])
        moment += THIGH_MASS * (hfe + knee) / 2 + SHANK_MASS * (knee + foot) / 2 + FOOT_MASS * foot
    return -moment / BASE_MASS


def urdf_text():
    a, b, c = BASE_SIZE
    head = (
        '<?xml version="1.0"?>\n'
        "<!-- Generated by make_urdf.py: edit that script, not this file. -->\n"
        '<robot name="quad_stability">\n'
        + materials()
        + '  <link name="base_link"/>\n'
        '  <link name="trunk">\n'
        + inertial(BASE_MASS, tuple(round(v, 5) for v in base_com_offset()), box_inertia(BASE_MASS, a, b, c))
        + visual(f'<box size="{a:g} {b:g} {c:g}"/>', "trunk")
        + f'    <collision>\n      <geometry><box size="{a:g} {b:g} {c:g}"/></geometry>\n    </collision>\n'
        "  </link>\n"
        + fixed_joint("trunk_fixed", "base_link", "trunk")
        + '  <link name="imu_link">\n'
        + visual(f'<box size="{" ".join(f"{v:g}" for v in IMU_SIZE)}"/>', "imu")
        + "  </link>\n"
        + fixed_joint("imu_fixed", "base_link", "imu_link")
    )
    return head + "".join(leg(i) for i in range(4)) + "</robot>\n"


if __name__ == "__main__":
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "quad_stability.urdf")
    with open(path, "w") as f:
        f.write(urdf_text())
    print(path)
