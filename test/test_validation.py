"""Every plot is accepted or rejected with exactly one counted reason."""

import numpy as np

from radar_bias_ros.core.network import Network, Radar
from radar_bias_ros.core.validation import validate_plots

from conftest import requires_ros

NET = Network((Radar("A", 0.0, 0.0, 70.0, 0.0014), Radar("B", 1e3, 0.0, 70.0, 0.0014)))


def test_each_bad_plot_counts_once_and_good_ones_keep_their_order():
    time = [1.0, 2.0, np.nan, 4.0, 5.0, 6.0, 7.0, 8.0, np.inf]
    radar = ["A", "B", "A", "C", "A", "B", "A", "B", "C"]
    target = ["t1", "t2", "t1", "t1", "", "t2", "t1", "t2", "t1"]
    rng = [1e5, 2e5, 1e5, 1e5, 1e5, -1.0, 1e5, 1e5, 1e5]
    az = [0.1, 1.0, 0.1, 0.1, 0.1, 1.0, 2 * np.pi, 6.2, 0.1]
    plots, rejected = validate_plots(NET, time, radar, target, rng, az)
    assert plots.time.tolist() == [1.0, 2.0, 8.0]
    assert plots.radar.tolist() == [0, 1, 1]
    assert dict(rejected) == {"unknown_radar": 2, "non_finite": 1, "no_target": 1, "bad_range": 1, "bad_azimuth": 1}
    assert len(plots) + sum(rejected.values()) == len(time)


def test_the_segmenter_and_the_gls_reject_what_validation_rejects():
    """One check (plot_faults) behind all three: the segmenter counts the plots validation would
    reject as unknown_radar, non_finite or bad_range (range <= 0), and the GLS refuses each."""
    import pytest

    from radar_bias_ros.core.gls import normal_equations_batch
    from radar_bias_ros.core.plots import PlotBatch
    from radar_bias_ros.core.segmenter import Segmenter

    time = np.array([1.0, 2.0, np.nan, 4.0, 5.0, 6.0])
    radar = np.array([0, 1, 0, 2, 0, 1])
    rng = np.array([1e5, 2e5, 1e5, 1e5, 0.0, 1e5])
    az = np.array([0.1, 1.0, 0.1, 0.1, 0.1, 1.0])
    seg = Segmenter(NET)
    seg.add(PlotBatch(time, radar, np.array(["t1"] * 6), rng, az))
    assert seg.stats["invalid"] == 3 and seg.pending_count == 3
    for bad in (2, 3, 4):
        keep = np.r_[0, 1, bad]
        with pytest.raises(ValueError):
            normal_equations_batch(NET, time[keep], radar[keep], rng[keep], az[keep])
    normal_equations_batch(NET, time[:2], radar[:2], rng[:2], az[:2])


def test_one_radar_per_message_and_mixed_ids_map_alike():
    assert NET.indices(np.array(["B"] * 4)).tolist() == [1, 1, 1, 1]
    assert NET.indices(["A", "Z", "B", "A"]).tolist() == [0, -1, 1, 0]
    assert NET.indices([]).tolist() == []


@requires_ros
def test_a_stamp_with_nanosec_out_of_range_is_rejected_not_shifted():
    from rclpy.serialization import serialize_message

    from radar_bias_msgs.msg import RadarPlot, RadarPlotArray
    from radar_bias_ros.io import cdr

    msg = RadarPlotArray()
    for i, target in enumerate(["A", "B", "LONGER", "C"]):  # mixed lengths: the general decoding path too
        plot = RadarPlot(radar_id="A", target_id=target, range=1e5, azimuth=0.1)
        plot.header.stamp.sec, plot.header.stamp.nanosec = 1_700_000_000 + i, 1_500_000_000 if i in (0, 2) else 5
        msg.plots.append(plot)
    cols = cdr.decode_plot_array(serialize_message(msg))
    plots, rejected = validate_plots(NET, cols.time, cols.radar_id, cols.target_id, cols.range, cols.azimuth)
    assert plots.target.tolist() == ["B", "C"] and rejected == {"non_finite": 2}


def test_infinite_range_alone_is_rejected():
    plots, rejected = validate_plots(NET, [1.0, 2.0], ["A", "A"], ["t", "t"], [np.inf, 1e5], [0.1, 0.1])
    assert plots.time.tolist() == [2.0] and rejected == {"non_finite": 1}
