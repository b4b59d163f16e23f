"""Every node's parameters in one typed place: name, default, meaning, allowed range.

The defaults are the paper's (Tables 1 and 2) where it gives a value; the rest
are chosen here, each with its reason in `config/paper.yaml`. The ROS nodes
declare these (nodes/common.py); the ROS-free tools read the same YAML files
with `load_yaml` and check them with `resolve`, so a value means the same thing
on both paths.

Per gait: a CoM-planning or QP parameter marked `per_gait` (say `raibert_k`) also
takes a walk value and a trot value, `walk.raibert_k` and `trot.raibert_k` (in a
params file a nested `walk:` / `trot:` block under ros__parameters), each unset
unless given; the plain `raibert_k` is the value of a gait whose own is unset and
of the stand. `for_gait` gives the values a gait runs with; `GaitValues` is what
the nodes and the ROS-free loop use to follow the running gait (its name comes from
/gait/state: gait_scheduler.gait_name).
"""
from dataclasses import dataclass, replace
from typing import Any

import yaml


class ParameterError(ValueError):
    """A parameter value outside its allowed range or of the wrong type."""


# How a change through the parameter services (`quad-stability-param set`, `ros2 param set`)
# takes effect while the node runs (nodes/common.py ParameterNode applies it between ticks):
READ_ONLY = "read-only"  # refused: the node is built from it at start-up (rates, mass, the model, the world)
NEXT_TICK = "next tick"  # from the next control tick on (a value used at a lift-off or support change: at the next one)
NEXT_CYCLE = "next gait cycle"  # at the running gait's next cycle boundary, so the schedule does not jump
AFTER_STAND = "after a stand"  # at the next touch-down the robot stands settle time, then steps with it
LIVE = (READ_ONLY, NEXT_TICK, NEXT_CYCLE, AFTER_STAND)


@dataclass(frozen=True)
class Param:
    name: str
    default: Any  # bool, int, float, str or a list of floats
    description: str
    low: float | None = None  # inclusive bounds for numbers (each element of a list)
    high: float | None = None
    choices: tuple = ()
    length: int | None = None  # required length of a list
    live: str = READ_ONLY  # how a change at run time takes effect (LIVE); what is not marked is refused
    per_gait: bool = False  # also has walk. and trot. forms (GAITS)
    gait: str = ""  # of a walk. or trot. form: its gait (unset by default: the plain parameter's value)

    def allowed(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        parts = []
        if self.length is not None:
            parts.append(f"{self.length} numbers")
        if self.low is not None or self.high is not None:
            lo = "-inf" if self.low is None else f"{self.low:g}"
            hi = "inf" if self.high is None else f"{self.high:g}"
            parts.append(f"each in [{lo}, {hi}]" if self.length else f"in [{lo}, {hi}]")
        return ", ".join(parts) or type(self.default).__name__

    def check(self, value: Any, node: str = "") -> Any:
        """The value converted to the parameter's type, or ParameterError naming it."""
        where = f"{node}: " if node else ""
        bad = ParameterError(f"{where}parameter '{self.name}' = {value!r} is invalid: allowed {self.allowed()}")
        d = self.default
        if isinstance(d, bool):
            if not isinstance(value, bool):
                raise bad
            return value
        if isinstance(d, str):
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise bad
            return value
        if isinstance(d, (list, tuple)):
            if not isinstance(value, (list, tuple)) or (self.length is not None and len(value) != self.length):
                raise bad
            items = [self._number(v, float, bad) for v in value]
            return items
        return self._number(value, type(d), bad)

    def _number(self, value, kind, bad):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        if kind is int and not float(value).is_integer():
            raise bad
        value = kind(value)
        if value != value or (self.low is not None and value < self.low) or (self.high is not None and value > self.high):
            raise bad  # NaN fails here too
        return value


def P(name, default, description, low=None, high=None, choices=(), length=None, live=READ_ONLY, per_gait=False):
    if live not in LIVE:
        raise ValueError(f"parameter {name}: live must be one of {LIVE}, got {live!r}")
    if per_gait and live == READ_ONLY:
        raise ValueError(f"parameter {name}: a per-gait parameter changes at a gait switch, so it cannot be read-only")
    return Param(name, default, description, low, high, tuple(choices), length, live, per_gait)


# The stepping gaits whose parameters can differ: a per_gait parameter x also takes walk.x and
# trot.x. Not per gait: the scheme (the condition an experiment compares; a CoM plan does not
# carry over from scheme 'none') and body_height_m (the base would rise or fall in the stand
# between two gaits: the height reference is not smoothed).
GAITS = ("walk", "trot")


CONTROL_RATE = P("control_rate_hz", 500.0, "Control loop rate: one command per sensor tick (Hz).", 50.0, 2000.0)

# The gait timing, shared (the '/**' section of a params file) by the gait scheduler, which
# runs it, and the CoM planner, which checks the asynchronous scheme against it.
GAIT_TIMING = (
    P("walk_period_s", 1.0, "Walk cycle time T (s), Sec. 3.1.", 0.2, 5.0, live=NEXT_CYCLE),
    P("walk_duty", 0.75, "Walk duty factor: stance share of the cycle.", 0.5, 0.95, live=AFTER_STAND),
    P("trot_period_s", 0.5, "Trot cycle time (s).", 0.2, 5.0, live=NEXT_CYCLE),
    P("trot_duty", 0.5, "Trot duty factor.", 0.3, 0.9, live=AFTER_STAND),
)
CMD_TIMEOUT = P("cmd_timeout_s", 0.5, "Without a /cmd_vel for this long the robot ramps down and stands (s).",
                0.05, 60.0, live=NEXT_TICK)
# The estimator and the planner sample the newest /joint_states (a lost or late one does
# not stall the tick); an older one than this is not used.
JOINT_STATES_MAX_AGE = P("joint_states_max_age_s", 0.05, "Newest /joint_states older than this (sim time) is "
                         "not used: the tick waits (s).", 0.001, 10.0, live=NEXT_TICK)

# Rate of tf, of sim time: the state publisher's leg joints, the estimator's odom -> base_link and
# the simulator's world -> base_link_truth (set it for all three in a params file's '/**').
TF_RATE = P("tf_rate_hz", 50.0, "Rate of tf (Hz, sim time): the first tick of each period is published "
            "(state_publisher: the leg joints; state_estimator: odom -> base_link; pybullet_sim: "
            "world -> base_link_truth).", 1.0, 1000.0)

# The estimator, planner and controller: how a tick's inputs are taken (the launcher sets it
# from --mode).
NEWEST_INPUTS = P("newest_inputs", False, "Real time: only the newest sensor sample is taken (a backlog is "
                  "dropped) and the controller uses the newest estimate and plan, carried forward by their age; "
                  "false (lockstep): every tick, with the estimate and plan of exactly the tick before.")

# Plausibility limits on what the GRF controller feeds the QP (controller.py). An estimate
# or reference gone wrong (a huge but finite velocity, say) would otherwise ask ProxQP for a
# wrench of 1e8 N, which it cannot solve to its tolerance in double precision (grf_qp.py).
# Each limit is well above the largest error of the closed-loop runs that did not fall (walk
# 0.1 m/s, trot 0.4 m/s, turning and reversing trot, a 10 N s lateral push in the trot,
# tuned.yaml: 0.21 m, 0.95 m/s, 0.63 rad, 2.7 rad/s), so it acts only on a falling robot or
# on bad data. The errors are limited in norm (the direction is kept), the angles per axis.
MAX_COM_POSITION_ERROR_M = 0.5  # about the body height: a larger error is no plan to follow
MAX_COM_VELOCITY_ERROR_M_S = 3.0  # the top speed (0.6 m/s) plus a fall from the body height (2.4 m/s)
MAX_ORIENTATION_ERROR_RAD = 1.0  # per roll, pitch, yaw: Eq. 15's small-angle reading means little beyond
MAX_ANGULAR_VELOCITY_ERROR_RAD_S = 10.0  # 4x the most seen while not falling
# The desired wrench (Eq. 16 right side) is limited to what the feet could give: each force
# component to N_LEGS * fz_max_N, each moment to that times this lever arm (more than the
# CoM -> foot distance at the legs' full reach, about 0.6 m).
MAX_FOOT_LEVER_ARM_M = 1.0

GAIT_SCHEDULER = (
    CONTROL_RATE,
    P("gait", "walk", "Gait pattern; changing it at run time passes through a stand.", choices=("walk", "trot", "stand"), live=AFTER_STAND),
    *GAIT_TIMING,
    CMD_TIMEOUT,
    P("switch_stand_s", 0.6, "Four-leg stand between two stepping gaits, or after a stop, before the next "
      "gait steps (s): the CoM loop's settling time (kp_com 50, kd_com 10: about 0.6 s), so the next gait "
      "starts from rest. (The stand the robot starts in lasts 0.3 s.)", 0.1, 5.0, live=NEXT_TICK),
)

COM_PLANNER = (
    CONTROL_RATE,
    NEWEST_INPUTS,
    P("scheme", "synchronous", "CoM-swing cooperation: the paper's synchronous, asynchronous (Fig. 4a) or none (baseline).",
      choices=("synchronous", "asynchronous", "none")),
    *GAIT_TIMING,
    P("stability_margin_m", 0.05, "Stability margin d of Eq. 4 (m), Table 2.", 0.0, 0.2, live=NEXT_TICK, per_gait=True),
    P("com_boundary_velocity", "zero", "CoM quintic end velocities: zero (Sec. 3.3.2) or the command.",
      choices=("zero", "command"), live=NEXT_TICK, per_gait=True),
    P("com_target_rule", "paper", "CoM target: paper (Eq. 3-7) or nearest (the point d inside the triangle "
      "nearest to the commanded path).", choices=("paper", "nearest"), live=NEXT_TICK, per_gait=True),
    P("foothold_update", "lift_off", "Swing footholds (Eq. 2): lift_off (once, Sec. 3.3.3) or every_tick (again "
      "each tick of the swing, with the newest command and velocity, and the CoM target with them).", choices=("lift_off", "every_tick"), live=NEXT_TICK, per_gait=True),
    P("raibert_k", 0.1, "Velocity-error gain k of Eq. 2 (s).", 0.0, 1.0, live=NEXT_TICK, per_gait=True),
    P("step_height_m", 0.06, "Swing apex height H_sw above the higher end point (m).", 0.0, 0.2, live=NEXT_TICK, per_gait=True),
    P("body_height_m", 0.315, "Desired base height H_d (m), Table 2.", 0.15, 0.40, live=NEXT_TICK),
    P("max_vx", 0.6, "|linear.x| limit of /cmd_vel (m/s).", 0.0, 2.0, live=NEXT_TICK, per_gait=True),
    P("max_vy", 0.4, "|linear.y| limit of /cmd_vel (m/s).", 0.0, 2.0, live=NEXT_TICK, per_gait=True),
    P("max_wz", 0.8, "|angular.z| limit of /cmd_vel (rad/s).", 0.0, 4.0, live=NEXT_TICK, per_gait=True),
    P("max_linear_accel", 1.0, "Ramp limit on the commanded linear velocity (m/s^2).", 0.01, 20.0, live=NEXT_TICK),
    P("max_yaw_accel", 2.0, "Ramp limit on the commanded yaw rate (rad/s^2).", 0.01, 50.0, live=NEXT_TICK),
    CMD_TIMEOUT,
    JOINT_STATES_MAX_AGE,
    P("marker_rate_hz", 50.0, "Rate of /plan/support_triangle (Hz; a whole divisor of the control rate); "
      "0: none.", 0.0, 500.0, live=NEXT_TICK),
)

STATE_ESTIMATOR = (
    CONTROL_RATE,
    NEWEST_INPUTS,
    JOINT_STATES_MAX_AGE,
    P("lowpass_cutoff_hz", 30.0, "Cut-off of the first-order low-pass on the leg-odometry velocity (Hz).", 0.5, 250.0, live=NEXT_TICK),
    P("initial_height_m", 0.315, "Base height at start-up (m).", 0.05, 1.0),
    TF_RATE,
)

GRF_CONTROLLER = (
    CONTROL_RATE,
    NEWEST_INPUTS,
    P("mass_kg", 10.5, "Robot mass m (kg), Table 1.", 0.1, 200.0),
    P("inertia_diag", [0.31, 1.09, 1.12], "Base inertia I_G about the CoM, base frame (kg m^2), Table 2.", 1e-4, 100.0, length=3),
    P("friction_mu", 0.6, "Friction coefficient mu of Eq. 22, Table 2.", 0.05, 2.0, live=NEXT_TICK, per_gait=True),
    P("kp_com", [50.0, 50.0, 50.0], "CoM position gain k_pa of Eq. 15 (1/s^2), Table 2.", 0.0, 5000.0, length=3, live=NEXT_TICK, per_gait=True),
    P("kd_com", [10.0, 10.0, 10.0], "CoM velocity gain k_da of Eq. 15 (1/s), Table 2.", 0.0, 500.0, length=3, live=NEXT_TICK, per_gait=True),
    P("kp_base", [50.0, 50.0, 50.0], "Orientation gain k_pb of Eq. 15 (1/s^2), Table 2.", 0.0, 5000.0, length=3, live=NEXT_TICK, per_gait=True),
    P("kd_base", [10.0, 10.0, 10.0], "Angular-velocity gain k_db of Eq. 15 (1/s), Table 2.", 0.0, 500.0, length=3, live=NEXT_TICK, per_gait=True),
    P("kp_swing", [100.0, 100.0, 100.0], "Swing joint stiffness k_p(high), HAA HFE KFE (N m/rad), Table 2.", 0.0, 1000.0, length=3, live=NEXT_TICK, per_gait=True),
    P("kd_swing", [12.0, 10.0, 7.0], "Swing joint damping k_d(high) (N m s/rad), Table 2.", 0.0, 100.0, length=3, live=NEXT_TICK, per_gait=True),
    P("kp_stance", [10.0, 10.0, 10.0], "Stance joint stiffness k_p(low) (N m/rad), Table 2.", 0.0, 1000.0, length=3, live=NEXT_TICK, per_gait=True),
    P("kd_stance", [5.0, 4.5, 3.0], "Stance joint damping k_d(low) (N m s/rad), Table 2.", 0.0, 100.0, length=3, live=NEXT_TICK, per_gait=True),
    P("qp_S", [5.0, 5.0, 10.0, 10.0, 10.0, 10.0], "Wrench-error weight S of Eq. 17, Table 2.", 1e-6, 1e6, length=6, live=NEXT_TICK, per_gait=True),
    P("qp_W_leg", [0.5, 0.5, 0.2], "Force weight W of Eq. 17 per leg (x, y, z), Table 2.", 0.0, 1e6, length=3, live=NEXT_TICK, per_gait=True),
    P("qp_delta", 10.0, "Weight delta of the energy term delta f^T W f, Table 2.", 0.0, 1e6, live=NEXT_TICK, per_gait=True),
    P("eco", True, "Energy-consumption optimisation: keep the delta f^T W f term of Eq. 17.", live=NEXT_TICK, per_gait=True),
    # Warm-started tick after tick in a 10 s closed-loop walk at 0.2 m/s (docs/paper-notes.md): with the
    # experiments' sensor noise 3e-5 missed 6 of 5000 ticks, 5e-5 3, 1e-4 none (3 seeds); without noise,
    # since the estimator's IMU and stance-edge terms, 3e-5 missed 1 of 5000, 5e-5 none. The lower bound
    # is the smallest value that missed no tick in either.
    P("qp_regularization", 1e-4, "Diagonal added to H without the energy term (eco off, or delta = 0: H singular): the smallest "
      "that lets ProxQP solve every tick within its iteration bound.", 1e-4, 1e-2, live=NEXT_TICK, per_gait=True),
    P("fz_min_N", 1.0, "Lower bound on a stance foot's normal force (N), Eq. 21.", 0.0, 100.0, live=NEXT_TICK, per_gait=True),
    P("fz_max_N", 150.0, "Upper bound on a stance foot's normal force (N), Eq. 21.", 1.0, 2000.0, live=NEXT_TICK, per_gait=True),
    P("sensor_timeout_s", 0.05, "Sensor data older than this (sim time) puts the controller in safe mode (s).", 0.001, 10.0, live=NEXT_TICK),
    P("safe_mode_kd", 1.0, "Joint damping in safe mode (N m s/rad).", 0.0, 50.0, live=NEXT_TICK),
    P("stall_timeout_s", 0.5, "No input at all for this long (wall time): the simulator or the drivers stalled; "
      "the watchdog trips (s).", 0.01, 60.0, live=NEXT_TICK),
)

STATE_PUBLISHER = (
    TF_RATE,
)

SIMULATOR = (
    CONTROL_RATE,
    P("mode", "lockstep", "lockstep: step when the command for the tick arrived; realtime: step on a wall timer.",
      choices=("lockstep", "realtime")),
    P("physics_rate_hz", 4000.0, "Physics step rate (Hz): the drives close their PD at every step "
      "(docs/motor-drives.md).", 100.0, 20000.0),
    P("lockstep_timeout_s", 1.0, "Wall time to wait for a command in lockstep before counting a missed deadline (s).", 0.001, 60.0, live=NEXT_TICK),
    P("startup_timeout_s", 30.0, "Wall time to wait at tick 0 for the very first command before stepping and counting "
      "deadlines (s).",
      0.0, 600.0, live=NEXT_TICK),
    # set by the launcher to what its own view of the graph holds: the simulator's view may lag (DDS
    # discovery under load), and a subscriber it does not list yet would miss the first ticks
    P("startup_joint_states_subscribers", 0, "Tick 0 waits (up to startup_timeout_s) until /joint_states has matched at "
      "least this many subscriptions, besides those the simulator's view of the graph lists.", 0, 1000),
    P("startup_clock_subscribers", 0, "The same for /clock.", 0, 1000),
    P("clock_rate_hz", 0.0, "Rate of /clock (Hz, sim time): 0 sends it every control tick, else every tick whose "
      "time is a multiple of its period, which must divide the gait scheduler's 0.02 s messages (at 500 Hz "
      "control: 250, 100 or 50 Hz). The launcher sets 50 Hz while nothing records or serves the run.", 0.0, 2000.0),
    P("ground_truth_rate_hz", 0.0, "Rate of /ground_truth/odom (Hz, sim time): 0 sends it every control tick, else "
      "every tick whose time is a multiple of its period (a whole divisor of control_rate_hz). The launcher sets "
      "its monitor's 100 Hz while nothing records or serves the run.", 0.0, 2000.0),
    P("command_timeout_s", 0.05, "No fresh /joint_commands for this long (sim time): the motors go to damping (s).",
      0.001, 10.0, live=NEXT_TICK),
    P("motor_damping_kd", 1.0, "Joint damping of the motors without commands (N m s/rad).", 0.0, 50.0, live=NEXT_TICK),
    P("joint_states_drop_fraction", 0.0, "Fault injection: share of /joint_states samples dropped (seeded).", 0.0, 0.9, live=NEXT_TICK),
    P("joint_states_delay_s", 0.0, "Fault injection: /joint_states samples are sent this much later (sim time, "
      "rounded up to control ticks) (s).", 0.0, 0.1, live=NEXT_TICK),
    P("joint_commands_drop_fraction", 0.0, "Fault injection: share of /joint_commands lost before the drives "
      "(seeded); the drives hold the last one and lockstep steps on at once.", 0.0, 0.9, live=NEXT_TICK),
    P("joint_commands_stall_at_s", -1.0, "Fault injection: from this sim time the controller's commands are lost "
      "for joint_commands_stall_s, as if it stalled (s); negative: off.", -1.0, 1e6, live=NEXT_TICK),
    P("joint_commands_stall_s", 0.0, "Fault injection: how long the stall lasts (sim time, s).", 0.0, 10.0, live=NEXT_TICK),
    P("seed", 0, "Seed of the sensor noise, the initial pose offset and the heightfield (a stream each).", 0, 2**31 - 1),
    P("initial_position_offset_m", 0.0, "Base x and y at the start: uniform in +-this about the origin, drawn from "
      "seed (m); 0: at the origin.", 0.0, 0.1),
    P("initial_attitude_offset_rad", 0.0, "Base roll, pitch and yaw at the start: uniform in +-this, drawn from "
      "seed (rad); 0: level, facing +x.", 0.0, 0.2),
    P("encoder_noise_rad", 0.0, "Joint position noise std (rad).", 0.0, 1.0),
    P("encoder_velocity_noise_rad_s", 0.0, "Joint velocity noise std (rad/s).", 0.0, 10.0),
    P("gyro_noise_rad_s", 0.0, "Gyro noise std (rad/s).", 0.0, 10.0),
    P("gyro_bias_rad_s", 0.0, "Gyro bias on each axis (rad/s).", -1.0, 1.0),
    P("accel_noise_m_s2", 0.0, "Accelerometer noise std (m/s^2).", 0.0, 50.0),
    P("accel_bias_m_s2", 0.0, "Accelerometer bias on each axis (m/s^2).", -10.0, 10.0),
    P("orientation_noise_rad", 0.0, "IMU orientation noise std (rad).", 0.0, 1.0),
    P("motor_delay_s", 0.0, "First-order lag of the motor torque (s); 0 = ideal.", 0.0, 0.1),
    P("motor_viscous_friction", 0.0, "Joint viscous friction (N m s/rad).", 0.0, 5.0),
    P("ground_friction", 1.0, "Lateral friction of the ground plane.", 0.05, 5.0),
    P("ground", "plane", "Ground: plane (flat, z = 0), heightfield (random bumps, 5 cm grid) or slope (uphill along +x).",
      choices=("plane", "heightfield", "slope")),
    P("ground_height_amplitude_m", 0.01, "Heightfield: heights uniform in +-this (m), drawn from seed.", 0.0, 0.1),
    P("ground_slope_deg", 5.0, "Slope: inclination about world y, uphill along +x (deg); negative: downhill.", -30.0, 30.0),
    P("gui", False, "Open the pybullet GUI."),
    P("push_point_in_base_m", [0.0, 0.0, 0.0], "Where a /sim/push acts, base frame (m).", -1.0, 1.0, length=3, live=NEXT_TICK),
    P("push_duration_s", 0.1, "How long a /sim/push lasts (s).", 0.001, 10.0, live=NEXT_TICK),
    TF_RATE,
)

NODE_PARAMS = {
    "gait_scheduler": GAIT_SCHEDULER,
    "com_planner": COM_PLANNER,
    "state_estimator": STATE_ESTIMATOR,
    "grf_controller": GRF_CONTROLLER,
    "state_publisher": STATE_PUBLISHER,
    "pybullet_sim": SIMULATOR,
}


def per_gait_forms(node_name: str) -> tuple:
    """The walk. and trot. forms of `node_name`'s per-gait parameters: the plain one's type,
    range and live rule, unset unless given."""
    return tuple(replace(s, name=f"{g}.{s.name}", per_gait=False, gait=g,
                         description=f"The {g}'s {s.name}; unset: {s.name}'s value.")
                 for g in GAITS for s in NODE_PARAMS[node_name] if s.per_gait)


def declared(node_name: str) -> tuple:
    """Every parameter `node_name` declares: params.py's, then their per-gait forms."""
    return NODE_PARAMS[node_name] + per_gait_forms(node_name)


def _flat(section: dict, prefix: str = "") -> dict:
    """A ros__parameters mapping with nested mappings as dotted names, as rcl reads a params file."""
    out = {}
    for key, value in section.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def load_yaml(path: str, node_name: str) -> dict:
    """The ros__parameters for `node_name` in a ROS params file, '/**' first, then the node's own;
    a nested block (`walk:` under ros__parameters) as dotted names (`walk.raibert_k`)."""
    with open(path) as f:
        doc = yaml.safe_load(f) or {}
    if not isinstance(doc, dict):
        raise ParameterError(f"{path}: not a ROS parameter file (top level must be a mapping)")
    values = {}
    for key in ("/**", node_name, "/" + node_name, "/**/" + node_name):  # "/**/node": in any namespace
        section = doc.get(key) or {}
        values.update(_flat(section.get("ros__parameters") or {}))
    return values


def resolve(node_name: str, overrides: dict | None = None) -> dict:
    """Defaults of `node_name`'s parameters, updated by `overrides` (unknown names ignored), checked;
    a per-gait form not given is None (unset)."""
    values = {}
    overrides = overrides or {}
    for spec in declared(node_name):
        value = overrides.get(spec.name, None if spec.gait else spec.default)
        values[spec.name] = None if spec.gait and value is None else spec.check(value, node_name)
    return values


def for_gait(values: dict, gait: str) -> dict:
    """A node's values (resolve's, or a node's self.p) as `gait` runs with them: each per-gait
    parameter at its gait's value where that is set, else the plain one. A stand (or a gait
    not in GAITS) runs with the plain values: it is derived from one /gait/state message alone,
    the same in every node whatever came before (the initial stand, the stand between two
    gaits, the stand when commands stop)."""
    out = dict(values)
    if gait in GAITS:
        prefix = gait + "."
        for key, value in values.items():
            if value is not None and key.startswith(prefix):
                out[key[len(prefix):]] = value
    return out


class GaitValues:
    """The values in effect for the gait that runs now (for_gait of `values`, a dict that
    run-time changes update in place): `select(gait)` at every tick returns the new set when
    the running gait's differs from the one in effect, else None (so a file without per-gait
    values never rebuilds anything); `refresh()` after a run-time change returns the set again."""

    def __init__(self, values: dict):
        self.values, self.gait = values, None
        self.current = for_gait(values, None)

    def select(self, gait: str):
        if gait == self.gait:
            return None
        self.gait = gait
        new = for_gait(self.values, gait)
        if new == self.current:
            return None
        self.current = new
        return new

    def refresh(self) -> dict:
        self.current = for_gait(self.values, self.gait)
        return self.current
