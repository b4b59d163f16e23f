# The paper's controller: Tables 1 and 2 as given (marked "Table"), and every
# value the paper leaves out, each with the reason it was chosen.
/**:
  ros__parameters:
    control_rate_hz: 500.0          # not given; the rate of unitree_guide and the MIT Cheetah software
    walk_period_s: 1.0              # Sec. 3.1: T = 1 s
    walk_duty: 0.75                 # Sec. 3.1: four legs, offsets 0.25, one leg swings at a time
    trot_period_s: 0.5              # not given; 0.25 s swings keep the 0.4 m/s stride (0.1 m) inside the leg's reach
    trot_duty: 0.5                  # Sec. 3.3.1: diagonal pairs alternate
    cmd_timeout_s: 0.5              # not given; half a walk cycle without a command brings the robot to a stand

/**/gait_scheduler:
  ros__parameters:
    gait: walk

/**/com_planner:
  ros__parameters:
    scheme: synchronous             # the paper's scheme (Sec. 3.3.1)
    stability_margin_m: 0.05        # Table 2: d
    raibert_k: 0.1                  # Sec. 3.2: k = 0.1
    step_height_m: 0.06             # not given; clears 1-2 cm of unevenness with a 0.315 m stance
    body_height_m: 0.315            # Table 2: H_d
    max_vx: 0.6                     # not given; 1.5x the paper's fastest command (0.4 m/s)
    max_vy: 0.4                     # not given; 2x the paper's lateral command
    max_wz: 0.8                     # not given; 4x the paper's yaw command
    max_linear_accel: 1.0           # not given; reaches 0.4 m/s in 0.4 s, well inside the friction cone
    max_yaw_accel: 2.0              # not given; the same time scale for turning

/**/state_estimator:
  ros__parameters:
    lowpass_cutoff_hz: 30.0         # not given; above the 1-2 Hz gait and below the 250 Hz Nyquist rate
    initial_height_m: 0.315         # Table 2: H_d, the initial stand

/**/grf_controller:
  ros__parameters:
    mass_kg: 10.5                   # Table 1
    inertia_diag: [0.31, 1.09, 1.12]               # Table 2: I_G
    friction_mu: 0.6                # Table 2
    kp_com: [50.0, 50.0, 50.0]      # Table 2: k_pa
    kd_com: [10.0, 10.0, 10.0]      # Table 2: k_da
    kp_base: [50.0, 50.0, 50.0]     # Table 2: k_pb
    kd_base: [10.0, 10.0, 10.0]     # Table 2: k_db
    kp_swing: [100.0, 100.0, 100.0] # Table 2: k_p (high)
    kd_swing: [12.0, 10.0, 7.0]     # Table 2: k_d (high)
    kp_stance: [10.0, 10.0, 10.0]   # Table 2: k_p (low)
    kd_stance: [5.0, 4.5, 3.0]      # Table 2: k_d (low)
    qp_S: [5.0, 5.0, 10.0, 10.0, 10.0, 10.0]       # Table 2: S
    qp_W_leg: [0.5, 0.5, 0.2]       # Table 2: W, whose nine numbers are a per-leg pattern
    qp_delta: 10.0                  # Table 2: delta
    eco: true                       # the paper's controller includes the energy term
    qp_regularization: 1.0e-4       # not given; without the energy term only (eco off or delta = 0: H singular): the smallest with which every tick solves
    fz_min_N: 1.0                   # not given; Eq. 21 lower bound, > 0 keeps stance feet loaded
    fz_max_N: 150.0                 # not given; about 1.5 m g on one foot
    sensor_timeout_s: 0.05          # not given; 25 control ticks
    safe_mode_kd: 1.0               # not given; damps a falling leg without fighting it

/**/pybullet_sim:
  ros__parameters:
    mode: lockstep
    physics_rate_hz: 4000.0         # not given; the drives close the joint PD at every step: Table 2's swing kd needs lambda_max(M^-1 Kd) dt < 1 (docs/motor-drives.md)
