"""The robot's URDF as a pinocchio model (free-flyer root): masses, limits, kinematics.

pinocchio orders the leg joints by its own traversal (LF, LH, RF, RH); every
12-vector here is in legs.JOINT_NAMES order (LF, RF, RH, LH) and mapped by name.
Quaternions are (x, y, z, w), as pinocchio's free-flyer configuration.
"""
import numpy as np
import pinocchio as pin

from quad_stability.legs import FOOT_NAMES, JOINT_NAMES, N_LEGS, leg_slice
from quad_stability.paths import default_urdf_path


class RobotModel:
    """pinocchio model built once, with one data reused by every query."""

    def __init__(self, model):
        self.model = model
        self.data = model.createData()
        self.joint_ids = joint_ids = [model.getJointId(name) for name in JOINT_NAMES]
        missing = [n for n, j in zip(JOINT_NAMES, joint_ids) if j >= model.njoints]
        if missing:
            raise ValueError(f"URDF lacks joints {missing}")
        # our joint k -> its index in pinocchio's q and v
        self.q_index = np.array([model.joints[j].idx_q for j in joint_ids])
        self.v_index = np.array([model.joints[j].idx_v for j in joint_ids])
        self.foot_frame_ids = [model.getFrameId(name) for name in FOOT_NAMES]
        root_id = model.getJointId("root_joint")

        self.mass = float(pin.computeTotalMass(model))  # kg
        self.base_mass = float(model.inertias[root_id].mass)  # kg
        self.joint_lower = model.lowerPositionLimit[self.q_index].copy()  # rad
        self.joint_upper = model.upperPositionLimit[self.q_index].copy()  # rad
        self.effort_limit = model.effortLimit[self.v_index].copy()  # N m
        self.velocity_limit = model.velocityLimit[self.v_index].copy()  # rad/s

    @classmethod
    def load(cls, urdf_path=None):
        path = urdf_path or default_urdf_path()
        return cls(pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer()))

    def to_pinocchio_q(self, p_base_in_world, quat_xyzw, q12):
        """Free-flyer configuration [p_base_in_world, quat (x, y, z, w), joints in pinocchio order]."""
        q = np.zeros(self.model.nq)
        q[0:3] = p_base_in_world
        quat = np.asarray(quat_xyzw, dtype=float)
        q[3:7] = quat / np.linalg.norm(quat)
        q[self.q_index] = q12
        return q

    def _q_base_at_identity(self, q12):
        return self.to_pinocchio_q(np.zeros(3), (0.0, 0.0, 0.0, 1.0), q12)

    def feet_positions_in_base(self, q12):
        """(4, 3) feet positions in the base frame (m), rows in LEG_NAMES order."""
        pin.framesForwardKinematics(self.model, self.data, self._q_base_at_identity(q12))
        return np.array([self.data.oMf[f].translation for f in self.foot_frame_ids])

    def feet_positions_in_world(self, p_base_in_world, quat_xyzw, q12):
        """(4, 3) feet positions in the world frame (m) for a base pose."""
        q = self.to_pinocchio_q(p_base_in_world, quat_xyzw, q12)
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMf[f].translation for f in self.foot_frame_ids])

    def feet_jacobians_in_base(self, q12):
        """(4, 3, 3) per-leg blocks d p_foot_i / d q_leg_i in the base frame (m/rad)."""
        q = self._q_base_at_identity(q12)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        jacobians = np.zeros((N_LEGS, 3, 3))
        for i, f in enumerate(self.foot_frame_ids):
            J = pin.getFrameJacobian(self.model, self.data, f, pin.LOCAL_WORLD_ALIGNED)
            jacobians[i] = J[:3, self.v_index[leg_slice(i)]]
        return jacobians

    def link_transforms(self, q12, link_pairs):
        """Each (parent, child) URDF link pair's transform at joints q12: ((n, 3) translations (m),
        (n, 4) quaternions x, y, z, w), the child link's frame in the parent's."""
        pin.framesForwardKinematics(self.model, self.data, self._q_base_at_identity(q12))
        placements = [self.data.oMf[self._body_frame(parent)].actInv(self.data.oMf[self._body_frame(child)])
                      for parent, child in link_pairs]
        return (np.array([M.translation for M in placements]),
                np.array([pin.Quaternion(M.rotation).coeffs() for M in placements]))

    def joint_transforms(self, q12):
        """Each leg joint's (JOINT_NAMES order) child link in its parent link at joints q12, as
        link_transforms; cheaper (a URDF joint's frame is its child link's, so this is pinocchio's
        placement of the joint in its parent joint)."""
        pin.forwardKinematics(self.model, self.data, self._q_base_at_identity(q12))
        placements = [self.data.liMi[j] for j in self.joint_ids]
        return (np.array([M.translation for M in placements]),
                np.array([pin.Quaternion(M.rotation).coeffs() for M in placements]))

    def _body_frame(self, link):
        frame = self.model.getFrameId(link, pin.BODY)
        if frame >= self.model.nframes:
            raise ValueError(f"URDF has no link {link!r}")
        return frame

    def com_in_base(self, q12):
        """Whole-robot centre of mass in the base frame (m)."""
        return pin.centerOfMass(self.model, self.data, self._q_base_at_identity(q12)).copy()

    def composite_inertia_in_base(self, q12):
        """Whole-robot rotational inertia about its CoM, base axes (kg m^2), from CCRBA."""
        q = self._q_base_at_identity(q12)
        pin.ccrba(self.model, self.data, q, np.zeros(self.model.nv))
        return self.data.Ig.inertia.copy()  # Ig: centroidal inertia, world axes = base axes here
