"""The parameters every node of this package declares, by name: what a shared section (`/**`)
of a parameters file may hold.

One file (config/novosibirsk.yaml) configures all the nodes, so its `/**` section holds the
parameters of each: `time_scale` there is synthetic_radars', not a typo for bias_estimator. A
node refuses a key of a shared section only when no node of this package has it
(nodes.common.check_params_files); a section naming the node must hold its own names only.
test/test_params_file_typos.py starts each node and checks these lists against the parameters
it really declares, so they cannot drift.
"""

from __future__ import annotations

from ..io.config import RADAR_KEYS

# ROS's own, declared by every rclpy node; qos_overrides.* once a publisher allows them
ROS_PARAMETERS = ("use_sim_time", "start_type_description_service")
NETWORK = ("radar_ids", "origin.latitude", "origin.longitude")  # and radars.<id>.<radar key>

NODE_PARAMETERS: dict[str, tuple[str, ...]] = {
    "bias_estimator": (
        "batch_messages", "batch_period", "derotate", "estimate", "jump_confirm", "max_time_jump",
        "merge.max_lateness", "merge.slack", "min_publish_interval", "plot_topics", "publish_period",
        "reference_ids", "reference_topics", "segment.delta", "segment.epsilon", "segment.manoeuvre_window",
        "segment.max_aircraft", "segment.max_duration", "segment.max_gap", "segment.min_duration",
        "segment.min_plots_per_radar", "segment.min_radars", "segment.outlier_gate", "segment.outlier_lookahead",
        "segment.release_step", "segment.reorder_window", "segment.significance", "segment.window_significance",
        "state_file", "time_bias_prior", "window_length"),
    "synthetic_radars": (
        "adsb_gross_error_probability", "adsb_rate", "adsb_share", "adsb_sigma", "adsb_topic",
        "detection_probability", "duration", "gross_error_probability", "max_plot_rate", "n_targets",
        "per_radar_topics", "sectors_per_scan", "seed", "start_time", "time_scale", "topic", "true_azimuth_bias",
        "true_range_bias", "true_range_gain", "true_time_bias", "turn_fraction", "wait_for_subscribers"),
    "accuracy_server": (
        "cache_dir", "config_file", "diagnostics_period", "follow_parameters", "frame_id", "grid_margin",
        "max_points_per_request", "occupancy_percentile", "resolution", "tolerance", "x_max", "x_min", "y_max",
        "y_min"),
    "asterix_bridge": (
        "address", "cat021_edition", "date", "dedupe", "default_altitude", "diagnostics_period", "file_path",
        "interface", "multicast_group", "port", "reference_ids", "reference_source_map", "reference_topics",
        "replay_rate", "source", "source_map", "topic", "wait_for_subscribers"),
}


def is_network_parameter(name: str) -> bool:
    """radar_ids, origin.latitude/longitude, radars.<id>.<one of the radar keys>."""
    parts = name.split(".")
    return name in NETWORK or (len(parts) == 3 and parts[0] == "radars" and parts[2] in RADAR_KEYS)


def package_parameter(name: str) -> bool:
    """Whether some node of this package (or ROS itself) has a parameter of this name."""
    return (name in ROS_PARAMETERS or name.startswith("qos_overrides.") or is_network_parameter(name)
            or any(name in names for names in NODE_PARAMETERS.values()))


def all_names() -> set[str]:
    """Every name of NODE_PARAMETERS, NETWORK and ROS_PARAMETERS (the nearest-name candidates)."""
    return {*ROS_PARAMETERS, *NETWORK, *(n for names in NODE_PARAMETERS.values() for n in names)}
