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


def load(path: str | os.PathLike, key: str) -> dict[str, np.ndarray]:
    """Arrays stored at path for key. FileNotFoundError if absent, CacheCorrupt if untrustworthy."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(path)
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
            return AccuracyGrid.from_arrays(load(path, key)), f"cache hit {path}"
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
