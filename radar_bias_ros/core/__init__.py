"""The mathematics of the paper (D.A. Bedin), free of ROS: numpy and scipy only."""
