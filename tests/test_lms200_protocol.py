"""LMS200 telegram protocol: CRC and frames against the telegram listing's printed examples, the
frame search on damaged streams, and measured-value decoding."""

from __future__ import annotations

import numpy as np
import pytest

from vecloc.lms200 import protocol as P
from vecloc.scan import FLAG_DAZZLE, FLAG_NO_RETURN, FLAG_OK

# complete telegrams printed in the TL (page): hex without the CRC, CRC bytes
TL_EXAMPLES = [
    ("02 00 01 00 31", "15 12"),  # status request (p. 52)
    ("02 00 02 00 20 40", "50 08"),  # 38400 Bd (doc)
    ("02 80 03 00 A0 00 10", "16 0A"),  # A0 reply (p. 45)
    ("02 00 0A 00 20 00 53 49 43 4B 5F 4C 4D 53", "BE C5"),  # installation mode (p. 41)
    ("02 00 02 00 20 24", "34 08"),  # continuous output (p. 33)
    ("02 00 02 00 20 48", "58 08"),  # 500 kBd (p. 44)
    ("02 00 02 00 30 01", "31 18"),  # one scan (p. 46)
    ("02 00 01 00 10", "34 12"),  # reset (p. 38)
    ("02 80 02 00 91 10", "79 30"),  # reset confirmation (p. 39)
    ("02 80 02 00 92 10", "7F 33"),  # not allowed (p. 39)
    ("02 00 01 00 3A", "1E 12"),  # type request (p. 65)
    ("02 00 05 00 3B B4 00 32 00", "3B 1F"),  # variant 180/0.5 (p. 66)
    ("02 80 07 00 BB 01 B4 00 32 00 10", "03 9D"),  # variant reply (p. 66)
    ("02 00 01 00 74", "50 12"),  # read configuration (p. 90)
    ("02 00 05 00 7C 00 00 00 00", "8F C4"),  # 7C example (p. 27)
]


@pytest.mark.parametrize(("body", "crc"), TL_EXAMPLES)
def test_crc_matches_the_telegram_listing(body: str, crc: str) -> None:
    c = P.crc16(bytes.fromhex(body))
    assert bytes((c & 0xFF, c >> 8)) == bytes.fromhex(crc)


def test_request_builders_reproduce_tl_telegrams() -> None:
    assert P.build_request(P.CMD_STATUS).hex(" ") == "02 00 01 00 31 15 12"
    assert P.build_request(P.CMD_MODE, b"\x00" + P.DEFAULT_PASSWORD).hex(" ").upper().endswith("BE C5")
    assert P.build_request(P.CMD_VARIANT, bytes.fromhex("B4003200")) == bytes.fromhex("02000500 3BB4003200 3B1F")
    # TL Table 7-123 (p. 102): the complete 77h telegram
    assert P.build_request(P.CMD_WRITE_CONFIG, P.DEFAULT_CONFIG.raw)[-2:] == bytes.fromhex("7B4B")
    assert P.build_reply(0xA0, b"\x00") == bytes.fromhex("0280030 0A000 10160A".replace(" ", ""))


def test_parse_telegram_splits_and_checks() -> None:
    tel = P.parse_telegram(bytes.fromhex("02 80 07 00 BB 01 B4 00 32 00 10 03 9D"))
    assert tel.is_reply and tel.command == 0xBB and tel.status == 0x10
    v = P.parse_variant_reply(tel)
    assert v == P.VariantReply(True, 180, 50)
    with pytest.raises(P.TelegramError, match="CRC"):
        P.parse_telegram(bytes.fromhex("02 80 07 00 BB 01 B4 00 32 00 10 03 9E"))
    with pytest.raises(P.TelegramError, match="length"):
        P.parse_telegram(bytes.fromhex("02 80 08 00 BB 01 B4 00 32 00 10 03 9D"))


def _scan_frame(ranges_m, **kw) -> bytes:
    return P.build_reply(P.REPLY_SCAN, P.encode_measurement(np.asarray(ranges_m), **kw))


def test_measurement_round_trip_with_flags() -> None:
    r = np.linspace(0.5, 7.5, 361)
    r[10] = np.nan  # no return
    r[20] = 9.0  # beyond 8 m: no return code
    dz = np.zeros(361, bool)
    dz[30] = True  # dazzle bit on a valid distance
    dz[40] = True
    r[40] = np.inf  # dazzle without distance: code 0x1FFE
    frame = _scan_frame(r, units_mm=True, dazzle=dz)
    assert len(frame) == 732  # TL 7.5.2: LEN 0x02D6, 732 bytes on the wire
    assert frame[2:4] == bytes.fromhex("D602") and frame[5:7] == bytes.fromhex("6941")
    m = P.decode_measurement(P.parse_telegram(frame))
    assert m.fov_deg == 180 and m.resolution_deg == 0.5
    np.testing.assert_allclose(m.angles_rad[[0, 180, 360]], [-np.pi / 2, 0.0, np.pi / 2], atol=1e-12)
    ok = m.flags == FLAG_OK
    np.testing.assert_allclose(m.ranges_m[ok], np.round(r[ok] * 1000) / 1000, atol=1e-9)
    assert m.flags[10] == FLAG_NO_RETURN and np.isnan(m.ranges_m[10])
    assert m.flags[20] == FLAG_NO_RETURN
    assert m.flags[30] == FLAG_DAZZLE and m.ranges_m[30] == pytest.approx(r[30], abs=1e-3)
    assert m.flags[40] == FLAG_DAZZLE and np.isnan(m.ranges_m[40])
    assert m.max_range_m == pytest.approx(8.183)


def test_measurement_cm_units_and_variants() -> None:
    for n, fov, res in ((181, 180, 1.0), (401, 100, 0.25), (201, 100, 0.5), (101, 100, 1.0)):
        r = np.full(n, 12.34)
        m = P.decode_measurement(P.parse_telegram(_scan_frame(r, units_mm=False)))
        assert (m.fov_deg, m.resolution_deg) == (fov, res)
        assert m.unit_m == 0.01 and m.max_range_m == pytest.approx(81.83)
        np.testing.assert_allclose(m.ranges_m, 12.34, atol=1e-9)
        assert np.rad2deg(m.angles_rad[0]) == pytest.approx(-fov / 2)
        assert np.rad2deg(m.angles_rad[-1]) == pytest.approx(fov / 2)


def test_16m_mode_uses_14_bits() -> None:
    r = np.full(361, 12.0)
    tel = P.parse_telegram(_scan_frame(r, measuring_mode=0x04))
    assert np.allclose(P.decode_measurement(tel, measuring_mode=0x04).ranges_m, 12.0)
    # read as 8 m mode the same words are wrong: bit 13 is taken for a flag
    assert not np.allclose(np.nan_to_num(P.decode_measurement(tel, measuring_mode=0x00).ranges_m), 12.0)


def test_realtime_indices_are_read() -> None:
    tel = P.parse_telegram(_scan_frame(np.ones(361), scan_index=7, telegram_index=250))
    m = P.decode_measurement(tel)
    assert (m.scan_index, m.telegram_index) == (7, 250)


def test_decode_rejects_inconsistent_counts() -> None:
    body = bytearray(P.encode_measurement(np.ones(361)))
    body[0] = 0x67  # 359 values announced, 361 carried
    with pytest.raises(P.TelegramError, match="announces"):
        P.decode_measurement(P.parse_telegram(P.build_reply(P.REPLY_SCAN, bytes(body))))


def test_scan_frames_handshake_and_junk() -> None:
    a = P.build_reply(0xA0, b"\x00")
    events, used = P.scan_frames(b"\x06" + a + b"\x15\xff\xfe")
    assert [e.kind for e in events] == ["ack", "frame", "nak", "junk"]
    assert used == len(a) + 4 and events[-1].size == 2


def test_scan_frames_waits_for_a_partial_frame() -> None:
    a = P.build_reply(0xA0, b"\x00")
    events, used = P.scan_frames(a[:5])
    assert events == [] and used == 0
    events, used = P.scan_frames(a[:5], final=True)
    assert [e.kind for e in events] == ["junk"] and used == 5


def test_fake_header_in_a_bad_frame_does_not_swallow_the_next_frame() -> None:
    r = np.full(361, 1.0)
    bad = bytearray(_scan_frame(r))
    # plant "02 80 D6 02" (a header announcing a full scan) in the range data, and spoil the CRC
    bad[100:104] = bytes.fromhex("0280D602")
    bad[-1] ^= 0xFF
    good = _scan_frame(np.full(361, 2.0))
    events, _ = P.scan_frames(bytes(bad) + good + good)
    frames = [e for e in events if e.kind == "frame"]
    assert len(frames) == 2 and frames[0].offset == len(bad)
    assert sum(e.kind == "crc_error" for e in events) == 2  # the real header and the fake one


def test_impossible_length_is_rejected_at_once() -> None:
    good = P.build_reply(0xA0, b"\x00")
    events, _ = P.scan_frames(bytes.fromhex("0280FFFF") + good, final=True)
    assert [e.kind for e in events] == ["bad_length", "junk", "frame"]


def test_config_block() -> None:
    cfg = P.DEFAULT_CONFIG
    assert len(cfg.raw) == 34 and cfg.units_mm and cfg.measuring_mode == 0 and not cfg.realtime_indices
    cm = cfg.with_settings(units_mm=False, realtime_indices=True, measuring_mode=4)
    assert not cm.units_mm and cm.realtime_indices and cm.measuring_mode == 4
    assert cm.raw[:4] == cfg.raw[:4] and cm.raw[7:] == cfg.raw[7:]
    ok, back = P.parse_config_reply(P.parse_telegram(P.build_reply(0xF7, b"\x01" + cm.raw)))
    assert ok and back == cm


def test_wire_time_and_scan_period() -> None:
    assert P.wire_time_s(732, 500000) == pytest.approx(0.01464)
    assert P.wire_time_s(732, 9600) == pytest.approx(0.7625)
    assert P.scan_period_s(0.5) == pytest.approx(0.02664)
    assert P.scan_period_s(1.0) == pytest.approx(0.01332)
