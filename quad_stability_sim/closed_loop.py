"""The whole controller and the simulator in one loop, without ROS.

Per control tick it runs exactly what the nodes run, with the same timing: the
controller's command of tick k from the sensors of tick k and the estimate and plan
of tick k-1 carried forward (of tick 0 at the first ticks), the estimator and planner
computing tick k for the next one, and the drives closing the joint PD at every
physics step. So it is the quick way to tune and to check the physics. The ROS path
is quad_stability_sim.launcher / stack. Per-gait values (params.for_gait) are taken as
the nodes take them: the gait named from the scheduler's /gait/state arrays
(gait_scheduler.gait_name), the planner's and the controller's set before the tick.
"""
import numpy as np

from quad_stability.command import CommandFilter
from quad_stability.controller import GrfController, Reference, base_state_carried_forward
from quad_stability.estimator import LegOdometry, trusted_stance_legs
from quad_stability.gait_scheduler import GaitScheduler, gait_name, patterns_from_params
from quad_stability.metrics import feet_support_triangle
from quad_stability.params import GAITS, GaitValues, for_gait, load_yaml, resolve
from quad_stability.rotations import quat_to_rotation, rotation_to_rpy
from quad_stability.state_machine import LocomotionPlanner
from quad_stability_sim.pybullet_backend import PybulletBackend, SimConfig


def node_params(params_file=None, overrides=None) -> dict:
    """{node: checked parameters} from a params file (or the defaults) and per-node overrides."""
    overrides = overrides or {}
    out = {}
    for node in ("gait_scheduler", "com_planner", "state_estimator", "grf_controller", "pybullet_sim"):
        values = load_yaml(params_file, node) if params_file else {}
        values.update(overrides.get(node, {}))
        out[node] = resolve(node, values)
    return out


class ClosedLoop:
    def __init__(self, params_file=None, overrides=None, sim_config: SimConfig | None = None):
        self.p = node_params(params_file, overrides)
        self.sim = PybulletBackend(sim_config or SimConfig.from_params(self.p["pybullet_sim"]))
        pg, pp, pe = self.p["gait_scheduler"], self.p["com_planner"], self.p["state_estimator"]
        self.patterns = patterns_from_params(pg)
        self.scheduler = GaitScheduler(self.patterns, pg["gait"], switch_stand_s=pg["switch_stand_s"])
        self.estimator = LegOdometry.from_params(pe)
        self.command = CommandFilter.from_params(pp)
        self.planner = LocomotionPlanner.from_params(pp)
        self.planner_values = GaitValues(pp)  # the plain values until a walk or trot runs
        self.controller_values = GaitValues(self.p["grf_controller"])
        for g in GAITS:  # a bad set of either gait fails here, as the node fails at start-up
            if for_gait(self.p["grf_controller"], g) != self.p["grf_controller"]:
                GrfController(for_gait(self.p["grf_controller"], g), self.sim.torque_limits)
        self.controller = GrfController(self.p["grf_controller"], self.sim.torque_limits)
        self.control_dt = 1.0 / pg["control_rate_hz"]
        self.steps_per_tick = int(round(self.control_dt / self.sim.dt))
        self.t = 0.0
        self.gait = pg["gait"]
        self.previous = None  # (t, estimated position, velocity, reference) of the last tick

    def tick(self):
        t = self.t
        s = self.sim.read_sensors()
        self.scheduler.request("stand" if self.command.timed_out(t) else self.gait)
        gait = self.scheduler.update(t)
        name = gait_name(*self.scheduler.wire(gait))
        values = self.planner_values.select(name)
        if values is not None:  # another gait runs, with other values (the nodes: the same)
            self.planner.configure(values)
            self.command.configure(values)
        values = self.controller_values.select(name)
        if values is not None:
            self.controller = GrfController(values, self.sim.torque_limits)
        est = self.estimator.update(t, s.q, s.qd, s.imu_quat_xyzw, s.imu_gyro_in_base, gait.contact,
                                    accel_in_base=s.imu_accel_in_base, trusted=trusted_stance_legs(gait))
        v_cmd = self.command.update(t, standing=gait.next_swing_leg < 0)
        plan = self.planner.update(t, est.p_com_in_world, est.v_com_in_world, est.rpy[2], est.p_feet_in_world,
                                   v_cmd, gait=gait)
        ref_now = Reference(plan.p_com_d, plan.v_com_d, plan.yaw_d, plan.yaw_rate_d, plan.p_feet_d, plan.v_feet_d)
        if self.previous is None:  # the first tick uses its own estimate and plan, as the node does
            self.previous = (t, est.p_com_in_world, est.v_com_in_world, ref_now)
        t_prev, p_prev, v_prev, ref_prev = self.previous
        base = base_state_carried_forward(p_prev, v_prev, quat_to_rotation(s.imu_quat_xyzw), s.imu_gyro_in_base,
                                          t - t_prev)
        out = self.controller.compute(base, s.q, s.qd, gait.contact, ref_prev.carried_forward(t - t_prev))
        self.previous = (t, est.p_com_in_world, est.v_com_in_world, ref_now)
        self.sim.set_joint_command(out.q_d, out.qd_d, out.tau_ff, out.kp, out.kd)
        self.sim.step(self.steps_per_tick)
        self.t = round((t + self.control_dt) * 1e9) / 1e9
        return est, plan, out

    def add_metrics(self, acc, est, plan, out):
        """The tick just run into a metrics.MetricsAccumulator, from the simulator's truth as
        quad-stability-report takes it from a bag: the planner's triangle and the swing legs'
        planned footholds (the estimator's frame) carried into the world by this tick's estimation
        error; the contact normal forces of the tick's last physics step; the QP's forces. The
        foothold is the one planned at this tick (report.py, from a bag: the last one planned, at
        touch-down; the same with foothold_update lift_off). Torque: Eq. 24 at the tick's start."""
        truth = self.sim.ground_truth()
        R = quat_to_rotation(truth.quat_base_xyzw)
        M = R @ quat_to_rotation(est.quat_xyzw).T

        def to_world(x):
            return (np.asarray(x, float) - est.p_com_in_world) @ M.T + truth.p_base_in_world

        tri_xyz = np.column_stack([plan.triangle, np.full(3, est.p_com_in_world[2])])  # z drops out
        feet_tri = feet_support_triangle(plan.gait, truth.p_feet_in_world, to_world(plan.footholds))
        acc.add(truth.t, truth.p_base_in_world[:2], to_world(tri_xyz)[:, :2], truth.p_feet_in_world,
                plan.contact, out.tau, truth.qd, out.f_world[:, 2], rotation_to_rpy(R),
                np.array([0.0, 0.0, plan.yaw_d]), truth.v_base_in_world, plan.v_com_d, out.qp.ok,
                out.qp.solve_time_us, feet_triangle=feet_tri, fz_realized=truth.foot_normal_force,
                f_world=out.f_world)

    def close(self):
        self.sim.close()
