std_msgs/Header header
RadarPlot[] plots
