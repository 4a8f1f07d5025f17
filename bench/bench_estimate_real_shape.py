"""Whole-process `radar-bias estimate` throughput on real-shaped logs (issue 12).

A simulated 4-radar log (config/novosibirsk.yaml, --targets aircraft, --duration s, 20 % of the
time in turns, gross errors) written three ways from the same plots:
  - real: one topic per radar, each radar's plots cut into messages of 4–25 plots (uniform);
  - 77 and 100: the same topics, 77 and 100 plots per message (the shape of the older benches).
The bags are generated once into build/bench_cache/ (ignored by git; delete it to regenerate).
Each run is a fresh `radar-bias estimate BAG --config F --json --quiet [--jobs N]` process:
wall time from start to exit (interpreter start-up included), peak RSS of the process tree
(sampled from /proc every 20 ms: with --jobs the workers' memory adds up; beside it the peak
summed PSS, which counts the pages a fork shares once), plots/s of wall
time and plots per CPU-second (user + sys of the tree: the fair figure when the machine is
shared; wall-time speed-ups of --jobs need idle cores).
--profile prints where the time goes (cProfile of estimate_bag in this process, by own time),
--venv runs another checkout's radar-bias (e.g. a branch's .venv) on the same bags.
The compiled kernels' cost is printed first: their ahead-of-time build (a fresh install's
bootstrap; numba compiling into an empty cache for a checkout without it) against loading them
(every later process).

Run: .venv/bin/python bench/bench_estimate_real_shape.py [--targets 600] [--duration 7200]
     [--jobs 1,2] [--variants real,77,100] [--profile] [--venv PATH/.venv] [--src CHECKOUT]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _common import CONFIG, ROOT, add_scenario_arguments, offline_scenario, profile_estimate

sys.path.insert(0, str(ROOT))

CACHE = ROOT / "build" / "bench_cache"
CACHE_VERSION = 1  # bump when the bag layout below changes
TARGET_RATE = 500_000.0  # plots/s whole process, one core (issue 12)
SIZES = {"real": (4, 25), "77": (77, 77), "100": (100, 100)}  # plots per message, inclusive range


def _topic(radar_id: str) -> str:
    return f"/{radar_id.lower()}/radar_plots"


def _cuts(n: int, lo: int, hi: int, rng: np.random.Generator) -> np.ndarray:
    """Message boundaries cutting n plots into pieces of lo..hi plots (the last may be shorter)."""
    sizes = rng.integers(lo, hi + 1, size=n // lo + 2)
    ends = np.cumsum(sizes)
    return np.r_[0, ends[ends < n], n]


def make_bags(targets: int, duration: float, variants: list[str]) -> dict[str, Path]:
    """Simulate once, write one bag per variant (skipped when cached); returns variant → bag dir."""
    key = f"v{CACHE_VERSION}_t{targets}_d{duration:g}"
    bags = {v: CACHE / f"{key}_{v}" for v in variants}
    todo = [v for v in variants if not (bags[v] / "done.json").is_file()]
    if not todo:
        return bags  # nothing imported: --profile then profiles the --src checkout
    from radar_bias_ros.core.simulator import Simulator
    from radar_bias_ros.io import cdr
    from radar_bias_ros.io.bag import BagWriter

    cfg, scenario, _ = offline_scenario(targets, duration, seed=7)
    ids = list(cfg.network.radar_ids)
    t0 = time.perf_counter()
    writers = {v: BagWriter(bags[v], overwrite=True, custom_data={"source": "bench_estimate_real_shape"})
               for v in todo}
    rngs = {v: np.random.default_rng(11) for v in todo}
    counts = {v: [0, 0] for v in todo}
    for batch, _truth in Simulator(scenario).chunks(300.0, until=duration):
        order = np.argsort(batch.time, kind="stable")
        batch = batch[order]
        for v in todo:
            lo, hi = SIZES[v]
            out = []  # (log time ns, topic, data)
            for k, rid in enumerate(ids):
                b = batch[batch.radar == k]
                stamps = cdr.seconds_to_ns(b.time)
                cuts = _cuts(len(b), lo, hi, rngs[v])
                for a, e in zip(cuts[:-1], cuts[1:]):
                    data = cdr.encode_plot_array(stamps[a:e], np.full(e - a, rid), b.target[a:e], b.range[a:e],
                                                 b.azimuth[a:e])
                    out.append((int(stamps[e - 1]), _topic(rid), data))
                    counts[v][0] += 1
                counts[v][1] += len(b)
            out.sort(key=lambda x: x[0])
            for t, topic, data in out:
                writers[v].write(topic, t, data, cdr.PLOT_ARRAY)
    for v in todo:
        writers[v].close()
        (bags[v] / "done.json").write_text(json.dumps({"messages": counts[v][0], "plots": counts[v][1]}))
    print(f"generated {', '.join(todo)} in {time.perf_counter() - t0:.0f} s into {CACHE}")
    return bags


def _tree(pid: int, cpu: dict, pss: list | None = None) -> int:
    """Resident set size [bytes] of pid and all its descendants (from /proc); records each
    process's CPU time so far [s] (utime + stime) in cpu[pid]; pss: appends their summed
    proportional set size [bytes] (a page shared by n processes, e.g. a fork's, counted 1/n in
    each: what the tree holds; the RSS sum counts it n times)."""
    total, stack, shared = 0, [pid], 0
    tick = os.sysconf("SC_CLK_TCK")
    while stack:
        p = stack.pop()
        try:
            with open(f"/proc/{p}/statm") as f:
                total += int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            cpu[p] = (int(fields[11]) + int(fields[12])) / tick
            if pss is not None:
                with open(f"/proc/{p}/smaps_rollup") as f:
                    shared += next((int(line.split()[1]) * 1024 for line in f if line.startswith("Pss:")), 0)
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    stack += [int(c) for c in f.read().split()]
        except (OSError, ValueError, IndexError):
            pass
    if pss is not None:
        pss.append(shared)
    return total


def run_process(exe: list[str], bag: Path, jobs: int | None, config: Path = CONFIG):
    """(wall s, CPU s of the process tree, peak tree RSS bytes, JSON result, idle-machine wall
    estimate s) of one `radar-bias estimate` process. CPU time (user + sys, the workers'
    included: wait4 of a process counts its waited-for children) is the fair figure on a shared
    machine; with workers, the wall time on idle cores is estimated from each process's CPU
    time (sampled): max(the busiest process, the tree's CPU / cores), the reader and the
    workers running as a pipeline."""
    cmd = exe + ["estimate", str(bag), "--config", str(config), "--json", "--quiet"]
    if jobs is not None:
        cmd += ["--jobs", str(jobs)]
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err)
        peak, cpu, pss = 0, {}, []
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            peak = max(peak, _tree(proc.pid, cpu, pss))
            time.sleep(0.02)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0), err.seek(0)
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}): {err.read().decode()[-2000:]}")
        total = usage.ru_utime + usage.ru_stime
        cpu[proc.pid] = max(cpu.get(proc.pid, 0.0), usage.ru_utime + usage.ru_stime - sum(
            v for k, v in cpu.items() if k != proc.pid))  # the parent alone (its workers subtracted)
        idle = max(max(cpu.values(), default=total), total / (os.cpu_count() or 1))
        run_process.per_process = [cpu[proc.pid]] + [v for k, v in cpu.items() if k != proc.pid]
        run_process.peak_pss = max(pss, default=0)
        return wall, total, peak, json.loads(out.read()), idle


def kernel_cost(python: Path, src: Path | None) -> None:
    """Print what the kernels cost a fresh install (the bootstrap's ahead-of-time build, timed
    again here into a temporary directory; or, for a checkout without it, numba compiling into
    an empty cache) and what every later process pays to load them (wall and CPU s)."""
    load = ("import sys, time; sys.path.insert(0, sys.argv[1]) if sys.argv[1] else None; "
            "c = time.process_time(); from radar_bias_ros.core import kernels; w = kernels.warm_up(); "
            "print(getattr(kernels, 'BACKEND', 'jit' if kernels.AVAILABLE else 'numpy'), w, "
            "time.process_time() - c, 'numba' in sys.modules)")
    build = ("import sys, time; sys.path.insert(0, sys.argv[1]) if sys.argv[1] else None; "
             "c, t = time.process_time(), time.perf_counter(); from radar_bias_ros.core import kernel_aot; "
             "kernel_aot.build(sys.argv[2]); print('aot', time.perf_counter() - t, time.process_time() - c, False)")

    def run(code, env=None, *extra):
        res = subprocess.run([str(python), "-c", code, str(src or ""), *extra], env=env, capture_output=True,
                             text=True)
        if res.returncode:
            print(f"kernels: none in {src or 'this checkout'} ({res.stderr.strip().splitlines()[-1]})")
            return None
        backend, wall, cpu, numba = res.stdout.split()
        return backend, float(wall), float(cpu), numba
    warm = run(load)
    if warm is None:
        return
    if warm[0] == "numpy":
        print("kernels: numba is not installed, the numpy reference runs")
        return
    with tempfile.TemporaryDirectory() as empty:
        cold = run(build, None, empty) if warm[0] == "aot" else run(load, {**os.environ, "NUMBA_CACHE_DIR": empty})
    if cold is None:
        return
    how = "built ahead of time (numba.pycc)" if warm[0] == "aot" else "compiled by numba's JIT into its cache"
    print(f"kernels: {how} once per install (tools/bootstrap.sh) in {cold[1]:.1f} s wall, {cold[2]:.1f} CPU s; "
          f"loaded by every later process in {warm[1]:.2f} s wall, {warm[2]:.2f} CPU s "
          f"({'numba loaded' if warm[3] == 'True' else 'no numba in the process'})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_scenario_arguments(ap, 600, 7200.0, ": ≈ 2.5 M plots")
    ap.add_argument("--variants", default="real,77,100", help="bag shapes to run [real,77,100]")
    ap.add_argument("--jobs", default="0,1,2", help="comma list of --jobs values; 0 = no --jobs option [0,1,2]")
    ap.add_argument("--venv", type=Path, default=Path(sys.executable).parent.parent,
                    help="venv whose bin/radar-bias is run [this one]")
    ap.add_argument("--src", type=Path, default=None,
                    help="run the radar_bias_ros package of this checkout (e.g. a worktree of main) with the venv")
    ap.add_argument("--profile", action="store_true", help="also cProfile estimate_bag on the first variant")
    args = ap.parse_args()
    variants = args.variants.split(",")
    bags = make_bags(args.targets, args.duration, variants)
    exe = [str(args.venv / "bin" / "radar-bias")]
    config = CONFIG if args.src is None else args.src.resolve() / "config" / "novosibirsk.yaml"  # its own keys
    if args.src is not None:
        exe = [str(args.venv / "bin" / "python"), "-c", "import sys; sys.path.insert(0, sys.argv.pop(1)); "
               "from radar_bias_ros.cli import main; sys.exit(main())", str(args.src.resolve())]
        sys.path.insert(0, str(args.src.resolve()))  # --profile profiles that checkout too
    print(f"radar-bias: {' '.join(exe[:1] + exe[-1:])}")
    kernel_cost(args.venv / "bin" / "python", args.src)
    for v in variants:
        meta = json.loads((bags[v] / "done.json").read_text())
        size = sum(f.stat().st_size for f in bags[v].glob("*.mcap"))
        print(f"[{v}] {meta['plots']:,} plots in {meta['messages']:,} messages "
              f"({meta['plots'] / meta['messages']:.1f} plots/message, {SIZES[v][0]}–{SIZES[v][1]}), "
              f"{size / 1e6:.0f} MB", flush=True)
        base = base_cpu = None
        for j in [int(x) for x in args.jobs.split(",")]:
            wall, cpu, peak, doc, idle = run_process(exe, bags[v], j or None, config)
            rate = meta["plots"] / wall
            base = base or wall
            base_cpu = base_cpu or idle
            note = "" if j <= 1 else (f", {base / wall:.2f}× the first in wall time; on idle cores ≈ {idle:.1f} s "
                                      f"(the busiest process; {base_cpu / idle:.2f}× the first)")
            verdict = "meets" if rate >= TARGET_RATE else "misses"
            print(f"  --jobs {j or '-'}: {wall:6.2f} s wall = {rate:9,.0f} plots/s ({verdict} {TARGET_RATE:,.0f}); "
                  f"CPU {cpu:6.2f} s = {meta['plots'] / cpu:9,.0f} plots per CPU-s; peak RSS {peak / 2**20:4.0f} MB"
                  f" (PSS {run_process.peak_pss / 2**20:4.0f} MB){note}; CPU s per process (the first: the command's) "
                  f"{', '.join(f'{c:.1f}' for c in run_process.per_process)}; λ̂ [mrad] {', '.join(f'{x * 1e3:+.4f}' for x in doc['azimuth_bias'])}, "
                  f"{doc.get('segment_count')} segments", flush=True)
    if args.profile:
        profile_estimate(bags[variants[0]], config)


if __name__ == "__main__":
    main()
