# ELRS receiver state reported by the board, on `board/rc`.

std_msgs/Header header
bool override_active           # the pilot has taken over; the board ignores SERVO_CMD
uint16[] channels              # channel values [us], as the receiver reports them
