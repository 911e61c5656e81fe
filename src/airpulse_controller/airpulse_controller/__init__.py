"""PID pitch and yaw loops on the measured control channels, allocation, references, arming and failsafe."""
