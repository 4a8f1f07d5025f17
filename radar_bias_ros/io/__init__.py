"""Configuration files, rosbag2 mcap logs and ASTERIX recordings, free of rclpy."""
