"""Fuzzing the parsers with hypothesis: arbitrary bytes and lines never raise anything but the
documented errors (TelegramError for telegram decoders; nothing at all from the frame search and
the log readers, which count bad records instead)."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vecloc.errors import LogError
from vecloc.io.carmen import CarmenReader
from vecloc.io.lms200_capture import Lms200CaptureReader
from vecloc.lms200 import protocol as P
from vecloc.scan import OdomRecord, Scan

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# byte soup rich in the protocol's special bytes
special = st.sampled_from([0x02, 0x80, 0x81, 0x06, 0x15, 0xB0, 0xA0, 0xD6, 0x00, 0xFF])
soup = st.lists(st.one_of(special, st.integers(0, 255)), max_size=600).map(bytes)


def _frames() -> st.SearchStrategy[bytes]:
    payload = st.binary(min_size=0, max_size=40)
    cmd = st.integers(0x80, 0xFF)
    return st.builds(lambda c, d: P.build_reply(c, d), cmd, payload)


@FUZZ
@given(soup, st.booleans(), st.booleans(), st.booleans())
def test_scan_frames_never_raises_and_accounts_for_every_byte(buf: bytes, final: bool, replies: bool, hs: bool) -> None:
    events, used = P.scan_frames(buf, final=final, replies=replies, handshake=hs)
    assert 0 <= used <= len(buf)
    if final:
        assert used == len(buf)
    covered = 0
    for ev in events:
        if ev.kind in ("frame", "junk", "ack", "nak"):
            assert ev.offset == covered  # contiguous, in order
            covered += ev.size
        if ev.kind == "frame":
            assert P.parse_telegram(ev.raw) == ev.telegram  # only CRC-valid frames are reported
    assert covered == used


@FUZZ
@given(st.lists(st.tuples(soup, _frames()), min_size=1, max_size=6), soup)
def test_frames_in_garbage_are_found(parts: list[tuple[bytes, bytes]], tail: bytes) -> None:
    buf, starts = b"", []
    for junk, frame in parts:
        buf += junk
        starts.append((len(buf), len(buf) + len(frame)))
        buf += frame
    buf += tail
    events, _ = P.scan_frames(buf, final=True)
    found = [(e.offset, e.offset + e.size) for e in events if e.kind == "frame"]
    for s, e in starts:
        # found, or covered by an earlier CRC-valid frame (a CRC collision in the garbage)
        assert (s, e) in found or any(fs < s < fe for fs, fe in found)


@FUZZ
@given(soup, st.lists(st.integers(1, 64), min_size=1, max_size=20))
def test_incremental_scanning_equals_one_pass(buf: bytes, cuts: list[int]) -> None:
    whole, _ = P.scan_frames(buf, final=True)
    pending, base, got, pos = b"", 0, [], 0
    for n in [*cuts, len(buf)]:
        chunk, pos = buf[pos : pos + n], pos + n
        pending += chunk
        final = pos >= len(buf)
        events, used = P.scan_frames(pending, final=final)
        got += [(base + e.offset, e.raw) for e in events if e.kind == "frame"]
        pending, base = pending[used:], base + used
        if final:
            break
    assert got == [(e.offset, e.raw) for e in whole if e.kind == "frame"]


@FUZZ
@given(soup)
def test_parse_telegram_raises_only_telegram_error(buf: bytes) -> None:
    try:
        tel = P.parse_telegram(buf)
    except P.TelegramError:
        return
    assert tel.command == buf[4]


telegrams = st.builds(
    P.Telegram,
    address=st.sampled_from([0x80, 0x00, 0x81]),
    command=st.sampled_from([0xB0, 0xA0, 0xBB, 0xBA, 0xB1, 0xF4, 0xF7, 0x90, 0x92]),
    data=st.one_of(soup, st.builds(lambda n, b: bytes((n & 0xFF, (n >> 8) & 0xFF)) + b, st.integers(0, 0xFFFF), soup)),
    status=st.integers(0, 255),
)


@FUZZ
@given(telegrams, st.sampled_from(sorted(P.MEASURING_MODES)), st.sampled_from([None, 180.0, 100.0]))
def test_decoders_raise_only_telegram_error(tel: P.Telegram, mode: int, fov: float | None) -> None:
    try:
        m = P.decode_measurement(tel, measuring_mode=mode, fov_deg=fov)
    except P.TelegramError:
        pass
    else:
        n = m.raw_values.shape[0]
        assert m.angles_rad.shape == m.ranges_m.shape == m.flags.shape == (n,)
        ok = np.isfinite(m.ranges_m)
        assert np.all(m.ranges_m[ok] >= 0) and np.all(m.ranges_m[ok] < m.max_range_m)
    for parse in (
        P.parse_mode_reply,
        P.parse_variant_reply,
        P.parse_type_reply,
        P.parse_status_reply,
        P.parse_config_reply,
    ):
        try:
            parse(tel)
        except P.TelegramError:
            pass


@FUZZ
@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=1, max_size=401),
    st.booleans(),
    st.sampled_from(sorted(P.MEASURING_MODES)),
)
def test_measurement_encoding_round_trips(ranges: list[float], mm: bool, mode: int) -> None:
    r = np.array(ranges)
    tel = P.parse_telegram(P.build_reply(P.REPLY_SCAN, P.encode_measurement(r, units_mm=mm, measuring_mode=mode)))
    try:
        m = P.decode_measurement(tel, measuring_mode=mode, fov_deg=None)
    except P.TelegramError:
        return  # a count that is no LMS variant
    unit = 0.001 if mm else 0.01
    ok = np.isfinite(m.ranges_m)
    np.testing.assert_allclose(m.ranges_m[ok], np.round(r[ok] / unit) * unit, atol=1e-9)
    with np.errstate(invalid="ignore"):
        assert not np.any(ok & ~(np.isfinite(r) & (r >= -unit / 2)))


# -- CARMEN ------------------------------------------------------------------------------------------
kinds = st.sampled_from(["ODOM", "FLASER", "RLASER", "ROBOTLASER1", "RAWLASER1", "PARAM", "#", "SYNC", "FLASER\t"])
number = st.one_of(
    st.integers(-5, 400).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["nan", "inf", "-inf", "1e400", "0x10", "", "-", "1.5.2", "81.91"]),
)
word = st.one_of(number, st.text(max_size=6))
lines = st.builds(lambda k, ws: " ".join([k, *ws]), kinds, st.lists(word, max_size=30))


def _nums(n: int) -> st.SearchStrategy[list[str]]:
    return st.lists(number, min_size=n, max_size=n)


# nearly well-formed lines: the right field layout, with counts and values drawn at random
structured = st.one_of(
    st.builds(lambda v: "ODOM " + " ".join(v) + " host 1.0", _nums(7)),
    st.builds(
        lambda n, d, v, p: f"FLASER {n} " + " ".join(v[: max(0, n + d)]) + " " + " ".join(p) + " host 2.0",
        st.integers(-2, 30),
        st.sampled_from([0, 0, 0, -2, -1, 1, 2]),
        _nums(32),
        _nums(7),
    ),
    st.builds(
        lambda c, n, d, v, k, p: (
            "ROBOTLASER1 0 "
            + " ".join(c)
            + f" 0 0 {n} "
            + " ".join(v[: max(0, n + d)])
            + f" {k} "
            + " ".join(p)
            + " host 3.0"
        ),
        _nums(4),
        st.integers(-2, 30),
        st.sampled_from([0, 0, 0, -2, -1, 1, 2]),
        _nums(32),
        st.sampled_from([0, 0, 0, -3, 1, 3]),
        _nums(14),
    ),
    st.builds(
        lambda c, n, v, p: "RAWLASER1 0 " + " ".join(c) + f" 0 0 {n} " + " ".join(v[: max(0, n)]) + " 0 " + " ".join(p),
        _nums(4),
        st.integers(-2, 30),
        _nums(32),
        _nums(3),
    ),
)


@settings(max_examples=120, deadline=None)
@given(st.lists(st.one_of(lines, structured), max_size=12), st.binary(max_size=64))
def test_carmen_reader_never_raises_on_bad_lines(text_lines: list[str], raw_tail: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "fuzz.clf"
        p.write_bytes(("\n".join(text_lines) + "\n").encode("utf-8", errors="surrogatepass") + raw_tail)
        with CarmenReader(p) as r:
            recs = list(r.records())
    for rec in recs:
        assert isinstance(rec, (Scan, OdomRecord))
        assert math.isfinite(rec.t)
        if isinstance(rec, Scan):
            assert np.all(np.isfinite(rec.angles_rad))  # found by this test: overflowing ROBOTLASER angles
    assert r.stats.scans + r.stats.odometry == len(recs)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(soup, _frames()), max_size=8).map(b"".join))
def test_capture_reader_never_raises(buf: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "cap.bin"
        p.write_bytes(buf)
        try:
            with Lms200CaptureReader(p) as r:
                scans = list(r.records())
        except LogError:
            return
    assert len(scans) == r.stats.scans


def test_carmen_overflowing_beam_angles_are_a_bad_line(tmp_path: Path) -> None:
    # found by the fuzzer: a huge finite resolution made infinite beam angles pass as a scan
    p = tmp_path / "overflow.clf"
    p.write_text("RAWLASER1 0 -1.5 3.1 1e308 80 0 0 3 1.0 2.0 3.0 0 5.0 host 5.0\n")
    with CarmenReader(p) as r:
        assert list(r.records()) == []
    assert r.stats.skipped == 1 and "overflow" in r.stats.first_problems[0]
