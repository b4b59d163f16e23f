# The paper's controller with the changes it needs in this simulator (pybullet,
# the URDF of urdf/, 500 Hz control). Anything not listed is config/paper.yaml's.
# Only what is forced, per gait: each line was removed alone and the robot fell or
# tilted past 0.3 rad (docs/paper-notes.md, "Tuning", has the runs and the numbers).
/**:
  ros__parameters:
    trot_period_s: 0.25             # paper: not given (paper.yaml 0.5); two-foot support is an inverted pendulum (sqrt(h/g) = 0.18 s): at 0.5 s, footholds planned at lift-off, the trot fell at 1.35 s

/**/gait_scheduler:
  ros__parameters:
    gait: walk

/**/com_planner:
  ros__parameters:
    stability_margin_m: 0.01        # paper 0.05; the trot's Eq. 4 target lies d sin 30 deg off the two-foot line (2.5 cm for 5 cm: a moment two feet cannot hold); with 0.05 the paper's two commands went 20 s (tilt 0.19, 0.26 rad) but the trot backward at 0.1 m/s from a stand ran at 0.22 m/s, sideways at 0.024 of 0.1
    foothold_update: every_tick     # paper: once at lift-off; a foot in the air when the command reverses landed where the old direction needed it, and the walk fell 2 s later (docs/measured.md); for the walk alone, the joystick campaign's trot-first seed 15 fell 2 s after a trot -> walk switch, seeds 4 and 12 tilted 0.32, 0.33 rad
    walk:                           # the walk's own values; the trot runs with the plain ones above
      com_target_rule: nearest      # paper Eq. 4-7 jumps a stride each time the diagonal changes: it plans 10.7 m/s^2 (p95) where friction allows 5.9, and the walk fell at 1.9 s
      stability_margin_m: 0.0       # paper 0.05 (5 cm fell at 1.7 s, 3 cm at 3.1 s); every cm of d is sway a sideways walk must cross back each phase (a reversal at 0.1 m/s at the end of RH's swing fell with 0.01, tilt 0.126 rad with 0; docs/measured.md)
                                    # the /cmd_vel limits (paper: not given; the trot keeps params.py's 0.6, 0.4, 0.8):
      max_vx: 0.2                   # the paper's fastest walk (Sec. 4.3); from a stand it fell at -0.28 and 0.6 m/s
      max_vy: 0.1                   # the paper's lateral walk command (Eq. 27), the joystick campaign's; sideways from a stand: tilt 0.032 rad (0.037 at 0.12); with d 0.01 it fell at 0.2
      max_wz: 0.6                   # turning in place at 0.6 rad/s from a stand: tilt 0.05 rad

/**/grf_controller:
  ros__parameters:
    qp_S: [5.0, 5.0, 10.0, 200.0, 200.0, 20.0]   # paper (5,5,10,10,10,10); the units of Eq. 16 (N, N m) are not given: two feet roll the base only by pushing sideways, and with the paper's S the Eq. 27 trot fell at 1.0 s
    walk:
      qp_delta: 1.0                 # paper 10; Eq. 17 with Table 2's numbers commands 0.9375 m g on three feet, and the Eq. 27 walk fell at 1.2 s
