"""Subcommands of `radar-bias`, one module each (see radar_bias_ros.cli)."""
