"""``vecloc record`` and ``vecloc emulate-lms200`` as real processes: a recording killed with SIGKILL
is readable up to its last scan; the emulator command serves a driver."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vecloc.cli import main as cli_main
from vecloc.io.carmen import CarmenReader
from vecloc.lms200.driver import LMS200, DriverParams
from vecloc.lms200.emulator import LMS200Emulator, LogSource, SceneSource

pytestmark = pytest.mark.timeout(60)

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def _scan_lines(path: Path) -> int:
    if not path.exists():
        return 0
    return sum(1 for line in path.read_bytes().splitlines() if line.startswith((b"FLASER", b"RAWLASER1")))


def test_record_killed_with_sigkill_is_readable(tmp_path: Path) -> None:
    out = tmp_path / "live.clf"
    with LMS200Emulator(SceneSource(), link=tmp_path / "ttyLMS") as emu:
        proc = subprocess.Popen(
            [sys.executable, "-m", "vecloc.cli", "record", "--lms200", emu.device_path, "--out", str(out)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            end = time.monotonic() + 30
            while _scan_lines(out) < 25 and time.monotonic() < end and proc.poll() is None:
                time.sleep(0.02)
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            os.kill(proc.pid, signal.SIGKILL)  # at an arbitrary moment of the stream
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
            if proc.stderr:
                proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    raw = out.read_bytes()
    assert raw.endswith(b"\n")  # no torn last line: each scan line went out in one write
    with CarmenReader(out) as r:
        scans = list(r.records())
    assert r.stats.skipped == 0
    assert len(scans) == _scan_lines(out) >= 25
    s = scans[-1]
    assert s.n_beams == 361
    assert s.ranges_m[0] == pytest.approx(2.0, abs=0.002)  # the emulated room's side wall


def test_record_n_scans_with_odometry(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import socket
    import threading

    out = tmp_path / "n.clf"
    stop = threading.Event()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]

    def send_odometry() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            while not stop.is_set():
                tx.sendto(f"ODOM 1.0 2.0 0.5 {time.time():.6f}\n".encode(), ("127.0.0.1", port))
                time.sleep(0.01)

    sender = threading.Thread(target=send_odometry, daemon=True)
    with LMS200Emulator(SceneSource()) as emu:
        sender.start()
        try:
            argv = ["record", "--lms200", emu.device_path, "--scans", "12", "--out", str(out), "--odom-udp", str(port)]
            assert cli_main(argv) == 0
        finally:
            stop.set()
            sender.join(2)
    assert "recorded 12 scans" in capsys.readouterr().err
    with CarmenReader(out) as r:
        recs = list(r.records())
    assert r.stats.scans == 12 and r.stats.odometry > 0 and r.stats.skipped == 0
    scans = [x for x in recs if hasattr(x, "ranges_m")]
    assert scans[-1].odom_pose == pytest.approx((1.0, 2.0, 0.5))
    assert cli_main(["record", "--lms200", emu.device_path, "--scans", "1", "--out", str(out)]) == 1  # exists


def test_emulate_command_serves_a_driver(tmp_path: Path) -> None:
    link = tmp_path / "ttyEMU"
    proc = subprocess.Popen(
        [sys.executable, "-m", "vecloc.cli", "emulate-lms200", "--link", str(link), "--duration", "30"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        assert line.startswith("LMS200 emulator on ") and str(link) in line
        params = DriverParams(probe_timeout_s=0.2, give_up_s=10.0)
        with LMS200(str(link), params) as drv:
            scans = [s for _, s in zip(range(5), drv.scans(), strict=False)]
        assert len(scans) == 5 and scans[0].n_beams == 361
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 0 and "scans sent" in err
        assert not link.exists()  # the link goes away with the emulator
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.skipif(not DATA.is_dir(), reason="shared data folder absent")
@pytest.mark.realdata
def test_emulator_replays_a_carmen_log() -> None:
    src = LogSource(DATA / "carmen" / "mit-csail.clf")
    assert len(src) == 1988
    with LMS200Emulator(src) as emu, LMS200(emu.device_path, DriverParams(probe_timeout_s=0.2, give_up_s=10.0)) as drv:
        got = [s for _, s in zip(range(3), drv.scans(), strict=False)]
    from vecloc.logs import read_scans

    logged, _ = read_scans(DATA / "carmen" / "mit-csail.clf")
    # the emulator streams the log from its first scan on; which one the driver caught first is
    # unknown, but every received scan equals one of the log's first scans to the millimetre
    for s in got:
        ok = np.isfinite(s.ranges_m)
        assert ok.sum() > 100
        assert any(np.allclose(s.ranges_m[ok], x.ranges_m[ok], atol=6e-4) for x in logged[:400])
