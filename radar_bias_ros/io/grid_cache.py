"""On-disk cache of accuracy grids: one .npz per input hash, integrity-checked, written atomically.

File: ``<cache_dir>/accuracy_grid_<key[:32]>.npz`` holding the grid's arrays plus two entries,
``_key`` (the full sha256 input key, :func:`radar_bias_ros.core.accuracy_grid.grid_key`) and
``_sha256`` (sha256 over every other entry's name, dtype, shape and bytes). A file whose key or
content hash does not match, or that does not load at all, is corrupt: it is rebuilt.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Callable

import numpy as np

from ..core.accuracy_grid import AccuracyGrid, GridSpec, build_grid, grid_key
from ..core.network import Network

DEFAULT_CACHE_DIR = "~/.cache/radar_bias_ros"


class CacheCorrupt(Exception):
    """A cache file exists but cannot be trusted (unreadable, wrong key, content hash mismatch)."""


def cache_path(cache_dir: str | os.PathLike, key: str) -> Path:
    return Path(cache_dir).expanduser() / f"accuracy_grid_{key[:32]}.npz"


def content_sha256(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over the arrays in name order: name, dtype, shape and raw bytes of each."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save(path: str | os.PathLike, arrays: dict[str, np.ndarray], key: str) -> None:
    """Write arrays + key + content hash to path atomically (temp file in the same dir, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = dict(arrays, _key=np.array(key), _sha256=np.array(content_sha256(arrays)))
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _check_sizes(path: Path, max_bytes: int | None) -> None:
    """CacheCorrupt when the zip's entries unpack to more than max_bytes (a zip bomb): checked
    on the declared sizes, which the zip reader then holds every entry to."""
    if max_bytes is None:
        return
    try:
        with zipfile.ZipFile(path) as z:
            total = sum(i.file_size for i in z.infolist())
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise CacheCorrupt(f"unreadable ({type(exc).__name__})") from None
    if total > max_bytes:
        raise CacheCorrupt(f"unpacks to {total} bytes, more than the {max_bytes} a grid of these inputs needs")


def load(path: str | os.PathLike, key: str, max_bytes: int | None = None) -> dict[str, np.ndarray]:
    """Arrays stored at path for key. FileNotFoundError if absent, CacheCorrupt if untrustworthy
    (or, given max_bytes, when it would unpack to more than that)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(path)
    _check_sizes(path, max_bytes)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except Exception as exc:  # zipfile/zlib/ValueError/EOFError…: any unreadable file is corrupt
        raise CacheCorrupt(f"unreadable ({type(exc).__name__}: {exc})") from exc
    stored_key, stored_hash = arrays.pop("_key", None), arrays.pop("_sha256", None)
    if stored_key is None or stored_hash is None:
        raise CacheCorrupt("missing key or content hash")
    if str(stored_key) != key:
        raise CacheCorrupt("key mismatch")
    if str(stored_hash) != content_sha256(arrays):
        raise CacheCorrupt("content hash mismatch")
    return arrays


SPOT_CELLS = 16       # nodes of a cached grid checked against eq. 8 before it is served
SPOT_RTOL = 1e-9      # node values are eq. 8 evaluated exactly: only rounding may differ


def _expected_bytes(network: Network, spec: GridSpec) -> int:
    """A generous bound on the unpacked size of a cached grid of these inputs [bytes]."""
    return 2 * 8 * spec.nx * spec.ny * (len(network) + 2) + (1 << 20)


def spot_check(grid: AccuracyGrid, network: Network, plots_per_segment=None) -> None:
    """CacheCorrupt unless SPOT_CELLS nodes spread over the grid hold J_k of eq. 8 (closed form)
    at those nodes: a file whose hash was recomputed over garbage is not served."""
    from ..core.closed_form import accuracy

    spec = grid.spec
    idx = np.unique(np.linspace(0, spec.nx * spec.ny - 1, SPOT_CELLS).astype(np.int64))
    iy, ix = np.divmod(idx, spec.nx)
    points = np.column_stack((spec.x[ix], spec.y[iy]))
    _, exact = accuracy(network, points, plots_per_segment)
    stored = grid.per_radar[iy, ix]
    same_inf = np.isinf(exact) == np.isinf(stored)
    finite = np.isfinite(exact) & np.isfinite(stored)
    close = np.isclose(stored[finite], exact[finite], rtol=SPOT_RTOL, atol=0.0)
    total = np.isclose(grid.accuracy[iy, ix], stored.sum(axis=1), rtol=SPOT_RTOL, atol=0.0) | \
        (np.isinf(grid.accuracy[iy, ix]) & np.isinf(stored).any(axis=1))
    if not (same_inf.all() and close.all() and total.all()):
        raise CacheCorrupt("content differs from eq. 8 at spot-checked nodes")


def load_or_build_grid(network: Network, spec: GridSpec, cache_dir: str | os.PathLike | None,
                       plots_per_segment=None, tolerance: float | None = None,
                       build: Callable[..., AccuracyGrid] = build_grid) -> tuple[AccuracyGrid, str]:
    """The grid for these inputs, from the cache when valid, else built (and stored).

    Returns (grid, status); status is one line for logs: ``cache hit <path>``,
    ``built in T s, cached at <path>``, ``rebuilt (cache corrupt: why) …`` or
    ``built …, not cached (why)``. cache_dir None or "" disables the cache.
    A cache that cannot be written never fails the build.
    """
    kwargs = {} if tolerance is None else {"tolerance": tolerance}
    key = grid_key(network, spec, plots_per_segment, **kwargs)
    path = cache_path(cache_dir, key) if cache_dir else None
    prefix = "built"
    if path is not None:
        try:
            grid = AccuracyGrid.from_arrays(load(path, key, _expected_bytes(network, spec)))
            spot_check(grid, network, plots_per_segment)
            return grid, f"cache hit {path}"
        except FileNotFoundError:
            pass
        except (CacheCorrupt, ValueError, KeyError) as exc:
            prefix = f"rebuilt (cache corrupt: {exc})"
    t0 = time.perf_counter()
    grid = build(network, spec, plots_per_segment, **kwargs)
    status = f"{prefix} in {time.perf_counter() - t0:.2f} s"
    if path is None:
        return grid, status + ", cache disabled"
    try:
        save(path, grid.to_arrays(), key)
    except OSError as exc:
        return grid, f"{status}, not cached ({exc})"
    return grid, f"{status}, cached at {path}"
