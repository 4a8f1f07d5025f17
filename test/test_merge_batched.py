"""core.merge: EventTimeMerge.push_release_many (compiled runs of messages) against push() then
release() per message, on random interleavings of 4 radars' streams with delays, a stalled radar,
re-sends (held, released and stale), late plots, empty messages with and without stamps and time
jumps: the same cells after each message, the same counts, the same state (issue 12)."""

from __future__ import annotations

import numpy as np
import pytest

from radar_bias_ros.core import kernels
from radar_bias_ros.core.merge import EventTimeMerge, MergeSettings
from radar_bias_ros.core.plots import PlotBatch

SETTINGS = MergeSettings(max_lateness=5.0, slack=2.0, step=1.0)


def _batch(time, radar, target) -> PlotBatch:
    n = len(time)
    return PlotBatch(np.asarray(time, float), np.asarray(radar, np.int64), np.array([f"T{g}" for g in target]),
                     np.full(n, 1e5) + np.arange(n), np.linspace(0.1, 1.0, n) if n else np.empty(0))


def _stream(seed: int, speed: float, duration: float = 1500.0):
    """(plots, arrival, source, stamp) per message, in arrival order, replayed at ×speed."""
    rng = np.random.default_rng(seed)
    msgs = []
    for k in range(4):
        period, delay = rng.uniform(4.0, 10.0), [0.0, 0.5, 3.0, 7.0][k]
        topic = f"r{min(k, 2)}"  # radars 2 and 3 share a topic: its empty messages are evidence for both
        t = rng.uniform(0.0, period)
        while t < duration:
            for sector in range(4):
                n = int(rng.integers(0, 9))
                lo = t + sector * period / 4
                times = np.sort(lo + rng.uniform(0.0, period / 4, n))
                if n > 2 and rng.random() < 0.2:  # a sector's own small disorder (within slack)
                    times[[0, -1]] = times[[-1, 0]]
                end = lo + period / 4
                arrival = (end + delay + rng.uniform(0.0, 0.05)) / speed
                if k == 1 and 300.0 < end < 400.0:  # a stall: a burst arrives at once, far too late
                    arrival = (400.0 + rng.uniform(0.0, 2e-4)) / speed
                stamp = end if rng.random() < 0.9 else None
                msgs.append([_batch(times, np.full(n, k), rng.integers(0, 12, n)), arrival, topic, stamp])
            t += period
    msgs.sort(key=lambda m: m[1])
    out = []
    for i, m in enumerate(msgs):
        out.append(m)
        u = rng.random()
        if u < 0.03 and i > 50:  # a re-send of a recent (held or released) or an old (stale) message
            back = int(rng.choice([1, 5, 20, 150]))
            old = out[-1 - min(back, len(out) - 1)]
            out.append([old[0], m[1], old[2], old[3]])
        elif u < 0.05 and len(m[0]):  # plots stamped in the past: late
            p = m[0]
            out[-1] = [PlotBatch(p.time - rng.uniform(3.0, 40.0), p.radar, p.target, p.range, p.azimuth), *m[1:]]
        elif u < 0.06:  # the arrival clock runs back a little: push() takes the running maximum
            out[-1] = [m[0], m[1] - 0.3 / speed, m[2], m[3]]
    jump = len(out) // 3  # a bogus stamp far ahead (rejected), then a confirmed clock move at the end
    out.insert(jump, [_batch([5e4, 5e4 + 1], [0, 0], [1, 2]), out[jump][1], "r0", None])
    tail = out[-1][1]
    out.append([_batch(np.arange(5) + 1e5, [3] * 5, [3] * 5), tail + 0.1 / speed, "r2", 1e5])
    out.append([_batch([], [], []), tail + 0.2 / speed, "r2", 1e5 + 9])
    out.append([_batch([1e5 + 10.0], [3], [3]), tail + 0.3 / speed, "r2", None])
    return out


def _state(m: EventTimeMerge) -> dict:
    pending, released = PlotBatch.concatenate(m._pending), PlotBatch.concatenate(m._released)
    fields = ("time", "radar", "target", "range", "azimuth")
    return {
        "arrays": [a.tolist() for a in (m.watermark, m.last_arrival, m.newest, m.decided, m._ref[:m._n_ref])],
        "clocks": (m.latest_arrival, m.first_arrival, m.frontier, m._n_ref, m._jump_guard.run),
        "rejected": +m.rejected,
        "sources": m._sources,
        "pending": [getattr(pending, f).tolist() for f in fields] + [m.held],
        "released": [getattr(released, f).tolist() for f in fields] + [m._n_released, m._n_kept],
    }


def _cells(cells: list[PlotBatch]) -> list:
    return [[c.time.tolist(), c.radar.tolist(), c.target.tolist(), c.range.tolist(), c.azimuth.tolist()]
            for c in cells]


def _both_routes(one: EventTimeMerge, many: EventTimeMerge, group: list) -> tuple[list, list]:
    """The cells released after each message of group ((plots, arrival, source, stamp) each):
    by push_release_many on `many`, and by push() then release() per message on `one`."""
    want = []
    for plots, arrival, source, stamp in group:
        one.push(plots, arrival, source, stamp)
        want.append(_cells(one.release()))
    bounds = np.r_[0, np.cumsum([len(m[0]) for m in group])]
    got = many.push_release_many(PlotBatch.concatenate([m[0] for m in group]), bounds, [m[1] for m in group],
                                 [m[2] for m in group], [m[3] for m in group])
    return [_cells(c) for c in got], want


@pytest.mark.skipif(not kernels.ENABLED, reason="numba missing: push_release_many is push() per message")
@pytest.mark.parametrize("seed, speed", [(1, 1.0), (2, 1.0), (3, 100.0), (4, 100.0)])
def test_batched_merge_equals_push_and_release_per_message(seed, speed):
    """×100: a stalled radar is still waited for (1 s of arrival clock) while the others run
    100 s ahead: stale re-sends of held plots."""
    stream = _stream(seed, speed)
    one = EventTimeMerge(4, SETTINGS, max_time_jump=60.0, jump_confirm=3)
    many = EventTimeMerge(4, SETTINGS, max_time_jump=60.0, jump_confirm=3)
    slow = []
    push = many.push
    many.push = lambda *a, **k: (slow.append(1), push(*a, **k))[1]  # the messages the compiled pass left
    rng = np.random.default_rng(seed)
    i = 0
    while i < len(stream):
        group = stream[i:i + int(rng.choice([1, 2, 7, 64, 300]))]
        got, want = _both_routes(one, many, group)
        assert got == want, f"messages {i}..{i + len(group)}"
        i += len(group)
        assert _state(many) == _state(one), f"after message {i}"
    r = one.rejected
    assert r["late"] > 100 and r["duplicate"] > 20 and r["time_jump"] == 2
    assert one._n_kept > 0  # the re-send memory was pruned
    assert 0 < len(slow) < 0.1 * len(stream)  # mostly compiled; re-sends and jumps the slow way
    assert _cells(one.flush()) == _cells(many.flush()) and _state(many) == _state(one)


def test_cell_order_sorts_ties_as_the_full_lexsort():
    """_cell_order sorts by the numeric keys and only the tied plots by the strings: the same
    order as one lexsort of every key (stable), with many equal times, radars and targets."""
    from radar_bias_ros.core.merge import _cell_order

    rng = np.random.default_rng(0)
    for trial in range(200):
        n = int(rng.integers(0, 60))
        t = rng.choice(rng.uniform(0, 5, 8), n) if trial % 2 else rng.uniform(0, 5, n)
        target = np.array([f"T{g}" for g in rng.integers(0, 3, n)], dtype=object if trial % 3 else str)
        p = PlotBatch(t, rng.integers(0, 3, n), target, rng.choice([1.0, 2.0], n), rng.choice([0.5, 0.7], n))
        event = rng.integers(0, 3, n)
        for first in ((), (event,)):
            want = np.lexsort((p.azimuth, p.range, p.target.astype(str), p.radar, p.time, *first))
            np.testing.assert_array_equal(_cell_order(p, *first), want)
