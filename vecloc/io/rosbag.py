"""ROS1 ``.bag`` files and ROS2 bag folders, read with ``rosbags`` (no ROS installation needed).

``sensor_msgs/LaserScan`` messages become :class:`~vecloc.scan.Scan` and ``nav_msgs/Odometry``
messages :class:`~vecloc.scan.OdomRecord`, in bag order. Topics are chosen with ``scan_topic`` /
``odom_topic`` or found by message type (one laser topic, or the one named ``scan``). A message
that cannot be decoded or holds non-finite values is counted and skipped.

Conventions: a scan's time is its header stamp (the bag's receive time when the stamp is zero);
beams that are not finite or outside [range_min, range_max] are no-return beams (NaN, flagged);
the sensor offset is the static transform from the odometry's child frame (``base_link``) to the
scan's frame, from ``/tf_static`` when the bag has it.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from vecloc.errors import LogError
from vecloc.logs import LogStats, register_reader
from vecloc.scan import FLAG_NO_RETURN, FLAG_OK, OdomRecord, Scan

__all__ = ["LASER_SCAN", "ODOMETRY", "RosbagReader", "bag_topics", "is_rosbag"]

log = logging.getLogger(__name__)

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"


def _bag_path(path: Path) -> Path:
    # a ROS2 bag is its folder; accept the folder, its metadata.yaml or one of its storage files
    if path.is_file() and (path.suffix in (".db3", ".mcap") or path.name == "metadata.yaml"):
        if (path.parent / "metadata.yaml").is_file():
            return path.parent
    return path


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _stamp(header: Any, fallback_ns: int) -> float:
    st = header.stamp
    t = float(st.sec) + 1e-9 * float(st.nanosec)
    return t if t > 0 else 1e-9 * fallback_ns


def _one_line(err: BaseException, limit: int = 240) -> str:
    """An exception's message on one line (rosbags' YAML errors span several), shortened to ``limit``."""
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


class RosbagReader:
    """Context manager over a ROS1 or ROS2 bag; :meth:`records` yields scans and odometry in bag order.

    >>> with RosbagReader("run.bag", scan_topic="/base_scan") as bag:   # doctest: +SKIP
    ...     for rec in bag.records(): ...
    """

    def __init__(
        self, path: str | os.PathLike[str], *, scan_topic: str | None = None, odom_topic: str | None = None
    ) -> None:
        self.path = _bag_path(Path(path))
        if not self.path.exists():
            raise LogError(f"bag {self.path} does not exist")
        self.scan_topic = scan_topic
        self.odom_topic = odom_topic
        self.stats = LogStats()
        self._reader: Any = None
        self._scan_conns: list[Any] = []
        self._odom_conns: list[Any] = []
        self._offsets: dict[str, tuple[float, float, float]] = {}

    # -- opening ------------------------------------------------------------------------------------
    def __enter__(self) -> RosbagReader:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        try:
            reader = AnyReader([self.path], default_typestore=get_typestore(Stores.LATEST))
            reader.open()
        except Exception as err:  # rosbags raises several unrelated types for unreadable bags
            raise LogError(f"cannot read bag {self.path}: {_one_line(err)}") from err
        self._reader = reader
        try:
            self._choose_topics()
            self._read_static_tf()
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            finally:
                self._reader = None

    @property
    def topics(self) -> dict[str, str]:
        """Topic -> message type of every connection in the bag."""
        if self._reader is None:
            raise LogError("RosbagReader.topics used outside its 'with' block")
        return {c.topic: c.msgtype for c in self._reader.connections}

    @property
    def expected_scans(self) -> int | None:
        """The number of scan messages the bag's index holds (before any is read)."""
        if self._reader is None:
            return None
        return sum(int(c.msgcount) for c in self._scan_conns)

    def _pick(self, wanted: str | None, msgtype: str, what: str, preferred: tuple[str, ...]) -> list[Any]:
        conns = self._reader.connections
        if wanted is not None:
            sel = [c for c in conns if c.topic == wanted]
            if not sel:
                raise LogError(f"bag {self.path} has no topic {wanted} (topics: {', '.join(sorted(self.topics))})")
            bad = [c for c in sel if c.msgtype != msgtype]
            if bad:
                raise LogError(f"topic {wanted} carries {bad[0].msgtype}, not {msgtype}")
            return sel
        sel = [c for c in conns if c.msgtype == msgtype]
        topics = sorted({c.topic for c in sel})
        if len(topics) > 1:
            named = [t for t in topics if t.rsplit("/", 1)[-1] in preferred]
            if len(named) != 1:
                raise LogError(f"bag {self.path} has several {what} topics ({', '.join(topics)}); choose one")
            sel = [c for c in sel if c.topic == named[0]]
        return sel

    def _choose_topics(self) -> None:
        self._scan_conns = self._pick(self.scan_topic, LASER_SCAN, "laser scan", ("scan", "base_scan"))
        if not self._scan_conns:
            raise LogError(
                f"bag {self.path} has no sensor_msgs/LaserScan topic (topics: {', '.join(sorted(self.topics))})"
            )
        self._odom_conns = self._pick(self.odom_topic, ODOMETRY, "odometry", ("odom", "odometry"))
        chosen = {id(c) for c in self._scan_conns + self._odom_conns}
        self.stats.other = sum(c.msgcount for c in self._reader.connections if id(c) not in chosen)

    def _read_static_tf(self) -> None:
        conns = [c for c in self._reader.connections if c.topic == "/tf_static" and c.msgtype == TF]
        edges: dict[str, tuple[str, tuple[float, float, float]]] = {}
        self._edges = edges
        if not conns:
            return  # rosbags reads every connection when given none
        it = self._reader.messages(connections=conns)
        while True:
            try:
                conn, _t, raw = next(it)
            except StopIteration:
                break
            except Exception as err:  # damaged bag data: the sensor offset is what it costs
                self.stats.skip(self.path.name, f"damaged bag data while reading /tf_static ({type(err).__name__})")
                break
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
            except Exception:  # a broken static transform only costs the sensor offset
                continue
            for tr in msg.transforms:
                p = tr.transform.translation
                edges[tr.child_frame_id.lstrip("/")] = (
                    tr.header.frame_id.lstrip("/"),
                    (float(p.x), float(p.y), _yaw(tr.transform.rotation)),
                )
        self._edges = edges

    def _sensor_offset(self, frame: str, base: str | None) -> tuple[float, float, float]:
        frame = frame.lstrip("/")
        if frame in self._offsets:
            return self._offsets[frame]
        pose = (0.0, 0.0, 0.0)
        f = frame
        found = False
        for _ in range(16):  # walk up to the robot's base frame
            if base is not None and f == base:
                found = True
                break
            if f not in self._edges:
                break
            parent, tr = self._edges[f]
            pose = _compose(tr, pose)
            f = parent
        out = pose if found and all(math.isfinite(v) for v in pose) else (0.0, 0.0, 0.0)
        self._offsets[frame] = out
        return out

    # -- records ------------------------------------------------------------------------------------
    def records(self) -> Iterator[Scan | OdomRecord]:
        if self._reader is None:
            raise LogError("RosbagReader.records() called outside its 'with' block")
        scan_ids = {id(c) for c in self._scan_conns}
        base: str | None = None
        name = self.path.name
        for conn, t_ns, raw in self._messages(name):
            where = f"{name}:{conn.topic}@{t_ns}"
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
            except Exception as err:  # rosbags' deserializers raise plain errors on bad bytes
                self.stats.skip(where, f"undecodable message ({type(err).__name__})")
                continue
            try:
                if id(conn) in scan_ids:
                    rec: Scan | OdomRecord = self._scan(msg, t_ns, base)
                    self.stats.scans += 1
                else:
                    base = msg.child_frame_id.lstrip("/") or base
                    rec = self._odom(msg, t_ns)
                    self.stats.odometry += 1
            except (ValueError, AttributeError, TypeError) as err:
                self.stats.skip(where, str(err))
                continue
            yield rec
        if self.stats.skipped:
            log.warning("%s: %s", name, self.stats.summary())

    def _messages(self, name: str) -> Iterator[tuple[Any, int, bytes]]:
        """The bag's messages; damaged bag data (a corrupt or truncated chunk) ends the reading with a
        counted, reported skip, keeping everything read before it."""
        assert self._reader is not None
        it = self._reader.messages(connections=self._scan_conns + self._odom_conns)
        last_t = None
        while True:
            try:
                item = next(it)
            except StopIteration:
                return
            except Exception as err:  # rosbags raises plain errors (OSError from bz2/lz4, ...) on bad bytes
                after = f" after t={last_t / 1e9:.3f} s" if last_t is not None else ""
                self.stats.skip(
                    f"{name}", f"damaged bag data{after} ({type(err).__name__}: {_one_line(err)}); the rest is not read"
                )
                return
            last_t = item[1]
            yield item

    def _scan(self, msg: Any, t_ns: int, base: str | None) -> Scan:
        r = np.asarray(msg.ranges, dtype=np.float64)
        if r.ndim != 1 or r.shape[0] == 0:
            raise ValueError("laser scan without ranges")
        a0, da = float(msg.angle_min), float(msg.angle_increment)
        rmin, rmax = float(msg.range_min), float(msg.range_max)
        if not all(math.isfinite(v) for v in (a0, da, rmin, rmax)) or da == 0.0 or rmax <= 0:
            raise ValueError("laser scan with a non-finite or empty angle / range configuration")
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(r) | (r < rmin) | (r > rmax)
        r[bad] = np.nan
        flags = np.where(bad, FLAG_NO_RETURN, FLAG_OK).astype(np.uint8)
        frame = str(msg.header.frame_id)
        return Scan(
            _stamp(msg.header, t_ns),
            a0 + da * np.arange(r.shape[0]),
            r,
            max_range_m=rmax,
            flags=flags,
            sensor_offset=self._sensor_offset(frame, base),
            meta={"type": "LaserScan", "frame_id": frame},
        )

    def _odom(self, msg: Any, t_ns: int) -> OdomRecord:
        p = msg.pose.pose.position
        th = _yaw(msg.pose.pose.orientation)
        x, y = float(p.x), float(p.y)
        if not all(math.isfinite(v) for v in (x, y, th)):
            raise ValueError("odometry with a non-finite pose")
        return OdomRecord(_stamp(msg.header, t_ns), x, y, th)


def bag_topics(path: str | os.PathLike[str]) -> dict[str, str]:
    """Topic -> message type of every connection of a ROS1 or ROS2 bag, without reading a message
    (to choose ``scan_topic`` / ``odom_topic``); raises :class:`LogError` for an unreadable bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    p = _bag_path(Path(path))
    if not p.exists():
        raise LogError(f"bag {p} does not exist")
    try:
        with AnyReader([p], default_typestore=get_typestore(Stores.LATEST)) as reader:
            return {c.topic: c.msgtype for c in reader.connections}
    except Exception as err:  # rosbags raises several unrelated types for unreadable bags
        raise LogError(f"cannot read bag {p}: {_one_line(err)}") from err


def is_rosbag(path: Path, head: bytes) -> bool:
    """A ROS1 bag (``#ROSBAG V2.0`` header) or a ROS2 bag folder (or a file in one)."""
    if head.startswith(b"#ROSBAG V2.0"):
        return True
    p = _bag_path(path)
    return p.is_dir() and (p / "metadata.yaml").is_file()


register_reader("rosbag", is_rosbag, RosbagReader)
