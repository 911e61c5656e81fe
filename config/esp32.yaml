# Parameters of the AirPulse graph against the real ESP32 board (ROS 2 params-file format).
# Load with: --ros-args --params-file config/sim.yaml
/**:
  ros__parameters: {}
