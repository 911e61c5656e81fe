# Attitude estimate (estimator), on `attitude`, one per IMU sample.
#
# roll/pitch/yaw: Z-Y-X Euler angles of the Madgwick orientation (paper appendix
# "State estimation and PID tuning"; Madgwick 2011), body frame FLU in world ENU,
# radians (REP 103). REP 103 pitch is the right-handed rotation about body y
# (left), so POSITIVE PITCH = NOSE DOWN; the robot flies nose-up at negative
# pitch (the paper's legacy log: Target_pitch -34..-6 deg, same convention).
#
# The *_slow fields are the RLS low-frequency mean c of the model
# y = a sin(phi) + b cos(phi) + c (paper Methods "Online pitch estimation using
# recursive least squares"); the harmonic is amplitude sqrt(a^2+b^2) and phase
# atan2(b, a).

std_msgs/Header header                 # stamp: the IMU sample's stamp

float64 roll                           # [rad], right wing down positive
float64 pitch                          # [rad], REP 103: nose-down positive
float64 yaw                            # [rad], counter-clockwise from above positive (ENU)

float64 roll_rate                      # body rates, bias-corrected gyro [rad/s]
float64 pitch_rate                     # about body y (left) [rad/s]
float64 yaw_rate

float64 pitch_slow                     # RLS slow pitch c [rad] (the controller's feedback)
float64 pitch_harmonic_amplitude       # wingbeat harmonic sqrt(a^2+b^2) of pitch [rad]
float64 pitch_harmonic_phase           # atan2(b, a) [rad]
float64 roll_slow                      # RLS slow roll c [rad]
float64 roll_harmonic_amplitude        # [rad]
float64 roll_harmonic_phase            # [rad]

bool rls_adaptive                      # regressor phase taken from the CPG (cpg/state)
bool accel_rejected                    # this sample's accelerometer correction was skipped
bool gyro_saturated                    # a gyro axis was at the sensor's range limit
