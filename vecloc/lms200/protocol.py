"""LMS200 telegrams: framing, CRC-16, building requests and replies, decoding replies (pure functions).

A telegram on the wire (TL 4.2, p. 21-24)::

    STX(02) | ADDR | LEN (u16 LE) | CMD | DATA ... | [STATUS, replies only] | CRC (u16 LE)

LEN counts CMD + DATA (+ STATUS), so a whole telegram is LEN + 6 bytes. There is no end marker and
0x02 occurs inside data, so a receiver trusts a frame only after its CRC; on a bad frame it moves on
ONE byte (:func:`scan_frames`), which keeps a fake header inside range data from swallowing the
real telegram that follows.

Errors: the decoders raise :class:`TelegramError` (a :class:`~vecloc.errors.DeviceError`) for a
telegram that is well framed but not what it claims to be; :func:`scan_frames` never raises.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from vecloc.errors import DeviceError
from vecloc.scan import FLAG_DAZZLE, FLAG_NO_RETURN, FLAG_OK

__all__ = [
    "ACK",
    "BAUD_CODES",
    "MAX_LEN",
    "NAK",
    "STX",
    "Event",
    "LmsConfig",
    "Measurement",
    "ModeReply",
    "Telegram",
    "TelegramError",
    "VariantReply",
    "build_reply",
    "build_request",
    "crc16",
    "decode_measurement",
    "encode_measurement",
    "parse_config_reply",
    "parse_mode_reply",
    "parse_status_reply",
    "parse_telegram",
    "parse_type_reply",
    "parse_variant_reply",
    "scan_frames",
    "scan_period_s",
    "variant_angles_rad",
    "wire_time_s",
]

STX = 0x02
ACK = 0x06
NAK = 0x15
#: largest LEN field we accept: a reply is at most 812 bytes (TL 4.2, p. 22; 814 with real-time indices)
MAX_LEN = 812
#: frame overhead: STX, ADDR, LEN (2), CRC (2)
OVERHEAD = 6

# commands (requests); the reply is command + 0x80 (TL 4.2), except reset 0x10 -> 0x91, then 0x90
CMD_RESET = 0x10
CMD_MODE = 0x20
CMD_SCAN = 0x30
CMD_STATUS = 0x31
CMD_TYPE = 0x3A
CMD_VARIANT = 0x3B
CMD_READ_CONFIG = 0x74
CMD_WRITE_CONFIG = 0x77
REPLY_POWER_ON = 0x90
REPLY_RESET = 0x91
REPLY_NOT_ALLOWED = 0x92
REPLY_SCAN = 0xB0

# sub-commands of 0x20 (TL 7.4.1, p. 40-44)
MODE_INSTALLATION = 0x00
MODE_CONTINUOUS = 0x24
MODE_POLLED = 0x25
#: group D of 0x20: baud rate -> sub-command (TL Table 7-17, p. 44)
BAUD_CODES = {38400: 0x40, 19200: 0x41, 9600: 0x42, 500000: 0x48}
DEFAULT_PASSWORD = b"SICK_LMS"

#: one mirror turn [s] (TL 3.4, p. 19): 75 Hz; 0.5 deg needs two interleaved turns, 0.25 deg four
MIRROR_TURN_S = 0.01332


class TelegramError(DeviceError):
    """A telegram is framed correctly but its content is not what its command says."""


def crc16(data: bytes | bytearray | memoryview) -> int:
    """The LMS CRC-16 (TL 9, p. 107): generator 0x8005, initial 0, one shift per byte.

    The TL's routine keeps the previous data byte in the high half of the word XORed in, so it is
    not a textbook table CRC: per byte b, crc = (crc << 1) ^ (0x8005 if carry), then crc ^= prev << 8 | b.
    """
    crc = 0
    prev = 0
    for b in bytes(data):
        if crc & 0x8000:
            crc = ((crc & 0x7FFF) << 1) ^ 0x8005
        else:
            crc = (crc << 1) & 0xFFFF
        crc ^= (prev << 8) | b
        prev = b
    return crc


def _frame(address: int, payload: bytes) -> bytes:
    if not payload:
        raise TelegramError("a telegram needs at least a command byte")
    if len(payload) > MAX_LEN:
        raise TelegramError(f"payload of {len(payload)} bytes exceeds the LMS maximum of {MAX_LEN}")
    head = bytes((STX, address & 0xFF, len(payload) & 0xFF, len(payload) >> 8)) + payload
    c = crc16(head)
    return head + bytes((c & 0xFF, c >> 8))


def build_request(command: int, data: bytes = b"", *, address: int = 0x00) -> bytes:
    """A host -> LMS telegram (no status byte). ``address`` 0 is broadcast, 1-0x7F one device."""
    if not 0 <= address <= 0x7F:
        raise TelegramError(f"host address must be 0-0x7F, got {address:#x}")
    return _frame(address, bytes((command,)) + bytes(data))


def build_reply(command: int, data: bytes = b"", *, status: int = 0x10, address: int = 0x80) -> bytes:
    """An LMS -> host telegram (what the emulator sends): ``command`` is the reply code (e.g. 0xA0)."""
    return _frame(address, bytes((command,)) + bytes(data) + bytes((status & 0xFF,)))


@dataclass(frozen=True)
class Telegram:
    """One CRC-checked telegram. ``data`` excludes the command and, for replies, the status byte."""

    address: int
    command: int
    data: bytes
    status: int | None = None

    @property
    def is_reply(self) -> bool:
        return bool(self.address & 0x80)


def parse_telegram(frame: bytes) -> Telegram:
    """Check a whole frame (STX .. CRC) and split it; raises :class:`TelegramError` if it is not one."""
    if len(frame) < OVERHEAD + 1 or frame[0] != STX:
        raise TelegramError("not an LMS telegram (too short or no STX)")
    n = frame[2] | (frame[3] << 8)
    if n < 1 or n > MAX_LEN or len(frame) != n + OVERHEAD:
        raise TelegramError(f"length field {n} does not match a frame of {len(frame)} bytes")
    got = frame[-2] | (frame[-1] << 8)
    if crc16(frame[:-2]) != got:
        raise TelegramError("CRC mismatch")
    return _split(bytes(frame))


def _split(frame: bytes) -> Telegram:
    address = frame[1]
    payload = frame[4:-2]
    if address & 0x80:
        if len(payload) < 2:
            raise TelegramError("a reply needs a command and a status byte")
        return Telegram(address, payload[0], payload[1:-1], payload[-1])
    return Telegram(address, payload[0], payload[1:], None)


# -- finding frames in a byte stream ---------------------------------------------------------------
@dataclass(frozen=True)
class Event:
    """What :func:`scan_frames` found at ``offset`` of the buffer.

    ``kind``: ``frame`` (``telegram`` and ``raw`` set), ``ack``, ``nak`` (one handshake byte between
    frames), ``junk`` (``size`` bytes that belong to no valid frame), ``crc_error`` (a header whose
    frame failed its CRC; the scan moved on one byte), ``bad_length`` (a header with an impossible LEN).
    """

    kind: str
    offset: int
    size: int = 1
    telegram: Telegram | None = None
    raw: bytes = field(default=b"", repr=False)


def _reply_address(a: int) -> bool:
    return a >= 0x80


def scan_frames(
    buf: bytes | bytearray,
    *,
    final: bool = False,
    replies: bool = True,
    addresses: frozenset[int] | None = None,
    handshake: bool = True,
) -> tuple[list[Event], int]:
    """Find telegrams in ``buf``; returns the events in order and how many leading bytes are done.

    The caller keeps ``buf[consumed:]`` and appends what arrives next. ``replies`` selects the
    direction (address >= 0x80: LMS -> host; else host -> LMS); ``addresses`` narrows it to a set.
    A candidate header at the end of the buffer waits for more bytes unless ``final`` (then it is
    given up and the scan moves on one byte). ``handshake`` reports 0x06 / 0x15 between frames as
    ``ack`` / ``nak``; otherwise they count as junk. Never raises.
    """
    data = bytes(buf)
    n = len(data)
    events: list[Event] = []
    junk_start = -1
    i = 0

    def flush_junk(end: int) -> None:
        nonlocal junk_start
        if junk_start >= 0 and end > junk_start:
            events.append(Event("junk", junk_start, end - junk_start))
        junk_start = -1

    def junk(at: int) -> None:
        nonlocal junk_start
        if junk_start < 0:
            junk_start = at

    while i < n:
        b = data[i]
        if b != STX:
            if handshake and b in (ACK, NAK):
                flush_junk(i)
                events.append(Event("ack" if b == ACK else "nak", i))
                i += 1
                continue
            nxt = data.find(b"\x02", i + 1)
            stop = n if nxt < 0 else nxt
            if handshake:
                # a handshake byte inside the run ends it
                for j in range(i, stop):
                    if data[j] in (ACK, NAK):
                        stop = j
                        break
            junk(i)
            i = stop
            continue
        # STX: is it a header?
        if i + 4 > n:
            if not final:
                break
            junk(i)
            i += 1
            continue
        a = data[i + 1]
        ok_addr = (addresses is not None and a in addresses) or (
            addresses is None and (_reply_address(a) if replies else not _reply_address(a))
        )
        if not ok_addr:
            junk(i)
            i += 1
            continue
        length = data[i + 2] | (data[i + 3] << 8)
        if length < (2 if replies else 1) or length > MAX_LEN:
            flush_junk(i)
            events.append(Event("bad_length", i))
            junk(i)
            i += 1
            continue
        end = i + length + OVERHEAD
        if end > n:
            if not final:
                break
            junk(i)
            i += 1
            continue
        frame = data[i:end]
        if crc16(frame[:-2]) != (frame[-2] | (frame[-1] << 8)):
            flush_junk(i)
            events.append(Event("crc_error", i))
            junk(i)
            i += 1  # ONE byte: a fake header in data must not swallow the next real frame
            continue
        flush_junk(i)
        events.append(Event("frame", i, end - i, _split(frame), frame))
        i = end
    consumed = i
    if junk_start >= 0:
        flush_junk(consumed)
    return events, consumed


# -- measured values (B0) --------------------------------------------------------------------------
#: measuring mode (config byte 5, TL 7.46.1 block D, p. 98) -> (distance bits, dazzle flag bit)
MEASURING_MODES: dict[int, tuple[int, int | None]] = {
    0x00: (13, 15),  # 8 m / 80 m; field A, field B, dazzle
    0x01: (13, None),  # 8 m / 80 m; reflector levels
    0x02: (13, None),  # 8 m / 80 m; fields A, B, C
    0x03: (14, None),  # 16 m; reflector levels
    0x04: (14, None),  # 16 m; fields A, B
    0x05: (15, None),  # 32 m; reflector level
    0x06: (15, None),  # 32 m; field A
    0x0F: (15, None),  # immediate transmission, 32 m, no flags
}

#: (number of values, partial) -> (field of view [deg], resolution [deg]) in standard mode (TL 7.5.2)
_VARIANT_BY_COUNT = {361: (180, 0.5), 181: (180, 1.0), 401: (100, 0.25), 201: (100, 0.5), 101: (100, 1.0)}


def scan_period_s(resolution_deg: float) -> float:
    """Time for one full scan: one mirror turn per 1 deg raster (TL 3.4): 13.32 / 26.64 / 53.28 ms."""
    turns = {1.0: 1, 0.5: 2, 0.25: 4}.get(float(resolution_deg))
    if turns is None:
        raise TelegramError(f"the LMS200 resolves 1, 0.5 or 0.25 deg, not {resolution_deg}")
    return turns * MIRROR_TURN_S


def wire_time_s(n_bytes: int, baud: int) -> float:
    """Seconds a frame of ``n_bytes`` takes on the line: 8N1 is 10 bits per byte (TL 4.1.1)."""
    return 10.0 * n_bytes / float(baud)


def variant_angles_rad(
    fov_deg: float, resolution_deg: float, *, start_offset_deg: float = 0.0, count: int | None = None
) -> np.ndarray:
    """Beam angles in the sensor frame (x forward, counter-clockwise).

    The LMS counts 0 deg at its right and scans to the left (TL Fig. 7-1/7-2); a 100 deg variant
    covers 40-140 deg of the 180 deg field. Sensor angle = device angle - 90 deg.
    """
    if count is None:
        count = round(fov_deg / resolution_deg) + 1
    first_deg = -fov_deg / 2.0 + start_offset_deg
    return np.deg2rad(first_deg + resolution_deg * np.arange(count))


@dataclass(frozen=True)
class Measurement:
    """A decoded B0 telegram. ``ranges_m`` is NaN where the device gave no distance."""

    angles_rad: np.ndarray
    ranges_m: np.ndarray
    flags: np.ndarray
    raw_values: np.ndarray
    unit_m: float
    max_range_m: float
    status: int
    fov_deg: float
    resolution_deg: float
    partial_raster: int | None = None
    scan_index: int | None = None
    telegram_index: int | None = None


def decode_measurement(tel: Telegram, *, measuring_mode: int = 0x00, fov_deg: float | None = None) -> Measurement:
    """Decode a B0 reply (TL 7.5.2, p. 47-51) into angles, ranges [m] and beam flags.

    Word A: bits 0-9 the count N, bit 13 partial (interlaced) scan, bits 11-12 its raster, bits
    14-15 the unit (00 cm, 01 mm). Each value: the low 13/14/15 bits (by ``measuring_mode``) are the
    distance; the top codes are reserved (TL 10.8, p. 124): all ones no return, -1 dazzle, -2
    overflow, -4 low SNR, -5 read error, -8 above maximum. In mode 00 bit 15 flags dazzle. The
    variant is inferred from N in standard mode (361: 180/0.5, 181: 180/1, 401: 100/0.25, ...)
    unless ``fov_deg`` says otherwise.
    """
    if tel.command != REPLY_SCAN:
        raise TelegramError(f"not a measurement telegram (command {tel.command:#04x})")
    if measuring_mode not in MEASURING_MODES:
        raise TelegramError(f"unknown measuring mode {measuring_mode:#04x}")
    d = tel.data
    if len(d) < 2:
        raise TelegramError("measurement telegram without its count word")
    word_a = d[0] | (d[1] << 8)
    count = word_a & 0x3FF
    unit_code = word_a >> 14
    if unit_code > 1:
        raise TelegramError(f"reserved unit code {unit_code} in measurement telegram")
    partial = bool(word_a & 0x2000)
    raster = (word_a >> 11) & 0x3
    extra = len(d) - 2 - 2 * count
    if count < 1 or extra not in (0, 2):
        raise TelegramError(f"measurement telegram announces {count} values but carries {len(d) - 2} bytes")
    raw = np.frombuffer(d, dtype="<u2", count=count, offset=2).astype(np.uint16)
    scan_index = telegram_index = None
    if extra == 2:
        scan_index, telegram_index = d[-2], d[-1]

    if partial:
        # interlaced: 1 deg raster shifted by 0.25 deg per turn (TL 7.5.2, p. 50)
        res = 1.0
        offset = 0.25 * raster
        expected = 181 if raster == 0 else 180
        if count != expected:
            raise TelegramError(f"partial scan raster {raster} must have {expected} values, not {count}")
        angles = variant_angles_rad(180.0, 1.0, start_offset_deg=offset, count=count)
        fov = 180.0
    else:
        if fov_deg is None:
            variant = _VARIANT_BY_COUNT.get(count)
            if variant is None:
                raise TelegramError(f"{count} values match no LMS200 variant")
            fov, res = float(variant[0]), variant[1]
        else:
            fov = float(fov_deg)
            res = fov / (count - 1) if count > 1 else 0.0
            if res not in (0.25, 0.5, 1.0):
                raise TelegramError(f"{count} values do not fit a {fov:g} deg field of view")
        angles = variant_angles_rad(fov, res)

    bits, dazzle_bit = MEASURING_MODES[measuring_mode]
    mask = (1 << bits) - 1
    unit_m = 0.001 if unit_code == 1 else 0.01
    dist = (raw & mask).astype(np.int64)
    top = mask
    reserved = dist >= top - 8  # TL 10.8: top codes are not distances
    ranges = np.where(reserved, np.nan, dist * unit_m)
    flags = np.full(count, FLAG_OK, dtype=np.uint8)
    flags[reserved] = FLAG_NO_RETURN
    dazzle = dist == top - 1
    if dazzle_bit is not None:
        dazzle |= (raw >> dazzle_bit).astype(bool) & ~reserved
    flags[dazzle] = FLAG_DAZZLE
    return Measurement(
        angles_rad=angles,
        ranges_m=ranges,
        flags=flags,
        raw_values=raw,
        unit_m=unit_m,
        max_range_m=(top - 8) * unit_m,
        status=int(tel.status or 0),
        fov_deg=fov,
        resolution_deg=res,
        partial_raster=raster if partial else None,
        scan_index=scan_index,
        telegram_index=telegram_index,
    )


def encode_measurement(
    ranges_m: np.ndarray,
    *,
    units_mm: bool = True,
    measuring_mode: int = 0x00,
    dazzle: np.ndarray | None = None,
    scan_index: int | None = None,
    telegram_index: int | None = None,
) -> bytes:
    """The data of a B0 reply for these ranges (NaN / inf / beyond range: no return code).

    The inverse of :func:`decode_measurement` (what the emulator sends).
    """
    r = np.asarray(ranges_m, dtype=np.float64)
    count = r.shape[0]
    if not 1 <= count <= 0x3FF:
        raise TelegramError(f"cannot encode {count} values")
    bits, dazzle_bit = MEASURING_MODES[measuring_mode]
    top = (1 << bits) - 1
    unit = 0.001 if units_mm else 0.01
    with np.errstate(invalid="ignore"):
        counts = np.round(np.where(np.isfinite(r), r, -1.0) / unit)
        valid = np.isfinite(r) & (counts >= 0) & (counts < top - 8)
    words = np.where(valid, counts, top).astype(np.int64)
    if dazzle is not None:
        dz = np.asarray(dazzle, dtype=bool)
        if dazzle_bit is not None:
            words = np.where(dz & valid, words | (1 << dazzle_bit), words)
            words = np.where(dz & ~valid, top - 1, words)
        else:
            words = np.where(dz, top - 1, words)
    word_a = count | ((1 if units_mm else 0) << 14)
    out = bytes((word_a & 0xFF, word_a >> 8)) + words.astype("<u2").tobytes()
    if scan_index is not None or telegram_index is not None:
        out += bytes(((scan_index or 0) & 0xFF, (telegram_index or 0) & 0xFF))
    return out


# -- configuration (74 / 77 -> F4 / F7) ------------------------------------------------------------
@dataclass(frozen=True)
class LmsConfig:
    """The device configuration block of 0x77 / 0xF4 (TL 7.46.1, p. 96-101; 34 bytes on V02.10+).

    Byte 4 is the availability (bit 1: send real-time indices), byte 5 the measuring mode, byte 6
    the unit (00 cm, 01 mm). Other bytes are kept as the device reported them.
    """

    raw: bytes

    def __post_init__(self) -> None:
        if len(self.raw) < 7:
            raise TelegramError(f"configuration block of {len(self.raw)} bytes is too short")

    @property
    def units_mm(self) -> bool:
        return self.raw[6] == 0x01

    @property
    def measuring_mode(self) -> int:
        return self.raw[5]

    @property
    def realtime_indices(self) -> bool:
        return bool(self.raw[4] & 0x02)

    def with_settings(
        self, *, units_mm: bool | None = None, measuring_mode: int | None = None, realtime_indices: bool | None = None
    ) -> LmsConfig:
        b = bytearray(self.raw)
        if units_mm is not None:
            b[6] = 0x01 if units_mm else 0x00
        if measuring_mode is not None:
            if measuring_mode not in MEASURING_MODES:
                raise TelegramError(f"unknown measuring mode {measuring_mode:#04x}")
            b[5] = measuring_mode
        if realtime_indices is not None:
            b[4] = (b[4] | 0x02) if realtime_indices else (b[4] & ~0x02)
        return replace(self, raw=bytes(b))


#: TL Table 7-123 (p. 102): a complete 77h configuration (mode 00, mm)
DEFAULT_CONFIG = LmsConfig(bytes.fromhex("00004600000001000002020200000a0a5064000a0a5080000a0a5064000000000200"))


def parse_config_reply(tel: Telegram) -> tuple[bool, LmsConfig]:
    """(accepted, configuration) from F4 (always accepted) or F7 (first data byte 01 = accepted)."""
    if tel.command == 0xF4:
        return True, LmsConfig(tel.data)
    if tel.command == 0xF7:
        if not tel.data:
            raise TelegramError("F7 reply without its confirmation byte")
        return tel.data[0] == 0x01, LmsConfig(tel.data[1:])
    raise TelegramError(f"not a configuration reply (command {tel.command:#04x})")


@dataclass(frozen=True)
class ModeReply:
    ok: bool
    code: int


def parse_mode_reply(tel: Telegram) -> ModeReply:
    """A0: 00 switched, 01 refused (wrong password or device fault) (TL 7.4.2, p. 45)."""
    if tel.command != 0xA0 or len(tel.data) < 1:
        raise TelegramError("not a mode switch reply")
    return ModeReply(tel.data[0] == 0x00, tel.data[0])


@dataclass(frozen=True)
class VariantReply:
    ok: bool
    fov_deg: int
    resolution_cdeg: int


def parse_variant_reply(tel: Telegram) -> VariantReply:
    """BB: 01 switched / 00 refused, then the angle [deg] and resolution [1/100 deg] (TL 7.16.2, p. 66)."""
    if tel.command != 0xBB or len(tel.data) < 5:
        raise TelegramError("not a variant reply")
    d = tel.data
    return VariantReply(d[0] == 0x01, d[1] | (d[2] << 8), d[3] | (d[4] << 8))


def parse_type_reply(tel: Telegram) -> str:
    """BA / 90: the ASCII type string, e.g. ``LMS200;30106;V02.10`` (TL 7.15.2, p. 65)."""
    if tel.command not in (0xBA, REPLY_POWER_ON):
        raise TelegramError("not a type reply")
    return tel.data.decode("ascii", errors="replace").strip()


def parse_status_reply(tel: Telegram) -> dict[str, object]:
    """B1: software version and operating mode (the first bytes of TL 7.6.2, p. 52)."""
    if tel.command != 0xB1 or len(tel.data) < 8:
        raise TelegramError("not a status reply")
    return {"version": tel.data[:7].decode("ascii", errors="replace").strip(), "mode": tel.data[7]}
