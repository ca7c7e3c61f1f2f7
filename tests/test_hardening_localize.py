"""Hardening of ``vecloc localize`` (issue 13): SIGTERM at any moment is one line and exit 130 (item 11);
a run that got almost no correction ends with one line naming the likely cause and fails with
--strict (item 13); a wrong map file is the same error in every command (item 13)."""

from __future__ import annotations

import csv
import json
import math
import random
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from conftest import cast, room_segments

from vecloc.cli import _interrupted, main
from vecloc.commands.localize import MIN_CORRECTED_SHARE, diagnose_run
from vecloc.geometry import compose
from vecloc.io.carmen import CarmenWriter
from vecloc.scan import Scan
from vecloc.vmap import VectorMap, save_map

ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 361)
START = (2.0, 2.0, math.atan2(0.005, 0.01))


def _write_trial(d: Path, n: int) -> None:
    """A 10 x 6 m room (JSON map, metres) and a CARMEN log of ``n`` scans driving across it."""
    segs = room_segments(10, 6)
    save_map(VectorMap.from_segments(segs), d / "room.json")
    rng = np.random.default_rng(1)
    odom = (0.0, 0.0, 0.0)  # not the map frame: --init says where the robot starts
    step = math.hypot(0.01, 0.005)
    with CarmenWriter(d / "run.clf") as w:
        for i in range(n):
            k = i % 300 if (i // 300) % 2 == 0 else 300 - i % 300  # there and back
            p = (START[0] + 0.01 * k, START[1] + 0.005 * k, START[2])
            if i:
                odom = compose(odom, (step if (i // 300) % 2 == 0 else -step, 0.0, 0.0))
            r = cast(p, ANGLES, segs) + rng.normal(0, 0.01, ANGLES.size)
            w.write(Scan(10.0 + 0.02664 * i, ANGLES, r, odom_pose=odom))


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("room")
    _write_trial(d, 150)
    return d


# -- item 11: SIGTERM ------------------------------------------------------------------------------
def test_an_interrupt_wrapped_by_compiled_code_is_recognised() -> None:
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise SystemError("<built-in function> returned a result with an exception set") from ki
    except SystemError as err:
        wrapped = err
    assert _interrupted(wrapped) and _interrupted(KeyboardInterrupt())
    assert not _interrupted(SystemError("a bug")) and not _interrupted(ValueError("x"))


_FORKED_TRIES = r"""
import json, os, random, signal, sys, time
from pathlib import Path
from vecloc.cli import main

base, d, n, seed = json.loads(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
assert main([*base, "--out", str(d / "warm.csv")]) == 0  # the kernels are loaded: every try starts alike
t0 = time.monotonic()
assert main([*base, "--out", str(d / "warm.csv"), "--force"]) == 0
t_run = time.monotonic() - t0  # one run as the children run it
rng = random.Random(seed)
results = []
for k in range(n):
    out = d / f"f{k}.csv"
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child is `vecloc localize` as the console script runs it
        os.close(r)
        os.dup2(w, 2)
        try:
            code = main([*base, "--out", str(out)])
        except BaseException:
            import traceback

            traceback.print_exc()
            code = 1
        sys.stderr.flush()
        os._exit(code)
    os.close(w)
    time.sleep(rng.uniform(0.0, t_run))
    os.kill(pid, signal.SIGTERM)
    _, status = os.waitpid(pid, 0)
    with os.fdopen(r) as fh:
        err = fh.read()
    rows = len(out.read_text().splitlines()) if out.exists() else 0
    results.append((os.waitstatus_to_exitcode(status), err, out.exists(), rows))
print(json.dumps(results))
"""


def _check_tries(results: list, n_scans: int) -> int:
    """Every exit is one line and no traceback; returns how many were interrupted."""
    interrupted = 0
    for rc, err, exists, rows in results:
        assert "Traceback" not in err and "Exception" not in err, err
        if rc == 130:
            interrupted += 1
            # outputs in progress are removed; one finished before the signal (written whole) stays
            assert err == "vecloc: interrupted\n" and (not exists or rows == n_scans + 1), (err, exists, rows)
        elif rc == 0:  # the signal came after the run
            assert err.count("\n") == 1 and err.startswith(f"vecloc: {n_scans} scans") and rows == n_scans + 1
        else:
            # before vecloc's handler was installed (importing), or after the run had finished and
            # the default action was back (shutting down): killed silently, nothing half-written
            assert rc == -signal.SIGTERM
            finished = err.count("\n") == 1 and err.startswith(f"vecloc: {n_scans} scans") and rows == n_scans + 1
            assert (err == "" and not exists) or finished, err
    return interrupted


def test_sigterm_at_random_moments_is_one_line_and_exit_130(tmp_path: Path) -> None:
    """20 forked runs of the command (as started by the console script, its modules imported) killed
    at random moments of the run, and 4 fresh processes killed at any moment from their start."""
    n_scans = 200
    _write_trial(tmp_path, n_scans)
    base = ["localize", "--map", str(tmp_path / "room.json"), "--log", str(tmp_path / "run.clf")]
    base += ["--init", ",".join(map(str, START))]
    rng = random.Random(13)

    def fresh(k: int) -> tuple[int, str, bool, int]:
        out = tmp_path / f"p{k}.csv"
        p = subprocess.Popen(
            [sys.executable, "-m", "vecloc.cli", *base, "--out", str(out)], stderr=subprocess.PIPE, text=True
        )
        time.sleep(rng.uniform(0.0, 3.0))
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
        return p.returncode, err, out.exists(), len(out.read_text().splitlines()) if out.exists() else 0

    with ThreadPoolExecutor(max_workers=2) as pool:
        fresh_runs = pool.map(fresh, range(4))
        forked = subprocess.run(
            [sys.executable, "-c", _FORKED_TRIES, json.dumps(base), str(tmp_path), "20", "13"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        fresh_results = list(fresh_runs)
    assert forked.returncode == 0, forked.stderr
    results = json.loads(forked.stdout)
    assert len(results) == 20
    assert _check_tries(results, n_scans) >= 8, results  # most land inside the run
    _check_tries(fresh_results, n_scans)
    assert not list(tmp_path.glob(".*.part")), "a temporary output was left behind"


# -- item 13: a run without corrections says why ----------------------------------------------------
def _diag(**kw) -> str | None:
    base = dict(first_corrected=None, map_extent_m=10.0, scan_reach_m=7.5, start="option", start_pose=(2, 2, 0.46))
    base.update(kw)
    counts = base.pop("counts", {"too_few_matches": 140, "lost": 10})
    return diagnose_run(counts, **base)


def test_sigterm_in_the_wrapper_never_escapes_main(monkeypatch, capsys) -> None:
    """The wrapper around a command (the handler being put back, the command already returned) is
    never interrupted: the outputs are complete, main returns 0; inside the command it is 130."""
    import os

    import vecloc.cli as cli

    def quick(args):
        return 0

    def terminated(args):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1.0)  # interrupted here
        return 0

    def register(sub, argv=None):
        sub.add_parser("quick").set_defaults(func=quick)
        sub.add_parser("terminated").set_defaults(func=terminated)

    real_signal = signal.signal
    calls = []

    def signal_then_term(signum, handler):
        calls.append(handler)
        if len(calls) == 2:  # main puts the previous handler back: a SIGTERM arrives right then
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)  # the Python handler runs here, inside the wrapper
        return real_signal(signum, handler)

    monkeypatch.setattr(cli, "_register_all", register)
    monkeypatch.setattr(cli.signal, "signal", signal_then_term)
    assert cli.main(["quick"]) == 0 and len(calls) == 2 and cli.termination_requested()
    assert calls[0] is cli._terminate and signal.getsignal(signal.SIGTERM) is calls[1]

    monkeypatch.setattr(cli.signal, "signal", real_signal)
    t0 = time.monotonic()
    assert cli.main(["terminated"]) == 130 and time.monotonic() - t0 < 0.5
    assert capsys.readouterr().err == "vecloc: interrupted\n"
    assert signal.getsignal(signal.SIGTERM) is calls[1]


def test_diagnosis_only_when_most_scans_got_no_correction() -> None:
    assert _diag(counts={"ok": 140, "singular": 10}) is None
    n = 200
    k = math.ceil(MIN_CORRECTED_SHARE * n)  # the share at which a run counts as corrected
    assert _diag(counts={"ok": k - 20, "singular": 20, "lost": n - k}) is None
    line = _diag(counts={"ok": k - 21, "singular": 20, "lost": n - k + 1})
    assert line is not None and line.startswith(f"only {k - 1} of {n} scans") and "\n" not in line
    assert _diag(counts={}) is None


def test_diagnosis_names_the_units_for_a_map_far_larger_or_smaller_than_the_scans() -> None:
    mm = _diag(map_extent_m=10_000.0, dxf=True)  # a drawing in mm read as metres
    assert "likely cause: the map's units" in mm and "1333 times larger" in mm and "--units" in mm
    small = _diag(map_extent_m=0.01)  # metres read as mm
    assert "the map's units" in small and "750 times smaller" in small and "'units'" in small
    assert "start pose" not in mm and "start pose" not in small  # with wrong units the start cannot be judged
    assert "units" not in _diag(map_extent_m=60.0)  # a building larger than one scan's reach is normal


def test_diagnosis_names_the_start_pose_or_the_tracking() -> None:
    opt = _diag()
    assert "likely cause: the start pose: --init 2,2,0.46" in opt and "--init global" in opt
    odo = _diag(start="odometry", start_pose=(0.5, 0.0, 0.0))
    assert "the first odometry pose (0.5, 0, 0)" in odo
    assert "global localization found no pose" in _diag(start="global", start_pose=None)
    late = _diag(counts={"ok": 30, "lost": 170}, first_corrected=2)
    assert "likely cause: the tracking" in late and "from scan 3" in late


def test_diagnosis_puts_the_layers_first_when_the_walls_were_left_out() -> None:
    walls = _diag(layers_left_out={"WALLS": 60, "PATH": 1}, map_vectors=68, dxf=True)
    cause = walls.split("likely cause: ", 1)[1]
    assert cause.startswith("the layers: WALLS, PATH (61 entities)") and "or the start pose" in cause
    doors = _diag(layers_left_out={"DOORS": 17}, map_vectors=124, dxf=True)
    cause = doors.split("likely cause: ", 1)[1]
    assert cause.startswith("the start pose") and "or the layers: DOORS (17 entities)" in cause


def _localize(capsys, *args: str) -> tuple[int, list[str]]:
    rc = main(["localize", *args])
    return rc, capsys.readouterr().err.splitlines()


def test_localize_ends_a_run_in_wrong_units_with_the_cause_and_strict_fails(room: Path, tmp_path: Path, capsys) -> None:
    vm = VectorMap.from_segments(room_segments(10, 6))
    doc = vm.to_json_dict()
    doc["units"] = "mm"  # the coordinates are metres: the map is read 1000 times too small
    (tmp_path / "mm.json").write_text(json.dumps(doc))
    args = ["--map", str(tmp_path / "mm.json"), "--log", str(room / "run.clf"), "--init", "0.002,0.002,0.46"]
    rc, err = _localize(capsys, *args, "--out", str(tmp_path / "a.csv"))
    assert rc == 0
    assert err[-1].startswith("vecloc: warning: only 0 of 150 scans (0%) were corrected by the map")
    assert "likely cause: the map's units: the map is 0.01 m across" in err[-1] and "'units'" in err[-1]
    rows = list(csv.reader(open(tmp_path / "a.csv")))
    assert len(rows) == 151  # the trajectory is written all the same
    rc, err = _localize(capsys, *args, "--out", str(tmp_path / "b.csv"), "--strict")
    assert rc == 1
    assert err[-1].startswith("vecloc: error: only 0 of 150 scans") and err[-1].endswith("(--strict)")
    assert (tmp_path / "b.csv").exists()


def test_localize_names_a_wrong_start_pose_and_a_good_run_passes_strict(room: Path, tmp_path: Path, capsys) -> None:
    args = ["--map", str(room / "room.json"), "--log", str(room / "run.clf")]
    rc, err = _localize(capsys, *args, "--init", "-30,40,0", "--out", str(tmp_path / "a.csv"), "--strict")
    assert rc == 1
    assert "likely cause: the start pose: --init -30,40,0 puts the robot where" in err[-1]
    rc, err = _localize(
        capsys, *args, "--init", ",".join(map(str, START)), "--out", str(tmp_path / "b.csv"), "--strict"
    )
    assert rc == 0 and len(err) == 1 and err[0].startswith("vecloc: 150 scans (ok ")


def test_a_log_given_as_the_map_is_one_message_in_every_command(room: Path, tmp_path: Path, capsys) -> None:
    log = str(room / "run.clf")
    assert main(["localize", "--map", log, "--log", log, "--out", str(tmp_path / "o.csv")]) == 1
    err_localize = capsys.readouterr().err
    assert main(["map", "info", log]) == 1
    err_info = capsys.readouterr().err
    for err in (err_localize, err_info):
        assert err.count("\n") == 1 and "unknown map format '.clf'; use .dxf or .json" in err
    assert "JSON" not in err_localize
