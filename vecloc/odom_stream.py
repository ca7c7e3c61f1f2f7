"""Odometry for live runs: a text line stream (serial port or localhost UDP), or a constant-velocity prediction.

Line format (ASCII, one reading a line, fields separated by spaces, at most 256 bytes)::

    ODOM <x_m> <y_m> <theta_rad> [<t_s>]

the robot's pose in its odometry frame; ``t_s`` is the sender's clock in seconds (the same clock as
the scans', e.g. Unix time), and when it is left out the line is stamped on arrival. A CARMEN
``ODOM`` line (``ODOM x y theta tv rv accel timestamp host logger_timestamp``) is read too, with its
``timestamp``. Blank lines and lines starting with ``#`` are ignored; any other line is a counted
bad line. Over UDP a datagram holds one or more lines; only loopback addresses are bound.

Without odometry, :class:`ConstantVelocityPredictor` extrapolates the last two pose estimates with
a constant twist (SE(2) exponential), which is what a live run feeds the localizer as odometry.
"""

from __future__ import annotations

import contextlib
import ipaddress
import math
import socket
import threading
import time
from collections import deque
from collections.abc import Callable

from vecloc.errors import DeviceError, LogError
from vecloc.geometry import se2_exp, se2_log
from vecloc.logs import LogStats
from vecloc.scan import OdomRecord

__all__ = [
    "ConstantVelocityPredictor",
    "LiveOdometry",
    "OdomLineError",
    "OdometryBuffer",
    "SerialOdometry",
    "UdpOdometry",
    "format_odom_line",
    "parse_odom_line",
    "predict_constant_velocity",
]

MAX_LINE_BYTES = 256

Pose = tuple[float, float, float]


class OdomLineError(LogError):
    """A line of the odometry stream is not in the documented format."""


def parse_odom_line(line: str | bytes, *, t_received: float) -> OdomRecord | None:
    """One line -> an :class:`OdomRecord`, ``None`` for a blank or comment line; raises :class:`OdomLineError`."""
    if isinstance(line, bytes):
        if len(line) > MAX_LINE_BYTES:
            raise OdomLineError(f"line of {len(line)} bytes (at most {MAX_LINE_BYTES})")
        line = line.decode("ascii", errors="replace")
    if len(line) > MAX_LINE_BYTES:
        raise OdomLineError(f"line of {len(line)} characters (at most {MAX_LINE_BYTES})")
    f = line.split()
    if not f or f[0].startswith("#"):
        return None
    if f[0] != "ODOM":
        raise OdomLineError(f"line starts with {f[0][:16]!r}, not ODOM")
    n = len(f) - 1
    try:
        if n == 3:
            x, y, th = (float(v) for v in f[1:4])
            t = t_received
        elif n == 4:
            x, y, th, t = (float(v) for v in f[1:5])
        elif n >= 7:  # CARMEN: x y theta tv rv accel timestamp [host logger_timestamp]
            x, y, th = (float(v) for v in f[1:4])
            t = float(f[7])
        else:
            raise OdomLineError(f"ODOM line with {n} fields (3, 4, or a CARMEN line)")
    except ValueError as err:
        raise OdomLineError(f"ODOM line with a field that is not a number ({err})") from err
    if not all(math.isfinite(v) for v in (x, y, th, t)):
        raise OdomLineError("ODOM line with a non-finite value")
    return OdomRecord(t, x, y, th)


def format_odom_line(rec: OdomRecord) -> str:
    """The line for a record (with its time), newline included."""
    return f"ODOM {rec.x:.6f} {rec.y:.6f} {rec.theta:.6f} {rec.t:.6f}\n"


# -- buffering and interpolation -------------------------------------------------------------------
def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class OdometryBuffer:
    """The most recent odometry records (thread-safe), with interpolation at a scan's time."""

    def __init__(self, maxlen: int = 1000) -> None:
        self._recs: deque[OdomRecord] = deque(maxlen=maxlen)
        self._new: deque[OdomRecord] = deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add(self, rec: OdomRecord) -> None:
        with self._lock:
            self._recs.append(rec)
            self._new.append(rec)

    def latest(self) -> OdomRecord | None:
        with self._lock:
            return self._recs[-1] if self._recs else None

    def drain(self) -> list[OdomRecord]:
        """Records added since the last call (e.g. to write them to a log)."""
        with self._lock:
            out = list(self._new)
            self._new.clear()
        return out

    def __len__(self) -> int:
        with self._lock:
            return len(self._recs)

    def pose_at(self, t: float, *, max_gap_s: float = 0.5) -> Pose | None:
        """Pose at ``t``: interpolated between the records around it, or the newest record if ``t``
        is at most ``max_gap_s`` after it; ``None`` when the buffer cannot tell."""
        with self._lock:
            recs = sorted(self._recs, key=lambda r: r.t)
        if not recs:
            return None
        if t >= recs[-1].t:
            last = recs[-1]
            return (last.x, last.y, last.theta) if t - last.t <= max_gap_s else None
        if t < recs[0].t:
            return None
        lo, hi = 0, len(recs) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if recs[mid].t <= t:
                lo = mid
            else:
                hi = mid
        a, b = recs[lo], recs[hi]
        if b.t - a.t > max_gap_s:
            return None
        u = 0.0 if b.t <= a.t else (t - a.t) / (b.t - a.t)
        return (a.x + u * (b.x - a.x), a.y + u * (b.y - a.y), a.theta + u * _wrap(b.theta - a.theta))


# -- sources ---------------------------------------------------------------------------------------
class _LineSource:
    """A thread that reads lines and fills an :class:`OdometryBuffer`; counts bad lines in ``stats``."""

    def __init__(self, *, clock: Callable[[], float] = time.time) -> None:
        self.buffer = OdometryBuffer()
        self.stats = LogStats()
        self._clock = clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def _line(self, raw: bytes, where: str) -> None:
        try:
            rec = parse_odom_line(raw, t_received=self._clock())
        except OdomLineError as err:
            with self._lock:
                self.stats.skip(where, str(err))
            return
        if rec is not None:
            with self._lock:
                self.stats.odometry += 1
            self.buffer.add(rec)

    def _loop(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._loop, name=type(self).__name__, daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class UdpOdometry(_LineSource):
    """Odometry lines in UDP datagrams on a loopback address (``port`` 0 picks a free one: see ``.port``)."""

    def __init__(self, port: int, *, host: str = "127.0.0.1", clock: Callable[[], float] = time.time) -> None:
        super().__init__(clock=clock)
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError as err:
            raise DeviceError(f"odometry UDP host must be a loopback address, got {host!r}") from err
        if not loopback:
            raise DeviceError(f"odometry UDP is bound to loopback addresses only, not {host}")
        fam = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(fam, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as err:
            self._sock.close()
            raise DeviceError(f"cannot listen for odometry on UDP {host}:{port}: {err.strerror}") from err
        self._sock.settimeout(0.1)
        self.port = self._sock.getsockname()[1]

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            for raw in data.splitlines():
                self._line(raw, f"udp:{self.port}")

    def stop(self) -> None:
        super().stop()
        with contextlib.suppress(OSError):
            self._sock.close()


class SerialOdometry(_LineSource):
    """Odometry lines on a serial port (newline-terminated)."""

    def __init__(self, port: str, *, baud: int = 115200, clock: Callable[[], float] = time.time) -> None:
        super().__init__(clock=clock)
        import serial

        try:
            self._ser = serial.serial_for_url(port, baudrate=baud, timeout=0.1)
        except (serial.SerialException, OSError, ValueError) as err:
            raise DeviceError(f"cannot open odometry port {port}: {err}") from err
        self.port = port

    def _loop(self) -> None:
        import serial

        pending = b""
        while not self._stop.is_set():
            try:
                data = self._ser.read(max(1, self._ser.in_waiting))
            except (serial.SerialException, OSError):
                time.sleep(0.1)  # unplugged: keep the thread; the caller sees no fresh odometry
                continue
            if not data:
                continue
            pending += data
            *lines, pending = pending.split(b"\n")
            if len(pending) > MAX_LINE_BYTES:
                self._line(pending, self.port)  # counted as too long
                pending = b""
            for raw in lines:
                self._line(raw.rstrip(b"\r"), self.port)

    def stop(self) -> None:
        super().stop()
        with contextlib.suppress(Exception):
            self._ser.close()


# -- constant-velocity prediction ------------------------------------------------------------------
_se2_log = se2_log
_se2_exp = se2_exp


def _relative(a: Pose, b: Pose) -> Pose:
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, _wrap(b[2] - a[2]))


def _compose(a: Pose, d: Pose) -> Pose:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], a[2] + d[2])


def predict_constant_velocity(
    t0: float, pose0: Pose, t1: float, pose1: Pose, t: float, *, max_horizon_s: float
) -> Pose:
    """Pose at ``t`` if the robot keeps the body-frame twist it had from ``pose0`` (at t0) to ``pose1`` (t1).

    Motion on a circular arc (constant speed and turn rate) is predicted exactly. Beyond
    ``max_horizon_s`` after ``t1`` the prediction is held (no runaway extrapolation).
    """
    if not t1 > t0:
        return pose1
    twist = _se2_log(_relative(pose0, pose1))
    h = min(max(t - t1, 0.0), max_horizon_s) / (t1 - t0)
    return _compose(pose1, _se2_exp((twist[0] * h, twist[1] * h, twist[2] * h)))


class ConstantVelocityPredictor:
    """Odometry substitute for live runs without odometry: extrapolates the last two estimates.

    ``update(t, pose)`` with each localizer estimate; ``predict(t)`` gives the pose to use as the
    odometry of a scan at ``t`` (the last estimate until there are two).
    """

    def __init__(self, *, max_horizon_s: float = 1.0) -> None:
        if not (math.isfinite(max_horizon_s) and max_horizon_s > 0):
            raise DeviceError(f"max_horizon_s must be positive, got {max_horizon_s}")
        self.max_horizon_s = max_horizon_s
        self._prev: tuple[float, Pose] | None = None
        self._last: tuple[float, Pose] | None = None

    def update(self, t: float, pose: Pose) -> None:
        if self._last is not None and t <= self._last[0]:
            return  # out of order: keep the newer estimate
        self._prev, self._last = self._last, (float(t), tuple(float(v) for v in pose))  # type: ignore[assignment]

    def predict(self, t: float) -> Pose | None:
        if self._last is None:
            return None
        if self._prev is None:
            return self._last[1]
        (t0, p0), (t1, p1) = self._prev, self._last
        return predict_constant_velocity(t0, p0, t1, p1, t, max_horizon_s=self.max_horizon_s)


class LiveOdometry:
    """The odometry pose for each live scan: from a stream if one is given, else predicted.

    >>> live = LiveOdometry(UdpOdometry(5601))        # doctest: +SKIP
    >>> pose = live.pose_for(scan.t); ...; live.observe(scan.t, estimate)
    """

    def __init__(
        self,
        source: _LineSource | None = None,
        *,
        predictor: ConstantVelocityPredictor | None = None,
        max_gap_s: float = 0.5,
    ) -> None:
        self.source = source
        self.predictor = predictor or ConstantVelocityPredictor()
        self.max_gap_s = max_gap_s

    def pose_for(self, t: float) -> Pose | None:
        """Odometry-frame pose from the stream (``None`` while it has nothing fresh), or, without a
        stream, the map-frame prediction from the estimates. The two are never mixed: they live in
        different frames."""
        if self.source is not None:
            return self.source.buffer.pose_at(t, max_gap_s=self.max_gap_s)
        return self.predictor.predict(t)

    def observe(self, t: float, pose: Pose) -> None:
        """Feed back the localizer's estimate (used by the prediction)."""
        self.predictor.update(t, pose)
