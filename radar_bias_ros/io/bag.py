"""rosbag2 logs in MCAP: write a bag directory as ROS 2 Jazzy does, read plots back fast.

One job per module, every public name importable from here:
- io.bag_writer: BagWriter (metadata.yaml + `<dir name>_0.mcap` in the ros2 profile, staged whole);
- io.bag_metadata: Qos profiles, rosbag2_bagfile_information (written, read_metadata);
- io.mcap_scan: MCAP records through the mcap library's StreamReader over a bounded stream
  (truncated and damaged files read up to the damage; chunks bounded against decompression
  bombs; the one-pass split of Message-only chunks, _message_records);
- io.bag_reader: open_bag → BagReader (plots and reference reports, log-time order, decoded
  by io.cdr / io.cdr_batch), to_plot_batch;
- io.bag_errors: BagError (one line) and BagWarning (read in part).
"""

from radar_bias_ros.io.bag_errors import BagError, BagWarning
from radar_bias_ros.io.bag_metadata import (ESTIMATE_QOS, INFINITE, METADATA_VERSION, PLOT_QOS, ROS_DISTRO, Qos,
                                            read_metadata)
from radar_bias_ros.io.bag_reader import (DECODE_BATCH, PLOT_TYPES, REFERENCE_TYPES, BagReader, PlotMessage,
                                          ReadStats, open_bag, to_plot_batch)
from radar_bias_ros.io.bag_writer import BagWriter
from radar_bias_ros.io.mcap_scan import LOOSE_BATCH, MAX_CHUNK_BYTES, MCAP_MAGIC, Channel, _message_records

__all__ = ["BagError", "BagWarning", "BagReader", "BagWriter", "Channel", "DECODE_BATCH", "ESTIMATE_QOS",
           "INFINITE", "LOOSE_BATCH", "MAX_CHUNK_BYTES", "MCAP_MAGIC", "METADATA_VERSION", "PLOT_QOS",
           "PLOT_TYPES", "PlotMessage", "Qos", "REFERENCE_TYPES", "ROS_DISTRO", "ReadStats", "_message_records",
           "open_bag", "read_metadata", "to_plot_batch"]
