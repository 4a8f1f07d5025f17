"""The window's array store against a plain list of segments (core/segment_store.py).

Segments come with t_end out of order, expire in bursts, some are replaced; after every step
the window must hold exactly the segments a list would, in their order, with the totals of a
correctly rounded sum over them (to the TwoSum's last bits; exactly after resum())."""

import math

import numpy as np

from radar_bias_ros.core.gls import SegmentInformation
from radar_bias_ros.core.information import InformationWindow

IDS = ["A", "B", "C"]


def _segment(rng: np.random.Generator, t_end: float) -> SegmentInformation:
    h = rng.normal(size=(5, 3)) * rng.choice([1e-3, 1.0, 1e4], size=3)
    plots = rng.integers(0, 30, size=3)
    h[:, plots == 0] = 0.0  # a radar without plots informs nothing
    return SegmentInformation(h.T @ h, h.T @ rng.normal(size=5), plots, t_end - 60.0, t_end, 1.0, 4)


def _fsums(segs: list[SegmentInformation]) -> tuple[np.ndarray, np.ndarray]:
    info = np.array([[math.fsum(s.information[i, j] for s in segs) for j in range(3)] for i in range(3)])
    return info, np.array([math.fsum(s.vector[i] for s in segs) for i in range(3)])


def test_store_matches_a_list_through_adds_expiries_and_replaces():
    rng = np.random.default_rng(5)
    w = InformationWindow(IDS, 300.0, resum_every=7)
    held: list[SegmentInformation] = []
    t = 0.0
    for step in range(400):
        t += rng.uniform(0.0, 8.0)
        for _ in range(rng.integers(0, 4)):
            s = _segment(rng, t - rng.uniform(0.0, 120.0))  # t_end out of order
            w.add(s)
            held.append(s)
        if held and step % 5 == 0:  # a rebuilt segment takes the place of a held one
            i = int(rng.integers(len(held)))
            new = _segment(rng, held[i].t_end)
            w.replace(held[i], new)
            held[i] = new
        dropped = w.expire(t)
        keep = [s for s in held if not s.t_end < t - 300.0]
        assert dropped == len(held) - len(keep)
        held = keep
        assert w.segments == held and w.segment_count == len(held)
        assert all(w.holds(s) for s in held)
        assert w.plot_count == sum(int(s.plot_count.sum()) for s in held)
        info, vec = _fsums(held)
        scale = max(np.abs(info).max(initial=0.0), 1.0)
        np.testing.assert_allclose(w.information, info, rtol=0, atol=1e-14 * scale)
        np.testing.assert_allclose(w.vector, vec, rtol=0, atol=1e-14 * max(np.abs(vec).max(initial=0.0), 1.0))
    w.resum()
    info, vec = _fsums(held)
    assert np.array_equal(w.information, info) and np.array_equal(w.vector, vec)


def test_a_segment_not_held_cannot_be_replaced_and_state_round_trips():
    rng = np.random.default_rng(6)
    w = InformationWindow(IDS, 300.0)
    segs = [_segment(rng, 100.0 + i) for i in range(200)]
    for s in segs:
        w.add(s)
    w.expire(100.0 + 300.0 + 150.0)  # the first 150 go
    assert not w.holds(segs[0]) and w.holds(segs[-1])
    try:
        w.replace(segs[0], segs[1])
    except ValueError as exc:
        assert "not in the window" in str(exc)
    else:
        raise AssertionError("replace of an expired segment accepted")
    back = InformationWindow.from_state(w.to_state(), IDS)
    assert back.segment_count == 50 and np.array_equal(back.information, w.information)


def test_extend_equals_adding_each_then_resum():
    rng = np.random.default_rng(7)
    segs = [_segment(rng, 100.0 + rng.uniform(0, 50)) for _ in range(300)]
    one, many = InformationWindow(IDS, 300.0), InformationWindow(IDS, 300.0)
    for s in segs:
        one.add(s)
    one.resum()
    many.extend(segs)
    assert many.segments == segs and many.plot_count == one.plot_count
    assert np.array_equal(many.information, one.information) and np.array_equal(many.vector, one.vector)
    assert one.expire(420.0) == many.expire(420.0) > 0 and many.segments == one.segments
