# One call of the tracker (palletrack.tracking.PalletTracker) and what it returned.
# header.stamp: the frame's capture stamp; header.frame_id: the camera's optical frame.
std_msgs/Header header
# "start" (the frame became the reference; no estimate) or "update"
string call
# start only: why the start failed (empty when it succeeded)
string start_error
# the fork state the tracker was given (the state at the frame's stamp)
palletrack_msgs/TruckState state
# update while withdrawing: the predicted pallet pose in o (row-major 4x4)
bool has_prior
float64[16] prior_t_o_pallet
# the TrackingEstimate (update only; see palletrack.tracking.TrackingEstimate)
bool valid
string reason
float64 relative_tilt
float64 pallet_tilt_change
float64 height_offset
float64 relative_roll
float64[16] t_c_correction
float64 fitness
float64 inlier_rmse
int32 iterations
bool converged
int32 num_reference
int32 num_measured
float64 elapsed_s
float64[36] information
float64[16] t_o_pallet
bool integrity_ok
float64 integrity_score
string integrity_reason
