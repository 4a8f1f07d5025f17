std_msgs/Header header
ReferencePlot[] plots
