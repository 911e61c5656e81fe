# Modulation command: attitude_controller -> star_cpg, on `control/modulation`.
#
# The PID output nu_x is allocated to one channel per axis,
# u_x = sat(g_x * nu_x; u_min, u_max) (paper Results "Demonstration of undulatory
# free flight", Eq. pid_control_allocation), and the per-wing inputs are
# reconstructed as delta_{L,R} = delta_0 + delta_s -/+ delta_d and
# A_{L,R} = A_0 + A_s -/+ A_d (paper Results "Mapping forces and torques").
# Angles in radians; stroke angle positive = wing up (paper Fig. 3A).

# header.stamp: stamp of the attitude estimate (hence of the IMU sample) this
# command was computed from; header.frame_id: "base_link".
std_msgs/Header header

# Stamp of the IMU sample this command reflects (carried through for latency).
builtin_interfaces/Time source_stamp

uint8 CHANNEL_OFFSET=0   # pitch on delta_s, yaw on delta_d (stroke offset)
uint8 CHANNEL_STAR=1     # pitch on A_s, yaw on A_d (stroke timing asymmetry)
uint8 channel

bool armed               # false: neutral modulation, the CPG parks the wings

float64 delta_s          # symmetric stroke offset (delta_L + delta_R)/2 [rad]; up = nose-down
float64 delta_d          # differential stroke offset (delta_R - delta_L)/2 [rad]
float64 a_s              # symmetric STAR parameter (A_L + A_R)/2 [-]; > 0 = nose-up
float64 a_d              # differential STAR parameter (A_R - A_L)/2 [-]

float64 delta_left       # left-wing stroke offset delta_L [rad]
float64 delta_right      # right-wing stroke offset delta_R [rad]
float64 a_left           # left-wing STAR parameter A_L [-], |A| < 0.5
float64 a_right          # right-wing STAR parameter A_R [-], |A| < 0.5

float64 amplitude        # stroke amplitude zeta (half peak-to-peak) [rad], both wings
float64 frequency        # nominal flapping frequency f [Hz], both wings
