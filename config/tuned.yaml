# The paper's controller with the changes it needs in this simulator (pybullet,
# the URDF of urdf/, 500 Hz control). Anything not listed is config/paper.yaml's.
# One line of reason per change; docs/paper-notes.md ("Tuning") has the numbers.
/**:
  ros__parameters:
    trot_period_s: 0.25             # paper: not given (paper.yaml 0.5); two-foot support is an inverted pendulum (~0.17 s time constant): 0.125 s stances tip less (roll RMS 0.11 rad at 0.3 s, 0.02 at 0.25 s, trot 0.2 m/s)

/**/gait_scheduler:
  ros__parameters:
    gait: walk

/**/com_planner:
  ros__parameters:
    raibert_k: 0.18                 # paper 0.1; ~sqrt(h/g), the capture-point gain: with 0.1 the trot drifted and fell in 3 s
    stability_margin_m: 0.01        # paper 0.05; a 5 cm margin at T = 1 s asks the CoM for 5-9 m/s^2, more than three feet can push (ZMP)
    com_target_rule: nearest        # paper Eq. 4-7 jumps a stride each time the diagonal changes; the walk fell within 3 s with it
    com_boundary_velocity: command  # paper: zero; stopping the CoM four times a cycle needs the same large accelerations
    foothold_update: every_tick     # paper: once at lift-off; a foot in the air when the command reverses landed where the old direction needed it, and the walk fell 2 s later; the CoM target follows the re-planned feet, or a sideways reversal swung the CoM 8 cm in 0.25 s
    walk:                           # the walk's own values; the trot runs with the plain ones above
      stability_margin_m: 0.0       # paper 0.05, trot 0.01; the target on the edge of the next triangle nearest the commanded path: every cm of d is sway a sideways walk must cross back each phase (a reversal at 0.1 m/s at the end of RH's swing fell with 0.01, tilt 0.126 rad with 0; docs/measured.md)
                                    # the /cmd_vel limits (paper: not given; the trot keeps params.py's 0.6, 0.4, 0.8):
      max_vx: 0.2                   # the paper's fastest walk (Sec. 4.3); from a stand it fell at -0.28 and 0.6 m/s
      max_vy: 0.1                   # the paper's lateral walk command (Eq. 27), the joystick campaign's; sideways from a stand: tilt 0.032 rad (0.037 at 0.12); with d 0.01 it fell at 0.2
      max_wz: 0.6                   # turning in place at 0.6 rad/s from a stand: tilt 0.05 rad

/**/grf_controller:
  ros__parameters:
    qp_S: [5.0, 5.0, 10.0, 200.0, 200.0, 20.0]   # paper (5,5,10,10,10,10); two feet can only roll the base by pushing sideways, and with the paper's S the QP gave up 85 % of the roll moment
    qp_delta: 1.0                   # paper 10; with 10 the QP supplies 5-9 % less than m g and the attitude moments it needs
