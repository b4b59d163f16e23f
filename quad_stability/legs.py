"""Leg order, joint names and the robot's geometry (paper Table 1).

Leg order everywhere is LF, RF, RH, LH (the paper's i = 1..4). A joint vector q
of length 12 is leg-major: [LF_HAA, LF_HFE, LF_KFE, RF_HAA, ...].

Quaternions in this package are (x, y, z, w), as in ROS, pybullet and
pinocchio's coeffs().
"""
from dataclasses import dataclass

import numpy as np

LEG_NAMES = ("LF", "RF", "RH", "LH")
JOINT_SUFFIXES = ("HAA", "HFE", "KFE")
JOINT_NAMES = tuple(f"{leg}_{j}" for leg in LEG_NAMES for j in JOINT_SUFFIXES)
FOOT_NAMES = tuple(f"{leg}_FOOT" for leg in LEG_NAMES)
N_LEGS = 4
N_JOINTS = 12
# Foot sphere radius (m). Foot positions are sphere centres: on flat ground at
# height h a stance foot's centre is at h + FOOT_RADIUS.
FOOT_RADIUS = 0.02

# Sign of each leg's hip offset: +1 front / -1 hind (x), +1 left / -1 right (y).
# Eq. 10 as printed assigns alpha to legs 1,4 and beta to legs 1,2; with the
# leg order LF, RF, RH, LH that would put LH's hip in front and RF's on the
# left, so the printed alpha/beta are swapped: x uses SIGN_X, y uses SIGN_Y.
SIGN_X = np.array([1.0, 1.0, -1.0, -1.0])
SIGN_Y = np.array([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class LegGeometry:
    """Table 1 lengths in metres (MIT Mini Cheetah leg geometry)."""

    l1: float = 0.049  # HAA axis lateral offset from the base centre
    l2: float = 0.190  # HAA axis longitudinal offset from the base centre
    l3: float = 0.062  # HFE axis lateral offset from the HAA axis
    l4: float = 0.209  # thigh: HFE to KFE
    l5: float = 0.195  # shank: KFE to foot contact point

    def hip_in_base(self, leg: int) -> np.ndarray:
        """HAA axis origin of `leg` in the base frame (m)."""
        return np.array([SIGN_X[leg] * self.l2, SIGN_Y[leg] * self.l1, 0.0])

    def nominal_foot_in_base(self, leg: int, height: float) -> np.ndarray:
        """Foot (centre) straight under the HFE axis at `height` below the base centre."""
        return np.array([SIGN_X[leg] * self.l2, SIGN_Y[leg] * (self.l1 + self.l3), -height])


def leg_slice(leg: int) -> slice:
    """Indices of `leg`'s three joints in a 12-vector."""
    return slice(3 * leg, 3 * leg + 3)
