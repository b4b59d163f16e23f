"""The ROS-free pybullet simulator backend: one robot on the ground, torque in, sensors out.

A thin ROS node wraps this later; nothing here imports rclpy or reads the wall clock.

Frames and units: world is z up (REP 103), SI units, quaternions (x, y, z, w).
Joint vectors are 12 long in legs.JOINT_NAMES order (LF, RF, RH, LH; HAA, HFE, KFE).
The URDF's links without an <inertial> are frames (base_link, the massless root that
KDL wants, and imu_link): pybullet would give each 1 kg, and take a massless root for a
fixed base, so it loads the URDF without them (pybullet_urdf_text): its base is the
trunk, which coincides with base_link, and the multibody is the same as with the
trunk as the URDF's root. pybullet's base pose is that of the base's inertial
frame (its CoM); everything here is converted to the base_link frame.

The motor drives. Each joint's drive holds the last command (set_joint_command: q_d,
qd_d, tau_ff, kp, kd) and closes its PD loop itself at every physics step, as real
quadruped drives do (the joint PD of Eq. 26 run at the physics rate, not held for a
control period):

    tau_command   tau_ff + kp (q_d - q) + kd (qd_d - qd), with q, qd the joint's state at the
                  start of the step; non-finite -> 0 (counted), clipped to the torque limits.
                  set_torque_command(tau) is the same with kp = kd = 0.

The torque path after it, evaluated before every physics step (pybullet forgets
TORQUE_CONTROL torques after each stepSimulation, so they are re-sent each step):

    tau_motor     first-order lag, time constant motor_delay_s (exact discretisation of
                  d tau/dt = (tau_command - tau)/T for a command held over the step; T = 0: no lag)
    velocity limit: where |qd| > velocity limit and tau_motor pushes the same way as qd,
                  that component is zeroed (the drive cannot add power past its speed limit;
                  it may still brake). Torque that slows the joint is left alone.
    tau_applied   tau_motor - motor_viscous_friction * qd  (what pybullet receives)

qd is the joint velocity at the start of the step. The IMU's linear acceleration is
the base (base_link origin) velocity's change since the previous read_sensors over
the time between, a_world = (v_now - v_at_last_read) / (n_steps physics_dt): an IMU's
output is the mean over its sample period, and one physics step's difference (the
model before) aliased the feet's contact impulses into the 500 Hz samples (the
estimate that integrates it read the trot 2 % off, docs/measured.md). It reports
the specific force
R_world_from_base^T (a_world - g_world), which is +9.81 m/s^2 on base z at rest.

The ground (SimConfig.ground): "plane", flat at z = 0; "heightfield", random bumps,
heights uniform in +-ground_height_amplitude_m on a grid of ground_cell_size_m
(drawn from the seed, on a stream of its own so the sensor noise is unchanged);
"slope", a plane through the origin tilted about world y by ground_slope_deg, so
that walking +x goes uphill (z = x tan(angle)). Gravity stays along world -z.

Determinism: the same config and the same sequence of calls (commands, steps,
sensor reads: noise is drawn at each read_sensors) give bit-identical results.
"""
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import pybullet
from pybullet_utils import bullet_client

from quad_stability.kinematics import feet_positions_in_base, inverse_kinematics, nominal_joint_positions
from quad_stability.legs import FOOT_NAMES, FOOT_RADIUS, JOINT_NAMES, N_JOINTS, N_LEGS
from quad_stability.paths import default_urdf_path

GROUNDS = ("plane", "heightfield", "slope")
_TERRAIN_STREAM = 1  # the heightfield's random stream: SeedSequence((1, seed)), apart from the noise's
_POSE_STREAM = 2  # the initial pose offset's: SeedSequence((2, seed))

# fell(): thresholds on the base
FALL_BASE_HEIGHT_M = 0.12
FALL_TILT_RAD = math.radians(60.0)


def pybullet_urdf_text(urdf_text: str) -> str:
    """The URDF without its frame links (no <inertial>), as pybullet must load it: a massless leaf
    on a fixed joint (imu_link) is dropped; a massless root (base_link) is replaced by its one
    massive child fixed at its origin (the trunk), which takes over the root's other children.
    (pybullet's URDF_MERGE_FIXED_LINKS would merge the feet into the shanks too, with their
    centre of mass misplaced.)"""
    robot = ET.fromstring(urdf_text)
    links = {link.get("name"): link for link in robot.findall("link")}
    frames = {name for name, link in links.items() if link.find("inertial") is None}
    joints = robot.findall("joint")
    parents = {j.find("parent").get("link") for j in joints}
    children = {j.find("child").get("link"): j for j in joints}
    for name in sorted(frames - parents):
        if name in children and children[name].get("type") == "fixed":
            robot.remove(children.pop(name))
            robot.remove(links.pop(name))
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise ValueError(f"URDF must have one root link, has {roots}")
    root = roots[0]
    if root in frames:
        fixed = [j for j in robot.findall("joint") if j.find("parent").get("link") == root
                 and j.get("type") == "fixed" and j.find("child").get("link") not in frames]
        origin = fixed[0].find("origin") if len(fixed) == 1 else None
        at_origin = len(fixed) == 1 and (origin is None or all(
            float(v) == 0.0 for key in ("xyz", "rpy") for v in origin.get(key, "0 0 0").split()))
        if not at_origin:
            raise ValueError(f"massless root {root!r} needs one massive link fixed at its origin")
        new_root = fixed[0].find("child").get("link")
        robot.remove(fixed[0])
        robot.remove(links.pop(root))
        for joint in robot.findall("joint"):
            if joint.find("parent").get("link") == root:
                joint.find("parent").set("link", new_root)
    return ET.tostring(robot, encoding="unicode")


def load_robot(client, urdf_path: str, **kwargs) -> int:
    """The robot's body id in a pybullet client, from the URDF less its frame-only links
    (pybullet_urdf_text), with the URDF's inertias; kwargs go to loadURDF."""
    with open(urdf_path) as f:
        text = pybullet_urdf_text(f.read())
    with tempfile.TemporaryDirectory() as tmp:  # loadURDF reads a file
        path = os.path.join(tmp, "robot.urdf")
        with open(path, "w") as f:
            f.write(text)
        return client.loadURDF(path, flags=pybullet.URDF_USE_INERTIA_FROM_FILE, **kwargs)


@dataclass(frozen=True)
class SimConfig:
    # s; 4 kHz: the drives' explicit PD needs lambda_max(M_leg^-1 Kd) dt < 1 to damp without
    # ringing, and Table 2's swing kd gives lambda_max 2350 1/s on these legs (docs/motor-drives.md)
    physics_dt: float = 0.00025
    gravity: float = 9.81  # m/s^2, along world -z
    ground_lateral_friction: float = 1.0
    ground: str = "plane"  # one of GROUNDS (module docstring)
    ground_height_amplitude_m: float = 0.01  # heightfield: heights uniform in +-this
    # heightfield grid spacing: about a foot's width (the sphere is 4 cm across), so each step
    # lands on other heights and a foot may sit on a facet's incline
    ground_cell_size_m: float = 0.05
    ground_size_m: float = 10.0  # heightfield side, centred on the start point (5 m each way)
    ground_slope_deg: float = 5.0  # slope: uphill along +x
    urdf_path: Optional[str] = None  # None: quad_stability.paths.default_urdf_path()
    # m, base_link origin above the ground at the stand (on uneven ground: above the mean
    # ground height under the four feet)
    initial_base_height: float = 0.315
    # m: the base starts this much higher, plus whatever lifts the lowest foot sphere clear of
    # the ground (the collision AABB carries a small margin)
    drop_clearance: float = 0.002
    # rad (12,); None: kinematics.nominal_joint_positions() (the 0.315 m stand, whatever the
    # initial base height: a base started in the air keeps the stand's joint angles); on a
    # heightfield or slope each foot is then moved up or down by IK onto its own ground
    initial_joint_positions: Optional[Sequence[float]] = None
    # The base's start pose, offset at random from the stand at the origin (drawn from the seed on
    # a stream of its own, so the noise and the heightfield are unchanged; 0: none): x and y
    # uniform in +-initial_position_offset_m (m), roll, pitch and yaw in
    # +-initial_attitude_offset_rad (rad); the feet then settle from there, as a robot put down
    # by hand does. Runs of different seeds then differ from the first tick.
    initial_position_offset_m: float = 0.0
    initial_attitude_offset_rad: float = 0.0
    # motor model
    motor_delay_s: float = 0.0  # s, time constant of a first-order lag on the torque; 0: off
    motor_viscous_friction: float = 0.0  # N m s/rad
    torque_limits: Optional[Sequence[float]] = None  # N m (12,); None: the URDF's effort
    velocity_limits: Optional[Sequence[float]] = None  # rad/s (12,); None: the URDF's velocity
    # joint encoders: white noise std
    encoder_position_noise_std: float = 0.0  # rad
    encoder_velocity_noise_std: float = 0.0  # rad/s
    # IMU: white noise std per axis, constant bias
    gyro_noise_std: float = 0.0  # rad/s
    gyro_bias_in_base: Sequence[float] = (0.0, 0.0, 0.0)  # rad/s
    accel_noise_std: float = 0.0  # m/s^2
    accel_bias_in_base: Sequence[float] = (0.0, 0.0, 0.0)  # m/s^2
    orientation_noise_std: float = 0.0  # rad, per axis of a small rotation in the base frame
    seed: int = 0
    gui: bool = False

    @classmethod
    def from_params(cls, p: dict) -> "SimConfig":
        """The configuration of pybullet_sim's parameters (params.SIMULATOR)."""
        return cls(
            physics_dt=1.0 / p["physics_rate_hz"], ground_lateral_friction=p["ground_friction"],
            ground=p["ground"], ground_height_amplitude_m=p["ground_height_amplitude_m"],
            ground_slope_deg=p["ground_slope_deg"],
            initial_position_offset_m=p["initial_position_offset_m"],
            initial_attitude_offset_rad=p["initial_attitude_offset_rad"],
            motor_delay_s=p["motor_delay_s"], motor_viscous_friction=p["motor_viscous_friction"],
            encoder_position_noise_std=p["encoder_noise_rad"],
            encoder_velocity_noise_std=p["encoder_velocity_noise_rad_s"],
            gyro_noise_std=p["gyro_noise_rad_s"], gyro_bias_in_base=(p["gyro_bias_rad_s"],) * 3,
            accel_noise_std=p["accel_noise_m_s2"], accel_bias_in_base=(p["accel_bias_m_s2"],) * 3,
            orientation_noise_std=p["orientation_noise_rad"], seed=p["seed"], gui=p["gui"])


@dataclass
class DriveCommand:
    """What each joint's drive holds between control ticks, (12,) each."""

    q_d: np.ndarray  # rad
    qd_d: np.ndarray  # rad/s
    tau_ff: np.ndarray  # N m
    kp: np.ndarray  # N m/rad
    kd: np.ndarray  # N m s/rad

    @classmethod
    def torque(cls, tau):
        zeros = np.zeros(N_JOINTS)
        return cls(zeros, zeros, np.asarray(tau, dtype=float), zeros, zeros)

    def arrays(self):
        return self.q_d, self.qd_d, self.tau_ff, self.kp, self.kd


@dataclass
class SensorReading:
    t: float  # s, sim time
    q: np.ndarray  # rad (12,)
    qd: np.ndarray  # rad/s (12,)
    tau_applied: np.ndarray  # N m (12,), the torque sent to pybullet in the last step
    tau_applied_mean: np.ndarray  # N m (12,), its mean over the steps since the previous read_sensors()
    imu_quat_xyzw: np.ndarray  # (4,), base orientation in world
    imu_gyro_in_base: np.ndarray  # rad/s (3,)
    imu_accel_in_base: np.ndarray  # m/s^2 (3,), specific force


@dataclass
class GroundTruth:
    t: float  # s
    p_base_in_world: np.ndarray  # m (3,)
    quat_base_xyzw: np.ndarray  # (4,), base orientation in world
    v_base_in_world: np.ndarray  # m/s (3,)
    omega_base_in_world: np.ndarray  # rad/s (3,)
    omega_base_in_base: np.ndarray  # rad/s (3,)
    q: np.ndarray  # rad (12,), noise free
    qd: np.ndarray  # rad/s (12,), noise free
    foot_normal_force: np.ndarray  # N (4,), sum of the normal forces of each foot's ground contacts
    # m (4, 3): the {LEG}_FOOT link frames: the foot sphere centres (legs.FOOT_RADIUS above
    # flat ground while standing).
    p_feet_in_world: np.ndarray


def quat_multiply_xyzw(a, b):
    """Hamilton product a * b of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def quat_from_rotation_vector_xyzw(rotvec_rad):
    angle_rad = float(np.linalg.norm(rotvec_rad))
    if angle_rad < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = np.asarray(rotvec_rad) / angle_rad
    return np.append(axis * math.sin(angle_rad / 2.0), math.cos(angle_rad / 2.0))


class PybulletBackend:
    def __init__(self, config: SimConfig = SimConfig()):
        self.config = config
        self.dt = float(config.physics_dt)
        mode = pybullet.GUI if config.gui else pybullet.DIRECT
        self.client = bullet_client.BulletClient(connection_mode=mode)
        self._cid = self.client._client  # the hot path calls pybullet directly, without the wrapper
        self._g_in_world = np.array([0.0, 0.0, -config.gravity])
        self._build_world()

    # ----- construction -----

    def _build_world(self):
        """Everything from an empty world: reset() calls it too, so that a reset backend
        is bit-identical to a new one (restoreState leaves stale contact reports behind)."""
        self.client.resetSimulation()
        self.client.setPhysicsEngineParameter(fixedTimeStep=self.dt)
        self.client.setRealTimeSimulation(0)
        self.client.setGravity(0.0, 0.0, -self.config.gravity)
        self.ground_id = self._load_ground()
        self._load_robot()
        self._set_initial_state()
        self._reset_bookkeeping()

    def _load_ground(self):
        """The ground body, of config.ground (module docstring)."""
        cfg = self.config
        ground_origin_z_m = 0.0
        if cfg.ground == "plane":
            shape = self.client.createCollisionShape(pybullet.GEOM_PLANE)
        elif cfg.ground == "slope":
            slope_rad = math.radians(cfg.ground_slope_deg)
            # normal tilted back from +z towards -x: the surface z = x tan(slope) rises along +x
            normal_in_world = [-math.sin(slope_rad), 0.0, math.cos(slope_rad)]
            shape = self.client.createCollisionShape(pybullet.GEOM_PLANE, planeNormal=normal_in_world)
        elif cfg.ground == "heightfield":
            shape, ground_origin_z_m = self._heightfield_shape()
        else:
            raise ValueError(f"ground {cfg.ground!r}: expected one of {GROUNDS}")
        ground_id = self.client.createMultiBody(
            baseMass=0.0, baseCollisionShapeIndex=shape, basePosition=[0.0, 0.0, ground_origin_z_m])
        self.client.changeDynamics(ground_id, -1, lateralFriction=cfg.ground_lateral_friction)
        return ground_id

    def _heightfield_shape(self):
        """A square random heightfield centred on the world origin: (shape, body z offset in m).

        Vertex (i, j) is at x = (i - (n-1)/2) cell, y = (j - (n-1)/2) cell (pybullet's rows
        run along x, and its data index is i + j n). Bullet centres the shape on the middle
        of its height range, so the body is raised by that middle to keep heights in world z.
        """
        cfg = self.config
        n = 2 * int(round(cfg.ground_size_m / cfg.ground_cell_size_m / 2.0)) + 1  # odd: a vertex at the origin
        rng = np.random.default_rng((_TERRAIN_STREAM, cfg.seed))
        heights_m = rng.uniform(-cfg.ground_height_amplitude_m, cfg.ground_height_amplitude_m, size=(n, n))
        shape = self.client.createCollisionShape(
            pybullet.GEOM_HEIGHTFIELD, meshScale=[cfg.ground_cell_size_m, cfg.ground_cell_size_m, 1.0],
            heightfieldData=heights_m.flatten(order="F").tolist(),  # i + j n: i (along x) fastest
            numHeightfieldRows=n, numHeightfieldColumns=n)
        return shape, 0.5 * (heights_m.min() + heights_m.max())

    def _load_robot(self):
        self.robot_id = load_robot(self.client, self.config.urdf_path or default_urdf_path(),
                                   basePosition=[0.0, 0.0, 1.0])
        joint_index_by_name, link_index_by_name = {}, {}
        effort_by_joint, velocity_by_joint = {}, {}
        for j in range(self.client.getNumJoints(self.robot_id)):
            info = self.client.getJointInfo(self.robot_id, j)
            name = info[1].decode()
            joint_index_by_name[name] = j
            link_index_by_name[info[12].decode()] = j  # a link's index is its parent joint's
            effort_by_joint[name], velocity_by_joint[name] = info[10], info[11]
        self.joint_ids = [joint_index_by_name[n] for n in JOINT_NAMES]
        self.foot_link_ids = [link_index_by_name[n] for n in FOOT_NAMES]
        self._leg_of_foot_link = {link: leg for leg, link in enumerate(self.foot_link_ids)}

        urdf_torque_limits = np.array([effort_by_joint[n] for n in JOINT_NAMES])
        urdf_velocity_limits = np.array([velocity_by_joint[n] for n in JOINT_NAMES])
        self.torque_limits = self._vector12(self.config.torque_limits, urdf_torque_limits)
        self.velocity_limits = self._vector12(self.config.velocity_limits, urdf_velocity_limits)

        # pybullet's base pose and velocity are those of the base's inertial frame (its CoM);
        # everything here speaks of the base_link frame, this far from it.
        self._base_com_in_base = np.array(self.client.getDynamicsInfo(self.robot_id, -1)[3])
        # No artificial damping: motor friction is the motor model's job.
        for link in [-1] + list(range(self.client.getNumJoints(self.robot_id))):
            self.client.changeDynamics(self.robot_id, link, linearDamping=0.0, angularDamping=0.0)
        # Switch off the default velocity motors, or TORQUE_CONTROL fights them.
        self.client.setJointMotorControlArray(
            self.robot_id, self.joint_ids, pybullet.VELOCITY_CONTROL,
            targetVelocities=[0.0] * N_JOINTS, forces=[0.0] * N_JOINTS)

    @staticmethod
    def _vector12(value, default):
        if value is None:
            return default.astype(float)
        vector = np.asarray(value, dtype=float)
        if vector.shape != (N_JOINTS,):
            raise ValueError(f"expected {N_JOINTS} values, got shape {vector.shape}")
        return vector

    def _set_initial_state(self):
        cfg = self.config
        rng = np.random.default_rng((_POSE_STREAM, cfg.seed))
        self.initial_offset_xy_m = rng.uniform(-1.0, 1.0, 2) * cfg.initial_position_offset_m
        self.initial_offset_rpy_rad = rng.uniform(-1.0, 1.0, 3) * cfg.initial_attitude_offset_rad
        if cfg.initial_joint_positions is None:
            q0 = nominal_joint_positions()
        else:
            q0 = np.asarray(cfg.initial_joint_positions, dtype=float)
        if q0.shape != (N_JOINTS,):
            raise ValueError(f"initial_joint_positions: expected {N_JOINTS} values")
        self._set_joints(q0)
        if cfg.ground == "plane":
            # Raise the base so that no foot sphere starts inside the ground.
            self._place_base(cfg.initial_base_height)
            lowest_foot_z_m = min(self.client.getAABB(self.robot_id, link)[0][2] for link in self.foot_link_ids)
            self.initial_base_z_m = cfg.initial_base_height + max(0.0, -lowest_foot_z_m) + cfg.drop_clearance
        else:
            base_z_m = self._stand_on_uneven_ground(q0, fit_feet=cfg.initial_joint_positions is None)
            # as on the plane: lift whatever foot is still inside the ground clear, plus the clearance
            deepest_m = min(self._foot_ground_distances_m())
            self.initial_base_z_m = base_z_m + max(0.0, -deepest_m) + cfg.drop_clearance
        self._place_base(self.initial_base_z_m)

    def _set_joints(self, q12):
        for joint_id, q in zip(self.joint_ids, q12):
            self.client.resetJointState(self.robot_id, joint_id, float(q), 0.0)

    def ground_under(self, points_xy_in_world):
        """Ground height (n,), m, and surface normal (n, 3) at each world x-y (n, 2): a ray
        straight down that sees the ground only (pybullet puts static bodies in Bullet's
        StaticFilter group, 2, and the robot's links in group 1)."""
        points_xy = np.atleast_2d(np.asarray(points_xy_in_world, dtype=float))
        ray_from = [[x, y, 100.0] for x, y in points_xy]
        ray_to = [[x, y, -100.0] for x, y in points_xy]
        hits = self.client.rayTestBatch(ray_from, ray_to, collisionFilterMask=2)
        if any(hit[0] != self.ground_id for hit in hits):
            raise RuntimeError("no ground under a queried point (off the heightfield?)")
        return np.array([hit[3][2] for hit in hits]), np.array([hit[4] for hit in hits])

    def _foot_ground_distances_m(self, max_m=0.05):
        """Signed distance of each foot sphere to the ground (4,), m, negative inside it;
        inf for a foot farther than max_m (a small search region keeps the heightfield quick)."""
        distances_m = np.full(N_LEGS, np.inf)
        for leg, link in enumerate(self.foot_link_ids):
            points = self.client.getClosestPoints(
                bodyA=self.robot_id, bodyB=self.ground_id, distance=max_m, linkIndexA=link)
            if points:
                distances_m[leg] = min(point[8] for point in points)  # contactDistance
        return distances_m

    def _stand_on_uneven_ground(self, q0, fit_feet):
        """Level base initial_base_height above the mean ground under the feet; with fit_feet,
        each foot moved vertically (IK) onto its own ground. Returns the base z (m).

        A foot centre touches a facet of normal n at FOOT_RADIUS / n_z above the ground
        under it; one pass of the closest-point distances takes out what that misses (a
        sphere that meets a neighbouring, higher facet first).
        """
        cfg = self.config
        self._place_base(cfg.initial_base_height)
        link_states = self.client.getLinkStates(self.robot_id, self.foot_link_ids, computeForwardKinematics=1)
        feet_xy_in_world = np.array([s[4][:2] for s in link_states])  # worldLinkFramePosition
        ground_z_m, normal_in_world = self.ground_under(feet_xy_in_world)
        touching_centre_z_m = ground_z_m + FOOT_RADIUS / normal_in_world[:, 2]  # per foot
        # on a plane touching_centre_z_m is FOOT_RADIUS: the base goes initial_base_height up
        base_z_m = float(np.mean(touching_centre_z_m)) - FOOT_RADIUS + cfg.initial_base_height
        self._place_base(base_z_m)
        if not fit_feet:
            return base_z_m
        p_feet_in_base = feet_positions_in_base(q0)
        p_feet_in_base[:, 2] += touching_centre_z_m - np.mean(touching_centre_z_m)
        for _ in range(3):
            q12, _ = inverse_kinematics(p_feet_in_base)
            self._set_joints(q12)
            gaps_m = self._foot_ground_distances_m()
            if not np.all(np.isfinite(gaps_m)):
                break  # a base started high: the legs keep the stand
            # the uniform part is the base's height, the legs take out only the rest
            foot_errors_m = gaps_m - np.mean(gaps_m)
            if np.max(np.abs(foot_errors_m)) < 1e-6:
                break
            p_feet_in_base[:, 2] -= foot_errors_m
        return base_z_m

    def _place_base(self, z_m):
        """base_link at z_m above the origin, plus the initial offset (level without one)."""
        quat_xyzw = self.client.getQuaternionFromEuler(self.initial_offset_rpy_rad.tolist())
        R_world_from_base = np.array(self.client.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)
        p_base_m = np.array([*self.initial_offset_xy_m, z_m])
        p_com = p_base_m + R_world_from_base @ self._base_com_in_base
        self.client.resetBasePositionAndOrientation(self.robot_id, p_com.tolist(), list(quat_xyzw))
        self.client.resetBaseVelocity(self.robot_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    def _reset_bookkeeping(self):
        self.t = 0.0
        self.step_count = 0
        self.non_finite_command_count = 0  # entries of torque commands that were NaN or inf
        self._drive_command = DriveCommand.torque(np.zeros(N_JOINTS))
        self._tau_motor = np.zeros(N_JOINTS)
        self._tau_applied = np.zeros(N_JOINTS)
        self._tau_applied_sum = np.zeros(N_JOINTS)
        self._steps_since_read = 0
        self._pushes = []  # [force_world (3,), point_in_base (3,), steps left]
        self._rng = np.random.default_rng(self.config.seed)
        self._read_state()
        self._a_base_in_world = np.zeros(3)  # the IMU's, over the steps up to the last read
        self._v_base_at_read = self._v_base_in_world.copy()

    def _read_joints(self):
        joint_states = pybullet.getJointStates(self.robot_id, self.joint_ids, physicsClientId=self._cid)
        self._q = np.array([s[0] for s in joint_states])
        self._qd = np.array([s[1] for s in joint_states])

    def _read_state(self):
        """Cache the joint and base state after a physics step (one query each)."""
        self._read_joints()
        p, quat = pybullet.getBasePositionAndOrientation(self.robot_id, physicsClientId=self._cid)
        v, omega = pybullet.getBaseVelocity(self.robot_id, physicsClientId=self._cid)
        self._quat_base_xyzw = np.array(quat)
        self._R_world_from_base = np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)
        w = self._omega_base_in_world = np.array(omega)
        r = self._R_world_from_base @ self._base_com_in_base  # base origin -> CoM, world
        self._p_base_in_world = np.array(p) - r
        # v_origin = v_com - omega x r, the cross product written out (np.cross costs 45 us)
        self._v_base_in_world = np.array(v) - np.array(
            [w[1] * r[2] - w[2] * r[1], w[2] * r[0] - w[0] * r[2], w[0] * r[1] - w[1] * r[0]])

    # ----- commands and stepping -----

    def set_joint_command(self, q_d, qd_d, tau_ff, kp, kd):
        """Hold this drive command ((12,) each: rad, rad/s, N m, N m/rad, N m s/rad) until the next
        one; the drives evaluate it at every physics step (module docstring)."""
        arrays = [np.array(a, dtype=float) for a in (q_d, qd_d, tau_ff, kp, kd)]
        for name, a in zip(DriveCommand.__dataclass_fields__, arrays):
            if a.shape != (N_JOINTS,):
                raise ValueError(f"joint command {name}: expected {N_JOINTS} values, got shape {a.shape}")
        self._drive_command = self._sanitized(DriveCommand(*arrays))

    def set_torque_command(self, tau12):
        """Hold this joint torque command (N m, (12,)) until the next one: a drive command with
        zero gains."""
        tau = np.array(tau12, dtype=float)
        if tau.shape != (N_JOINTS,):
            raise ValueError(f"torque command: expected {N_JOINTS} values, got shape {tau.shape}")
        self._drive_command = self._sanitized(DriveCommand.torque(tau))

    def _sanitized(self, command):
        """A joint with any non-finite value in its command gets zero torque (counted)."""
        bad = ~np.all(np.isfinite(np.stack(command.arrays())), axis=0)
        if bad.any():
            self.non_finite_command_count += int(bad.sum())
            for a in command.arrays():
                a[bad] = 0.0
        return command

    def _drive_torque(self):
        """The drives' PD on this step's joint state, clipped to the torque limits."""
        c = self._drive_command
        tau = c.tau_ff + c.kp * (c.q_d - self._q) + c.kd * (c.qd_d - self._qd)
        return np.clip(tau, -self.torque_limits, self.torque_limits)

    def apply_external_force(self, force_world, point_in_base, duration_s):
        """Push the base with force_world (N) at point_in_base (m) for duration_s (at least one step)."""
        steps = max(1, int(round(duration_s / self.dt)))
        self._pushes.append([np.array(force_world, dtype=float), np.array(point_in_base, dtype=float), steps])

    def _motor_torque(self):
        tau_command = self._drive_torque()
        if self.config.motor_delay_s > 0.0:
            alpha = 1.0 - math.exp(-self.dt / self.config.motor_delay_s)
            self._tau_motor = self._tau_motor + alpha * (tau_command - self._tau_motor)
        else:
            self._tau_motor = tau_command
        tau = self._tau_motor.copy()
        pushing_past_limit = (np.abs(self._qd) > self.velocity_limits) & (tau * self._qd > 0.0)
        tau[pushing_past_limit] = 0.0
        return tau - self.config.motor_viscous_friction * self._qd

    def _apply_pushes(self):
        still_active = []
        for push in self._pushes:
            force_world, point_in_base, _ = push
            point_in_world = self._p_base_in_world + self._R_world_from_base @ point_in_base
            self.client.applyExternalForce(
                self.robot_id, -1, force_world.tolist(), point_in_world.tolist(), pybullet.WORLD_FRAME)
            push[2] -= 1
            if push[2] > 0:
                still_active.append(push)
        self._pushes = still_active

    def step(self, n_steps=1):
        """Advance n_steps physics steps with the held drive command.

        The drives need the joint state at every step; the base state is read only where
        something uses it: the last step and while a push acts.
        """
        for i in range(n_steps):
            self._tau_applied = self._motor_torque()
            pybullet.setJointMotorControlArray(self.robot_id, self.joint_ids, pybullet.TORQUE_CONTROL,
                                               forces=self._tau_applied.tolist(), physicsClientId=self._cid)
            self._tau_applied_sum += self._tau_applied
            self._steps_since_read += 1
            self._apply_pushes()
            pybullet.stepSimulation(physicsClientId=self._cid)
            self.step_count += 1
            if i == n_steps - 1 or self._pushes:
                self._read_state()
            else:
                self._read_joints()
        self.t = self.step_count * self.dt

    # ----- outputs -----

    def read_sensors(self) -> SensorReading:
        """Encoders and IMU with the configured noise (drawn anew at each call)."""
        cfg, rng = self.config, self._rng
        q, qd = self._q.copy(), self._qd.copy()
        if cfg.encoder_position_noise_std > 0.0:
            q += cfg.encoder_position_noise_std * rng.standard_normal(N_JOINTS)
        if cfg.encoder_velocity_noise_std > 0.0:
            qd += cfg.encoder_velocity_noise_std * rng.standard_normal(N_JOINTS)

        if self._steps_since_read:  # the mean acceleration since the last read (module docstring)
            self._a_base_in_world = (self._v_base_in_world - self._v_base_at_read) / (self._steps_since_read * self.dt)
            self._v_base_at_read = self._v_base_in_world.copy()
        R_base_from_world = self._R_world_from_base.T
        gyro_in_base = R_base_from_world @ self._omega_base_in_world + np.asarray(cfg.gyro_bias_in_base)
        if cfg.gyro_noise_std > 0.0:
            gyro_in_base += cfg.gyro_noise_std * rng.standard_normal(3)
        accel_in_base = R_base_from_world @ (self._a_base_in_world - self._g_in_world)
        accel_in_base += np.asarray(cfg.accel_bias_in_base)
        if cfg.accel_noise_std > 0.0:
            accel_in_base += cfg.accel_noise_std * rng.standard_normal(3)
        quat_xyzw = self._quat_base_xyzw.copy()
        if cfg.orientation_noise_std > 0.0:
            rotvec_in_base = cfg.orientation_noise_std * rng.standard_normal(3)
            quat_xyzw = quat_multiply_xyzw(quat_xyzw, quat_from_rotation_vector_xyzw(rotvec_in_base))
        if self._steps_since_read:
            tau_mean = self._tau_applied_sum / self._steps_since_read
        else:
            tau_mean = self._tau_applied.copy()
        self._tau_applied_sum = np.zeros(N_JOINTS)
        self._steps_since_read = 0
        return SensorReading(
            t=self.t, q=q, qd=qd, tau_applied=self._tau_applied.copy(), tau_applied_mean=tau_mean,
            imu_quat_xyzw=quat_xyzw,
            imu_gyro_in_base=gyro_in_base, imu_accel_in_base=accel_in_base)

    def _ground_contacts(self):
        return self.client.getContactPoints(bodyA=self.robot_id, bodyB=self.ground_id)

    def base_truth(self):
        """(p_base_in_world, quat_base_xyzw, v_base_in_world, omega_base_in_base) of the last step: the
        part of ground_truth() that costs no contact or link query (copies)."""
        return (self._p_base_in_world.copy(), self._quat_base_xyzw.copy(), self._v_base_in_world.copy(),
                self._R_world_from_base.T @ self._omega_base_in_world)

    def foot_normal_forces(self) -> np.ndarray:
        """(4,) N: each foot's ground contact normal forces of the last physics step, summed."""
        foot_normal_force = np.zeros(N_LEGS)
        for contact in self._ground_contacts():
            leg = self._leg_of_foot_link.get(contact[3])  # linkIndexA
            if leg is not None:
                foot_normal_force[leg] += contact[9]  # normalForce
        return foot_normal_force

    def ground_truth(self) -> GroundTruth:
        foot_normal_force = self.foot_normal_forces()
        link_states = self.client.getLinkStates(self.robot_id, self.foot_link_ids, computeForwardKinematics=1)
        p_feet_in_world = np.array([s[4] for s in link_states])  # worldLinkFramePosition
        return GroundTruth(
            t=self.t,
            p_base_in_world=self._p_base_in_world.copy(),
            quat_base_xyzw=self._quat_base_xyzw.copy(),
            v_base_in_world=self._v_base_in_world.copy(),
            omega_base_in_world=self._omega_base_in_world.copy(),
            omega_base_in_base=self._R_world_from_base.T @ self._omega_base_in_world,
            q=self._q.copy(),
            qd=self._qd.copy(),
            foot_normal_force=foot_normal_force,
            p_feet_in_world=p_feet_in_world,
        )

    def fell(self) -> bool:
        """Base below 0.12 m, tilted more than 60 deg, or touching the ground."""
        if self._p_base_in_world[2] < FALL_BASE_HEIGHT_M:
            return True
        tilt_rad = math.acos(min(1.0, max(-1.0, self._R_world_from_base[2, 2])))
        if tilt_rad > FALL_TILT_RAD:
            return True
        base_contacts = self.client.getContactPoints(
            bodyA=self.robot_id, bodyB=self.ground_id, linkIndexA=-1)
        return len(base_contacts) > 0

    # ----- lifetime -----

    def reset(self):
        """Back to the state at construction: the initial stand at rest, t = 0, seed re-applied."""
        self._build_world()

    def close(self):
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close()
