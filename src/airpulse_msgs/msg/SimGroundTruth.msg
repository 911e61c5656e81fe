# Simulated robot truth (sim_board only), on `sim/ground_truth`. World ENU, body FLU.

std_msgs/Header header
geometry_msgs/Quaternion orientation     # body to world
float64 roll                             # Z-Y-X Euler angles of orientation [rad], REP 103
float64 pitch
float64 yaw
geometry_msgs/Vector3 angular_velocity   # body frame [rad/s]
geometry_msgs/Point position             # CG position in world [m]
geometry_msgs/Vector3 velocity           # CG velocity in world [m/s]
float64[2] wing_angle                    # actual stroke angle after servo dynamics [rad] (left, right)
float64 pitch_moment                     # aerodynamic + inertial pitch moment about CG, body y [N m]
