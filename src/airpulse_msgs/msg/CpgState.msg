# State of the STAR rhythm generator (star_cpg), on `cpg/state`, one per servo step.
#
# Per wing: y = zeta*sin(omega) + delta, d(omega)/dt = pi*f/p(omega),
# p(omega) = 0.5 - A*cos(omega) (paper Eqs. S3M and STAR); omega = 0 is
# mid-downstroke. Angles in radians.

std_msgs/Header header                # stamp: time of this servo step

float64 phase_left                    # unwrapped phase omega_L [rad]
float64 phase_right                   # unwrapped phase omega_R [rad]
float64 phase_rate_left               # d(omega_L)/dt [rad/s]
float64 phase_rate_right              # d(omega_R)/dt [rad/s]
float64 stroke_left                   # commanded stroke angle y_L [rad]
float64 stroke_right                  # commanded stroke angle y_R [rad]

float64 a_left                        # STAR parameter applied, after clamping [-]
float64 a_right
float64 delta_left                    # stroke offset applied, after rate limiting [rad]
float64 delta_right
float64 amplitude                     # amplitude zeta applied [rad]
float64 frequency                     # frequency f applied [Hz]

bool a_clamped                        # a commanded |A| exceeded a_max and was clamped
bool modulation_stale                 # no fresh modulation: nominal rhythm, zero modulation
bool armed                            # false: wings parked at neutral
