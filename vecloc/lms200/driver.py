"""SICK LMS200 driver over a serial port (pyserial): set-up, continuous scans, recovery from faults.

Set-up (TL 4.5, p. 25): find the rate the device talks at (a type request at the last known rate,
9600, the requested rate, then 19200 / 38400 / 500k), polled mode, switch to the requested rate
(the A0 reply still comes at the old one), the variant (180 deg / 0.5 deg by default), the
configuration (mm units; written only if it differs, since each write costs an EEPROM cycle: read
74 -> F4, installation mode with the password, 77 -> F7, polled mode), then continuous output 24h.

Reception: bytes go through :func:`~vecloc.lms200.protocol.scan_frames` (frame search, length
check, CRC, one-byte resync after a bad frame); a candidate frame that stops growing for
``stale_frame_s`` is given up. Every request is retried (``retries``), waiting 30 ms after a NAK
(TL 4.3). :class:`DriverStats` counts CRC errors, NAKs, timeouts, junk bytes and recoveries.

Recovery, without the caller doing anything: no scan for ``scan_timeout_s`` (plus the wire time
of one scan) or a port error (adapter unplugged) closes what is needed and runs the set-up again
with exponential back-off, probing all rates (a power-cycled device is back at 9600 Bd).

Time stamps: ``Scan.t`` is the host's wall clock when the telegram started to arrive (time of its
last byte minus its wire time at the current rate), i.e. just after the device finished the scan.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields
from typing import Any

import serial

from vecloc.errors import DeviceError
from vecloc.lms200 import protocol as P
from vecloc.scan import Scan

__all__ = ["LMS200", "DriverParams", "DriverStats"]

log = logging.getLogger(__name__)

_SERIAL_ERRORS = (serial.SerialException, OSError)


@dataclass(frozen=True)
class DriverParams:
    """How to talk to the device. Rates in Bd, times in seconds."""

    baud: int = 500000  # the paper's robot: RS-422 at 500 kBd; RS-232 adapters stop at 38400
    fov_deg: int = 180  # 180 or 100
    resolution_deg: float = 0.5  # 1, 0.5 or 0.25 (0.25 only with 100 deg)
    units_mm: bool = True
    measuring_mode: int | None = None  # None: keep the device's (0x00: 8 m, dazzle flagged)
    realtime_indices: bool | None = None  # None: keep the device's; True adds scan / telegram counters
    address: int = 0  # 0 broadcast, 1-0x7F one device
    password: bytes = P.DEFAULT_PASSWORD
    probe_rates: tuple[int, ...] = (9600, 19200, 38400, 500000)
    request_timeout_s: float = 1.0  # TL 4.3 / doc: 1 s normal
    mode_timeout_s: float = 3.0  # mode changes up to 3 s
    config_timeout_s: float = 15.0  # configuration writes up to 15 s
    probe_timeout_s: float = 0.3  # per rate while detecting it
    retries: int = 3
    nak_wait_s: float = 0.03  # TL 4.3: resend no sooner than 30 ms after a NAK
    scan_timeout_s: float = 0.5  # no scan this long (beyond one scan's wire time): recover
    stale_frame_s: float = 0.1  # a partial frame that stops growing is given up
    reconnect_min_s: float = 0.1  # back-off between recovery attempts, doubling up to max
    reconnect_max_s: float = 2.0
    give_up_s: float | None = None  # None: recover for ever
    read_timeout_s: float = 0.02

    def __post_init__(self) -> None:
        if self.baud not in P.BAUD_CODES:
            raise DeviceError(f"baud must be one of {sorted(P.BAUD_CODES)}, got {self.baud}")
        if (self.fov_deg, round(self.resolution_deg * 100)) not in {
            (180, 100),
            (180, 50),
            (100, 100),
            (100, 50),
            (100, 25),
        }:
            raise DeviceError(
                f"the LMS200 has no {self.fov_deg} deg / {self.resolution_deg} deg variant "
                "(180/1, 180/0.5, 100/1, 100/0.5, 100/0.25)"
            )
        if self.measuring_mode is not None and self.measuring_mode not in P.MEASURING_MODES:
            raise DeviceError(f"unknown measuring mode {self.measuring_mode:#04x}")
        if not 0 <= self.address <= 0x7F:
            raise DeviceError(f"address must be 0-0x7F, got {self.address}")
        if len(self.password) != 8:
            raise DeviceError("the installation password is exactly 8 bytes")
        bad = [r for r in self.probe_rates if r not in P.BAUD_CODES]
        if bad or not self.probe_rates:
            raise DeviceError(f"probe rates must be LMS rates, got {self.probe_rates}")
        if self.retries < 1:
            raise DeviceError(f"retries must be >= 1, got {self.retries}")
        for f in fields(self):
            if f.name.endswith("_s"):
                v = getattr(self, f.name)
                if v is None and f.name == "give_up_s":
                    continue
                if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                    raise DeviceError(f"{f.name} must be a positive number of seconds, got {v}")


@dataclass
class DriverStats:
    """What the driver saw since it was created."""

    frames: int = 0
    scans: int = 0
    crc_errors: int = 0  # candidate frames that failed their CRC
    bad_lengths: int = 0  # headers with an impossible length
    junk_bytes: int = 0  # bytes in no valid frame
    naks: int = 0
    not_allowed: int = 0  # 0x92 replies
    timeouts: int = 0  # requests without a reply, and scan streams that stopped
    bad_telegrams: int = 0  # valid frames with inconsistent content
    lost_telegrams: int = 0  # gaps in the telegram counter (real-time indices)
    power_ons: int = 0  # 0x90 telegrams seen
    port_errors: int = 0
    recoveries: int = 0
    reopens: int = 0
    config_writes: int = 0

    def summary(self) -> str:
        return (
            f"{self.scans} scans, {self.crc_errors} CRC errors, {self.naks} NAKs, {self.timeouts} timeouts, "
            f"{self.junk_bytes} junk bytes, {self.recoveries} recoveries ({self.port_errors} port errors)"
        )


class LMS200:
    """One LMS200 on a serial port.

    >>> with LMS200("/dev/ttyUSB0", DriverParams(baud=38400)) as lms:   # doctest: +SKIP
    ...     for scan in lms.scans(max_scans=100): ...

    ``scans()`` connects if needed and keeps going through faults; ``connect()`` alone raises
    :class:`~vecloc.errors.DeviceError` when no device answers at any rate.
    """

    def __init__(
        self,
        port: str,
        params: DriverParams | None = None,
        *,
        serial_factory: Callable[..., Any] | None = None,
    ) -> None:
        self.port = port
        self.params = params or DriverParams()
        self.stats = DriverStats()
        self.type_string = ""
        self._factory = serial_factory or serial.serial_for_url
        self._ser: Any = None
        self._buf = bytearray()
        self._rx_last = 0.0
        self._baud: int | None = None
        self._config: P.LmsConfig | None = None
        self._streaming = False
        self._last_telegram_index: int | None = None
        self._last_t = -math.inf

    # -- public ---------------------------------------------------------------------------------------
    @property
    def baud(self) -> int | None:
        """The rate the host talks at now (None before the first connection)."""
        return self._baud

    @property
    def config(self) -> P.LmsConfig | None:
        return self._config

    def connect(self) -> None:
        """Open the port, find the device's rate and set it up for continuous output."""
        try:
            if self._ser is None:
                self._open(self._baud or 9600)
            self._setup()
        except _SERIAL_ERRORS as err:
            self._close_port()
            raise DeviceError(f"LMS200 on {self.port}: {err}") from err

    def scans(self, max_scans: int | None = None) -> Iterator[Scan]:
        """Scans as they arrive (``max_scans`` of them, or for ever), recovering from faults."""
        if not self._streaming:
            self.connect()
        n = 0
        last_scan = time.monotonic()
        while max_scans is None or n < max_scans:
            try:
                events = self._read_events()
            except _SERIAL_ERRORS as err:
                self.stats.port_errors += 1
                self._recover(f"port error ({err})")
                last_scan = time.monotonic()
                continue
            for ev, t_wall in events:
                tel = ev.telegram
                if tel is None:
                    continue
                if tel.command == P.REPLY_SCAN:
                    scan = self._to_scan(tel, t_wall, len(ev.raw))
                    if scan is None:
                        continue
                    last_scan = time.monotonic()
                    n += 1
                    yield scan
                    if max_scans is not None and n >= max_scans:
                        return
                elif tel.command == P.REPLY_POWER_ON:
                    self.stats.power_ons += 1
            if time.monotonic() - last_scan > self._scan_timeout():
                self.stats.timeouts += 1
                self._recover(f"no scan for {self._scan_timeout():.2f} s")
                last_scan = time.monotonic()

    def close(self) -> None:
        """Stop continuous output (best effort) and close the port."""
        if self._ser is not None and self._streaming:
            with contextlib.suppress(DeviceError, *_SERIAL_ERRORS):
                self._request(P.CMD_MODE, bytes((P.MODE_POLLED,)), 0xA0, 0.3, retries=1)
        self._streaming = False
        self._close_port()

    def __enter__(self) -> LMS200:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- port -------------------------------------------------------------------------------------------
    def _open(self, baud: int) -> None:
        self._ser = self._factory(self.port, baudrate=baud, timeout=self.params.read_timeout_s, write_timeout=1.0)
        self._baud = baud
        self._buf.clear()

    def _close_port(self) -> None:
        if self._ser is not None:
            with contextlib.suppress(*_SERIAL_ERRORS):
                self._ser.close()
        self._ser = None
        self._buf.clear()

    def _set_baud(self, baud: int) -> None:
        self._ser.baudrate = baud
        self._baud = baud
        self._buf.clear()

    def _read_events(self) -> list[tuple[P.Event, float]]:
        """Read what arrives within one read timeout; the events found, each with the wall time its last byte came."""
        ser = self._ser
        if ser is None:
            raise serial.SerialException("port closed")
        data = ser.read(max(1, ser.in_waiting))
        now = time.monotonic()
        t_wall = time.time()
        if data:
            self._buf += data
            self._rx_last = now
        stale = bool(self._buf) and now - self._rx_last > self.params.stale_frame_s
        if not data and not stale:
            return []
        events, used = P.scan_frames(self._buf, final=stale, addresses=frozenset({0x80 | self.params.address}))
        total = len(self._buf)
        del self._buf[:used]
        baud = self._baud or 9600
        out = []
        for ev in events:
            # the bytes after this event in the buffer arrived after it: its end was that much earlier
            t_end = t_wall - P.wire_time_s(total - ev.offset - ev.size, baud)
            if ev.kind == "frame":
                self.stats.frames += 1
            elif ev.kind == "crc_error":
                self.stats.crc_errors += 1
            elif ev.kind == "bad_length":
                self.stats.bad_lengths += 1
            elif ev.kind == "junk":
                self.stats.junk_bytes += ev.size
            out.append((ev, t_end))
        return out

    # -- requests ---------------------------------------------------------------------------------------
    def _request(
        self,
        cmd: int,
        data: bytes,
        expect: int,
        timeout_s: float,
        *,
        retries: int | None = None,
        count_timeouts: bool = True,
    ) -> P.Telegram:
        """Send a request and wait for its reply; retries after a NAK (30 ms later) or a timeout."""
        frame = P.build_request(cmd, data, address=self.params.address)
        tries = retries or self.params.retries
        timeouts = naks = 0
        # a timeout uses one of ``tries``; a NAK proves the device heard us, so it is retried up to
        # ``params.retries`` times on its own (a probe with one try still survives a NAK)
        while timeouts < tries and naks <= self.params.retries:
            self._ser.reset_input_buffer()
            self._buf.clear()
            self._ser.write(frame)
            self._ser.flush()
            deadline = time.monotonic() + timeout_s
            nak = False
            first = True  # the device's NAK is the first byte after a request; a 0x15 in noise is not one
            while time.monotonic() < deadline and not nak:
                for ev, _t in self._read_events():
                    if ev.kind == "nak":
                        if first:
                            self.stats.naks += 1
                            nak = True
                            break
                        self.stats.junk_bytes += 1
                        continue
                    first = first and ev.kind == "ack"
                    tel = ev.telegram
                    if tel is None:
                        continue
                    if tel.command == expect:
                        return tel
                    if tel.command == P.REPLY_NOT_ALLOWED:
                        self.stats.not_allowed += 1
                        raise DeviceError(f"LMS200 on {self.port}: command {cmd:#04x} not allowed now (0x92)")
                    if tel.command == P.REPLY_POWER_ON:
                        self.stats.power_ons += 1
            if nak:
                naks += 1
                time.sleep(self.params.nak_wait_s)
                continue
            timeouts += 1
            if count_timeouts:
                self.stats.timeouts += 1
        raise DeviceError(f"LMS200 on {self.port}: no reply {expect:#04x} to command {cmd:#04x} ({tries} tries)")

    def _mode(self, sub: int, extra: bytes = b"") -> None:
        tel = self._request(P.CMD_MODE, bytes((sub,)) + extra, 0xA0, self.params.mode_timeout_s)
        reply = P.parse_mode_reply(tel)
        if not reply.ok:
            what = "wrong installation password" if sub == P.MODE_INSTALLATION else f"mode {sub:#04x} refused"
            raise DeviceError(f"LMS200 on {self.port}: {what}")

    def _probe(self, baud: int) -> bool:
        try:
            self._set_baud(baud)
            time.sleep(0.005)
            tel = self._request(P.CMD_TYPE, b"", 0xBA, self.params.probe_timeout_s, retries=1, count_timeouts=False)
        except DeviceError:
            return False
        self.type_string = P.parse_type_reply(tel)
        return True

    def _detect_rate(self) -> int:
        p = self.params
        order = []
        for r in (self._baud, 9600, p.baud, *p.probe_rates):
            if r is not None and r not in order:
                order.append(r)
        for r in order:
            if self._probe(r):
                log.debug("LMS200 on %s answers at %d Bd (%s)", self.port, r, self.type_string)
                return r
        raise DeviceError(f"no LMS200 answers on {self.port} at {', '.join(map(str, order))} Bd")

    def _switch_baud(self, baud: int) -> None:
        self._mode(P.BAUD_CODES[baud])  # the A0 reply comes at the old rate
        self._set_baud(baud)
        time.sleep(0.01)
        if not self._probe(baud):
            raise DeviceError(f"LMS200 on {self.port} does not answer after switching to {baud} Bd")

    def _set_variant(self) -> None:
        p = self.params
        res = round(p.resolution_deg * 100)
        data = bytes((p.fov_deg & 0xFF, p.fov_deg >> 8, res & 0xFF, res >> 8))
        v = P.parse_variant_reply(self._request(P.CMD_VARIANT, data, 0xBB, p.mode_timeout_s))
        if not v.ok or (v.fov_deg, v.resolution_cdeg) != (p.fov_deg, res):
            raise DeviceError(f"LMS200 on {self.port} refused the {p.fov_deg} deg / {p.resolution_deg} deg variant")

    def _configure(self) -> None:
        p = self.params
        _, cfg = P.parse_config_reply(self._request(P.CMD_READ_CONFIG, b"", 0xF4, p.request_timeout_s))
        want = cfg.with_settings(
            units_mm=p.units_mm, measuring_mode=p.measuring_mode, realtime_indices=p.realtime_indices
        )
        if want.raw != cfg.raw:
            self._mode(P.MODE_INSTALLATION, p.password)
            tel = self._request(P.CMD_WRITE_CONFIG, want.raw, 0xF7, p.config_timeout_s)
            ok, cfg = P.parse_config_reply(tel)
            self.stats.config_writes += 1
            self._mode(P.MODE_POLLED)
            if not ok or cfg.units_mm != p.units_mm:
                raise DeviceError(f"LMS200 on {self.port} rejected the configuration")
        self._config = cfg

    def _setup(self) -> None:
        self._streaming = False
        self._detect_rate()
        self._mode(P.MODE_POLLED)  # variant and configuration need polled mode; replies are not mixed with scans
        if self._baud != self.params.baud:
            self._switch_baud(self.params.baud)
        self._set_variant()
        self._configure()
        self._mode(P.MODE_CONTINUOUS)
        self._streaming = True
        self._last_telegram_index = None
        log.info("LMS200 on %s streaming at %d Bd (%s)", self.port, self._baud, self.type_string)

    def _recover(self, reason: str) -> None:
        """Set the device up again (re-opening the port if it failed) until it streams; back-off between tries."""
        self.stats.recoveries += 1
        self._streaming = False
        log.warning("LMS200 on %s: %s; recovering", self.port, reason)
        p = self.params
        delay = p.reconnect_min_s
        t0 = time.monotonic()
        while True:
            try:
                if self._ser is None:
                    self._open(self._baud or 9600)
                    self.stats.reopens += 1
                self._setup()
                return
            except _SERIAL_ERRORS as err:
                self.stats.port_errors += 1
                self._close_port()
                last: Exception = err
            except DeviceError as err:
                last = err
            if p.give_up_s is not None and time.monotonic() - t0 > p.give_up_s:
                raise DeviceError(f"LMS200 on {self.port} lost ({reason}) and not back after {p.give_up_s} s: {last}")
            time.sleep(delay)
            delay = min(2 * delay, p.reconnect_max_s)

    # -- scans ------------------------------------------------------------------------------------------
    def _scan_timeout(self) -> float:
        n = round(self.params.fov_deg / self.params.resolution_deg) + 1
        return self.params.scan_timeout_s + 2.0 * P.wire_time_s(2 * n + 10, self._baud or 9600)

    def _to_scan(self, tel: P.Telegram, t_wall: float, n_bytes: int) -> Scan | None:
        mode = self._config.measuring_mode if self._config is not None else 0x00
        if mode not in P.MEASURING_MODES:
            mode = 0x00
        try:
            m = P.decode_measurement(tel, measuring_mode=mode, fov_deg=float(self.params.fov_deg))
        except P.TelegramError as err:
            self.stats.bad_telegrams += 1
            log.debug("bad measurement telegram: %s", err)
            return None
        if m.telegram_index is not None:
            if self._last_telegram_index is not None:
                self.stats.lost_telegrams += (m.telegram_index - self._last_telegram_index - 1) % 256
            self._last_telegram_index = m.telegram_index
        self.stats.scans += 1
        t = t_wall - P.wire_time_s(n_bytes, self._baud or 9600)
        t = max(t, self._last_t + 1e-6)  # strictly increasing even if the wall clock steps back
        self._last_t = t
        meta: dict[str, Any] = {"type": "LMS200", "status": m.status, "baud": self._baud}
        if m.scan_index is not None:
            meta["scan_index"] = m.scan_index
            meta["telegram_index"] = m.telegram_index
        return Scan(t, m.angles_rad, m.ranges_m, max_range_m=m.max_range_m, flags=m.flags, meta=meta)
