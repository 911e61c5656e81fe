# Wing servo command: star_cpg -> board_bridge (forwarded as SERVO_CMD), on `servo/command`.
# Index 0 = left wing servo, 1 = right wing servo.

uint8 LEFT=0
uint8 RIGHT=1

std_msgs/Header header                  # stamp: time of the servo step
builtin_interfaces/Time source_stamp    # IMU sample this command reflects (latency tracing)
uint32 sequence                         # increments by one per command

float64[2] angle                        # commanded stroke angle per servo [rad], after limits
uint16[2] pulse_us                      # PWM pulse width per servo [us], after calibration and limits
bool armed                              # false: wings parked
