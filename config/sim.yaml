# AirPulse graph against the SIMULATED board (ROS 2 params-file format, one section per node).
# Load with: --ros-args --params-file config/sim.yaml   (airpulse sim does; flight.launch.py board:=sim)
# Values are the nodes' defaults unless a comment says otherwise; every value is range-checked
# at start-up (a bad one stops the node naming parameter, value and allowed range).
# Simulated time (docs/simulation.md, "Time"): sim_board owns the clock (/clock = its physics time)
# and every other node runs with use_sim_time: true.

sim_board:
  ros__parameters:
    listen: tcp://127.0.0.1:5760      # the board side of the link (airpulse sim picks a free port)
    imu_rate_hz: 100.0                # 100..1000
    mag_rate_hz: 50.0
    baro_rate_hz: 50.0
    power_rate_hz: 20.0
    heartbeat_rate_hz: 5.0
    servo_timeout: 0.1                # firmware servo watchdog [s]
    host_timeout: 0.5
    rc_override: false                # simulate the ELRS pilot override
    real_time_factor: 1.0             # sim seconds per wall second (airpulse sim --speed; 0 = max)
    publish_clock: true               # the board clock is the physics time, published as /clock
    start_paused: true                # wait at 0 s for sim/unpause (the director: once the loop is complete)
    pause_at_s: 1.0                   # pause again here; the director arms in the pause (deterministic)
    initial_pitch_deg: -34.0          # hand-launched at the first reference of the default profile (Fig. 5F)
    seed: 0
    hold_until_armed: true            # hand launch: held at the initial pose until armed and flapping...
    launch_delay_s: 0.5               # ...for this long, then released
    lockstep: true                    # one IMU period of physics per SERVO_CMD (a loaded host waits)
    lockstep_depth: 1                 # strict: the SERVO_CMD of sample k lets the physics run to k+1
    lockstep_timeout_ms: 250.0        # no answer this long (wall): the host is gone, the physics runs free

board_bridge:
  ros__parameters:
    use_sim_time: true
    cpg_node: star_cpg                # the only publisher of servo/command forwarded to the board
    servo_left:  {min_us: 500.0, max_us: 2500.0}   # = star_cpg's calibrated limits: no pulse outside
    servo_right: {min_us: 500.0, max_us: 2500.0}   #   them leaves the host
    port: tcp://127.0.0.1:5760        # the simulated board; the real one: serial:///dev/ttyUSB0:921600
    heartbeat_period: 0.2
    connection_timeout: 0.5           # board declared lost after this long without a heartbeat [s]
    retry_period: 0.2
    status_period: 0.2
    imu_frame_id: imu_link
    latency_log: ''                   # path: log imu_stamp_ns,arrival_ns,sent_ns per SERVO_CMD
    realtime:                         # airpulse_ros/realtime.py; airpulse sim/fly: on unless --no-realtime
      enabled: true
      priority: 46                    # executor and middleware threads
      reader_priority: 48             # the port reader: the highest of the chain
      cpus: ''                        # any CPU
      lock_memory: true
      gc: freeze                      # collected at a known point (a timer), never inside a callback
      gc_period: 1.0

estimator:
  ros__parameters:
    use_sim_time: true
    gain: 0.1
    zeta: 0.0
    use_mag: false                    # the paper flew 6-axis indoors
    world_frame: enu
    constant_dt: 0.01                 # = 1 / sim_board imu_rate_hz: the simulated board's IMU samples are
                                      # exactly one period of physics (and of stamps) apart
    orientation_stddev: 0.05
    sensor_to_body_rpy_deg: [0.0, 0.0, 0.0]   # the board sends body-frame FLU (docs/protocol.md)
    gyro_saturation_deg_s: 1990.0
    max_dt: 0.1
    time_jump_reset: 1.0
    rls_pitch: true
    rls_roll: true
    rls_frequency_hz: 3.25
    rls_forgetting: 0.97
    rls_use_cpg_phase: true           # the paper's adaptive regressor from cpg/state
    rls_cpg_timeout: 0.1
    baro_reference_samples: 10
    realtime:                         # airpulse_ros/realtime.py; airpulse sim/fly: on unless --no-realtime
      enabled: true
      priority: 43
      cpus: ''                        # any CPU
      lock_memory: true
      gc: freeze                      # collected at a known point (a timer), never inside a callback
      gc_period: 1.0

attitude_controller:
  ros__parameters:
    use_sim_time: true
    channel: offset                   # offset | star; the gains default to the paper's for the channel
    pitch_feedback: pitch_slow
    derivative_cutoff_hz: 2.0
    delta_s_max_deg: 15.0
    delta_d_max_deg: 15.0
    a_s_max: 0.3
    a_d_max: 0.3
    delta_wing_max_deg: 20.0
    a_wing_max: 0.3
    star_a_per_deg: 0.015             # A per degree of nu on the STAR channel, tuned on the simulated plant
                                      # (0.02 left a lightly damped +-5 deg slow oscillation)
    delta0_deg: 0.0
    a0: 0.0
    amplitude_deg: 45.0
    frequency: 3.25
    estimate_timeout: 0.05            # as on the real board: sim time does not advance while a host stalls
    stamp_future_tolerance: 0.05      # an estimate stamped further ahead of the node clock is rejected [s]
    arm_fresh_estimates: 10           # arming needs this many consecutive fresh estimates from `estimator`
    auto_arm: false
    reference: profile                # profile | topic | fixed
    profile: step                     # the paper's Fig. 5F pitch steps
    step_times: [0.0, 11.0, 13.5, 18.25]
    step_pitch_deg: [-34.0, -6.0, -34.0, -15.0]
    realtime:                         # airpulse_ros/realtime.py; airpulse sim/fly: on unless --no-realtime
      enabled: true
      priority: 44
      cpus: ''                        # any CPU
      lock_memory: true
      gc: freeze                      # collected at a known point (a timer), never inside a callback
      gc_period: 1.0

star_cpg:
  ros__parameters:
    use_sim_time: true
    mode: slaved                      # one servo step per modulation (the board's single loop)
    servo_rate_hz: 100.0
    law: extended
    smoothing: auto
    filter_cutoff_hz: 2.0
    a_max: 0.45
    modulation_timeout: 0.15   # < 0.2 s: the fallback, timer tick and scheduling included, lands within 0.2 s of the last modulation
    nominal_frequency: 3.25
    nominal_amplitude_deg: 45.0
    nominal_delta_deg: 0.0
    nominal_a: 0.0
    park_angle_deg: 0.0
    servo_left:  {neutral_us: 1400.0, us_per_rad: 896.0, direction: 1,  min_us: 500.0, max_us: 2500.0}
    servo_right: {neutral_us: 1600.0, us_per_rad: 896.0, direction: -1, min_us: 500.0, max_us: 2500.0}
    realtime:                         # airpulse_ros/realtime.py; airpulse sim/fly: on unless --no-realtime
      enabled: true
      priority: 45
      cpus: ''                        # any CPU
      lock_memory: true
      gc: freeze                      # collected at a known point (a timer), never inside a callback
      gc_period: 1.0

recorder:
  ros__parameters:
    use_sim_time: true
    bag: ''                           # '' -> bags/rosbag2_<UTC date-time>
    include_regex: ''
    exclude_regex: ''
    compression: none                 # rosbag2_storage_mcap's default; zstd | lz4 for smaller bags
    chunk_duration_s: 1.0             # the most a SIGKILL can lose
    split_size_mb: 0.0
    split_duration_s: 0.0

ground_station:
  ros__parameters:
    use_sim_time: true
    host: 127.0.0.1
    port: 8765
    status_line: true
