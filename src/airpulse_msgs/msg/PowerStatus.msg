# Board power (INA219 per-servo current), on `board/power`.
# Index 0 = left wing servo, 1 = right wing servo.

std_msgs/Header header
float64 bus_voltage            # servo rail voltage [V] (8.2 V nominal)
float64[2] servo_current       # current per servo [A]
float64 power                  # total servo power bus_voltage * sum(current) [W]
