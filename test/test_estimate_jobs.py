"""`radar-bias estimate --jobs N`: the aircraft partitioned over processes give the result of one
process (core.partition, commands.estimate_jobs), and that result is a good estimate."""

from __future__ import annotations

import json
import subprocess
from collections import Counter
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from radar_bias_ros.cli import main
from radar_bias_ros.commands.estimate import estimator_settings
from radar_bias_ros.commands.estimate_jobs import estimate_bag_jobs
from radar_bias_ros.core.estimator import OnlineEstimator
from radar_bias_ros.core.partition import BackEstimator, FrontEstimator, fixed_settings, share_of
from radar_bias_ros.io.bag import open_bag
from radar_bias_ros.io.config import load_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "novosibirsk.yaml"
RTOL = 1e-9


def _simulate(out: Path, true_deg: list[float], duration: float = 1200, targets: int = 24) -> Path:
    code = main(["simulate", "--config", str(CONFIG), "--duration", str(duration), "--out", str(out), "--seed", "3",
                 "--targets", str(targets), "--true-bias", ",".join(map(str, true_deg)), "--turn-fraction", "0.2",
                 "--detection-probability", "0.95", "--gross-error-probability", "0.002", "--sectors", "16"])
    assert code == 0
    return out


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    return _simulate(tmp_path_factory.mktemp("jobs") / "small_bias", [0.1, -0.2, 0.3, -0.05])


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG, node_name="bias_estimator")


def _truth(bag: Path) -> np.ndarray:
    return np.array(json.loads((bag / "ground_truth.json").read_text())["azimuth_bias"])


def _assert_same(a, b) -> None:
    sa, sb = a.solution, b.solution
    assert (sa.segment_count, sa.plot_count) == (sb.segment_count, sb.plot_count)
    np.testing.assert_allclose(sa.azimuth_bias, sb.azimuth_bias, rtol=RTOL, atol=0)
    np.testing.assert_allclose(sa.covariance, sb.covariance, rtol=RTOL, atol=0)
    np.testing.assert_allclose(sa.full_covariance, sb.full_covariance, rtol=RTOL, atol=0)
    for kind in ("range_bias", "range_gain", "time_bias"):  # to 1e-9 of the largest of each kind
        va, vb = np.asarray(getattr(sa, kind), float), np.asarray(getattr(sb, kind), float)
        np.testing.assert_allclose(va, vb, rtol=0, atol=RTOL * np.nanmax(np.abs(vb), initial=1e-300))
    la, lb = a.statistics["linearised_about"], b.statistics["linearised_about"]
    assert la.get("settled") == lb.get("settled")
    ra, rb = np.asarray(la.get("reference_bias", [])), np.asarray(lb.get("reference_bias", []))
    np.testing.assert_allclose(ra, rb, rtol=RTOL, atol=RTOL * np.abs(rb).max(initial=0.0))
    strip = ("linearised_about",)
    assert {k: v for k, v in a.statistics.items() if k not in strip} == \
        {k: v for k, v in b.statistics.items() if k not in strip}
    assert (a.messages, a.plots) == (b.messages, b.plots)


@pytest.fixture(scope="module")
def one(bag, cfg):
    """--jobs 1 (in this process)."""
    return estimate_bag_jobs(bag, cfg.network, estimator_settings(cfg.parameters), 1)


def test_any_number_of_jobs_gives_the_result_of_one(bag, cfg, one):
    _assert_same(estimate_bag_jobs(bag, cfg.network, estimator_settings(cfg.parameters), 3), one)
    sol = one.solution
    sigma = np.sqrt(np.diag(sol.covariance))
    assert all(sol.observable) and sol.segment_count > 100
    assert np.all(np.abs(sol.azimuth_bias - _truth(bag)) < 3 * sigma)
    assert one.statistics["passes"] == 2
    # the linearisation point is the first pass's λ̂: within a few of its σ of the final one
    lam_ref = np.array(one.statistics["linearised_about"]["reference_bias"])[:len(sol.azimuth_bias)]  # λ first
    assert np.all(np.abs(lam_ref - sol.azimuth_bias) < 1e-4)


def test_shares_together_are_the_single_estimator(bag, cfg):
    """The partition machinery alone changes nothing: a plain OnlineEstimator (de-rotation off,
    the same fixed λ_ref), fed message by message, holds exactly the segments of three shares
    fed by one front."""
    base = estimator_settings(cfg.parameters)
    settings = fixed_settings(replace(base, segmenter=replace(base.segmenter,
                                                              reference_bias=np.radians([0.1, -0.2, 0.3, -0.05]))))
    plain = OnlineEstimator(cfg.network, settings)
    backs = [BackEstimator(cfg.network, settings) for _ in range(3)]
    front = FrontEstimator(cfg.network, settings, 3, lambda j, plots, clock: backs[j].add_share(plots, clock))
    for m in open_bag(bag).plot_messages():
        cols = (m.plots.time, m.plots.radar_id, m.plots.target_id, m.plots.range, m.plots.azimuth)
        plain.add_columns(*cols)
        front.add_columns(*cols)
    plain.flush()
    for b in backs:
        b.flush()

    def key(seg):
        return (seg.t_start, seg.t_end, tuple(seg.plot_count))

    # the same segments (times, plots per radar), their information equal to rounding (segments
    # closed together are computed as one batch: the companions differ between the runs)
    ours = sorted((g for b in backs for g in b.window.segments), key=key)
    theirs = sorted(plain.window.segments, key=key)
    assert [key(g) for g in ours] == [key(g) for g in theirs] and len(ours) > 100
    for a, b in zip(ours, theirs):
        scale = np.abs(b.information).max()
        np.testing.assert_allclose(a.information, b.information, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(a.vector, b.vector, rtol=0, atol=1e-9 * np.abs(b.vector).max())
    assert all(len(b.window.segments) > 20 for b in backs)
    assert front.accepted == plain.accepted and front.rejected == plain.rejected
    assert sum((Counter(b.segmenter.stats) for b in backs), Counter()) == plain.segmenter.stats


def test_share_of_is_stable_and_covers_every_share():
    ids = np.array([f"{a:06X}" for a in range(500)])
    s = share_of(ids, 3)
    assert set(s.tolist()) == {0, 1, 2} and np.array_equal(s, share_of(ids[::-1], 3)[::-1])
    assert share_of(np.array(["3C660C"]), 2).tolist() == [1]  # crc32 0x… is odd: fixed across runs


def test_large_bias_linearised_about_the_first_pass(tmp_path, cfg):
    """λ of 2°: linearised about the first pass's θ̂, λ̂ within 3σ of the truth, equal for 1 and
    2 jobs; with de-rotation off, one pass about 0."""
    bag = _simulate(tmp_path / "large", [2.0, -1.5, 0.5, 1.0])
    settings = estimator_settings(cfg.parameters)
    one = estimate_bag_jobs(bag, cfg.network, settings, 1)
    _assert_same(estimate_bag_jobs(bag, cfg.network, settings, 2), one)
    sigma = np.sqrt(np.diag(one.solution.covariance))
    assert np.all(np.abs(one.solution.azimuth_bias - _truth(bag)) < 3 * sigma)
    no_derotation = estimate_bag_jobs(bag, cfg.network, replace(settings, derotate=False), 1)
    assert no_derotation.statistics["passes"] == 1 and no_derotation.statistics["linearised_about"] == {}


def test_cli_jobs_2_equals_jobs_1(bag, one):
    """A whole process with its two worker processes, against --jobs 1."""
    out = subprocess.run([sys.executable, "-m", "radar_bias_ros.cli", "estimate", str(bag), "--config", str(CONFIG),
                          "--json", "--quiet", "--jobs", "2"], capture_output=True, text=True, check=True)
    assert out.stderr == ""
    two, one = json.loads(out.stdout), one.solution.to_json_dict()
    assert one["segment_count"] == two["segment_count"] > 100
    np.testing.assert_allclose(two["azimuth_bias"], one["azimuth_bias"], rtol=RTOL, atol=0)
    np.testing.assert_allclose(two["covariance"], one["covariance"], rtol=RTOL, atol=0)


def test_jobs_refuses_out_and_zero(bag, tmp_path, capsys):
    assert main(["estimate", str(bag), "--config", str(CONFIG), "--jobs", "2", "--out", str(tmp_path / "e")]) == 2
    assert "--out" in capsys.readouterr().err and not (tmp_path / "e").exists()
    for bad in ("0", "65"):
        assert main(["estimate", str(bag), "--config", str(CONFIG), "--jobs", bad]) == 2
        assert "--jobs" in capsys.readouterr().err
