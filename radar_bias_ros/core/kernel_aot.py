"""The kernels compiled ahead of time: one C extension, no numba (nor LLVM) at run time.

numba's JIT costs every process that reaches a kernel ≈ 108 MB of RSS and 0.5–1.2 CPU s (numba,
llvmlite, scipy.linalg, the cache index) before any data: most of an estimator node's start-up
and why two `estimate --jobs 2` processes stay above 500 MB (README, *Offline throughput*).
numba.pycc compiles the same Python sources (kernels.py, split_kernel.py) by the same LLVM into
an extension module that needs only numpy: tools/bootstrap.sh builds it (`python -m
radar_bias_ros.core.kernel_aot`), kernels._jit binds it at import. No fma and no fast-math, as
the JIT: the bits are the same (test_kernels runs through it).

An extension compiled ahead of time has one signature per kernel and checks nothing: an array
of another dtype, rank or layout is read as raw memory. So every call is checked here against
SIGNATURES (dtype, rank, C order, alignment, writable where the kernel writes) and anything
else goes to the JIT route (counted in FALLBACKS; test/conftest.py fails any test that makes
one). The module's name carries a digest of its sources and of numpy's version: after any
edit the stale module is simply not found, and the JIT runs until the next bootstrap.
"""

from __future__ import annotations

import collections
import hashlib
import importlib
import pathlib
import sys
import sysconfig
import time
import warnings

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
EXT_SUFFIX = sysconfig.get_config_var("EXT_SUFFIX")  # this interpreter's ABI: ".cpython-312-x86_64-linux-gnu.so"
SOURCES = ("kernels.py", "split_kernel.py", "kernel_aot.py", "gls.py")  # gls: MOTION, frozen into _fit

# Each kernel's arguments: dtype and rank as numba spells them, "::1" = C order (otherwise any
# strides), "!" = written in place; scalars "i8" / "f8".
_F1, _F2, _F3, _I1, _B1 = "f8[::1]", "f8[:,::1]", "f8[:,:,::1]", "i8[::1]", "b1[::1]"
SIGNATURES: dict[str, tuple[str, ...]] = {
    "_normal_from_rows": (_F3, _F2),
    "_plot_rows": (_F2, _F2, _F1, _I1, _F1, _F2, _F1, _F1, _I1, "i8", _F2, _F1),
    "_grouped_normal_from_rows": (_F3, _F2, _I1, "i8"),
    "_group_sums": (_F2, _I1, "i8"),
    "_solve_quadratic": ("f8[:,:,:]", "f8[:,:]", "b1[:,::1]", "f8"),
    "_paper_residual": (_F1, _F1, _F2, "i8"),
    "_run_cumsums": (_F2, _I1),
    "_take_runs": (_F2 + "!", "i8[:,::1]!", "i8", _I1, "i8", _I1),
    "_window_starts": (_F1, _I1, "f8"),
    "_column_fsums": (_F2,),
    "_two_sum_rows": (_F1 + "!", _F1 + "!", _F2, "f8"),
    "_merge_messages": (_F1, _I1, _I1, _F1, _F1, _I1, "b1[:,::1]!", "i8", _F1 + "!", _F1 + "!", _F1 + "!",
                        _F1 + "!", _F2 + "!", _I1 + "!", _F1, _B1 + "!", _B1 + "!", _I1 + "!", _F1 + "!",
                        _F2 + "!", _B1 + "!", _I1 + "!"),
    "_split_runs": (_F2 + "!", _F2, _I1, _I1, _I1, _F1, _I1, _I1, _F1, _I1, _B1, _F1, _F1, _B1 + "!",
                    _F1 + "!", _I1 + "!", _B1 + "!"),
}
_DTYPES = {"f8": np.dtype(np.float64), "i8": np.dtype(np.int64), "b1": np.dtype(np.bool_)}
FALLBACKS: collections.Counter = collections.Counter()  # kernel name -> calls the checks sent to the JIT


def _parse(spec: str) -> tuple:
    """(dtype, rank, C order, written) of an argument spec; rank 0 for a scalar."""
    written, spec = spec.endswith("!"), spec.rstrip("!")
    if "[" not in spec:
        return _DTYPES[spec], 0, False, False
    dtype, dims = spec[:-1].split("[")
    return _DTYPES[dtype], dims.count(":") - dims.count("::1"), dims.endswith("::1"), written


def digest() -> str:
    """16 hex digits of the kernels' sources and numpy's version: the module name's suffix."""
    h = hashlib.sha256(np.__version__.encode())
    for name in SOURCES:
        h.update((HERE / name).read_bytes())
    return h.hexdigest()[:16]


def module_name() -> str:
    return f"_aot_{digest()}"


def module_path(directory: pathlib.Path) -> pathlib.Path:
    """Where the module of these sources is, or would be, in directory."""
    return pathlib.Path(directory) / (module_name() + EXT_SUFFIX)


def _load():
    """The compiled module for these sources, or None (not built, built from other sources, or
    the sources themselves absent: a .pyc-only install cannot tell, so it does not load one)."""
    try:
        return importlib.import_module(f"{__package__}.{module_name()}")
    except (ImportError, OSError):
        return None


_MODULE = _load()
LOADED = _MODULE is not None


def _array_ok(a, dtype, rank, c_order, written) -> bool:
    if type(a) is not np.ndarray or a.dtype != dtype or a.ndim != rank:
        return False
    flags = a.flags
    return flags.aligned and (flags.c_contiguous or not c_order) and (flags.writeable or not written)


def checked(name: str, fallback):
    """The ahead-of-time kernel `name` behind its argument checks (fallback, the JIT route, for
    any call that does not match SIGNATURES exactly); None where the module is not built."""
    fn = getattr(_MODULE, name, None)
    if fn is None:
        return None
    specs = [_parse(s) for s in SIGNATURES[name]]
    scalar = {"i": (int, np.integer), "f": (float, np.floating)}

    def call(*args):
        if len(args) == len(specs):
            for a, (dtype, rank, c_order, written) in zip(args, specs):
                if rank == 0:
                    if not isinstance(a, scalar[dtype.kind]) or isinstance(a, (bool, np.bool_)):
                        break
                elif not _array_ok(a, dtype, rank, c_order, written):
                    break
            else:
                return fn(*args)
        FALLBACKS[name] += 1
        if FALLBACKS[name] == 1:  # once per kernel: the JIT costs numba's ≈ 100 MB and a compile stall
            warnings.warn(f"kernel {name} called outside its compiled signature (kernel_aot.SIGNATURES): "
                          "run by numba's JIT instead (plain Python without numba)", RuntimeWarning, stacklevel=2)
        return fallback(*args)
    call.__name__ = name
    return call


def build(out_dir: pathlib.Path | None = None) -> pathlib.Path:
    """Compile every kernel of SIGNATURES into core/_aot_<digest>.so (numba.pycc, this machine's
    compiler), or into out_dir (setup.py's build, a benchmark's timing), and remove the modules
    this interpreter's ABI built in that directory before this build began (older sources; not
    a newer build that finished first). Returns the module's path."""
    import tempfile

    import numba
    from numba import types
    from numba.pycc import CC

    from . import kernels, split_kernel  # noqa: F401  (defines every kernel)

    kernels._define_inner(numba)
    name = module_name()
    out = HERE if out_dir is None else pathlib.Path(out_dir)
    began = time.time()
    with tempfile.TemporaryDirectory(prefix="_aot_build_", dir=out) as tmp:  # _aot_*: ignored by git
        cc = CC(name)
        cc.output_dir = tmp
        cc.verbose = False
        for kernel, specs in SIGNATURES.items():
            fn = kernels.py_function(kernel)
            args = tuple(_numba_type(types, s) for s in specs)
            jit = numba.njit(fn)
            jit.compile(args)  # its return type, as the JIT infers it
            cc.export(kernel, jit.overloads[args].signature.return_type(*args))(fn)
        cc.compile()
        target = out / (name + EXT_SUFFIX)
        (pathlib.Path(tmp) / target.name).replace(target)
    for old in out.glob(f"_aot_*{EXT_SUFFIX}"):
        if old.name != target.name and old.stat().st_mtime < began:
            old.unlink(missing_ok=True)
    return target


def _numba_type(types, spec: str):
    dtype, rank, c_order, _ = _parse(spec)
    scalar = {"f": types.float64, "i": types.int64, "b": types.boolean}[dtype.kind]
    return scalar if rank == 0 else types.Array(scalar, rank, "C" if c_order else "A")


if __name__ == "__main__":  # tools/bootstrap.sh: once per change of the kernels' sources
    t0 = time.perf_counter()
    path = build()
    print(f"radar_bias_ros kernels compiled ahead of time in {time.perf_counter() - t0:.1f} s: {path.name}",
          file=sys.stderr)
    print(path.name)  # for the bootstrap's stamp
