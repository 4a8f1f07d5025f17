# One position report of an aircraft by a reference source without bias (ADS-B, multilateration).
std_msgs/Header header    # header.stamp: time of applicability of the position (GNSS time)
string source_id          # one of the configured reference_ids
string target_id          # same identity as RadarPlot.target_id (Mode S address)
float64 x                 # position in plane Π [m]
float64 y
float64 sigma             # 1-σ error of each horizontal coordinate [m]
