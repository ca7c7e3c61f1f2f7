"""A software SICK LMS200 on a pseudo-terminal: the telegrams a driver uses, with ACK/NAK and timing.

The emulator owns the master side of a pty (``os.openpty``); a driver opens the slave path with a
real ``serial.Serial``. It answers the requests of TL 6-7 (reset 10, mode 20 incl. installation
mode, continuous output, polled mode and the four baud rates, one scan 30, status 31, type 3A,
variant 3B, configuration 74 / 77), acknowledges each good telegram with 0x06, answers a bad CRC
with 0x15 only and a foreign address with silence (TL 4.3, p. 24), and streams B0 scans at the
mirror rate (one scan every 26.64 ms at 0.5 deg) from a built-in scene or a log.

Scenes: :class:`FloorSource` (the default; ``maps/emulator-floor.json``), a room joined to a ring
of corridors with the sensor driving a loop through it, and :class:`SceneSource` (the older
10 m x 4 m room, ``maps/emulator-room.json``). Ranges come from the simulator's ray casting
(:func:`vecloc.sim.raycast.raycast`). The scene's clock starts at the first scan measured, so the
sensor is at the scene's ``START_POSE`` when a host starts streaming. ``on_scan`` is told about
every scan telegram streamed (:class:`SentScan`: its time on the host's clock and the sensor pose
it was measured at), which is how ``vecloc emulate-lms200 --truth`` writes the path it drove.

Baud rates on a pty: termios speeds are not enforced on a pseudo-terminal (bytes pass at any
setting), so the emulator keeps the rate the device is at, reads the rate the host set with
``tcgetattr`` on the slave, and when they differ it behaves as a real line would: bytes from the
host are dropped (the device cannot read them) and bytes to the host are replaced by noise. The
wire time of each telegram (10 bits a byte) is kept too, so at 9600 Bd continuous output skips
scans as the device does (TL Table 10-17) and only 500 kBd carries every scan.

Faults on request (thread-safe, from any thread): :meth:`corrupt_next` (bad CRCs),
:meth:`garbage_next` (junk with a fake header between frames), :meth:`fake_header_next` (a bad
frame whose range data holds a header), :meth:`nak_next`, :meth:`power_cycle` (back at 9600 Bd,
polled mode, then the 0x90 power-on telegram), :meth:`go_silent` and :meth:`unplug` (the pty
disappears and comes back, like a USB adapter; needs ``link``). :class:`FaultRates` injects the
first three at random.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import logging
import math
import os
import select
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from vecloc.errors import DeviceError, ParameterError
from vecloc.lms200 import protocol as P
from vecloc.params import _p, _Validated
from vecloc.sim.raycast import raycast
from vecloc.sim.simulate import _pose_on, _smooth_path
from vecloc.vmap import VectorMap

__all__ = [
    "EmulatorStats",
    "EmulatorTiming",
    "FaultRates",
    "FloorSource",
    "LMS200Emulator",
    "LogSource",
    "RouteParams",
    "SceneSource",
    "SentScan",
]

log = logging.getLogger(__name__)

_SPEEDS = {getattr(termios, f"B{b}"): b for b in (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 500000)}
_VARIANTS = {(180, 100), (180, 50), (100, 100), (100, 50), (100, 25)}


@dataclass(frozen=True)
class EmulatorTiming:
    """Delays of the emulated device [s]. The device's own limits (TL 4.3) are in the comments;
    the defaults are short so tests run fast, but keep the order of events."""

    ack_delay_s: float = 0.002  # device: ACK/NAK within 60 ms
    reply_delay_s: float = 0.004  # after the ACK, ordinary replies
    mode_change_s: float = 0.03  # device: up to 3 s
    config_write_s: float = 0.1  # device: up to 15 s (EEPROM write)
    power_on_s: float = 0.3  # device: up to 60 s before the 0x90 telegram
    host_gap_s: float = 0.05  # device: 6 ms between host bytes; lenient for a loaded test machine
    pace_wire: bool = True  # keep the wire time of each telegram (skip scans at low rates)

    def __post_init__(self) -> None:
        for name in ("ack_delay_s", "reply_delay_s", "mode_change_s", "config_write_s", "power_on_s", "host_gap_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise DeviceError(f"emulator timing {name} must be >= 0, got {v}")


@dataclass(frozen=True)
class FaultRates:
    """Probabilities of random faults: per scan telegram (bad CRC, junk before it) and per request (NAK)."""

    bad_crc: float = 0.0
    garbage: float = 0.0
    nak: float = 0.0

    def __post_init__(self) -> None:
        for name in ("bad_crc", "garbage", "nak"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise DeviceError(f"fault rate {name} must be in [0, 1], got {v}")


@dataclass
class EmulatorStats:
    """What the emulator did (read by tests; written only by the emulator thread)."""

    requests: int = 0
    acks: int = 0
    naks: int = 0
    ignored_requests: int = 0  # foreign address or dropped partial telegram
    scans_sent: int = 0
    scans_skipped: int = 0  # line busy (low baud rate) or device silent
    telegrams_sent: int = 0
    bad_crcs_sent: int = 0
    garbage_sent: int = 0
    fake_headers_sent: int = 0
    garbled_in_bytes: int = 0  # host bytes at the wrong rate
    garbled_out_bytes: int = 0  # device bytes the host reads at the wrong rate
    overrun_bytes: int = 0  # nobody reading: the pty buffer was full
    power_cycles: int = 0
    baud_switches: int = 0
    config_writes: int = 0
    unplugs: int = 0


class ScanSource(Protocol):
    """What the emulator measures: ranges [m] (NaN = no return) for beam angles [rad] of scan ``k``
    measured at scene time ``t_s`` [s]. A source that also has ``pose(t_s) -> (x, y, theta)`` tells
    :class:`SentScan` where the sensor was."""

    def ranges(self, k: int, t_s: float, angles_rad: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class SentScan:
    """One scan telegram the emulator streamed (given to ``on_scan``, from the emulator's thread).

    ``t_wall_s`` is on the host's clock (``time.time()``) and is the time a driver stamps it with:
    the moment its last byte reached the pty minus its wire time at the device's rate (the emulator
    writes a telegram at once, as if its transmission had just ended; ``LMS200`` subtracts the wire
    time from the arrival of the last byte). The scan was measured at that moment, at scene time
    ``t_scene_s``, from ``pose_xyt`` (None for a source without poses). ``intact`` is False for a
    telegram sent with a bad CRC (a driver drops it) or garbled by a baud-rate mismatch.
    """

    k: int
    t_wall_s: float
    t_scene_s: float
    pose_xyt: tuple[float, float, float] | None
    intact: bool


class SceneSource:
    """A built-in scene: a 10 m x 4 m room with a 1 m door (x 4-5 m, north wall) onto a far wall,
    and a 0.5 m pillar at (7.25, 1.25) m. The sensor drives to and fro along y = 2 m at
    ``speed_mps`` between x = 1.5 and 8.5 m, facing +x: looking down the room it sees past 8 m
    (no return in mm mode), through the door it sees 12 m."""

    def __init__(self, *, speed_mps: float = 0.3) -> None:
        if not (math.isfinite(speed_mps) and speed_mps >= 0):
            raise DeviceError(f"scene speed must be >= 0, got {speed_mps}")
        self.speed_mps = speed_mps
        walls = [
            ((0, 0), (10, 0)),
            ((10, 0), (10, 4)),
            ((10, 4), (5, 4)),
            ((4, 4), (0, 4)),
            ((0, 4), (0, 0)),
            ((4, 4), (4, 4.2)),
            ((5, 4), (5, 4.2)),
            ((-5, 14), (15, 14)),  # far wall beyond the door
            ((7, 1), (7.5, 1)),
            ((7.5, 1), (7.5, 1.5)),
            ((7.5, 1.5), (7, 1.5)),
            ((7, 1.5), (7, 1)),
        ]
        self._segments = np.array([(*w[0], *w[1]) for w in walls], dtype=np.float64)

    #: the scene as a vector map (free space on the left of every vector): ``maps/emulator-room.json``
    MAP_SEGMENTS = (
        (0, 0, 10, 0),
        (10, 0, 10, 4),
        (10, 4, 5, 4),
        (4, 4, 0, 4),
        (0, 4, 0, 0),
        (4, 4.2, 4, 4),  # door jambs, facing the opening
        (5, 4, 5, 4.2),
        (15, 14, -5, 14),  # the far wall, seen through the door
        (7, 1, 7, 1.5),  # the pillar, facing outward
        (7, 1.5, 7.5, 1.5),
        (7.5, 1.5, 7.5, 1),
        (7.5, 1, 7, 1),
    )
    #: where the sensor is at t = 0
    START_POSE = (1.5, 2.0, 0.0)

    @classmethod
    def vector_map(cls) -> VectorMap:
        """The scene's walls as a :class:`VectorMap`, so a live demo can localize against it."""
        return VectorMap.from_segments(np.array(cls.MAP_SEGMENTS, float), meta={"source": "LMS200 emulator scene"})

    def pose(self, t_s: float) -> tuple[float, float, float]:
        """Sensor pose (x [m], y [m], theta [rad]) at time ``t_s``."""
        span = 7.0
        s = (self.speed_mps * t_s) % (2 * span)
        x = 1.5 + (s if s <= span else 2 * span - s)
        return (x, 2.0, 0.0)

    def ranges(self, k: int, t_s: float, angles_rad: np.ndarray) -> np.ndarray:
        r, _ = raycast(self.pose(t_s), angles_rad, self._segments, math.inf)
        return np.where(np.isfinite(r), r, np.nan)


@dataclass(frozen=True)
class RouteParams(_Validated):
    """The drive through :class:`FloorSource` and its sensor's noise (the simulator's model)."""

    speed_mps: float = _p(0.3, "m/s", 0.0, 2.0, "speed along the route (0: the sensor stands at the start)")
    turn_rate_deg_s: float = _p(
        45.0, "deg/s", 5.0, 180.0, "heading rate through the corners; corner radius = speed / rate"
    )
    range_noise_m: float = _p(0.01, "m", 0.0, 0.1, "standard deviation of the Gaussian range noise")
    dropout_prob: float = _p(0.002, "1", 0.0, 0.5, "probability that a beam returns nothing")
    seed: int = _p(0, "1", 0, 2**32 - 1, "seed of the range noise and dropouts")


class FloorSource:
    """The default built-in scene: a room joined to a ring of 2 m corridors, driven as a loop.

    The room is 8 m x 6 m (x 0-8, y 0-6) with a 0.5 m pillar at (6.75, 4.25); corridor C1 leaves
    its east wall (y 1-3) and runs 13 m east, C2 runs 9 m north (x 19-21), C3 runs 20 m back west
    (y 10-12, a door recess at x 11-12 in its north wall), and C4 comes 4 m south (x 1-3) into the
    room's north wall. The sensor starts at :attr:`START_POSE` (in the room, 2.5 m before the
    corridor, facing it) and drives the corridors' centre lines: east down C1, left into C2, left
    into C3, left into C4, left in the room, and on round, at ``speed_mps`` with every 90 deg
    corner an arc at ``turn_rate_deg_s``. In C1, once out of the room (x 8-12.8 m) the LMS200 in
    its 8 m mode sees only the corridor's two parallel walls. The map is the scene:
    ``maps/emulator-floor.json`` (:meth:`vector_map`).
    """

    #: the walls as vectors with free space on their left (outline counter-clockwise, block and pillar clockwise)
    MAP_SEGMENTS = (
        # outline: room south and east walls, C1, C2, C3 (with its door recess), C4, room north and west walls
        (0, 0, 8, 0),
        (8, 0, 8, 1),
        (8, 1, 21, 1),
        (21, 1, 21, 12),
        (21, 12, 12, 12),
        (12, 12, 12, 12.3),
        (12, 12.3, 11, 12.3),
        (11, 12.3, 11, 12),
        (11, 12, 1, 12),
        (1, 12, 1, 6),
        (1, 6, 0, 6),
        (0, 6, 0, 0),
        # the block inside the ring: room east wall, room north wall, C4 east, C3 south, C2 west, C1 north
        (8, 3, 8, 6),
        (8, 6, 3, 6),
        (3, 6, 3, 10),
        (3, 10, 19, 10),
        (19, 10, 19, 3),
        (19, 3, 8, 3),
        # the pillar in the room
        (6.5, 4, 6.5, 4.5),
        (6.5, 4.5, 7, 4.5),
        (7, 4.5, 7, 4),
        (7, 4, 6.5, 4),
    )
    #: the route's corners [m]: it starts and ends at the start pose, so it closes on a straight
    ROUTE_XY = ((5.5, 2.0), (20.0, 2.0), (20.0, 11.0), (2.0, 11.0), (2.0, 2.0), (5.5, 2.0))
    #: where the sensor is at scene time 0: x [m], y [m], theta [rad] (``--init 5.5,2,0``)
    START_POSE = (5.5, 2.0, 0.0)
    #: the largest corner radius the route takes: half its shortest leg (3.5 m, into the start) [m]
    MAX_CORNER_RADIUS_M = 1.75
    #: ray casting reach [m]: beyond any wall of the floor; the device's measuring mode cuts it
    MAX_RANGE_M = 80.0

    def __init__(self, params: RouteParams | None = None) -> None:
        self.params = params or RouteParams()
        p = self.params
        self.corner_radius_m = p.speed_mps / math.radians(p.turn_rate_deg_s)
        if self.corner_radius_m > self.MAX_CORNER_RADIUS_M:
            need = math.degrees(p.speed_mps / self.MAX_CORNER_RADIUS_M)
            raise ParameterError(
                f"at {p.speed_mps:g} m/s a turn rate of {p.turn_rate_deg_s:g} deg/s makes corners of radius "
                f"{self.corner_radius_m:.2f} m, wider than the route's {self.MAX_CORNER_RADIUS_M} m: "
                f"give a turn rate of at least {math.ceil(need)} deg/s"
            )
        self._pieces = _smooth_path(np.array(self.ROUTE_XY, dtype=np.float64), self.corner_radius_m)
        self.route_length_m = float(self._pieces[-1].s0 + self._pieces[-1].length)
        self._segments = np.array(self.MAP_SEGMENTS, dtype=np.float64)
        self._rng = np.random.default_rng(p.seed)
        raycast(self.START_POSE, np.zeros(1), self._segments, 1.0)  # load the compiled kernel now, not at scan 1

    @property
    def loop_s(self) -> float:
        """Time for one loop of the route [s] (inf when standing)."""
        return self.route_length_m / self.params.speed_mps if self.params.speed_mps > 0 else math.inf

    @classmethod
    def vector_map(cls) -> VectorMap:
        """The scene's walls as a :class:`VectorMap` (what ``maps/emulator-floor.json`` holds)."""
        return VectorMap.from_segments(
            np.array(cls.MAP_SEGMENTS, float),
            layer_names=("WALLS",),
            meta={"source": "LMS200 emulator floor scene"},
        )

    def pose(self, t_s: float) -> tuple[float, float, float]:
        """Sensor pose (x [m], y [m], theta [rad] in (-pi, pi]) at scene time ``t_s`` [s], looping."""
        if self.params.speed_mps == 0.0:
            return self.START_POSE
        s = (self.params.speed_mps * t_s) % self.route_length_m
        x, y, th = _pose_on(self._pieces, s)
        return (float(x), float(y), math.atan2(math.sin(th), math.cos(th)))

    def ranges(self, k: int, t_s: float, angles_rad: np.ndarray) -> np.ndarray:
        p = self.params
        r, _ = raycast(self.pose(t_s), angles_rad, self._segments, self.MAX_RANGE_M)
        if p.range_noise_m > 0:
            r = r + p.range_noise_m * self._rng.standard_normal(r.shape)
        if p.dropout_prob > 0:
            r[self._rng.random(r.shape) < p.dropout_prob] = np.inf
        return np.where(np.isfinite(r) & (r > 0), r, np.nan)


class LogSource:
    """Scans of a log (any format :func:`vecloc.logs.open_log` reads), replayed in order, looping;
    resampled to the emulated variant's beam angles (nearest beam within half a step)."""

    def __init__(self, path: str | os.PathLike[str], *, loop: bool = True) -> None:
        from vecloc.logs import read_scans
        from vecloc.scan import FLAG_OK

        scans, _ = read_scans(path)
        self._scans = scans
        self._ok = FLAG_OK
        self.loop = loop

    def __len__(self) -> int:
        return len(self._scans)

    def ranges(self, k: int, t_s: float, angles_rad: np.ndarray) -> np.ndarray:
        if not self.loop and k >= len(self._scans):
            return np.full(np.asarray(angles_rad).shape, np.nan)
        s = self._scans[k % len(self._scans)]
        r = s.ranges_m.copy()
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(r) | (r >= s.max_range_m) | (r <= 0)
        if s.flags is not None:
            bad |= np.asarray(s.flags) != self._ok
        r[bad] = np.nan
        order = np.argsort(s.angles_rad)
        src_a = s.angles_rad[order]
        src_r = r[order]
        want = np.asarray(angles_rad, dtype=np.float64)
        j = np.clip(np.searchsorted(src_a, want), 1, max(1, src_a.shape[0] - 1))
        left = np.clip(j - 1, 0, src_a.shape[0] - 1)
        right = np.clip(j, 0, src_a.shape[0] - 1)
        pick = np.where(np.abs(src_a[left] - want) <= np.abs(src_a[right] - want), left, right)
        step = float(np.median(np.diff(src_a))) if src_a.shape[0] > 1 else 0.0
        out = src_r[pick]
        out[np.abs(src_a[pick] - want) > 0.5 * step + 1e-9] = np.nan
        return out


@dataclass(order=True)
class _Out:
    due: float
    seq: int
    data: bytes = field(compare=False)
    what: str = field(compare=False, default="reply")
    then: Callable[[], None] | None = field(compare=False, default=None)
    before: Callable[[], None] | None = field(compare=False, default=None)


class LMS200Emulator:
    """A software LMS200 on a pseudo-terminal; use as a context manager or :meth:`start` / :meth:`stop`.

    >>> with LMS200Emulator() as emu:                     # doctest: +SKIP
    ...     ser = serial.Serial(emu.device_path, 9600)

    ``link``: a path kept as a symbolic link to the current pty (needed for :meth:`unplug`, whose
    new pty gets a new name). ``units_mm`` / ``measuring_mode`` / ``realtime_indices``: the device's
    stored configuration at start. ``dazzle_beams``: beam indices reported dazzled in every scan.
    ``source``: what it measures (default :class:`FloorSource`). ``on_scan``: called from the
    emulator's thread with a :class:`SentScan` for each scan streamed; keep it short (append to a queue).
    """

    def __init__(
        self,
        source: ScanSource | None = None,
        *,
        timing: EmulatorTiming | None = None,
        faults: FaultRates | None = None,
        seed: int = 0,
        link: str | os.PathLike[str] | None = None,
        address: int = 0,
        baud: int = 9600,
        units_mm: bool = True,
        measuring_mode: int = 0x00,
        realtime_indices: bool = False,
        dazzle_beams: tuple[int, ...] = (),
        type_string: str = "LMS200;30106;V02.10 ",
        password: bytes = P.DEFAULT_PASSWORD,
        on_scan: Callable[[SentScan], None] | None = None,
    ) -> None:
        if baud not in P.BAUD_CODES:
            raise DeviceError(f"the LMS200 talks at {sorted(P.BAUD_CODES)} Bd, not {baud}")
        if not 0 <= address <= 0x7F:
            raise DeviceError(f"device address must be 0-0x7F, got {address}")
        self.source: ScanSource = source if source is not None else FloorSource()
        self.on_scan = on_scan
        self.timing = timing or EmulatorTiming()
        self.faults = faults or FaultRates()
        self.link = Path(link) if link is not None else None
        if self.link is not None:
            # the link is ours to replace only if it is a link (to an old pty); never a user's file
            if self.link.exists() and not self.link.is_symlink():
                raise DeviceError(f"--link {self.link} exists and is not a link; choose another path")
            if (
                self.link.is_symlink()
                and self.link.resolve().exists()
                and not str(self.link.resolve()).startswith("/dev/")
            ):
                raise DeviceError(
                    f"--link {self.link} points to {self.link.resolve()}, not a device; choose another path"
                )
            if not self.link.parent.is_dir():
                raise DeviceError(f"--link folder {self.link.parent} does not exist")
        self.address = address
        self.type_string = type_string
        self.password = bytes(password)
        self.dazzle_beams = tuple(int(i) for i in dazzle_beams)
        self.stats = EmulatorStats()
        self._rng = np.random.default_rng(seed)
        self._config = bytearray(
            P.DEFAULT_CONFIG.with_settings(
                units_mm=units_mm, measuring_mode=measuring_mode, realtime_indices=realtime_indices
            ).raw
        )
        self._power_on_baud = 9600
        self._baud = baud
        self._mode = P.MODE_POLLED
        self._fov = 180
        self._res_cdeg = 50
        self._master: int | None = None
        self._slave: int | None = None
        self._pts: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._commands: deque[tuple[str, float]] = deque()
        self._out: list[_Out] = []
        self._seq = itertools.count()
        self._rx = bytearray()
        self._rx_last = 0.0
        self._wire_free = 0.0
        self._scan_k = 0
        self._scan_index = 0
        self._telegram_index = 0
        self._next_scan_t = 0.0
        self._t_start = 0.0
        self._t_scene0: float | None = None  # monotonic time of the first scan measured: scene time 0
        self._deaf_until = 0.0  # power off / booting / silent: neither hears nor speaks
        self._boot_at: float | None = None  # when the 0x90 power-on telegram goes out
        self._replug_at: float | None = None
        self._pending = {"crc": 0, "garbage": 0, "fake": 0, "nak": 0}
        self._garbage_size = 48

    # -- life cycle -------------------------------------------------------------------------------
    @property
    def device_path(self) -> str:
        """The path a driver opens: ``link`` if given, else the pty's slave."""
        if self.link is not None:
            return str(self.link)
        if self._pts is None:
            raise DeviceError("the emulator is not running")
        return self._pts

    @property
    def baud(self) -> int:
        """The rate the emulated device talks at now."""
        return self._baud

    @property
    def mode(self) -> int:
        """The operating mode (0x24 continuous, 0x25 polled, 0x00 installation)."""
        return self._mode

    @property
    def config(self) -> P.LmsConfig:
        return P.LmsConfig(bytes(self._config))

    @property
    def variant(self) -> tuple[int, int]:
        """(field of view [deg], resolution [1/100 deg])."""
        return (self._fov, self._res_cdeg)

    def start(self) -> str:
        if self._thread is not None:
            return self.device_path
        self._open_pty()
        self._stop.clear()
        self._t_start = time.monotonic()
        self._next_scan_t = self._t_start
        self._thread = threading.Thread(target=self._run, name="lms200-emulator", daemon=True)
        self._thread.start()
        self._ready.wait(2.0)
        return self.device_path

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._close_pty()

    def __enter__(self) -> LMS200Emulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- faults (any thread) ----------------------------------------------------------------------
    def corrupt_next(self, n: int = 1) -> None:
        """The next ``n`` scan telegrams go out with a wrong CRC."""
        self._commands.append(("crc", float(n)))

    def garbage_next(self, n: int = 1, *, size: int = 48) -> None:
        """Junk bytes (starting with a fake header ``02 80 D6 02``) before the next ``n`` scan telegrams."""
        self._garbage_size = max(4, int(size))
        self._commands.append(("garbage", float(n)))

    def fake_header_next(self, n: int = 1) -> None:
        """The next ``n`` scan telegrams carry a header ``02 80 D6 02`` in their range data and a bad CRC."""
        self._commands.append(("fake", float(n)))

    def nak_next(self, n: int = 1) -> None:
        """The next ``n`` good requests are answered with NAK only, as if their CRC were wrong."""
        self._commands.append(("nak", float(n)))

    def power_cycle(self, off_s: float = 0.1) -> None:
        """Power off for ``off_s``, boot (``timing.power_on_s``), then 0x90 at 9600 Bd in polled mode."""
        self._commands.append(("power", float(off_s)))

    def go_silent(self, seconds: float) -> None:
        """Neither hear nor speak for ``seconds``; then carry on in the same state."""
        self._commands.append(("silent", float(seconds)))

    def unplug(self, seconds: float) -> None:
        """The pty disappears for ``seconds`` (a USB adapter pulled), then a new one appears at ``link``."""
        if self.link is None:
            raise DeviceError("unplug needs the emulator to keep a link path")
        self._commands.append(("unplug", float(seconds)))

    # -- pty ----------------------------------------------------------------------------------------
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing, before any driver opens it
        attrs = termios.tcgetattr(slave)
        attrs[4] = attrs[5] = termios.B9600
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._pts = os.ttyname(slave)
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            os.symlink(self._pts, tmp)
            os.replace(tmp, self.link)
        self._rx.clear()

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                if self.link.is_symlink():
                    self.link.unlink()

    def _host_baud(self) -> int | None:
        if self._slave is None:
            return None
        try:
            return _SPEEDS.get(termios.tcgetattr(self._slave)[5])
        except termios.error:
            return None

    # -- main loop ----------------------------------------------------------------------------------
    def _run(self) -> None:
        self._ready.set()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                self._apply_commands(now)
                self._power_and_plug(now)
                if self._master is None:
                    time.sleep(0.005)
                    continue
                wait = min(0.01, max(0.0, self._next_deadline() - now))
                try:
                    readable, _, _ = select.select([self._master], [], [], wait)
                except (OSError, ValueError):
                    readable = []
                if readable:
                    try:
                        data = os.read(self._master, 4096)
                    except BlockingIOError:
                        data = b""
                    except OSError:
                        data = b""
                    if data:
                        self._on_host_bytes(data, time.monotonic())
                now = time.monotonic()
                self._check_host_timeout(now)
                self._flush_due(now)
                self._stream(now)
        except Exception:  # pragma: no cover - a bug in the emulator must be visible
            log.exception("LMS200 emulator stopped")
            raise

    def _next_deadline(self) -> float:
        t = self._next_scan_t
        if self._out:
            t = min(t, self._out[0].due)
        return t

    def _apply_commands(self, now: float) -> None:
        while self._commands:
            kind, value = self._commands.popleft()
            if kind in self._pending:
                self._pending[kind] += int(value)
            elif kind == "power":
                self.stats.power_cycles += 1
                self._reset_state()
                self._deaf_until = now + value + self.timing.power_on_s
                self._boot_at = self._deaf_until
            elif kind == "silent":
                self._deaf_until = max(self._deaf_until, now + value)
            elif kind == "unplug":
                self.stats.unplugs += 1
                self._close_pty()
                self._out.clear()
                self._replug_at = now + value

    def _reset_state(self) -> None:
        self._baud = self._power_on_baud
        self._mode = P.MODE_POLLED
        self._fov, self._res_cdeg = 180, 50
        self._out.clear()
        self._rx.clear()

    def _power_and_plug(self, now: float) -> None:
        if self._replug_at is not None and now >= self._replug_at:
            self._replug_at = None
            self._open_pty()
        if self._boot_at is not None and now >= self._boot_at:
            self._boot_at = None
            # power-on telegram (TL 6.1): type string, at 9600 Bd
            self._emit(P.build_reply(P.REPLY_POWER_ON, self.type_string.encode("ascii")), now)

    def _deaf(self, now: float) -> bool:
        return now < self._deaf_until

    # -- host -> device -----------------------------------------------------------------------------
    def _on_host_bytes(self, data: bytes, now: float) -> None:
        if self._deaf(now):
            return
        if self._host_baud() != self._baud:
            self.stats.garbled_in_bytes += len(data)  # the device cannot read them
            self._rx.clear()
            return
        self._rx += data
        self._rx_last = now
        self._parse_requests(now)

    def _check_host_timeout(self, now: float) -> None:
        if self._rx and now - self._rx_last > self.timing.host_gap_s:
            self.stats.ignored_requests += 1  # TL 4.3: a gap in a telegram makes the device ignore it
            self._rx.clear()

    def _parse_requests(self, now: float) -> None:
        buf = self._rx
        while buf:
            i = buf.find(b"\x02")
            if i < 0:
                buf.clear()
                return
            del buf[:i]
            if len(buf) < 4:
                return
            length = buf[2] | (buf[3] << 8)
            if length < 1 or length > P.MAX_LEN:
                del buf[:1]
                continue
            if len(buf) < length + P.OVERHEAD:
                return
            frame = bytes(buf[: length + P.OVERHEAD])
            addr = frame[1]
            if addr not in (0, self.address):
                del buf[: len(frame)]
                self.stats.ignored_requests += 1  # TL 4.3: wrong address, the device stays silent
                continue
            self.stats.requests += 1
            crc_ok = P.crc16(frame[:-2]) == (frame[-2] | (frame[-1] << 8))
            del buf[: len(frame)]
            nak = not crc_ok
            if crc_ok and self._pending["nak"] > 0:
                self._pending["nak"] -= 1
                nak = True
            elif crc_ok and self.faults.nak and self._rng.random() < self.faults.nak:
                nak = True
            if nak:
                self.stats.naks += 1
                self._schedule(now + self.timing.ack_delay_s, bytes((P.NAK,)), "nak")
                continue
            self.stats.acks += 1
            self._schedule(now + self.timing.ack_delay_s, bytes((P.ACK,)), "ack")
            self._handle(frame[4], frame[5:-2], now + self.timing.ack_delay_s)

    # -- requests -------------------------------------------------------------------------------------
    def _reply(
        self,
        at: float,
        command: int,
        data: bytes = b"",
        then: Callable[[], None] | None = None,
        before: Callable[[], None] | None = None,
    ) -> None:
        self._schedule(at, P.build_reply(command, data, address=0x80 | self.address), "reply", then, before)

    def _handle(self, cmd: int, data: bytes, t_ack: float) -> None:
        tm = self.timing
        at = t_ack + tm.reply_delay_s
        if cmd == P.CMD_RESET:
            self._reply(at, P.REPLY_RESET, then=self._soft_reset)
        elif cmd == P.CMD_MODE and data:
            self._handle_mode(data, t_ack + tm.mode_change_s)
        elif cmd == P.CMD_SCAN and data[:1] == b"\x01":
            self._reply(at, P.REPLY_SCAN, self._scan_data(self._scene_time(time.monotonic())))
        elif cmd == P.CMD_STATUS:
            body = self.type_string.split(";")[-1].strip().encode("ascii")[:7].ljust(7, b" ")
            self._reply(at, 0xB1, body + bytes((self._mode,)) + bytes(152 - 8))
        elif cmd == P.CMD_TYPE:
            self._reply(at, 0xBA, self.type_string.encode("ascii"))
        elif cmd == P.CMD_VARIANT and len(data) >= 4:
            fov, res = data[0] | (data[1] << 8), data[2] | (data[3] << 8)
            ok = self._mode != P.MODE_CONTINUOUS and (fov, res) in _VARIANTS
            if ok:
                self._fov, self._res_cdeg = fov, res
            cur = bytes((self._fov & 0xFF, self._fov >> 8, self._res_cdeg & 0xFF, self._res_cdeg >> 8))
            self._reply(t_ack + tm.mode_change_s, 0xBB, bytes((1 if ok else 0,)) + cur)
        elif cmd == P.CMD_READ_CONFIG:
            self._reply(at, 0xF4, bytes(self._config))
        elif cmd == P.CMD_WRITE_CONFIG:
            if self._mode != P.MODE_INSTALLATION:
                self._reply(at, P.REPLY_NOT_ALLOWED)
                return
            ok = len(data) >= 7
            if ok:
                n = min(len(data), len(self._config))
                self._config[:n] = data[:n]
                self.stats.config_writes += 1
            self._reply(t_ack + tm.config_write_s, 0xF7, bytes((1 if ok else 0,)) + bytes(self._config))
        else:
            self._reply(at, P.REPLY_NOT_ALLOWED)

    def _handle_mode(self, data: bytes, at: float) -> None:
        sub = data[0]
        if sub == P.MODE_INSTALLATION:
            ok = data[1:9] == self.password
            if ok:
                self._mode = P.MODE_INSTALLATION
            self._reply(at, 0xA0, b"\x00" if ok else b"\x01")
        elif sub in (P.MODE_CONTINUOUS, P.MODE_POLLED):

            def switch(sub: int = sub) -> None:
                self._mode = sub
                self._next_scan_t = max(self._next_scan_t, time.monotonic())

            self._reply(at, 0xA0, b"\x00", before=switch)  # in effect when the reply goes out
        elif sub in P.BAUD_CODES.values():
            new = {v: k for k, v in P.BAUD_CODES.items()}[sub]

            def switch_baud(new: int = new) -> None:
                self._baud = new
                self.stats.baud_switches += 1

            self._reply(at, 0xA0, b"\x00", then=switch_baud)  # the reply still goes at the old rate
        else:
            self._reply(at, P.REPLY_NOT_ALLOWED)

    def _soft_reset(self) -> None:
        self._reset_state()
        now = time.monotonic()
        self._deaf_until = now + self.timing.power_on_s
        self._boot_at = self._deaf_until

    # -- device -> host -------------------------------------------------------------------------------
    def _schedule(
        self,
        due: float,
        data: bytes,
        what: str,
        then: Callable[[], None] | None = None,
        before: Callable[[], None] | None = None,
    ) -> None:
        heapq.heappush(self._out, _Out(due, next(self._seq), data, what, then, before))

    def _flush_due(self, now: float) -> None:
        while self._out and self._out[0].due <= now:
            item = heapq.heappop(self._out)
            if self._deaf(now):
                continue
            if item.before is not None:
                item.before()
            self._emit(item.data, now)
            if item.what == "reply":
                self.stats.telegrams_sent += 1
            if item.then is not None:
                item.then()

    def _emit(self, data: bytes, now: float) -> None:
        if self._master is None:
            return
        if self._host_baud() != self._baud:
            self.stats.garbled_out_bytes += len(data)
            data = self._rng.integers(0, 256, len(data), dtype=np.uint8).tobytes()
        if self.timing.pace_wire:
            self._wire_free = max(self._wire_free, now) + P.wire_time_s(len(data), self._baud)
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                self.stats.overrun_bytes += len(view)
                return
            except OSError:
                return
            view = view[n:]

    def _angles(self) -> np.ndarray:
        return P.variant_angles_rad(float(self._fov), self._res_cdeg / 100.0)

    def _scene_time(self, t_mono: float) -> float:
        """Scene time [s] of a measurement at monotonic time ``t_mono``; the first one is scene time 0."""
        if self._t_scene0 is None:
            self._t_scene0 = t_mono
        return t_mono - self._t_scene0

    def _scan_frame_bytes(self) -> int:
        """Length of the next B0 scan telegram [bytes]: it does not depend on the ranges."""
        n = self._angles().shape[0]
        data = 2 + 2 * n + (2 if P.LmsConfig(bytes(self._config)).realtime_indices else 0)
        return P.OVERHEAD + 2 + data  # frame + command + data + status

    def _scan_data(self, t: float) -> bytes:
        """The B0 data of scan ``self._scan_k`` measured at scene time ``t`` [s]."""
        cfg = P.LmsConfig(bytes(self._config))
        angles = self._angles()
        ranges = np.asarray(self.source.ranges(self._scan_k, t, angles), dtype=np.float64)
        if ranges.shape != angles.shape:
            raise DeviceError(f"scan source gave {ranges.shape} ranges for {angles.shape} beams")
        dazzle = None
        if self.dazzle_beams:
            dazzle = np.zeros(angles.shape[0], dtype=bool)
            dazzle[[i for i in self.dazzle_beams if 0 <= i < angles.shape[0]]] = True
        mode = cfg.measuring_mode if cfg.measuring_mode in P.MEASURING_MODES else 0
        self._telegram_index = (self._telegram_index + 1) % 256
        return P.encode_measurement(
            ranges,
            units_mm=cfg.units_mm,
            measuring_mode=mode,
            dazzle=dazzle,
            scan_index=self._scan_index if cfg.realtime_indices else None,
            telegram_index=self._telegram_index if cfg.realtime_indices else None,
        )

    def _stream(self, now: float) -> None:
        period = P.scan_period_s(self._res_cdeg / 100.0)
        if now < self._next_scan_t:
            return
        # mirror ticks since the last call: measure on the last one only (no bursts after a stall)
        missed = int((now - self._next_scan_t) // period)
        self._next_scan_t += (missed + 1) * period
        turns = round(period / P.MIRROR_TURN_S)
        self._scan_index = (self._scan_index + turns * (missed + 1)) % 256
        if self._mode != P.MODE_CONTINUOUS or self._master is None:
            return
        self.stats.scans_skipped += missed
        if self._deaf(now) or (self.timing.pace_wire and self._wire_free > now + 1e-4):
            self.stats.scans_skipped += 1
            return
        # the telegram goes out at once, as if its transmission ended now: it was measured one wire time ago
        wire = P.wire_time_s(self._scan_frame_bytes(), self._baud)
        t_mono, t_wall = time.monotonic(), time.time()
        t_scene = self._scene_time(t_mono - wire)
        frame = bytearray(P.build_reply(P.REPLY_SCAN, self._scan_data(t_scene), address=0x80 | self.address))
        k = self._scan_k
        self._scan_k += 1
        bad_crc = fake = False
        if self._pending["fake"] > 0:
            self._pending["fake"] -= 1
            fake = True
            frame[200:204] = bytes.fromhex("0280D602")  # a header announcing a whole scan
            c = P.crc16(bytes(frame[:-2]))
            frame[-2:] = bytes((c & 0xFF, c >> 8))  # valid for the planted bytes; spoiled below
        if self._pending["crc"] > 0:
            self._pending["crc"] -= 1
            bad_crc = True
        elif self.faults.bad_crc and self._rng.random() < self.faults.bad_crc:
            bad_crc = True
        garbage = False
        if self._pending["garbage"] > 0:
            self._pending["garbage"] -= 1
            garbage = True
        elif self.faults.garbage and self._rng.random() < self.faults.garbage:
            garbage = True
        if garbage:
            junk = (
                bytes.fromhex("0280D602") + self._rng.integers(0, 256, self._garbage_size - 4, dtype=np.uint8).tobytes()
            )
            self._emit(junk, now)
            self.stats.garbage_sent += 1
        if bad_crc or fake:
            frame[-1] ^= 0x5A
            self.stats.bad_crcs_sent += int(bad_crc)
            self.stats.fake_headers_sent += int(fake)
        intact = not (bad_crc or fake) and self._host_baud() == self._baud
        self._emit(bytes(frame), now)
        self.stats.scans_sent += 1
        self.stats.telegrams_sent += 1
        if self.on_scan is not None:
            pose_at = getattr(self.source, "pose", None)
            pose = None
            if callable(pose_at):
                x, y, th = pose_at(t_scene)
                pose = (float(x), float(y), float(th))
            self.on_scan(SentScan(k, t_wall - wire, t_scene, pose, intact))
