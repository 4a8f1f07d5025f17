"""The runs closing together are split in batches of at most SPLIT_BATCH_PLOTS plots (memory bound):
any batch size gives the same segments, and their information to rounding."""

import numpy as np
import pytest

from radar_bias_ros.core import segmenter as seg_module
from radar_bias_ros.core.model import DEFAULT_ESTIMATE, BiasModel
from radar_bias_ros.core.segmenter import Segmenter
from radar_bias_ros.core.simulator import Scenario, scan_batches, simulate

from test_pipeline import BIAS, novosibirsk


def _segments(net, batches, settled: bool) -> list:
    model = BiasModel(len(net), DEFAULT_ESTIMATE)
    seg = Segmenter(net, model=model)
    ref = np.zeros(model.size)
    out = []
    for b in batches:
        out += seg.add(b, reference_bias=ref, settled=settled)
    return out + seg.flush()  # the flush closes every aircraft's run at once: many batches


@pytest.mark.parametrize("settled", [False, True])
def test_any_batch_size_gives_the_same_segments(monkeypatch, settled):
    net = novosibirsk()
    plots, _ = simulate(Scenario(net, BIAS, n_targets=30, duration=600.0, turn_fraction=0.2, seed=5))
    batches = [b for _, b in scan_batches(plots, net)]
    monkeypatch.setattr(seg_module, "SPLIT_BATCH_PLOTS", 10**9)  # every step's runs in one batch
    whole = _segments(net, batches, settled)
    monkeypatch.setattr(seg_module, "SPLIT_BATCH_PLOTS", 50)  # a batch per run or two
    cut = _segments(net, batches, settled)
    assert len(whole) > 20 and len(cut) == len(whole)
    for a, b in zip(whole, cut):
        assert (a.target_id, a.reason, a.information.t_start, a.information.t_end) == \
            (b.target_id, b.reason, b.information.t_start, b.information.t_end)
        np.testing.assert_array_equal(a.information.plot_count, b.information.plot_count)
        scale = np.abs(a.information.information).max()
        np.testing.assert_allclose(b.information.information, a.information.information, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(b.information.vector, a.information.vector, rtol=1e-9,
                                   atol=1e-12 * np.abs(a.information.vector).max())
