"""Opening any supported log by its content, and pairing scans with odometry.

Readers are context managers with a ``records()`` generator of :class:`~vecloc.scan.Scan` and
:class:`~vecloc.scan.OdomRecord`, and a ``stats`` attribute (:class:`LogStats`). They are chosen
from a table of (name, sniff, factory); formats add themselves with :func:`register_reader`.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from vecloc.errors import LogError
from vecloc.scan import OdomRecord, Scan

__all__ = ["LogReader", "LogStats", "open_log", "read_scans", "register_reader", "scans_with_odometry"]

_MAX_NAMED = 5


@dataclass
class LogStats:
    """What a reader saw: counts of records and of skipped records, with the first few named."""

    scans: int = 0
    odometry: int = 0
    other: int = 0
    skipped: int = 0
    first_problems: list[str] = field(default_factory=list)

    def skip(self, where: str, why: str) -> None:
        self.skipped += 1
        if len(self.first_problems) < _MAX_NAMED:
            self.first_problems.append(f"{where}: {why}")

    def summary(self) -> str:
        s = f"{self.scans} scans, {self.odometry} odometry records, {self.skipped} bad record(s) skipped"
        if self.first_problems:
            s += " (first: " + "; ".join(self.first_problems) + ")"
        return s


class LogReader(Protocol):
    stats: LogStats

    def __enter__(self) -> LogReader: ...
    def __exit__(self, *exc: object) -> None: ...
    def records(self) -> Iterator[Scan | OdomRecord]: ...


@dataclass(frozen=True)
class _Entry:
    name: str
    sniff: Callable[[Path, bytes], bool]
    factory: Callable[..., LogReader]


_READERS: list[_Entry] = []


def register_reader(name: str, sniff: Callable[[Path, bytes], bool], factory: Callable[..., LogReader]) -> None:
    """Add a format: ``sniff(path, first_bytes)`` says whether ``factory(path, **options)`` reads it."""
    _READERS.insert(0, _Entry(name, sniff, factory))


def _carmen(path: Path, **options: Any) -> LogReader:
    from vecloc.io.carmen import CarmenReader

    return CarmenReader(path, **options)


def _is_carmen(path: Path, head: bytes) -> bool:
    if head[:2] == b"\x1f\x8b":
        return True  # gzip: CARMEN logs are the compressed text format we read
    text = head.decode("ascii", errors="replace")
    words = {line.split(" ", 1)[0] for line in text.splitlines()}
    return bool(
        words & {"#", "ODOM", "FLASER", "RLASER", "ROBOTLASER1", "RAWLASER1", "PARAM", "SYNC"}
    ) or path.suffix in (".clf", ".log")


_READERS.append(_Entry("carmen", _is_carmen, _carmen))


def _load_plugins() -> None:
    # readers that live in their own modules register themselves on import
    for module in ("vecloc.io.rosbag", "vecloc.io.lms200_capture"):
        try:
            __import__(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise


def open_log(path: str | os.PathLike[str], **options: Any) -> LogReader:
    """A reader for ``path``, chosen by content; raises :class:`LogError` if none reads it."""
    _load_plugins()
    p = Path(path)
    if not p.exists():
        raise LogError(f"log {p} does not exist")
    head = b""
    if p.is_file():
        try:
            with open(p, "rb") as fh:
                head = fh.read(4096)
        except OSError as err:
            raise LogError(f"cannot read log {p}: {err.strerror}") from err
        if not head:
            raise LogError(f"log {p} is empty")
    for entry in _READERS:
        if entry.sniff(p, head):
            try:
                return entry.factory(p, **options)
            except TypeError as err:
                if options and "unexpected keyword" in str(err):
                    names = ", ".join(sorted(options))
                    raise LogError(f"{p} is a {entry.name} log: option(s) {names} do not apply to it") from err
                raise
    raise LogError(f"{p} is not a log format vecloc reads ({', '.join(e.name for e in _READERS)})")


def _interp_pose(a: OdomRecord, b: OdomRecord, t: float) -> tuple[float, float, float]:
    if b.t <= a.t:
        return (b.x, b.y, b.theta)
    u = min(1.0, max(0.0, (t - a.t) / (b.t - a.t)))
    dth = math.atan2(math.sin(b.theta - a.theta), math.cos(b.theta - a.theta))
    return (a.x + u * (b.x - a.x), a.y + u * (b.y - a.y), a.theta + u * dth)


def scans_with_odometry(records: Iterable[Scan | OdomRecord]) -> Iterator[Scan]:
    """Scans in log order, each with an odometry pose.

    A scan that carries its own (CARMEN ``FLASER``) keeps it; otherwise the pose is interpolated
    between the odometry records around the scan's time (held back until the next one arrives),
    or taken from the nearest one at the ends. Scans of a log with no odometry have ``None``.
    """
    import dataclasses

    pending: list[Scan] = []
    last: OdomRecord | None = None
    for rec in records:
        if isinstance(rec, OdomRecord):
            for s in pending:
                pose = _interp_pose(last, rec, s.t) if last is not None else (rec.x, rec.y, rec.theta)
                yield dataclasses.replace(s, odom_pose=pose)
            pending.clear()
            last = rec
        elif rec.odom_pose is not None:
            yield from pending  # cannot happen in well-formed logs; keep order
            pending.clear()
            yield rec
        else:
            pending.append(rec)
    for s in pending:
        yield dataclasses.replace(s, odom_pose=(last.x, last.y, last.theta)) if last is not None else s


def read_scans(path: str | os.PathLike[str], **options: Any) -> tuple[list[Scan], LogStats]:
    """All scans of a log, with odometry attached; raises :class:`LogError` if there are none."""
    with open_log(path, **options) as reader:
        scans = list(scans_with_odometry(reader.records()))
    if not scans:
        raise LogError(f"{path} holds no usable scans ({reader.stats.summary()})")
    t = np.array([s.t for s in scans])
    back = int((np.diff(t) < 0).sum()) if t.size > 1 else 0
    if back:
        first = int(np.flatnonzero(np.diff(t) < 0)[0]) + 1
        logging.getLogger(__name__).warning(
            "%s: time runs backwards %d time(s) (first at scan %d: %.6f after %.6f); scans are kept in log order",
            path,
            back,
            first,
            t[first],
            t[first - 1],
        )
    return scans, reader.stats
