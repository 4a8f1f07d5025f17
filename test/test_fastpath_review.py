"""Review of the compiled fast paths (issue 12) on odd input: each must give what its
per-message / numpy reference gives, and bad input must not corrupt the accumulated state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from radar_bias_ros.core import kernels
from radar_bias_ros.core.merge import EventTimeMerge, MergeSettings
from test_merge_batched import _batch, _both_routes, _state


def _nan_arrival_stream():
    """Two radars one message a second; radar 1 falls silent after t = 5; one message of radar 0
    comes with a NaN arrival clock just after."""
    msgs = []
    for i in range(40):
        for k in range(2):
            if k == 1 and i > 5:
                continue
            arrival = math.nan if (i, k) == (6, 0) else i + 0.1 * k
            msgs.append((_batch([i + 0.5], [k], [k]), arrival, f"r{k}", None))
    return msgs


@pytest.mark.skipif(not kernels.ENABLED, reason="numba missing: push_release_many is push() per message")
def test_a_nan_arrival_clock_is_no_clock_reading_on_both_paths():
    """A NaN arrival must not enter the merge's clocks: the per-message path then judged the
    silent radar's lateness NaN (never late) and released nothing ever after, while the
    compiled path dropped it after max_lateness: their cells differed from message 13 on."""
    settings = MergeSettings(max_lateness=1.0, slack=0.0, step=1.0)
    msgs = _nan_arrival_stream()
    one, many = EventTimeMerge(2, settings), EventTimeMerge(2, settings)
    got, want = _both_routes(one, many, msgs)
    assert got == want
    assert _state(many) == _state(one)
    assert np.isfinite(one._ref[:one._n_ref]).all() and math.isfinite(one.latest_arrival)
    assert one.frontier >= 30.0  # radar 1 is no longer waited for: the cells keep coming


def test_a_segment_object_added_twice_expires_without_losing_the_window():
    """The array store keys slots by the object's id: the same SegmentInformation added twice (or
    put in place of another while held) made expire() raise KeyError after the totals were
    already taken out, leaving totals and store disagreeing (a list of segments took it)."""
    from radar_bias_ros.core.information import InformationWindow
    from test_segment_store import IDS, _fsums, _segment

    rng = np.random.default_rng(11)
    w = InformationWindow(IDS, 300.0)
    a, b, c = _segment(rng, 100.0), _segment(rng, 101.0), _segment(rng, 700.0)
    w.add(a)
    w.add(a)
    w.add(b)
    w.replace(b, a)  # b's place taken by a third copy of a
    w.add(c)
    assert w.segment_count == 4 and w.holds(a) and not w.holds(b)
    assert w.expire(500.0) == 3
    assert w.segments == [c] and w.segment_count == 1 and w.plot_count == int(c.plot_count.sum())
    info, vec = _fsums([c])
    assert np.array_equal(w.information, info) and np.array_equal(w.vector, vec)
