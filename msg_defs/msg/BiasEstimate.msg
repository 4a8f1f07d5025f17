std_msgs/Header header    # header.stamp: time of the newest plot used
string[] radar_ids        # order of every per-radar array and of the matrix below
float64[] azimuth_bias    # estimated λ_k [rad]; NaN where not observable
float64[] covariance      # P_λλ, row-major M×M [rad²]; NaN rows/columns where not observable
bool[] observable         # λ_k can be estimated from the current window
uint32 segment_count      # straight-line segments used
uint32 plot_count         # plots in those segments
float64 accuracy          # J = trace of P_λλ over the observable radars [rad²]
string[] parameters       # every estimated quantity, `<radar_id>/<kind>`: the order of full_covariance
float64[] range_bias      # b_k [m] per radar_ids; NaN where not estimated or not observable
float64[] range_gain      # g_k [1] per radar_ids; NaN likewise
float64[] time_bias       # τ_k [s] per radar_ids; NaN likewise
float64[] full_covariance # covariance of all `parameters`, row-major; `covariance` above is its λ block
