"""radar_bias_ros: online estimation of radar azimuth biases and its geometric accuracy.

The numerical core (:mod:`radar_bias_ros.core`) imports numpy and scipy only; the ROS 2
nodes (:mod:`radar_bias_ros.nodes`) translate messages to arrays and back.
"""

__version__ = "0.1.0"
