"""Issue 13, items 5, 7 (outputs) and 8: no command overwrites its own input, even with --force;
read-only folders and full disks give one line and leave no temporary file; a command with
several outputs leaves none of them when one fails."""

from __future__ import annotations

import errno
import shutil
from pathlib import Path

import numpy as np
import pytest

from vecloc import atomic
from vecloc.atomic import AtomicFile, OutputSet, check_outputs
from vecloc.cli import main
from vecloc.errors import OutputError
from vecloc.lms200 import protocol as P

MAPS = Path(__file__).resolve().parents[1] / "maps"


def _one_line_error(capsys, *words: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [ln for ln in err if ln.startswith("vecloc: error:")]
    assert len(errors) == 1 and "Traceback" not in "\n".join(err), err
    for w in words:
        assert w in errors[0], errors[0]
    return errors[0]


def _capture(path: Path, n: int = 3) -> bytes:
    raw = b"".join(P.build_reply(P.REPLY_SCAN, P.encode_measurement(np.full(361, 2.0 + k))) for k in range(n))
    path.write_bytes(raw)
    return raw


# -- item 5: an input is never an output --------------------------------------------------------------
def test_simulate_never_writes_over_its_world_or_path_file(tmp_path, capsys):
    world = tmp_path / "w.dxf"
    shutil.copy(MAPS / "sim-clean.dxf", world)
    before = world.read_bytes()
    args = ["simulate", "--world", str(world), "--max-scans", "5", "--force"]
    assert main([*args, "--out", str(world), "--truth", str(tmp_path / "t.csv")]) == 1
    _one_line_error(capsys, "is one of the inputs")
    assert world.read_bytes() == before and not (tmp_path / "t.csv").exists()
    path_file = tmp_path / "path.csv"
    path_file.write_text("x,y\n1,1\n5,1\n")
    ok = ["simulate", "--world", "clean", "--path", str(path_file), "--max-scans", "5", "--force"]
    assert main([*ok, "--out", str(tmp_path / "r.clf"), "--truth", str(path_file)]) == 1
    _one_line_error(capsys, "is one of the inputs")
    assert path_file.read_text() == "x,y\n1,1\n5,1\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["path.csv", "w.dxf"]  # no temporary file either


def test_lms200_decode_never_writes_over_its_capture(tmp_path, capsys):
    cap = tmp_path / "cap.bin"
    raw = _capture(cap)
    assert main(["lms200", "decode", str(cap), "--out", str(cap), "--force"]) == 1
    _one_line_error(capsys, "is one of the inputs")
    assert cap.read_bytes() == raw
    link = tmp_path / "link.clf"
    link.symlink_to(cap)  # the same file under another name
    assert main(["lms200", "decode", str(cap), "--out", str(link), "--force"]) == 1
    assert cap.read_bytes() == raw
    assert main(["lms200", "decode", str(cap), "--out", str(tmp_path / "ok.clf")]) == 0
    lines = (tmp_path / "ok.clf").read_text().splitlines()
    assert sum(ln.startswith("RAWLASER1 ") for ln in lines) == 3


def test_export_never_writes_its_sidecar_over_the_map(tmp_path, capsys):
    from vecloc.vmap import VectorMap, save_map

    g = tmp_path / "g.json"
    save_map(VectorMap.from_segments([[0, 0, 10, 0], [10, 0, 10, 10]]), g)
    before = g.read_bytes()
    args = ["export", "--trial", "clean", "--max-scans", "5", "--map", str(g), "--out", str(tmp_path / "g.html")]
    assert main([*args, "--force"]) == 1
    _one_line_error(capsys, "is one of the inputs")
    assert g.read_bytes() == before and not (tmp_path / "g.html").exists()
    # a NAME.json that is not an export's sidecar is not replaced either
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": 1}')
    args = ["export", "--trial", "clean", "--max-scans", "5", "--out", str(tmp_path / "notes.html"), "--force"]
    assert main(args) == 1
    _one_line_error(capsys, "not the sidecar of an export")
    assert notes.read_text() == '{"mine": 1}'


def test_check_outputs(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("in")
    with pytest.raises(OutputError, match="one of the inputs"):
        check_outputs([b, tmp_path / "x" / ".." / "a.csv"], [a], overwrite=True)
    with pytest.raises(OutputError, match="same file"):
        check_outputs([b, tmp_path / "." / "b.csv"])
    with pytest.raises(OutputError, match="folder"):
        check_outputs([tmp_path])
    with pytest.raises(OutputError, match="does not exist"):
        check_outputs([tmp_path / "nope" / "b.csv"])
    with pytest.raises(OutputError, match="exists"):
        check_outputs([a])
    assert check_outputs([a, b], overwrite=True) == [a, b]


# -- item 8: read-only folders, full disks, a failing second output -----------------------------------------
@pytest.fixture
def full_disk(monkeypatch):
    """Every AtomicFile writes into /dev/full: the temporary file is made, writes fail with ENOSPC."""
    real_fdopen = atomic.os.fdopen

    def fdopen(fd, mode="r", **kw):
        atomic.os.close(fd)
        return open("/dev/full", mode, **kw)

    monkeypatch.setattr(atomic.os, "fdopen", fdopen)
    yield
    monkeypatch.setattr(atomic.os, "fdopen", real_fdopen)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_a_full_disk_is_one_error_and_leaves_no_temporary_file(tmp_path, full_disk):
    out = tmp_path / "x.csv"
    with pytest.raises(OutputError, match="No space left"):
        with AtomicFile(out) as f:
            f.fh.write("a" * 100)  # buffered: the disk is found full when the file is closed
    assert list(tmp_path.iterdir()) == []
    # an error in the block, then a close that fails too: the temporary file still goes
    with pytest.raises(RuntimeError):
        with AtomicFile(out) as f:
            f.fh.write("a" * 100)
            raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []
    # a big write fails inside the block: one line, no temporary file
    with pytest.raises(OutputError, match="No space left"):
        with AtomicFile(out, binary=True) as f:
            f.fh.write(b"a" * 1_000_000)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_commands_on_a_full_disk_print_one_line(tmp_path, full_disk, capsys):
    src = tmp_path / "m.json"
    shutil.copy(MAPS / "emulator-room.json", src)
    assert main(["map", "convert", str(src), str(tmp_path / "out.json")]) == 1
    _one_line_error(capsys, "No space left")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_a_read_only_folder_is_one_error(tmp_path, monkeypatch, capsys):
    def mkstemp(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(atomic.tempfile, "mkstemp", mkstemp)
    with pytest.raises(OutputError, match=r"cannot write in .*Read-only file system"):
        AtomicFile(tmp_path / "x.csv")
    src = tmp_path / "m.json"
    shutil.copy(MAPS / "emulator-room.json", src)
    assert main(["map", "convert", str(src), str(tmp_path / "out.json")]) == 1
    _one_line_error(capsys, "Read-only file system")
    assert main(["lms200", "decode", str(src), "--out", str(tmp_path / "o.clf")]) == 1
    _one_line_error(capsys, "Read-only file system")


def test_simulate_leaves_no_output_when_a_later_one_fails(tmp_path, monkeypatch, capsys):
    o = tmp_path / "o"
    o.mkdir()
    args = ["simulate", "--world", "clean", "--max-scans", "5", "--out", str(o / "s.clf")]
    assert main([*args, "--truth", str(o / "nope" / "t.csv")]) == 1
    _one_line_error(capsys, "does not exist")
    assert list(o.iterdir()) == []  # s.clf is not there under its final name
    # the third file fails on a full disk: neither of the first two is left
    import vecloc.sim.output as sim_output

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(sim_output, "write_truth_tum", full)
    assert main([*args, "--truth", str(o / "t.csv")]) == 1
    _one_line_error(capsys, "No space left")
    assert list(o.iterdir()) == []
    monkeypatch.undo()
    assert main([*args, "--truth", str(o / "t.csv")]) == 0
    assert sorted(p.name for p in o.iterdir()) == ["s.clf", "t.csv", "t.tum"]


def test_output_set_renames_all_or_removes_all(tmp_path, monkeypatch):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    with OutputSet([a, b]) as out:
        out.temp(a).write_text("A")
        out.temp(b).write_text("B")
        assert not a.exists()
    assert (a.read_text(), b.read_text()) == ("A", "B")
    real_replace = atomic.os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    c, d = tmp_path / "c.txt", tmp_path / "d.txt"
    with pytest.raises(OutputError, match="No space left"):
        with OutputSet([c, d]) as out:
            out.temp(c).write_text("C")
            out.temp(d).write_text("D")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]


def test_an_interrupt_between_two_statements_leaves_no_temporary_output(tmp_path: Path) -> None:
    # an interrupt can land after a temporary file exists and before the code that would remove it
    # runs (before a ``with`` is entered, between two outputs of a set): the command's interrupt
    # handler removes every output still unfinished, and only those
    done = tmp_path / "done.csv"
    with AtomicFile(done) as fh:
        fh.fh.write("kept\n")
    cut_short = AtomicFile(tmp_path / "cut.csv")  # never committed nor aborted
    pending = OutputSet([tmp_path / "a.log", tmp_path / "b.csv"])
    assert len(list(tmp_path.glob(".*.part"))) == 3
    assert atomic.remove_unfinished() == 3
    assert not list(tmp_path.glob(".*.part")) and done.read_text() == "kept\n"
    assert atomic.remove_unfinished() == 0
    cut_short.abort()  # removing twice is harmless
    pending.abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["done.csv"]
