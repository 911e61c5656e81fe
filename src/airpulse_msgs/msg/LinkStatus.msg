# Board link status (board_bridge), on `board/link`, transient-local (latched).
# Counters are cumulative since the node started.

std_msgs/Header header
bool connected                 # a board heartbeat arrived within the connection timeout
string port                    # the link URL
uint32 reconnects              # times the port was (re)opened after a loss

uint64 frames_rx               # valid frames received
uint64 frames_tx               # frames sent
uint64 crc_errors              # frames dropped for a CRC-32 mismatch
uint64 framing_errors          # frames dropped for COBS or length errors
uint64 unknown_messages        # frames dropped for an unknown message id or protocol version
uint64 invalid_values          # frames dropped for a NaN/inf, a value beyond its sensor range or a flag out of range
uint64 dropped_sequence        # sequence numbers missing between received frames
uint64 bytes_rx
uint64 bytes_tx
float64 rx_frame_rate          # [frames/s], over the last status period
float64 rx_byte_rate           # [bytes/s]
float64 tx_byte_rate           # [bytes/s]

float64 heartbeat_age          # seconds since the last board heartbeat [s]; inf if none
uint16 protocol_version        # the board's, from its heartbeat
string firmware_version
bool board_armed               # the board's own armed state
bool watchdog_tripped          # the board reports its servo watchdog parked the wings

float64 imu_age                # seconds since the last valid IMU frame on this opening of the port [s]; inf if none
bool imu_missing               # connected, but no valid IMU frame for imu_timeout (0.5 s): arming is refused
uint64 text_suppressed         # board TEXT lines dropped by the per-severity rate limit
