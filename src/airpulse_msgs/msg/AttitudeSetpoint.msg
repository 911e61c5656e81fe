# Attitude reference for attitude_controller, on `attitude/setpoint`.
# Radians, REP 103 (pitch positive = nose down; yaw counter-clockwise from above, ENU).

std_msgs/Header header
float64 pitch          # pitch reference theta_ref [rad]
float64 yaw            # yaw (heading) reference psi_ref [rad]
bool track_yaw         # false: the yaw loop holds zero differential command
