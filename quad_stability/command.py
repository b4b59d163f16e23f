"""The velocity command as the planner uses it: checked, clamped, ramped, timed out.

/cmd_vel's linear.x, linear.y (m/s, base frame) and angular.z (rad/s) are used.
A non-finite command is dropped; values beyond the limits are clamped; the
used command moves towards the latest one at bounded acceleration, and after
`timeout_s` without a command it ramps to zero (the robot comes to a stand).
The limits can change while a command holds (each gait has its own: a walk's
are smaller than a trot's); the command as sent is kept, so after a switch to
larger limits it is no longer clamped to the smaller ones.
"""
import numpy as np


class CommandFilter:
    def __init__(self, max_vx, max_vy, max_wz, max_linear_accel, max_yaw_accel, timeout_s):
        self.requested = np.zeros(3)  # the latest finite command as sent
        self.target = np.zeros(3)  # it, clamped to the limits
        self.set_limits(max_vx, max_vy, max_wz, max_linear_accel, max_yaw_accel, timeout_s)
        self.current = np.zeros(3)
        self.t_last_command = None
        self.t_prev = None

    @staticmethod
    def limits_from_params(p: dict) -> tuple:
        """The limits of com_planner's parameters, in set_limits' order."""
        return p["max_vx"], p["max_vy"], p["max_wz"], p["max_linear_accel"], p["max_yaw_accel"], p["cmd_timeout_s"]

    @classmethod
    def from_params(cls, p: dict) -> "CommandFilter":
        return cls(*cls.limits_from_params(p))

    def set_limits(self, max_vx, max_vy, max_wz, max_linear_accel, max_yaw_accel, timeout_s) -> None:
        """The limits (also new ones at run time: the latest command is clamped to them)."""
        self.limits = np.array([max_vx, max_vy, max_wz], float)
        self.accel = np.array([max_linear_accel, max_linear_accel, max_yaw_accel], float)
        self.timeout_s = float(timeout_s)
        self.target = np.clip(self.requested, -self.limits, self.limits)

    def configure(self, p: dict) -> None:
        """The limits of com_planner's parameters (those of the running gait, params.for_gait)."""
        self.set_limits(*self.limits_from_params(p))

    def set(self, t: float, vx: float, vy: float, wz: float) -> str:
        """Takes a new command at time t; returns '' or why it was changed or dropped."""
        raw = np.array([vx, vy, wz], float)
        if not np.all(np.isfinite(raw)):
            return "non-finite command dropped"
        self.requested = raw
        self.target = np.clip(raw, -self.limits, self.limits)
        self.t_last_command = t
        return "clamped to the limits" if np.any(self.target != raw) else ""

    def timed_out(self, t: float) -> bool:
        return self.t_last_command is None or t - self.t_last_command > self.timeout_s

    def update(self, t: float, standing: bool = False) -> np.ndarray:
        """The command to use at t: (vx, vy, wz), ramped towards the target; towards zero
        after a timeout or while the robot stands (a gait switch), so that the next gait
        starts from rest and speeds up at the ramp's rate."""
        target = np.zeros(3) if standing or self.timed_out(t) else self.target
        dt = 0.0 if self.t_prev is None else max(t - self.t_prev, 0.0)
        self.t_prev = t
        step = self.accel * dt
        gap = target - self.current
        # Within one step the target is taken as it is: current + (target - current) can be
        # 1 ulp past it, and so past the limit. A partial step never passes the limit either.
        self.current = np.where(np.abs(gap) <= step, target,
                                np.clip(self.current + np.clip(gap, -step, step), -self.limits, self.limits))
        return self.current.copy()

    @property
    def is_zero(self) -> bool:
        return bool(np.all(np.abs(self.current) < 1e-9))
