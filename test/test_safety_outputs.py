"""A bag the command line writes appears whole or not at all (issue 14, second pass): simulate,
import-asterix, estimate --out and record build it in a temporary sibling (io.staging) and move
it into place only on success; a failure part-way leaves the user's directory as it was."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import ROOT, requires_ros
from radar_bias_ros import cli as radar_bias
from radar_bias_ros.io.bag import BagWriter, open_bag
from radar_bias_ros.io.staging import OutputError, StagedDirectory

EXE = str(Path(sys.prefix) / "bin" / "radar-bias")
CONFIG = ROOT / "config" / "novosibirsk.yaml"
ASTERIX_CONFIG = ROOT / "config" / "asterix_sample.yaml"


def snapshot(path: Path) -> dict:
    return {str(p.relative_to(path)): (p.read_bytes() if p.is_file() else None) for p in sorted(path.rglob("*"))}


def simulate(out: Path, *more: str) -> None:
    assert radar_bias.main(["simulate", "--config", str(CONFIG), "--duration", "120", "--targets", "3",
                            "--out", str(out), *more]) == 0


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "bag"
    assert radar_bias.main(["simulate", "--config", str(CONFIG), "--duration", "900", "--targets", "6",
                            "--out", str(out)]) == 0
    return out


def _pcap() -> Path:
    asterix = pytest.importorskip("asterix")
    return Path(asterix.get_sample_file("cat_034_048.pcap"))


def _disk_full_after(monkeypatch, n: int) -> None:
    """BagWriter.write fails with ENOSPC from its n-th call on, as a full disk would."""
    calls = {"n": 0}
    write = BagWriter.write

    def failing(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] >= n:
            raise OSError(28, "No space left on device")
        return write(self, *args, **kwargs)
    monkeypatch.setattr(BagWriter, "write", failing)


def _commands(tmp_path: Path, bag: Path) -> dict[str, list[str]]:
    out = str(tmp_path / "work" / "out")
    return {"simulate": ["simulate", "--config", str(CONFIG), "--duration", "120", "--targets", "3", "--out", out],
            "import-asterix": ["import-asterix", str(_pcap()), "--config", str(ASTERIX_CONFIG), "--out", out],
            "estimate": ["estimate", str(bag), "--config", str(CONFIG), "--out", out, "--quiet"]}


@pytest.mark.parametrize("command", ["simulate", "import-asterix", "estimate"])
@pytest.mark.parametrize("existing", [False, True])
def test_a_writer_failing_part_way_leaves_nothing_and_keeps_the_old_bag(tmp_path, bag, monkeypatch, capsys,
                                                                          command, existing):
    args = _commands(tmp_path, bag)[command]
    work = tmp_path / "work"
    work.mkdir()
    (work / "notes.txt").write_text("the user's")
    if existing:  # an older result the user asked to replace: kept whole when the new one fails
        with BagWriter(work / "out") as old:
            old.write("/radar_plots", 1, b"old", "radar_bias_msgs/msg/RadarPlotArray")
        args.append("--overwrite")
    before, inputs = snapshot(work), snapshot(bag)
    capsys.readouterr()
    _disk_full_after(monkeypatch, 2)
    assert radar_bias.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0], err
    assert snapshot(work) == before, "no partial bag, no temporary directory, the old bag untouched"
    assert snapshot(bag) == inputs


def test_a_failure_in_a_directory_we_created_removes_it_too(tmp_path, monkeypatch, capsys):
    _disk_full_after(monkeypatch, 3)
    out = tmp_path / "new" / "deeper" / "bag"
    assert radar_bias.main(["simulate", "--config", str(CONFIG), "--duration", "60", "--targets", "2",
                            "--out", str(out)]) == 2
    assert list(tmp_path.iterdir()) == []


def test_estimate_refused_after_reading_leaves_no_out_bag(tmp_path, bag, capsys):
    """The log was read but every plot is of a radar the config does not know: exit 2, and no
    --out bag (it used to be written, then the run called an error)."""
    other = tmp_path / "other.yaml"
    other.write_text(CONFIG.read_text().replace("TOLMACHEVO_1", "ELSEWHERE_1").replace("TOLMACHEVO_2", "ELSEWHERE_2")
                     .replace("EAST_225", "ELSEWHERE_3").replace("NORTH_380", "ELSEWHERE_4"))
    out = tmp_path / "estimates"
    assert radar_bias.main(["estimate", str(bag), "--config", str(other), "--out", str(out), "--quiet"]) == 2
    captured = capsys.readouterr()
    assert "from a configured radar" in captured.err and "wrote" not in captured.out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.yaml"]


def test_success_replaces_an_old_bag_and_its_ground_truth_whole(tmp_path):
    out = tmp_path / "bag"
    simulate(out, "--seed", "1")
    first = snapshot(out)
    simulate(out, "--seed", "2", "--overwrite")
    second = snapshot(out)
    assert sorted(second) == sorted(first) == ["bag_0.mcap", "ground_truth.json", "metadata.yaml"]
    assert second["ground_truth.json"] != first["ground_truth.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]
    assert sum(1 for _ in open_bag(out).plot_messages()) > 0


@pytest.mark.parametrize("kind", ["foreign_file", "symlink", "file"])
def test_a_path_that_is_not_a_bag_is_never_replaced(tmp_path, capsys, kind):
    out = tmp_path / "out"
    keep = tmp_path / "keep"
    keep.mkdir()
    (keep / "data.csv").write_text("1,2,3")
    if kind == "foreign_file":
        out.mkdir()
        (out / "metadata.yaml").write_text("x")
        (out / "thesis.tex").write_text("years of work")
    elif kind == "symlink":
        out.symlink_to(keep, target_is_directory=True)
    else:
        out.write_text("a file")
    before = snapshot(tmp_path)
    assert radar_bias.main(["simulate", "--config", str(CONFIG), "--duration", "60", "--targets", "2",
                            "--out", str(out), "--overwrite"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0], err
    assert snapshot(tmp_path) == before


def test_staged_directory_commit_and_abort(tmp_path):
    target = tmp_path / "t"
    with StagedDirectory(target, what="bag") as stage:
        (stage.path / "a.mcap").write_bytes(b"1")
        assert stage.path.parent == tmp_path and stage.path.name.startswith(".t.partial-") and not target.exists()
    assert snapshot(tmp_path) == {"t": None, "t/a.mcap": b"1"}
    with pytest.raises(OutputError, match="already exists"):
        StagedDirectory(target)
    with pytest.raises(RuntimeError):
        with StagedDirectory(target, overwrite=True, owned=lambda n: n.endswith(".mcap")) as stage:
            (stage.path / "b.mcap").write_bytes(b"2")
            raise RuntimeError("fails part-way")
    assert snapshot(tmp_path) == {"t": None, "t/a.mcap": b"1"}
    with StagedDirectory(target, overwrite=True, owned=lambda n: n.endswith(".mcap")) as stage:
        (stage.path / "b.mcap").write_bytes(b"2")
    assert snapshot(tmp_path) == {"t": None, "t/b.mcap": b"2"}


@pytest.mark.parametrize("out", [".", "sub/..", "./"])
@pytest.mark.parametrize("command", ["simulate", "estimate"])
def test_the_working_directory_as_out_is_refused_before_any_work(tmp_path, bag, monkeypatch, capsys, command, out):
    """`--out .` in an empty working directory: the bag would be built inside the directory it
    is to replace (`..partial-*` in it, then "already exists" at the end), or replace the shell's
    working directory by another inode. Refused at once, one line, nothing written; ./bag works."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    # simulate refuses any existing --out without --overwrite ("already exists"): with it
    args = {"simulate": ["simulate", "--config", str(CONFIG), "--duration", "120", "--targets", "3", "--overwrite",
                         "--out"],
            "estimate": ["estimate", str(bag), "--config", str(CONFIG), "--quiet", "--out"]}[command]
    assert radar_bias.main(args + [out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is the working directory" in err[0], err
    assert snapshot(tmp_path) == {"work": None}
    assert radar_bias.main(args + ["./bag"]) == 0
    assert open_bag(work / "bag").metadata["message_count"] > 0 if command == "simulate" else (work / "bag").is_dir()


def test_staged_directory_names_its_target_absolutely(tmp_path, monkeypatch):
    """A relative target with . or .. in it stages beside the directory it names, not inside it."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a").mkdir()
    with StagedDirectory("a/../t/./", what="bag") as stage:
        assert stage.path.parent == tmp_path and stage.path.name.startswith(".t.partial-")
        (stage.path / "x.mcap").write_bytes(b"1")
    assert snapshot(tmp_path) == {"a": None, "t": None, "t/x.mcap": b"1"}
    with pytest.raises(OutputError, match="working directory"):
        StagedDirectory(".", what="bag")
    monkeypatch.chdir(tmp_path / "a")
    with pytest.raises(OutputError, match="working directory"):
        StagedDirectory(tmp_path / "a", overwrite=True, what="bag")
    assert snapshot(tmp_path) == {"a": None, "t": None, "t/x.mcap": b"1"}


def test_a_link_then_dotdot_is_where_the_system_takes_it(tmp_path, monkeypatch, capsys):
    """`L/../rec` with L -> deep/a names deep/rec (the kernel follows L, then ..), as the input
    check resolves it. Read as text it was ./rec: estimate --overwrite replaced its own input."""
    (tmp_path / "deep" / "a").mkdir(parents=True)
    (tmp_path / "L").symlink_to("deep/a")
    monkeypatch.chdir(tmp_path)
    simulate(tmp_path / "rec")
    before = snapshot(tmp_path / "rec")
    assert radar_bias.main(["estimate", "rec", "--config", str(CONFIG), "--quiet", "--out", "L/../rec",
                            "--overwrite"]) == 0
    assert snapshot(tmp_path / "rec") == before
    assert open_bag(tmp_path / "deep" / "rec").metadata["message_count"] > 0
    simulate(Path("L/../sim"))
    assert (tmp_path / "deep" / "sim" / "metadata.yaml").is_file() and not (tmp_path / "sim").exists()
    assert not list(tmp_path.glob("**/.*partial*"))


def test_a_removed_working_directory_gives_one_line(tmp_path, monkeypatch, capsys):
    gone = tmp_path / "gone"
    gone.mkdir()
    monkeypatch.chdir(gone)
    gone.rmdir()
    for out in ("x", "."):
        assert radar_bias.main(["simulate", "--config", str(CONFIG), "--duration", "60", "--targets", "1",
                                "--out", out]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "working directory no longer exists" in err[0], err
    with pytest.raises(OutputError, match="no longer exists"):
        StagedDirectory("x", what="bag")
    assert list(tmp_path.iterdir()) == []


def test_a_committed_directory_has_the_umask_mode_not_mkdtemps_0700(tmp_path):
    """Other users read a bag as they read any file the user writes (a mkdtemp directory is 0700)."""
    mask = os.umask(0o027)
    try:
        with StagedDirectory(tmp_path / "t", what="bag") as stage:
            (stage.path / "a.mcap").write_bytes(b"1")
            assert stage.path.stat().st_mode & 0o777 == 0o700  # private while it is partial
    finally:
        os.umask(mask)
    assert (tmp_path / "t").stat().st_mode & 0o777 == 0o750


# --------------------------------------------------------------------------- real processes


@requires_ros
def test_record_with_nothing_to_record_leaves_no_bag(tmp_path):
    r = subprocess.run([EXE, "record", str(tmp_path / "rec"), "--topics", "--estimate-topic="],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "nothing to record" in r.stderr, r.stderr
    assert list(tmp_path.iterdir()) == []


@requires_ros
def test_record_into_the_working_directory_is_refused_at_once(tmp_path):
    """`record .` in an empty directory recorded, then failed at the end ("already exists") and
    left the messages in `./..partial-*`: now refused before it subscribes."""
    r = subprocess.run([EXE, "record", ".", "--duration", "30"], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path)
    assert r.returncode == 2 and "is the working directory" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and list(tmp_path.iterdir()) == []


def test_simulate_stopped_by_sigterm_leaves_nothing(tmp_path):
    """SIGTERM half-way (a supervisor stopping the job) removes the half-written bag."""
    proc = subprocess.Popen([EXE, "simulate", "--config", str(CONFIG), "--duration", "86400", "--targets", "200",
                             "--out", str(tmp_path / "bag")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 60
    while not any(p.stat().st_size > 0 for p in tmp_path.glob(".bag.partial-*/*.mcap")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []
    assert os.path.isdir(tmp_path)
