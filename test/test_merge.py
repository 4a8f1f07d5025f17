"""core.merge: the event-time merge gives the same estimate whatever the interleaving of the
radars' streams, waits for a late radar only up to max_lateness (arrival clock), and counts
every plot it does not use (issue 10)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from radar_bias_ros.commands.estimate import estimator_settings
from radar_bias_ros.core.merge import EventTimeMerge, MergedEstimator, MergeSettings
from radar_bias_ros.core.plots import PlotBatch
from radar_bias_ros.io.bag import open_bag
from radar_bias_ros.io.config import load_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "novosibirsk.yaml"


@pytest.fixture(scope="module")
def messages(tmp_path_factory):
    """A 4-radar, 4-topic bag (≈ 4 plots per message) as a list of decoded messages."""
    from radar_bias_ros.cli import main

    out = tmp_path_factory.mktemp("merge") / "bag"
    assert main(["simulate", "--config", str(CONFIG), "--duration", "900", "--out", str(out), "--seed", "5",
                 "--targets", "16", "--true-bias", "0.1,-0.2,0.3,-0.05", "--turn-fraction", "0.2",
                 "--topic-per-radar"]) == 0
    return list(open_bag(out).plot_messages())


def _run(msgs, arrivals, merge=None):
    cfg = load_config(CONFIG, node_name="bias_estimator")
    est = MergedEstimator(cfg.network, estimator_settings(cfg.parameters), merge)
    for m, t in zip(msgs, arrivals):
        c = m.plots
        est.add_columns(c.time, c.radar_id, c.target_id, c.range, c.azimuth, arrival=t, source=m.topic,
                        stamp=c.header_stamp_ns * 1e-9)
    return est


def _interleave(msgs, delay: dict, speed: float, seed: int):
    """Per-topic order kept, topics shuffled: each topic's messages arrive at log/speed + delay[topic]
    plus a random jitter; returns the messages and arrival times in arrival order."""
    rng = np.random.default_rng(seed)
    t = np.array([m.log_time_ns * 1e-9 for m in msgs])
    arrival = (t - t[0]) / speed + np.array([delay.get(m.topic, 0.0) for m in msgs])
    arrival += rng.uniform(0, 0.01, len(msgs))
    by_topic = {}
    for i, m in enumerate(msgs):  # jitter must not reorder a topic: take its running maximum
        prev = by_topic.get(m.topic)
        if prev is not None:
            arrival[i] = max(arrival[i], arrival[prev])
        by_topic[m.topic] = i
    order = np.argsort(arrival, kind="stable")
    return [msgs[i] for i in order], arrival[order]


def _same(a: MergedEstimator, b: MergedEstimator) -> None:
    sa, sb = a.core.solve(), b.core.solve()
    assert sa.segment_count == sb.segment_count > 50 and sa.plot_count == sb.plot_count
    np.testing.assert_array_equal(sa.azimuth_bias, sb.azimuth_bias)
    np.testing.assert_array_equal(sa.covariance, sb.covariance)
    assert a.core.statistics()["rejected"] == b.core.statistics()["rejected"]


def test_any_interleaving_gives_the_log_order_answer(messages):
    offline = _run(messages, [m.log_time_ns * 1e-9 for m in messages])
    topics = sorted({m.topic for m in messages})
    for seed, speed, delay in [(1, 1000.0, {}), (2, 100.0, {topics[3]: 2.0}), (3, 10.0, {topics[0]: 4.0}),
                               (4, 1.0, {topics[1]: 4.5, topics[2]: 3.0})]:
        msgs, arrival = _interleave(messages, delay, speed, seed)
        live = _run(msgs, arrival)
        _same(live, offline)
        assert "out_of_order" not in live.core.statistics()["rejected"]
        assert "late" not in live.core.statistics()["rejected"]


def test_a_radar_later_than_max_lateness_is_dropped_and_its_plots_counted_late(messages):
    topics = sorted({m.topic for m in messages})
    slow = topics[2]  # 20 s late at ×10: 200 s of plot time, 20 s of arrival clock
    msgs, arrival = _interleave(messages, {slow: 20.0}, 10.0, 7)
    est = _run(msgs, arrival, MergeSettings(max_lateness=5.0))
    stats = est.core.statistics()
    late = stats["rejected"]["late"]
    sent = sum(len(m.plots) for m in messages if m.topic == slow)
    assert 0.1 * sent < late < sent and "out_of_order" not in stats["rejected"]
    # every plot is used, rejected with a reason or still held
    assert stats["accepted"] + sum(stats["rejected"].values()) + est.merge.held == sum(len(m.plots) for m in messages)
    # the radar is waited for again once it caught up: after the end it is not behind
    assert est.not_waited() == []


def test_a_radar_that_stops_is_no_longer_waited_for(messages):
    topics = sorted({m.topic for m in messages})
    stop = messages[len(messages) // 2].log_time_ns
    cut = [m for m in messages if not (m.topic == topics[1] and m.log_time_ns > stop)]
    msgs, arrival = _interleave(cut, {}, 100.0, 9)
    est = _run(msgs, arrival)
    assert est.not_waited() == [topics[1].rsplit("/", 1)[1]]
    newest = max(m.log_time_ns for m in cut) * 1e-9
    assert est.core.newest_time > newest - 10.0  # the others went on to the end (slack, a sector, a cell)
    _same(est, _run(cut, [m.log_time_ns * 1e-9 for m in cut]))  # and nothing was late


def test_watermarks_cells_and_time_jumps():
    def batch(t, radar):
        t = np.asarray(t, float)
        return PlotBatch(t, np.full(len(t), radar, np.int64), np.array(["A"] * len(t)), np.full(len(t), 1e5),
                         np.full(len(t), 1.0))

    m = EventTimeMerge(2, MergeSettings(max_lateness=1.0, slack=0.5, step=1.0), max_time_jump=60.0,
                       jump_confirm=2)
    m.push(batch([10.2, 11.7], 0), arrival=0.0, source="a")
    assert m.release() == [] and m.held == 2  # radar 1 not heard yet: waited for up to 1 s
    m.push(batch([], 1), arrival=0.1, source="b", stamp=30.0)  # empty, unknown topic: no evidence
    assert m.release() == []
    m.push(batch([12.9], 1), arrival=0.2, source="b")
    cells = m.release()  # frontier ⌊min(11.7, 12.9) − 0.5⌋ = 11: the cell [10, 11)
    assert [c.time.tolist() for c in cells] == [[10.2]] and m.frontier == 11.0
    m.push(batch([], 1), arrival=0.3, source="b", stamp=20.0)  # empty sector of radar 1: W_1 = 20
    m.push(batch([200.0], 0), arrival=0.4, source="a")  # a bogus stamp far ahead
    assert m.rejected["time_jump"] == 1 and m.watermark[0] == 11.7
    m.push(batch([10.5], 0), arrival=0.5, source="a")
    assert m.rejected["late"] == 1
    # radar 0 silent: after 1 s of arrival clock and 1 s of plot time behind it is not waited for
    assert m.waited(now=0.6).all() and not m.waited(now=2.0)[0]
    assert [c.time.tolist() for c in m.release(now=2.0)] == [[11.7], [12.9]] and m.frontier == 19.0
    m.push(batch([300.0, 300.5, 301.0], 0), arrival=0.7, source="a")  # a run of 3 > jump_confirm 2
    assert m.rejected["time_jump"] == 1 and m.watermark[0] == 301.0  # the clock moved: taken
    with pytest.raises(ValueError, match="slack"):
        MergeSettings(slack=-1.0)
    with pytest.raises(ValueError, match="unknown merge"):
        MergeSettings.from_parameters({"merge.lateness": 3})


def test_many_messages_at_once_equal_one_by_one(messages):
    """The node's path (cdr.decode_plot_arrays + push_messages per receive batch) against the
    offline one (decode_plot_array + push_columns per message): same plots, same cells."""
    from radar_bias_ros.io import cdr

    raws = [cdr.encode_plot_columns(m.plots) for m in messages]
    raws[40:40] = [b"\x00\x01\x00\x00junk", raws[10][:-3]]  # undecodable: skipped
    topics = [m.topic for m in messages]
    topics[40:40] = ["x", "y"]
    arrival = np.array([m.log_time_ns * 1e-9 for m in messages])
    arrival = np.r_[arrival[:40], arrival[39], arrival[39], arrival[40:]]
    offline = _run(messages, arrival[np.r_[0:40, 42:len(arrival)]])
    cfg = load_config(CONFIG, node_name="bias_estimator")
    live = MergedEstimator(cfg.network, estimator_settings(cfg.parameters))
    rng = np.random.default_rng(3)
    i = 0
    while i < len(raws):
        k = int(rng.integers(1, 300))
        cols, counts, stamps, errors = cdr.decode_plot_arrays(raws[i:i + k])
        live.push_messages(cols, counts, arrival[i:i + k], topics[i:i + k], stamps * 1e-9)
        live.release()
        i += k
    assert live.merge.held == offline.merge.held
    _same(live, offline)


def test_decode_plot_arrays_equals_decode_plot_array(messages):
    from radar_bias_ros.io import cdr

    raws = [cdr.encode_plot_columns(m.plots) for m in messages[:400]]
    one = cdr.encode_plot_array([1], ["R"], ["T"], [1.0], [0.5])
    bad = [b"\x00\x01\x00\x00junk", raws[5][:-3], one[:-1], b"\x01\x01\x00\x00" + raws[7][4:],
           one.replace(b"R\x00", b"\xff\x00")]  # truncated, big-endian, not UTF-8
    big = cdr.encode_plot_columns(cdr.PlotColumns.concatenate([m.plots for m in messages[:30]]))  # > 16 plots
    raws = raws[:100] + bad + [big, cdr.encode_plot_array([], [], [], [], [], header_stamp_ns=7)] + raws[100:]
    cols, counts, stamps, errors = cdr.decode_plot_arrays(raws)
    want, want_counts, want_stamps = [], [], []
    for raw in raws:
        try:
            c = cdr.decode_plot_array(raw)
        except cdr.CdrError:
            want_counts.append(-1)
            continue
        want.append(c)
        want_counts.append(len(c))
        want_stamps.append(c.header_stamp_ns)
    ref = cdr.PlotColumns.concatenate(want)
    for f in ("stamp_ns", "radar_id", "target_id", "range", "azimuth", "frame_id"):
        np.testing.assert_array_equal(getattr(cols, f), getattr(ref, f))
    assert counts.tolist() == want_counts and len(errors) == len(bad)
    assert stamps[counts >= 0].tolist() == want_stamps


def test_the_estimator_guards_time_jumps_as_the_merge_does():
    """OnlineEstimator's guard (plots.TimeJumpGuard): ahead of the newest plot by more than
    max_time_jump, rejected until more than jump_confirm in a row; a plot in time resets the run."""
    from radar_bias_ros.core.estimator import EstimatorSettings, OnlineEstimator
    from radar_bias_ros.core.network import Network, Radar

    net = Network((Radar("R1", 0.0, 0.0, 70.0, 0.0014, 5.0), Radar("R2", 1e4, 0.0, 70.0, 0.0014, 5.0)))
    est = OnlineEstimator(net, EstimatorSettings(max_time_jump=60.0, jump_confirm=2))

    def add(*t):
        t = np.asarray(t, float)
        est.add(PlotBatch(t, np.zeros(len(t), np.int64), np.array(["A"] * len(t)), np.full(len(t), 1e5),
                          np.full(len(t), 1.0)))

    add(10.0)
    add(200.0, 201.0)  # a run of 2: rejected
    add(20.0)  # in time: the run starts again
    add(300.0)
    assert est.rejected["time_jump"] == 3 and est.newest_time == 20.0 and est.accepted == 2
    add(301.0, 302.0)  # a run of 3 > jump_confirm: the clock moved
    assert est.rejected["time_jump"] == 3 and est.newest_time == 302.0 and est.accepted == 4


def test_a_resent_plot_is_a_duplicate_before_and_after_its_release_and_a_stale_one_late():
    """Re-sends are classified by plot time alone, as the node's timing cannot change them: an
    exact re-send is `duplicate` whether its original is still held (the segmenter counts it) or
    already released (the merge remembers it); one more than RESEND_HORIZON behind its radar's
    newest plot is `late`, held original or not; a new plot below the frontier is `late`."""
    from radar_bias_ros.core.merge import RESEND_HORIZON
    from radar_bias_ros.io import cdr

    cfg = load_config(CONFIG, node_name="bias_estimator")
    ids = cfg.network.radar_ids
    assert 50.0 - 10.2 > RESEND_HORIZON > 50.0 - 48.3

    def message(t, target="T", radars=ids[:3]):  # radar ids[3] silent: everything held until it speaks
        n = len(radars)
        return cdr.encode_plot_array([int((1e6 + t) * 1e9)] * n, list(radars), [target] * n, [1e5] * n, [1.0] * n)
    held = [message(10.2), message(10.2),              # a re-send while its original is held
            message(48.3), message(50.0),
            message(10.2),                             # stale (40 s behind), original still held
            message(50.5, radars=ids[3:])]             # radar 3 speaks: the frontier passes 49
    after = [message(48.3),                            # re-send of a released plot
             message(10.2),                            # stale re-send of a released plot
             message(45.0, target="U")]                # a new plot below the frontier

    def run(batches):
        est = MergedEstimator(cfg.network, estimator_settings(cfg.parameters),
                              MergeSettings(max_lateness=1.0, slack=0.5, step=1.0))
        for raws in batches:
            cols, counts, stamps, errors = cdr.decode_plot_arrays(raws)
            est.push_messages(cols, counts, np.zeros(len(raws)), ["s"] * len(raws), stamps * 1e-9)
            est.release(now=0.0)
        est.flush()
        return est, est.core.statistics()["rejected"]

    one_by_one, rejected = run([[m] for m in held + after])
    assert one_by_one.merge.frontier == 1e6 + 49.0
    assert (rejected["duplicate"], rejected["late"]) == (6, 9)
    assert one_by_one.merge.rejected == Counter(duplicate=3, late=9)  # the segmenter: the held re-send
    # all at once (a loaded node: no release between them) or the late ones in one vectorised pass
    assert run([held[:1], held[1:] + after[:2]])[1] == rejected - Counter(late=3)
    assert run([[m] for m in held] + [after])[1] == rejected


def test_messages_in_groups_equal_one_by_one(messages):
    """`radar-bias estimate`'s path (add_many_columns per group of messages) against add_columns per
    message, on a stream with late, re-sent, empty and malformed messages: the same segments
    closed after each message, the same estimate, counters, frontier and held plots."""
    from radar_bias_ros.io import cdr

    rng = np.random.default_rng(11)
    msgs = []
    for i, m in enumerate(messages):
        c, u = m.plots, rng.random()
        if u < 0.05:  # out of order: some of these come after their cell was released
            c = cdr.PlotColumns(c.stamp_ns - int(rng.uniform(1, 8) * 1e9), *(getattr(c, f) for f in c.FIELDS[1:]),
                                header_stamp_ns=c.header_stamp_ns)
        elif u < 0.07:  # an empty message: its header stamp is watermark evidence
            c = cdr.PlotColumns.empty()
            c.header_stamp_ns = m.plots.header_stamp_ns
        elif u < 0.075 and i > 600:  # a NaN range: that group goes one by one
            c = cdr.PlotColumns(*(getattr(c, f).copy() for f in c.FIELDS), header_stamp_ns=c.header_stamp_ns)
            c.range[0] = np.nan
        msgs.append(type(m)(m.topic, m.log_time_ns, c))
        if u > 0.97:  # re-sent
            msgs.append(type(m)(m.topic, m.log_time_ns + 1, c))
    arrival = [m.log_time_ns * 1e-9 for m in msgs]
    one = _run(msgs, arrival)
    cfg = load_config(CONFIG, node_name="bias_estimator")
    grouped = MergedEstimator(cfg.network, estimator_settings(cfg.parameters))
    ref = MergedEstimator(cfg.network, estimator_settings(cfg.parameters))
    sizes = rng.integers(1, 200, len(msgs))
    i = 0
    while i < len(msgs):
        group = msgs[i:i + int(sizes[i])]
        closed = grouped.add_many_columns(cdr.PlotColumns.concatenate([m.plots for m in group]),
                                          [len(m.plots) for m in group], arrival[i:i + len(group)],
                                          [m.topic for m in group], [m.plots.header_stamp_ns * 1e-9 for m in group])
        for m, t, got in zip(group, arrival[i:], closed):
            c = m.plots
            want = ref.add_columns(c.time, c.radar_id, c.target_id, c.range, c.azimuth, arrival=t, source=m.topic,
                                   stamp=c.header_stamp_ns * 1e-9)
            assert [(s.target_id, s.reason) for s in got] == [(s.target_id, s.reason) for s in want]
        i += len(group)
    rejected = one.core.statistics()["rejected"]
    assert rejected["late"] > 0 and rejected["duplicate"] > 0 and rejected["non_finite"] > 0
    _same(grouped, one)
    assert grouped.merge.frontier == one.merge.frontier and grouped.merge.held == one.merge.held
    grouped.flush(), one.flush()
    _same(grouped, one)
