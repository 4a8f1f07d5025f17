"""The kernels compiled ahead of time (core/kernel_aot.py): built by the bootstrap for these very
sources, run without numba in the process, and behind argument checks that send anything the
compiled signatures do not describe to the JIT instead of reading it as raw memory. That its
bits are the reference's is test_kernels' business (it runs through this module)."""

import math
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from radar_bias_ros.cli import main
from radar_bias_ros.core import kernel_aot, kernels

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "novosibirsk.yaml"
requires_module = pytest.mark.skipif(not kernels.AOT, reason="the ahead-of-time module is not built (or RADAR_BIAS_KERNELS)")


@pytest.mark.skipif(not kernels.NUMBA or shutil.which("cc") is None or "RADAR_BIAS_KERNELS" in os.environ,
                    reason="numba or a C compiler missing, or the route chosen by RADAR_BIAS_KERNELS")
def test_the_bootstrap_built_the_module_of_these_sources():
    assert kernel_aot.LOADED and kernels.BACKEND == "aot", \
        f"no {kernel_aot.module_name()} in {kernel_aot.HERE}: run tools/bootstrap.sh"


def test_the_digest_follows_every_source(tmp_path, monkeypatch):
    """An edit of any kernel source names another module: the stale one is never loaded."""
    before = kernel_aot.digest()
    for edited in kernel_aot.SOURCES:
        copy = tmp_path / edited
        copy.mkdir()
        for name in kernel_aot.SOURCES:
            (copy / name).write_bytes((kernel_aot.HERE / name).read_bytes() + b"#" * (name == edited))
        monkeypatch.setattr(kernel_aot, "HERE", copy)
        assert kernel_aot.digest() != before, edited
        monkeypatch.undo()
    assert kernel_aot.digest() == before


@requires_module
def test_an_estimate_loads_no_numba(tmp_path):
    """A whole `radar-bias estimate` process (reading, segmenting, the window, every kernel) runs
    on the compiled module alone, with the result of the JIT route to the last byte."""
    bag = tmp_path / "bag"
    assert main(["simulate", "--config", str(CONFIG), "--duration", "900", "--out", str(bag), "--seed", "8",
                 "--targets", "16", "--true-bias", "0.1,-0.2,0.3,-0.05", "--turn-fraction", "0.2"]) == 0
    code = ("import sys; from radar_bias_ros import cli; rc = cli.main(); "
            "print('numba' in sys.modules, 'llvmlite' in sys.modules, file=sys.stderr); sys.exit(rc)")
    args = ["estimate", str(bag), "--config", str(CONFIG), "--json", "--quiet"]
    runs = {}
    for mode in ("1", "jit"):
        env = {**os.environ, "RADAR_BIAS_KERNELS": mode, "_ROS_WHEELS_BOOTSTRAP_COMPLETE": "1"}
        res = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True,
                             timeout=300)
        assert res.returncode == 0, res.stderr
        runs[mode] = res.stdout, res.stderr.split()[-2:]
    assert runs["1"][1] == ["False", "False"] and runs["jit"][1] == ["True", "True"]
    assert runs["1"][0] == runs["jit"][0] and '"azimuth_bias"' in runs["1"][0]


@requires_module
def test_a_call_the_signatures_do_not_describe_goes_to_the_jit():
    """Another layout, dtype or rank, a read-only array where the kernel writes: never handed to
    the compiled code (which would read or write it as raw memory), counted, and computed by
    the JIT (or refused by it)."""
    rng = np.random.default_rng(1)
    a = rng.normal(size=(50, 3)) * 10.0 ** rng.integers(-8, 8, size=(50, 3))
    want = np.array([math.fsum(c) for c in a.T])
    assert np.array_equal(kernels._column_fsums(np.ascontiguousarray(a.T)), want)
    assert not kernel_aot.FALLBACKS
    with pytest.warns(RuntimeWarning, match="_column_fsums called outside its compiled signature"):
        kernels._column_fsums(a.T)
    for odd in (a.T, np.asfortranarray(a.T), a.T.astype(np.float32)):  # strided, Fortran, float32
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # said once per kernel, not per call
            got = kernels._column_fsums(odd)
        assert np.allclose(got, want, rtol=1e-6) and (odd.dtype != np.float64 or np.array_equal(got, want))
    assert kernel_aot.FALLBACKS["_column_fsums"] == 4
    total = np.zeros(3)
    total.flags.writeable = False
    with pytest.raises(Exception), pytest.warns(RuntimeWarning):  # numba refuses to write a read-only array
        kernels._two_sum_rows(total, np.zeros(3), a, 1.0)
    assert not total.any() and kernel_aot.FALLBACKS["_two_sum_rows"] == 1
    with pytest.warns(RuntimeWarning):
        kernels._group_sums(a, np.zeros(50, np.int32), 1)  # an int32 key
    assert kernel_aot.FALLBACKS["_group_sums"] == 1
    kernel_aot.FALLBACKS.clear()


def test_every_kernel_has_a_signature():
    """Each kernel kernels._jit wraps is compiled ahead of time (none left to the JIT)."""
    from radar_bias_ros.core import split_kernel  # noqa: F401  (its kernel registered)
    assert set(kernels._PY) == set(kernel_aot.SIGNATURES)


def test_the_digest_covers_every_module_the_kernels_import_from():
    """A constant a kernel imports (gls.MOTION) is frozen into the machine code: the module it
    comes from is one of the digest's sources, or an edit of it would leave a stale module."""
    import re
    imported = set()
    for name in ("kernels.py", "split_kernel.py"):
        text = (kernel_aot.HERE / name).read_text()
        imported |= {m + ".py" for m in re.findall(r"^from \.(\w+) import", text, re.M)}
        imported |= {m + ".py" for m in re.findall(r"^from \. import (\w+)", text, re.M)}
    assert imported and imported <= set(kernel_aot.SOURCES), imported - set(kernel_aot.SOURCES)


def test_without_its_sources_no_module_is_loaded(tmp_path, monkeypatch):
    """A .pyc-only install cannot tell whether a module is stale: it loads none (and imports)."""
    monkeypatch.setattr(kernel_aot, "HERE", tmp_path)
    assert kernel_aot._load() is None


@requires_module
def test_without_numba_a_refused_call_runs_the_plain_function():
    """The module built, numba gone since: a call the checks refuse runs the Python function
    (slow, the same result), as every kernel did without numba before."""
    code = ("import importlib.util, sys; real = importlib.util.find_spec; "
            "importlib.util.find_spec = lambda n, *a: None if n == 'numba' else real(n, *a); "
            "import numpy as np; from radar_bias_ros.core import kernels, kernel_aot; "
            "parts = np.arange(12).reshape(4, 3); bounds = np.array([0, 1, 4]); "
            "got = kernels.run_cumsums(parts, bounds); "
            "want = kernels.run_cumsums(parts.astype(float), bounds); "
            "print(kernels.BACKEND, dict(kernel_aot.FALLBACKS), np.array_equal(got, want), 'numba' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "_ROS_WHEELS_BOOTSTRAP_COMPLETE": "1"})
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["aot", "{'_run_cumsums':", "1}", "True", "False"]
