# The attitude controller's answer to one `control/arm` request, on `control/arm_reply`.

std_msgs/Header header
uint32 request_id              # the request's
bool success                   # the request was carried out
bool armed                     # the controller's state after it
string message                 # what happened: "armed", "cannot arm: ...", "refused: ..."
