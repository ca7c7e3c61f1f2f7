"""Raw LMS200 captures: every telegram of the real capture, and a damaged copy loses only what was damaged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vecloc.cli import main as cli_main
from vecloc.errors import LogError
from vecloc.io.carmen import CarmenReader
from vecloc.io.lms200_capture import Lms200CaptureReader
from vecloc.lms200 import protocol as P
from vecloc.logs import open_log, read_scans
from vecloc.scan import FLAG_OK

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
CAPTURE = DATA / "lms200" / "lms200-capture-a.bin"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="shared data folder absent")


def _telegram_spans(raw: bytes) -> list[tuple[int, int]]:
    """(start, end) of each telegram of an undamaged capture, walking the length fields."""
    spans, i = [], 0
    while i < len(raw):
        n = raw[i + 2] | (raw[i + 3] << 8)
        spans.append((i, i + n + 6))
        i += n + 6
    return spans


def _decode(path: Path) -> tuple[Lms200CaptureReader, list]:
    reader = Lms200CaptureReader(path)
    with reader:
        scans = list(reader.records())
    return reader, scans


@needs_data
@pytest.mark.realdata
def test_real_capture_every_telegram() -> None:
    reader, scans = _decode(CAPTURE)
    assert reader.telegrams == 149
    assert len(scans) == 138 and reader.stats.other == 11
    assert reader.stats.skipped == 0 and reader.damaged_bytes == 0
    assert reader.telegram_counts == {0xA0: 6, 0xB0: 138, 0xB1: 2, 0xBA: 1, 0xF4: 1, 0xF7: 1}
    s = scans[0]
    assert s.n_beams == 361
    assert s.angles_rad[0] == pytest.approx(-np.pi / 2) and s.angles_rad[-1] == pytest.approx(np.pi / 2)
    # the device reports measuring mode 04 (16 m, 14 distance bits) in its F4/F7 replies
    assert s.max_range_m == pytest.approx(16.375)
    ok = s.flags == FLAG_OK
    assert np.all(np.isfinite(s.ranges_m[ok])) and np.nanmax(s.ranges_m) > 8.183
    # nominal scan period at 0.5 deg
    assert scans[1].t - scans[0].t == pytest.approx(0.02664)


@needs_data
@pytest.mark.realdata
def test_open_log_sniffs_the_capture() -> None:
    scans, stats = read_scans(CAPTURE)
    assert len(scans) == 138 and stats.skipped == 0
    with open_log(CAPTURE) as r:
        assert isinstance(r, Lms200CaptureReader)


@needs_data
@pytest.mark.realdata
def test_decode_command_writes_a_carmen_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "a.clf"
    assert cli_main(["lms200", "decode", str(CAPTURE), "--out", str(out)]) == 0
    assert "149 telegrams (138 scans, 11 replies), 0 damaged" in capsys.readouterr().out
    _, scans = _decode(CAPTURE)
    with CarmenReader(out) as r:
        back = list(r.records())
    assert len(back) == 138 and r.stats.skipped == 0
    for a, b in zip(scans, back, strict=True):
        ok = a.flags == FLAG_OK
        np.testing.assert_allclose(b.ranges_m[ok], a.ranges_m[ok], atol=5e-4)
        assert np.all(b.ranges_m[~ok] >= 81.9)  # CARMEN's no-return value
    # refuses to overwrite without --overwrite
    assert cli_main(["lms200", "decode", str(CAPTURE), "--out", str(out)]) == 1


def _damage(raw: bytes, spans, which, where: list[float], rng) -> bytes:
    b = bytearray(raw)
    for k, u in zip(which, where):
        s, e = spans[k]
        pos = s + min(e - s - 1, int(u * (e - s)))
        b[pos] ^= int(rng.integers(1, 256))
    return bytes(b)


@needs_data
@pytest.mark.realdata
def test_damaged_copy_loses_only_damaged_telegrams(tmp_path: Path) -> None:
    raw = CAPTURE.read_bytes()
    spans = _telegram_spans(raw)
    rng = np.random.default_rng(5)
    # damage 12 separate telegrams, one byte each, anywhere in the telegram (STX, LEN, data, CRC)
    which = sorted(rng.choice(np.arange(0, 149, 2), size=12, replace=False).tolist())
    where = [0.0, 0.01, 0.02, 0.5, 0.99, 0.3, 0.7, 0.9, 0.1, 0.6, 0.8, 0.4]
    bad = tmp_path / "damaged.bin"
    bad.write_bytes(_damage(raw, spans, which, where, rng))
    reader, scans = _decode(bad)
    assert reader.telegrams == 149 - 12
    assert reader.stats.skipped == 12  # one damaged region per damaged telegram
    _, good = _decode(CAPTURE)
    scan_ids = [k for k, (s, _) in enumerate(spans) if raw[s + 4] == P.REPLY_SCAN]
    kept = [good[i] for i, k in enumerate(scan_ids) if k not in which]
    assert len(scans) == len(kept)
    for a, b in zip(scans, kept, strict=True):
        np.testing.assert_array_equal(a.flags, b.flags)
        np.testing.assert_array_equal(np.nan_to_num(a.ranges_m, nan=-1), np.nan_to_num(b.ranges_m, nan=-1))


@needs_data
@pytest.mark.realdata
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    which=st.sets(st.integers(0, 148), min_size=1, max_size=20),
    seed=st.integers(0, 2**32 - 1),
    truncate=st.integers(0, 800),
)
def test_any_damage_costs_only_the_damaged_telegrams(which: set[int], seed: int, truncate: int) -> None:
    raw = CAPTURE.read_bytes()
    spans = _telegram_spans(raw)
    rng = np.random.default_rng(seed)
    b = bytearray(raw)
    for k in which:
        s, e = spans[k]
        b[int(rng.integers(s, e))] ^= int(rng.integers(1, 256))
    lost = set(which)
    if truncate:  # a capture cut short loses the telegrams it cuts
        b = b[: len(b) - truncate]
        lost |= {k for k, (s, e) in enumerate(spans) if e > len(b)}
    events, _ = P.scan_frames(bytes(b), final=True, handshake=False)
    got = [e.offset for e in events if e.kind == "frame"]
    assert got == [s for k, (s, _) in enumerate(spans) if k not in lost]


def test_empty_or_foreign_files_are_clear_errors(tmp_path: Path) -> None:
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 4)
    reader, scans = _decode(junk)
    assert scans == [] and reader.telegrams == 0 and reader.stats.skipped == 1
    with pytest.raises(LogError, match="does not exist"):
        Lms200CaptureReader(tmp_path / "missing.bin")
    assert cli_main(["lms200", "decode", str(junk), "--out", str(tmp_path / "x.clf")]) == 1
