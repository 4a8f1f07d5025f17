"""Fuzz (issue 14): mutated configs, bags, pcaps, state and cache files and raw CDR, fixed seeds.

Every command run must end with exit 0 or 2, no traceback, stderr of short lines (one line on
an error), nothing touched outside its output path, peak RSS below RSS_LIMIT. In-process, the
readers may only raise their own one-line errors. Bounded to about 30 s.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT

EXE = str(Path(sys.prefix) / "bin" / "radar-bias")
CONFIG = ROOT / "config" / "novosibirsk.yaml"
RSS_LIMIT_MB = 600
HOSTILE = ["1e308", "-1", ".nan", ".inf", "[1, 2]", "abc", "1" + "0" * 400, "{}", "''", "-1e-300", "true",
           "\"\u00e9\u00e9\"", "[" * 50 + "]" * 50, "0", "1e-9", "100000000"]

# runs argv[1:] in the cwd, passes its exit code and stderr through, prints its peak RSS [kB]
RSS_OF = """import resource, subprocess, sys
r = subprocess.run(sys.argv[1:], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
sys.stderr.write(r.stderr)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
sys.exit(r.returncode)"""


def tree(path: Path, skip: str) -> dict:
    return {str(p.relative_to(path)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(path.rglob("*")) if not str(p.relative_to(path)).startswith(skip)}


def run_checked(cwd: Path, *args: str, out: str = "out") -> int:
    """Run radar-bias with args in cwd and check everything the issue asks of a run."""
    before = tree(cwd, out)
    r = subprocess.run([sys.executable, "-c", RSS_OF, EXE, *args], cwd=cwd, capture_output=True, text=True,
                       timeout=120)
    what = f"radar-bias {' '.join(args)}"
    assert r.returncode in (0, 2), f"{what}: exit {r.returncode}\n{r.stderr[-3000:]}"
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in r.stderr, f"{what}:\n{r.stderr[-3000:]}"
    assert all(len(ln) < 300 for ln in lines), f"{what}: long line\n{r.stderr[:1000]}"
    assert r.returncode == 0 or len(lines) == 1, f"{what}: exit 2 needs one line\n{r.stderr[-2000:]}"
    assert len(lines) <= 3, f"{what}: too many lines\n{r.stderr[-2000:]}"
    rss = int(r.stdout.split()[-1]) / 1e3
    assert rss < RSS_LIMIT_MB, f"{what}: peak RSS {rss:.0f} MB"
    assert tree(cwd, out) == before, f"{what}: touched something outside its output"
    return r.returncode


def _rmtree(p: Path) -> None:
    import shutil

    shutil.rmtree(p, ignore_errors=True)


def mutate_bytes(rng: np.random.Generator, data: bytes) -> bytes:
    b = bytearray(data)
    kind = rng.integers(5)
    if kind == 0:  # flip a few bytes
        for i in rng.integers(0, len(b), size=rng.integers(1, 8)):
            b[i] = int(rng.integers(256))
    elif kind == 1:  # truncate
        del b[int(rng.integers(8, len(b))):]
    elif kind == 2:  # an absurd length field somewhere
        i = int(rng.integers(8, len(b) - 8))
        b[i:i + 8] = rng.choice([b"\xff" * 8, struct.pack("<Q", 1 << 40), b"\x01" * 8])
    elif kind == 3:  # garbage inserted
        i = int(rng.integers(8, len(b)))
        b[i:i] = rng.integers(0, 256, size=int(rng.integers(1, 64)), dtype=np.uint8).tobytes()
    else:  # a run zeroed
        i = int(rng.integers(8, len(b)))
        b[i:i + int(rng.integers(1, 200))] = b"\0" * len(b[i:i + 200][:int(rng.integers(1, 200))])
    return bytes(b)


def mutate_yaml(rng: np.random.Generator, text: str) -> str:
    lines = text.splitlines()
    values = [i for i, ln in enumerate(lines) if ":" in ln and not ln.strip().startswith("#")]
    for _ in range(int(rng.integers(1, 4))):
        i = int(rng.choice(values))
        key, _, _ = lines[i].partition(":")
        choice = rng.integers(3)
        if choice == 0:
            lines[i] = f"{key}: {rng.choice(HOSTILE)}"
        elif choice == 1:
            del lines[i]
            values = [j for j in values if j < len(lines)]
        else:
            lines[i] = lines[i][: int(rng.integers(0, len(lines[i]) + 1))]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    w = tmp_path_factory.mktemp("fuzz")
    (w / "config.yaml").write_bytes(CONFIG.read_bytes())
    from radar_bias_ros.io.bag import BagWriter

    rng = np.random.default_rng(0)
    with BagWriter(w / "good", chunk_size=4000) as bw:
        for k in range(120):
            t = 1.8e9 + 2.5 * k + np.arange(6) * 0.01
            bw.write_plots("/radar_plots", int(t[-1] * 1e9), t, rng.choice(["TOLMACHEVO_1", "EAST_225"], 6),
                           rng.choice(["A1", "B22", "C333"], 6), rng.uniform(1e4, 2e5, 6), rng.uniform(0, 6, 6))
    return w


def test_fuzz_configs(work):
    rng = np.random.default_rng(14)
    base = CONFIG.read_text()
    for i in range(7):
        (work / "c.yaml").write_text(mutate_yaml(rng, base))
        cmd = [["accuracy", "--config", "c.yaml", "--at", "1000,2000"],
               ["estimate", "good", "--config", "c.yaml", "--quiet"]][i % 2]
        run_checked(work, *cmd)


def test_fuzz_bags(work):
    rng = np.random.default_rng(15)
    (mcap,) = (work / "good").glob("*.mcap")
    data = mcap.read_bytes()
    for i in range(8):
        (work / "m.mcap").write_bytes(mutate_bytes(rng, data))
        args = ["--out", "out", "--quiet"] if i % 3 == 0 else ["--json", "--quiet"]
        run_checked(work, "estimate", "m.mcap", "--config", "config.yaml", *args)
        _rmtree(work / "out")


def test_fuzz_pcaps(work):
    asterix = pytest.importorskip("asterix")
    rng = np.random.default_rng(16)
    data = Path(asterix.get_sample_file("cat_034_048.pcap")).read_bytes()
    (work / "ax.yaml").write_bytes((ROOT / "config" / "asterix_sample.yaml").read_bytes())
    for _ in range(5):
        (work / "p.pcap").write_bytes(mutate_bytes(rng, data))
        run_checked(work, "import-asterix", "p.pcap", "--config", "ax.yaml", "--out", "out")
        _rmtree(work / "out")


def test_fuzz_cdr_in_process():
    """2000 mutated RadarPlotArray messages: decoded (consistent columns) or CdrError, nothing else."""
    from radar_bias_ros.io import cdr

    rng = np.random.default_rng(17)
    msgs = []
    for n, ids in ((5, ["TOLMACHEVO_1"] * 5), (6, ["A", "BB", "CCC", "A", "BB", "CCC"])):
        msgs.append(cdr.encode_plot_array(np.arange(n, dtype=np.int64) * 10**9, np.array(ids),
                                          np.array([f"T{i}" for i in range(n)]), np.full(n, 5e4), np.ones(n)))
    for i in range(2000):
        raw = mutate_bytes(rng, msgs[i % 2])
        try:
            c = cdr.decode_plot_array(raw)
        except cdr.CdrError:
            continue
        assert len({len(c.stamp_ns), len(c.radar_id), len(c.target_id), len(c.range), len(c.azimuth)}) == 1


def test_fuzz_state_files_in_process(tmp_path):
    """Mutated state files (checksum recomputed or not): loaded, set aside or refused, never a crash."""
    import hashlib

    from radar_bias_ros.core.estimator import EstimatorSettings, OnlineEstimator
    from radar_bias_ros.io.config import load_config
    from radar_bias_ros.io.state import StateFile

    cfg = load_config(CONFIG, node_name="bias_estimator")
    settings = EstimatorSettings.from_parameters(cfg.parameters)
    good = StateFile(tmp_path / "s.json")
    good.save(OnlineEstimator(cfg.network, settings).snapshot())
    text = (tmp_path / "s.json").read_text()
    rng = np.random.default_rng(18)
    for i in range(200):
        f = tmp_path / f"m{i}.json"
        doc = json.loads(text)
        if i % 2:  # bad content under a valid checksum
            keys = list(doc["payload"])
            doc["payload"][str(rng.choice(keys))] = json.loads(str(rng.choice(
                ['[1, 2]', '"a"', 'null', '{"x": 1}', '[["a"]]', '-1e308', '[]', '{}'])))
            doc["sha256"] = hashlib.sha256(json.dumps(doc["payload"], sort_keys=True).encode()).hexdigest()
            f.write_text(json.dumps(doc))
        else:
            f.write_bytes(mutate_bytes(rng, text.encode()))
        est = OnlineEstimator(cfg.network, settings)
        try:
            state = StateFile(f).load()
            if state is not None:
                est.restore(state)
        except ValueError as exc:
            assert len(str(exc)) < 300


def test_fuzz_cache_files_in_process(tmp_path):
    """Mutated grid caches: served only when they hold eq. 8, else rebuilt; never a crash."""
    from radar_bias_ros.core.accuracy_grid import GridSpec
    from radar_bias_ros.io import grid_cache
    from radar_bias_ros.io.config import load_network

    net = load_network(CONFIG)
    spec = GridSpec(-40e3, 40e3, -40e3, 40e3, 8000.0)
    grid, _ = grid_cache.load_or_build_grid(net, spec, tmp_path)
    (path,) = tmp_path.glob("*.npz")
    data = path.read_bytes()
    rng = np.random.default_rng(19)
    for _ in range(30):
        path.write_bytes(mutate_bytes(rng, data))
        got, status = grid_cache.load_or_build_grid(net, spec, tmp_path)
        np.testing.assert_allclose(got.per_radar, grid.per_radar, rtol=1e-9)
