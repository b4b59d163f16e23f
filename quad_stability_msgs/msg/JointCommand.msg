# One control tick's command to the joint drives, one entry per named joint.
# Each drive applies, at its own rate until the next command,
#   tau = effort + kp (position - q) + kd (velocity - qd),   clipped to its torque limit,
# where q, qd are its own encoder readings (the joint PD of Eq. 26 closed in the drive).
std_msgs/Header header   # stamp: the control tick whose sensors this command answers
string[] name            # joint names; every array below is as long as this one
float64[] position       # q_d, desired position (rad)
float64[] velocity       # qd_d, desired velocity (rad/s)
float64[] effort         # tau_ff, feed-forward torque (N m)
float64[] kp             # stiffness (N m/rad)
float64[] kd             # damping (N m s/rad)
