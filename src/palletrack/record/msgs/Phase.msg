# The controller's phase, on every change, with the event text that came with it.
std_msgs/Header header
string phase
string halt_reason
string event
