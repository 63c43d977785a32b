# What the controller commanded this step (palletrack.control.ForkCommand).
std_msgs/Header header
float64 lift_velocity
float64 tilt_reference
float64 drive_velocity
# a palletrack.control.Phase value: idle, lowering, aligning, withdrawing, done, halted
string phase
string halt_reason
