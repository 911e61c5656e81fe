# attitude_controller status, on `control/status`, one per attitude estimate.
# Errors e_x = x_ref - x_hat (paper Eq. pid_virtual_modulation), radians.

std_msgs/Header header                 # stamp: the attitude estimate's stamp
bool armed
bool failsafe                          # estimate stale or non-finite: neutral modulation, integrators frozen
string failsafe_reason                 # "" | "stale" | "non-finite" | "no estimate"
uint8 channel                          # Modulation.CHANNEL_OFFSET or CHANNEL_STAR

float64 pitch_reference                # [rad]
float64 pitch_feedback                 # the value the loop used (RLS slow pitch by default) [rad]
float64 pitch_error                    # [rad]
float64 pitch_integral                 # integral of the pitch error [rad s]
float64 pitch_virtual                  # nu_theta, PID output before allocation [rad]
float64 pitch_command                  # u_theta after sign and saturation (delta_s [rad] or A_s [-])
bool pitch_saturated

float64 yaw_reference                  # [rad]
float64 yaw_feedback                   # [rad]
float64 yaw_error                      # wrapped to (-pi, pi] [rad]
float64 yaw_integral                   # [rad s]
float64 yaw_virtual                    # nu_psi [rad]
float64 yaw_command                    # u_psi (delta_d [rad] or A_d [-])
bool yaw_saturated

uint64 estimates_received
uint64 failsafe_count                  # transitions into failsafe
