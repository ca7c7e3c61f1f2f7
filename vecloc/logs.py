"""Opening any supported log by its content, and pairing scans with odometry.

Readers are context managers with a ``records()`` generator of :class:`~vecloc.scan.Scan` and
:class:`~vecloc.scan.OdomRecord`, and a ``stats`` attribute (:class:`LogStats`); a reader that
knows how many scans it holds before reading them says so in ``expected_scans``. They are chosen
from a table of (name, sniff, factory); formats add themselves with :func:`register_reader`.

:class:`ScanStream` reads a log one scan at a time (memory does not grow with the log's length);
:func:`read_scans` holds all of it, for the tools that need random access.
"""

from __future__ import annotations

import logging
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from vecloc.errors import LogError
from vecloc.geometry import interpolate_pose
from vecloc.scan import OdomRecord, Scan

__all__ = [
    "MAX_PENDING_SCANS",
    "LogReader",
    "LogStats",
    "ScanStream",
    "open_log",
    "read_scans",
    "register_reader",
    "scans_with_odometry",
]

_MAX_NAMED = 5
#: scans held back waiting for the next odometry record, at most; beyond, the oldest go on with the
#: last odometry pose (or none, before the log's first one), so a log without odometry streams too
MAX_PENDING_SCANS = 1000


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
    return interpolate_pose(a.t, (a.x, a.y, a.theta), b.t, (b.x, b.y, b.theta), t)


def scans_with_odometry(
    records: Iterable[Scan | OdomRecord], *, max_pending: int = MAX_PENDING_SCANS
) -> Iterator[Scan]:
    """Scans in log order, each with an odometry pose.

    A scan that carries its own (CARMEN ``FLASER``) keeps it; otherwise the pose is interpolated
    between the odometry records around the scan's time (held back until the next one arrives),
    or taken from the nearest one at the ends. Scans of a log with no odometry have ``None``.
    At most ``max_pending`` scans are held back: in a longer stretch without odometry the oldest
    go on with the last odometry pose, or with ``None`` before the log's first odometry record.
    """
    import dataclasses

    pending: deque[Scan] = deque()
    last: OdomRecord | None = None

    def held(s: Scan) -> Scan:
        return dataclasses.replace(s, odom_pose=(last.x, last.y, last.theta)) if last is not None else s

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
            if len(pending) > max_pending:
                yield held(pending.popleft())
    for s in pending:
        yield held(s)


class ScanStream:
    """The scans of a log with odometry attached (:func:`scans_with_odometry`), read as they are used.

    >>> with ScanStream("run.clf") as scans:            # doctest: +SKIP
    ...     for scan in scans: ...
    ...     print(scans.count, scans.stats.summary())

    Iterating raises :class:`LogError` at the end when the log held no usable scans, and warns once
    when time runs backwards (scans are kept in log order). It can be iterated once.
    ``expected_scans`` is the reader's count before reading, when it knows one (ROS bags), else None.
    """

    def __init__(self, path: str | os.PathLike[str], **options: Any) -> None:
        self.path = Path(path)
        self._options = options
        self._reader: LogReader | None = None
        self._started = False
        self.count = 0  #: scans yielded so far
        self.backwards = 0  #: times the scan time went back so far

    def __enter__(self) -> ScanStream:
        self._reader = open_log(self.path, **self._options).__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            try:
                self._reader.__exit__(*exc)
            finally:
                self._reader = None

    @property
    def stats(self) -> LogStats:
        if self._reader is None:
            raise LogError("ScanStream.stats used outside its 'with' block")
        return self._reader.stats

    @property
    def expected_scans(self) -> int | None:
        return getattr(self._reader, "expected_scans", None)

    def __iter__(self) -> Iterator[Scan]:
        if self._reader is None:
            raise LogError("ScanStream iterated outside its 'with' block")
        if self._started:
            raise LogError(f"{self.path} is being read already; open it again to read it again")
        self._started = True
        return self._scans(self._reader)

    def _scans(self, reader: LogReader) -> Iterator[Scan]:
        prev_t: float | None = None
        first_back: tuple[int, float, float] | None = None
        for scan in scans_with_odometry(reader.records()):
            if prev_t is not None and scan.t < prev_t:
                self.backwards += 1
                if first_back is None:
                    first_back = (self.count, scan.t, prev_t)
            prev_t = scan.t
            self.count += 1
            yield scan
        if not self.count:
            raise LogError(f"{self.path} holds no usable scans ({reader.stats.summary()})")
        if first_back is not None:
            logging.getLogger(__name__).warning(
                "%s: time runs backwards %d time(s) (first at scan %d: %.6f after %.6f); scans are kept in log order",
                self.path,
                self.backwards,
                *first_back,
            )


def read_scans(path: str | os.PathLike[str], **options: Any) -> tuple[list[Scan], LogStats]:
    """All scans of a log, with odometry attached; raises :class:`LogError` if there are none.

    This holds the whole log in memory; :class:`ScanStream` reads one scan at a time.
    """
    with ScanStream(path, **options) as stream:
        scans = list(stream)
        return scans, stream.stats
