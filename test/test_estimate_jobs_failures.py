"""`radar-bias estimate --jobs N` when something goes wrong: a worker process that dies, Ctrl-C, the
parent killed, an input error. Each run is a whole CLI process (its workers forked, as from a
shell), with a failure injected at a fixed point of the feed (no timing)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from radar_bias_ros.cli import main

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "novosibirsk.yaml"
HANG = 120  # [s] a run still going after this long is hung (not a timing assertion: runs take ~3 s)

# Runs the CLI (argv[2:]) with `argv[1]` = "WHO:WHAT:PASS" injected at the 20th add_share of that
# pass: WHO "worker" (the first worker) or "parent" (the reading process, which segments share 0);
# WHAT "kill" (SIGKILL itself), "raise", "result" (worker: raises instead of sending its result),
# "sigint" (parent: Ctrl-C to the whole process group, as a terminal sends it).
INJECT = r'''
import os, signal, sys
from radar_bias_ros import cli
from radar_bias_ros.commands import estimate_jobs
from radar_bias_ros.core import partition

who, what, when = sys.argv[1].split(":")
when, parent = int(when), os.getpid()
state = {"pass": 0, "adds": 0}
init, add, send = partition.BackEstimator.__init__, partition.BackEstimator.add_share, estimate_jobs._send_result

def mine():
    return (os.getpid() == parent) == (who == "parent") and state["pass"] == when

def fail():
    if what == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    if what == "sigint":
        os.killpg(0, signal.SIGINT)
        return
    raise RuntimeError("injected failure")

def my_init(self, *a, **k):
    state["pass"] += 1
    state["adds"] = 0
    init(self, *a, **k)

def my_add(self, *a, **k):
    if mine() and what != "result":
        state["adds"] += 1
        if state["adds"] == 20:
            fail()
    return add(self, *a, **k)

def my_send(conn, result):
    if mine() and what == "result":
        fail()
    send(conn, result)

partition.BackEstimator.__init__, partition.BackEstimator.add_share = my_init, my_add
estimate_jobs._send_result = my_send
assert "numba" not in sys.modules  # the workers are forked: they run the patched code
sys.argv[1:] = sys.argv[2:]
sys.exit(cli.main())  # argv from sys.argv: with the CLI's SIGTERM handler, as `radar-bias`
'''


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("jobs_fail") / "bag"
    assert main(["simulate", "--config", str(CONFIG), "--duration", "600", "--out", str(out), "--seed", "5",
                 "--targets", "12", "--true-bias", "0.1,-0.2,0.3,-0.05", "--turn-fraction", "0.2"]) == 0
    return out


def _group(pgid: int) -> list[str]:
    """Processes left in the run's process group (zombies included)."""
    out = subprocess.run(["ps", "-o", "pid=,stat=,args=", "-g", str(pgid)], capture_output=True, text=True).stdout
    return out.splitlines()


def _run(tmp_path: Path, inject: str, args: list[str], *, wait_group: bool = False):
    """(returncode, stdout, stderr, processes left in its group) of the injected CLI run."""
    script = tmp_path / "inject.py"
    script.write_text(INJECT)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, str(script), inject, *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # as from a shell
    try:
        out, err = p.communicate(timeout=HANG)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"{inject}: the run hung")
    left = _group(p.pid)
    deadline = time.monotonic() + HANG
    while wait_group and left and time.monotonic() < deadline:  # orphans, if any, must end by themselves
        time.sleep(0.2)
        left = _group(p.pid)
    if left:
        os.killpg(p.pid, signal.SIGKILL)
    return p.returncode, out, err, left


def _estimate(bag: Path, jobs: int) -> list[str]:
    return ["estimate", str(bag), "--config", str(CONFIG), "--json", "--quiet", "--jobs", str(jobs)]


def test_input_error_reads_the_same_with_workers(tmp_path):
    """A log the reader refuses (no plot channel): the error of --jobs 1, word for word, and no
    worker's traceback (terminated workers used to raise the CLI's SIGTERM handler, inherited
    across the fork)."""
    from radar_bias_ros.io.bag import BagWriter

    with BagWriter(tmp_path / "empty") as w:
        w.add_topic("/other", "std_msgs/msg/String")
    runs = {j: _run(tmp_path, "none:none:0", _estimate(tmp_path / "empty", j)) for j in (1, 2, 3)}
    assert runs[1][0] == 2 and "error:" in runs[1][2] and runs[1][3] == []
    for j in (2, 3):
        assert runs[j] == runs[1]


@pytest.mark.parametrize("jobs,when", [(2, 1), (2, 2), (3, 2)])
def test_ctrl_c_ends_quietly_with_its_workers(bag, tmp_path, jobs, when):
    """Ctrl-C (SIGINT to the whole process group) while the workers are fed: 130, no result, no
    traceback of any process, no process left."""
    code, out, err, left = _run(tmp_path, f"parent:sigint:{when}", _estimate(bag, jobs))
    assert (code, out, err, left) == (130, "", "", [])


@pytest.mark.parametrize("jobs,inject", [(2, "worker:kill:1"), (2, "worker:kill:2"), (3, "worker:kill:2"),
                                         (2, "worker:result:1"), (2, "worker:result:2"), (2, "worker:raise:2")])
def test_a_worker_that_dies_ends_the_run_with_one_error(bag, tmp_path, jobs, inject):
    """A worker killed (the OOM killer, kill -9) or failing while it is fed, or before it sends its
    result, in either pass: no hang, no result, exit 2 with the CLI's one-line error (the worker's
    own traceback above it when it raised), no process left."""
    code, out, err, left = _run(tmp_path, inject, _estimate(bag, jobs))
    assert (code, out, left) == (2, "", [])
    last = err.splitlines()[-1]
    assert last.startswith("radar-bias estimate: error: a --jobs worker process ") and "Traceback" not in last
    if "kill" in inject:
        assert "Traceback" not in err and "killed by SIGKILL" in last
    else:  # raised: the worker's traceback says what went wrong
        assert "RuntimeError: injected failure" in err and "exit code 1" in last


@pytest.mark.parametrize("jobs", [2, 3])
def test_no_sender_thread_outlives_a_failed_run(bag, monkeypatch, jobs):
    """A worker killed mid-feed (here from the parent, in this process): the error, and no
    sender thread left behind. One left in its send at interpreter exit crashed the CLI now and
    then (SIGSEGV after "deallocated BytesIO object has exported buffers", --jobs 3)."""
    import threading

    from radar_bias_ros.commands import estimate_jobs
    from radar_bias_ros.commands.estimate import estimator_settings
    from radar_bias_ros.core import partition
    from radar_bias_ros.io.config import load_config

    cfg = load_config(CONFIG, node_name="bias_estimator")
    started, adds = [], []
    init, add = estimate_jobs._Workers.__init__, partition.BackEstimator.add_share

    def my_init(self, *a, **k):
        init(self, *a, **k)
        started.append(self)

    def my_add(self, *a, **k):
        adds.append(1)
        if len(adds) == 20:
            os.kill(started[0].procs[0].pid, signal.SIGKILL)
        return add(self, *a, **k)

    monkeypatch.setattr(estimate_jobs._Workers, "__init__", my_init)
    monkeypatch.setattr(partition.BackEstimator, "add_share", my_add)
    with pytest.raises(ChildProcessError, match="killed by SIGKILL"):
        estimate_jobs.estimate_bag_jobs(bag, cfg.network, estimator_settings(cfg.parameters), jobs)
    assert [t for t in threading.enumerate() if t.name == "estimate-jobs-sender"] == []
    assert not any(p.is_alive() for p in started[0].procs)


@pytest.mark.parametrize("jobs", [2, 3])
def test_workers_end_when_the_parent_is_killed(bag, tmp_path, jobs):
    """The reading process killed (kill -9, the OOM killer: it is the largest): its workers see
    their pipe close and end by themselves, quietly. A forked worker used to hold the parent's end
    of its own pipe (and of the earlier workers'), so it waited for ever."""
    code, out, err, left = _run(tmp_path, "parent:kill:2", _estimate(bag, jobs), wait_group=True)
    assert (code, out, left) == (-signal.SIGKILL, "", [])
    assert "Traceback" not in err
