# What the truck reported (palletrack.kinematics.ForkState); SI units, radians.
# header.stamp: the receive time on the controller's clock (ForkState.stamp).
std_msgs/Header header
float64 reach
float64 fork_height
float64 tilt
bool limit_switch
float64 odometry
# the truck's own clock (s; NaN if unknown)
float64 truck_stamp
