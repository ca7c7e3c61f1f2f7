"""Raw LMS200 byte captures: the bytes a host received from the device, telegrams back to back.

Every telegram is found by STX, address, length and CRC (:func:`vecloc.lms200.protocol.scan_frames`);
a damaged telegram costs only its own bytes: they are reported as one skipped region, and the
search resumes one byte after the damaged header. Measurement telegrams (B0) become
:class:`~vecloc.scan.Scan`; configuration replies (F4 / F7) in the capture set the measuring
mode the following measurements are decoded with (e.g. 16 m mode uses 14 distance bits).

A capture has no clock: scan times are ``t0`` plus the scan's index times the nominal scan period
(26.64 ms at 0.5 deg), or from the real-time scan counter (13.32 ms a mirror turn) when present.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from vecloc.errors import LogError
from vecloc.lms200 import protocol as P
from vecloc.logs import LogStats, register_reader
from vecloc.scan import Scan

__all__ = ["Lms200CaptureReader", "is_lms200_capture"]

log = logging.getLogger(__name__)

_CHUNK = 1 << 16


class Lms200CaptureReader:
    """Context manager over a raw capture; :meth:`records` yields one :class:`Scan` per B0 telegram.

    ``telegrams`` counts every valid telegram (scans and replies), ``damaged_bytes`` the bytes that
    belonged to none. ``measuring_mode`` overrides what the capture's configuration replies say.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        measuring_mode: int | None = None,
        scan_period_s: float | None = None,
        t0: float = 0.0,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise LogError(
                f"capture {self.path} does not exist" if not self.path.exists() else f"{self.path} is not a file"
            )
        if measuring_mode is not None and measuring_mode not in P.MEASURING_MODES:
            raise LogError(f"unknown LMS measuring mode {measuring_mode:#04x}")
        if scan_period_s is not None and not scan_period_s > 0:
            raise LogError(f"scan period must be positive, got {scan_period_s}")
        self._mode_override = measuring_mode
        self._period = scan_period_s
        self._t0 = float(t0)
        self.stats = LogStats()
        self.telegrams = 0
        self.damaged_bytes = 0
        self.telegram_counts: dict[int, int] = {}
        self._fh: BinaryIO | None = None

    def __enter__(self) -> Lms200CaptureReader:
        try:
            self._fh = open(self.path, "rb")
        except OSError as err:
            raise LogError(f"cannot read capture {self.path}: {err.strerror}") from err
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def records(self) -> Iterator[Scan]:
        if self._fh is None:
            raise LogError("Lms200CaptureReader.records() called outside its 'with' block")
        name = self.path.name
        mode = self._mode_override if self._mode_override is not None else 0x00
        buf = b""
        base = 0  # file offset of buf[0]
        n_scans = 0
        last_scan_index: int | None = None
        turns = 0
        pending_junk: tuple[int, int] | None = None  # (offset, size), merged across chunks

        def report(junk: tuple[int, int]) -> None:
            self.damaged_bytes += junk[1]
            self.stats.skip(f"{name}@{junk[0]}", f"{junk[1]} bytes without a valid telegram")

        while True:
            try:
                chunk = self._fh.read(_CHUNK)
            except OSError as err:
                raise LogError(f"cannot read capture {self.path}: {err.strerror}") from err
            final = not chunk
            buf += chunk
            events, used = P.scan_frames(buf, final=final, handshake=False)
            for ev in events:
                if ev.kind == "junk":
                    off = base + ev.offset
                    if pending_junk is not None and pending_junk[0] + pending_junk[1] == off:
                        pending_junk = (pending_junk[0], pending_junk[1] + ev.size)
                    else:
                        if pending_junk is not None:
                            report(pending_junk)
                        pending_junk = (off, ev.size)
                    continue
                if ev.kind != "frame" or ev.telegram is None:
                    continue  # crc_error / bad_length are inside the junk runs
                if pending_junk is not None:
                    report(pending_junk)
                    pending_junk = None
                tel = ev.telegram
                self.telegrams += 1
                self.telegram_counts[tel.command] = self.telegram_counts.get(tel.command, 0) + 1
                if tel.command in (0xF4, 0xF7):
                    try:
                        accepted, cfg = P.parse_config_reply(tel)
                    except P.TelegramError:
                        accepted = False
                    if accepted and self._mode_override is None and cfg.measuring_mode in P.MEASURING_MODES:
                        mode = cfg.measuring_mode
                if tel.command != P.REPLY_SCAN:
                    self.stats.other += 1
                    continue
                try:
                    m = P.decode_measurement(tel, measuring_mode=mode)
                except P.TelegramError as err:
                    self.stats.skip(f"{name}@{base + ev.offset}", str(err))
                    continue
                if m.scan_index is not None:
                    if last_scan_index is not None:
                        turns += (m.scan_index - last_scan_index) % 256
                    last_scan_index = m.scan_index
                    t = self._t0 + turns * P.MIRROR_TURN_S
                else:
                    period = self._period or P.scan_period_s(m.resolution_deg)
                    t = self._t0 + n_scans * period
                n_scans += 1
                self.stats.scans += 1
                yield Scan(
                    t,
                    m.angles_rad,
                    m.ranges_m,
                    max_range_m=m.max_range_m,
                    flags=m.flags,
                    meta={"type": "LMS200", "offset": base + ev.offset, "status": m.status},
                )
            buf = buf[used:]
            base += used
            if final:
                break
        if pending_junk is not None:
            report(pending_junk)
        if self.stats.skipped:
            log.warning("%s: %s", name, self.stats.summary())


def is_lms200_capture(path: Path, head: bytes) -> bool:
    """A file whose first bytes hold at least one CRC-valid LMS reply telegram."""
    if not head or path.is_dir():
        return False
    events, _ = P.scan_frames(head, handshake=False)
    return any(e.kind == "frame" for e in events)


register_reader("lms200-capture", is_lms200_capture, Lms200CaptureReader)
