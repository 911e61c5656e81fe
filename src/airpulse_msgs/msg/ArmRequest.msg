# Arm or disarm the attitude controller, on `control/arm` (reliable, volatile). The controller
# takes arm = true only from the graph's flight director (publisher identity, docs/architecture.md,
# "Who may arm"); arm = false (the safe side) from anyone, naming the sender. Answered on
# `control/arm_reply` with the same request_id.

std_msgs/Header header
bool arm                       # true: arm, false: disarm
uint32 request_id              # chosen by the sender, echoed in the reply
