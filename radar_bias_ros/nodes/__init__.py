"""Thin rclpy nodes over the numerical core."""
