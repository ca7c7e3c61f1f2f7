"""CARMEN log reading and writing (``ODOM``, ``FLASER``, ``RLASER``, ``ROBOTLASER1``, ``RAWLASER1``).

Plain or gzip-compressed (detected from the file's first bytes, not its name). A malformed line
is counted and skipped; the first few are named in one warning. Lines of other message types
(``PARAM``, ``SYNC``, ``TRUEPOS``, ...) are ignored and counted separately.

The timestamp of a record is the message's own ``timestamp`` field (the third field from the end),
which is what ground-truth ``.relations`` files refer to.

A line is malformed (counted, skipped) when its reading count does not match the fields that
follow (``FLASER 200`` with 361 readings would otherwise read its pose from range values), or when
it holds values no robot logs: a negative range, a range, a pose coordinate or a time beyond
:data:`MAX_RANGE_M`, :data:`MAX_POSE_M`, :data:`MAX_HEADING_RAD`, :data:`MAX_TIME_S`, or when it
is longer than :data:`MAX_LINE_CHARS` (read past in pieces: a log of one huge line costs no memory).
"""

from __future__ import annotations

import gzip
import io
import logging
import math
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TextIO

import numpy as np

from vecloc.errors import LogError
from vecloc.logs import LogStats
from vecloc.scan import OdomRecord, Scan

__all__ = ["CarmenReader", "CarmenWriter", "format_odom", "format_scan"]

log = logging.getLogger(__name__)

#: CARMEN writes this range for a beam with no return in the logs we know
CARMEN_NO_RETURN_M = 81.91
#: beyond these a value is not a measurement but a damaged line [m, m, rad, s]
MAX_RANGE_M = 1e5
MAX_POSE_M = 1e7
MAX_HEADING_RAD = 1e6
MAX_TIME_S = 1e11
#: a longer line is not a record (the longest, 100,000 readings with remissions, is about 2 MB):
#: it is skipped as it is read, never held whole [characters]
MAX_LINE_CHARS = 1 << 22


def _open_text(path: Path) -> TextIO:
    try:
        with open(path, "rb") as fh:
            magic = fh.read(2)
    except OSError as err:
        raise LogError(f"cannot read log {path}: {err.strerror}") from err
    if magic == b"\x1f\x8b":
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8", errors="replace")
    return open(path, encoding="utf-8", errors="replace")


def _bounded_lines(fh: TextIO) -> Iterator[str | None]:
    """The lines of ``fh``; None for a line longer than :data:`MAX_LINE_CHARS` (read past in pieces)."""
    while True:
        line = fh.readline(MAX_LINE_CHARS)
        if not line:
            return
        if len(line) < MAX_LINE_CHARS or line.endswith("\n"):
            yield line
            continue
        while True:
            more = fh.readline(MAX_LINE_CHARS)
            if not more or more.endswith("\n"):
                break
        yield None


class CarmenReader:
    """Context manager over a CARMEN log; :meth:`records` yields :class:`Scan` and :class:`OdomRecord`.

    >>> with CarmenReader("run.clf") as log:          # doctest: +SKIP
    ...     for rec in log.records(): ...
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise LogError(
                f"log {self.path} does not exist" if not self.path.exists() else f"{self.path} is not a file"
            )
        self.stats = LogStats()
        self._fh: TextIO | None = None

    def __enter__(self) -> CarmenReader:
        self._fh = _open_text(self.path)
        return self

    def __exit__(self, *exc) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def records(self) -> Iterator[Scan | OdomRecord]:
        if self._fh is None:
            raise LogError("CarmenReader.records() called outside its 'with' block")
        name = self.path.name
        try:
            for lineno, line in enumerate(_bounded_lines(self._fh), 1):
                if line is None:
                    self.stats.skip(f"{name}:{lineno}", f"line longer than {MAX_LINE_CHARS:,} characters")
                    continue
                rec = self._parse(line, f"{name}:{lineno}")
                if rec is not None:
                    yield rec
        except (OSError, EOFError, gzip.BadGzipFile) as err:
            # a truncated gzip stream: keep what was read, report the rest
            self.stats.skip(f"{name}", f"stream ends early ({err})")
        if self.stats.skipped:
            log.warning("%s: %s", name, self.stats.summary())

    def _parse(self, line: str, where: str) -> Scan | OdomRecord | None:
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            return None
        kind = fields[0]
        parser = _PARSERS.get(kind)
        if parser is None:
            self.stats.other += 1
            return None
        try:
            rec: Scan | OdomRecord = parser(fields)
        except (ValueError, IndexError) as err:
            self.stats.skip(where, f"malformed {kind} line ({err})")
            return None
        if isinstance(rec, Scan):
            self.stats.scans += 1
        else:
            self.stats.odometry += 1
        return rec


def _finite(values: list[float], what: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"non-finite {what}")


def _pose(values: tuple[float, float, float], what: str = "pose") -> tuple[float, float, float]:
    _finite(list(values), what)
    x, y, th = values
    if abs(x) > MAX_POSE_M or abs(y) > MAX_POSE_M or abs(th) > MAX_HEADING_RAD:
        raise ValueError(f"implausible {what} ({x:.3g}, {y:.3g}, {th:.3g})")
    return values


def _ranges(fields: list[str], start: int, n: int, trailing: int | None = None) -> np.ndarray:
    """The n readings from ``start``; ``trailing``: how many fields must follow them exactly."""
    if n < 1 or n > 100_000:
        raise ValueError(f"implausible number of readings {n}")
    if len(fields) < start + n:
        raise ValueError(f"{n} readings announced, {len(fields) - start} fields present")
    if trailing is not None and len(fields) != start + n + trailing:
        raise ValueError(f"{n} readings announced, but {len(fields) - start - trailing} values before the pose fields")
    # NaN or inf ranges are beams without a return, not a malformed line
    r = np.array(fields[start : start + n], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        bad = np.count_nonzero((r < 0) | (np.isfinite(r) & (r > MAX_RANGE_M)))
    if bad:
        raise ValueError(f"{bad} negative or implausible range reading(s)")
    return r


def _timestamp(fields: list[str]) -> float:
    t = float(fields[-3])
    if not math.isfinite(t):
        raise ValueError("non-finite timestamp")
    if abs(t) > MAX_TIME_S:
        raise ValueError(f"implausible timestamp {t:.3g}")
    return t


def _parse_odom(f: list[str]) -> OdomRecord:
    if len(f) < 7:
        raise ValueError("too few fields")
    x, y, th = _pose((float(f[1]), float(f[2]), float(f[3])))
    return OdomRecord(_timestamp(f), x, y, th)


def _parse_flaser(f: list[str]) -> Scan:
    n = int(f[1])
    # readings, then exactly: x y theta odom_x odom_y odom_theta timestamp host logger_timestamp
    ranges = _ranges(f, 2, n, trailing=9)
    rest = f[2 + n :]
    _pose((float(rest[0]), float(rest[1]), float(rest[2])), "laser pose")
    odom = _pose((float(rest[3]), float(rest[4]), float(rest[5])))
    step = math.pi / (n - 1) if n > 1 else 0.0
    angles = -math.pi / 2 + step * np.arange(n)
    return Scan(
        _timestamp(f), angles, ranges, max_range_m=CARMEN_NO_RETURN_M - 0.01, odom_pose=odom, meta={"type": f[0]}
    )


def _beam_angles(start: float, res: float, n: int) -> np.ndarray:
    with np.errstate(over="ignore", invalid="ignore"):
        angles = start + res * np.arange(n)
    if not np.all(np.isfinite(angles)):
        raise ValueError("beam angles overflow")
    return angles


def _relative(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float]:
    """Pose b expressed in the frame of pose a."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    dth = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
    return (c * dx + s * dy, -s * dx + c * dy, dth)


def _laser_config(f: list[str]) -> tuple[float, float, float, float]:
    start, fov, res, max_range = (float(v) for v in f[2:6])
    _finite([start, fov, res, max_range], "laser configuration")
    if abs(start) > 4 * math.pi or abs(fov) > 4 * math.pi or abs(res) > 2 * math.pi or not 0 < max_range <= MAX_RANGE_M:
        raise ValueError("implausible laser configuration")
    return start, fov, res, max_range


def _remissions(f: list[str], k: int, trailing: int) -> list[str]:
    """The fields after the remission block at ``k``; exactly ``trailing`` of them."""
    if len(f) <= k:
        raise ValueError("remission count missing")
    n_rem = int(f[k])
    if n_rem < 0 or len(f) != k + 1 + n_rem + trailing:
        raise ValueError(f"readings, remissions and pose fields do not add up ({len(f)} fields)")
    return f[k + 1 + n_rem :]


def _parse_robotlaser(f: list[str]) -> Scan:
    start, fov, res, max_range = _laser_config(f)
    n = int(f[8])
    ranges = _ranges(f, 9, n)
    # remissions, then exactly: laser pose (3), robot pose (3), tv rv fwd side turn, timestamp host logger
    rest = _remissions(f, 9 + n, 14)
    laser = _pose((float(rest[0]), float(rest[1]), float(rest[2])), "laser pose")
    robot = _pose((float(rest[3]), float(rest[4]), float(rest[5])))
    offset = _relative(robot, laser)
    if math.hypot(offset[0], offset[1]) > 2.0:
        offset = (0.0, 0.0, 0.0)
    angles = _beam_angles(start, res, n)
    return Scan(
        _timestamp(f),
        angles,
        ranges,
        max_range_m=max_range,
        odom_pose=robot,
        sensor_offset=offset,
        meta={"type": f[0], "fov_rad": fov},
    )


def _parse_rawlaser(f: list[str]) -> Scan:
    start, _fov, res, max_range = _laser_config(f)
    n = int(f[8])
    ranges = _ranges(f, 9, n)
    _remissions(f, 9 + n, 3)  # then exactly: timestamp host logger_timestamp
    return Scan(_timestamp(f), _beam_angles(start, res, n), ranges, max_range_m=max_range, meta={"type": f[0]})


_PARSERS: dict[str, Callable[[list[str]], Scan | OdomRecord]] = {
    "ODOM": _parse_odom,
    "FLASER": _parse_flaser,
    "RLASER": _parse_flaser,
    "ROBOTLASER1": _parse_robotlaser,
    "ROBOTLASER2": _parse_robotlaser,
    "RAWLASER1": _parse_rawlaser,
    "RAWLASER2": _parse_rawlaser,
}


# -- writing ---------------------------------------------------------------------------------------
def _fmt_range(r: float, max_range: float) -> str:
    if not math.isfinite(r) or r >= max_range:
        return f"{CARMEN_NO_RETURN_M:.2f}"
    return f"{r:.3f}"


def format_odom(rec: OdomRecord, *, host: str = "vecloc", logger_t: float | None = None) -> str:
    lt = rec.t if logger_t is None else logger_t
    return f"ODOM {rec.x:.6f} {rec.y:.6f} {rec.theta:.6f} 0.000000 0.000000 0.000000 {rec.t:.6f} {host} {lt:.6f}"


def format_scan(scan: Scan, *, host: str = "vecloc", logger_t: float | None = None) -> str:
    """One line: ``FLASER`` for a 180 deg scan from -90 deg without sensor offset, else ``ROBOTLASER1``;
    ``RAWLASER1`` (no pose fields) for a scan without odometry, so that none is invented on reading."""
    n = scan.n_beams
    lt = scan.t if logger_t is None else logger_t
    ranges = " ".join(_fmt_range(float(r), scan.max_range_m) for r in scan.ranges_m)
    pose = scan.odom_pose or (0.0, 0.0, 0.0)
    a = scan.angles_rad
    step = (a[-1] - a[0]) / (n - 1) if n > 1 else 0.0
    is_flaser = (
        n > 1
        and abs(a[0] + math.pi / 2) < 1e-6
        and abs(a[-1] - math.pi / 2) < 1e-6
        and np.allclose(np.diff(a), step, atol=1e-9)
        and scan.sensor_offset == (0.0, 0.0, 0.0)
    )
    p = f"{pose[0]:.6f} {pose[1]:.6f} {pose[2]:.6f}"
    if scan.odom_pose is None:
        fov = step * (n - 1) if n > 1 else 0.0
        start = float(a[0]) + scan.sensor_offset[2] if n else 0.0
        return (
            f"RAWLASER1 0 {start:.9f} {fov:.9f} {step:.9f} {scan.max_range_m:.6f} 0.010000 0 {n} {ranges} 0 "
            f"{scan.t:.6f} {host} {lt:.6f}"
        )
    if is_flaser:
        return f"FLASER {n} {ranges} {p} {p} {scan.t:.6f} {host} {lt:.6f}"
    ox, oy, oth = scan.sensor_offset
    c, s = math.cos(pose[2]), math.sin(pose[2])
    laser = (pose[0] + c * ox - s * oy, pose[1] + s * ox + c * oy, pose[2] + oth)
    lp = f"{laser[0]:.6f} {laser[1]:.6f} {laser[2]:.6f}"
    fov = step * (n - 1) if n > 1 else 0.0
    return (
        f"ROBOTLASER1 0 {a[0]:.9f} {fov:.9f} {step:.9f} {scan.max_range_m:.6f} 0.010000 0 {n} {ranges} 0 "
        f"{lp} {p} 0.000000 0.000000 0.000000 0.000000 0.000000 {scan.t:.6f} {host} {lt:.6f}"
    )


class CarmenWriter:
    """Appends records as CARMEN lines, one line written and flushed per record.

    A recording killed at any moment is readable up to its last complete line. An existing file
    is refused unless ``overwrite`` (or ``append``) is given.
    """

    def __init__(
        self, path: str | os.PathLike[str], *, overwrite: bool = False, append: bool = False, fsync: bool = False
    ) -> None:
        self.path = Path(path)
        if self.path.exists() and not (overwrite or append):
            raise LogError(f"{self.path} exists; refusing to overwrite it")
        self._fsync = fsync
        try:
            self._fh = open(self.path, "a" if append else "w", encoding="utf-8")
        except OSError as err:
            raise LogError(f"cannot write {self.path}: {err.strerror}") from err
        if not append or self._fh.tell() == 0:
            self._write("# vecloc CARMEN log\n# message formats defined: ODOM FLASER ROBOTLASER1 RAWLASER1")

    def _write(self, line: str) -> None:
        self._fh.write(line + "\n")
        self._fh.flush()
        if self._fsync:
            os.fsync(self._fh.fileno())

    def write(self, rec: Scan | OdomRecord) -> None:
        self._write(format_scan(rec) if isinstance(rec, Scan) else format_odom(rec))

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> CarmenWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
