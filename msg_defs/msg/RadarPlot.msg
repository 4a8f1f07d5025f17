# One radar plot: a single range/azimuth measurement of one aircraft.
std_msgs/Header header    # header.stamp: time of the measurement
string radar_id           # one of the configured radar_ids
string target_id          # aircraft identity shared by all radars (e.g. Mode S address "3C660C")
float64 range             # measured range in plane Π [m]
float64 azimuth           # measured azimuth [rad], clockwise from north, in [0, 2π)
