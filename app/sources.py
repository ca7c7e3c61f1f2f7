"""Where the dashboard's scans come from: replays (logs, simulated trials) and live sensors.

A :class:`Replay` is a finished list of scans with their times, and ground truth when the run has
it (simulated trials). A :class:`LiveSource` runs a reader thread over any iterator of scans (the
LMS200 driver, or a fake in tests) and hands the consumer only the newest one: a
:class:`LatestSlot` holds one scan, and a scan that arrives before the previous one was taken
replaces it (counted as dropped). A slow consumer therefore never builds a backlog.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vecloc.errors import LogError, MapError, VeclocError
from vecloc.geometry import compose, relative
from vecloc.scan import Scan
from vecloc.vmap import VectorMap, load_map

__all__ = [
    "BUILTIN_TRIALS",
    "CORRIDOR_PATH_XY",
    "LatestSlot",
    "LiveSource",
    "LogScans",
    "Replay",
    "SourceError",
    "builtin_trial",
    "lms200_scans",
    "load_replay",
    "log_topics",
    "odometry_in_map",
]

log = logging.getLogger(__name__)

#: the repository's built-in maps
MAPS_DIR = Path(__file__).resolve().parent.parent / "maps"

#: centre line of ``maps/corridor.dxf`` [m] (east 60 m, north 30 m, west 45 m; see tools/make_maps.py)
CORRIDOR_PATH_XY = ((0.0, 0.0), (60.0, 0.0), (60.0, 30.0), (15.0, 30.0))

#: simulated trials offered by the dashboard: name -> (world, map file used for localization)
BUILTIN_TRIALS = ("corridor", "clean", "cluttered")


class SourceError(VeclocError):
    """A source cannot be opened (no such trial, a device that does not answer, ...)."""


@dataclass(frozen=True, eq=False)
class Replay:
    """A finished run: ``scans`` in time order, ``truth_xyt`` (N, 3) map-frame ground truth or None.

    ``init_pose`` is where the localizer starts (map frame); ``map`` is the map that goes with the
    run when it brings one (simulated trials), else None. ``init_global``: the localizer starts with
    no pose and finds it by global localization (``--init global``); ``init_pose`` is then unused.
    """

    name: str
    scans: list[Scan]
    truth_xyt: np.ndarray | None = None
    init_pose: tuple[float, float, float] | None = None
    map: VectorMap | None = None
    summary: str = ""
    init_global: bool = False

    def __post_init__(self) -> None:
        if not self.scans:
            raise SourceError(f"{self.name}: no scans")
        if self.truth_xyt is not None and np.asarray(self.truth_xyt).shape != (len(self.scans), 3):
            raise SourceError(
                f"{self.name}: ground truth has {np.shape(self.truth_xyt)} rows, expected ({len(self)}, 3)"
            )

    def __len__(self) -> int:
        return len(self.scans)

    @property
    def times_s(self) -> np.ndarray:
        return np.array([s.t for s in self.scans], np.float64)

    @property
    def duration_s(self) -> float:
        return float(self.scans[-1].t - self.scans[0].t)

    @property
    def start_pose(self) -> tuple[float, float, float]:
        """The localizer's initial pose: ``init_pose``, else the first scan's odometry, else the origin."""
        if self.init_pose is not None:
            return tuple(float(v) for v in self.init_pose)
        odom = self.scans[0].odom_pose
        return tuple(float(v) for v in odom) if odom is not None else (0.0, 0.0, 0.0)

    @property
    def localizer_init(self) -> tuple[float, float, float] | str:
        """What :class:`vecloc.localizer.Localizer` is started with: ``"global"`` or the start pose."""
        return "global" if self.init_global else self.start_pose


def odometry_in_map(scans: list[Scan], start_pose) -> np.ndarray:
    """(N, 3) odometry poses moved into the map frame so the first one sits at ``start_pose``.

    Scans without odometry repeat the previous pose (the start pose before the first reading).
    """
    out = np.empty((len(scans), 3))
    ref = None
    last = tuple(float(v) for v in start_pose)
    for k, s in enumerate(scans):
        if s.odom_pose is not None:
            if ref is None:
                ref = s.odom_pose
            last = compose(start_pose, relative(ref, s.odom_pose))
        out[k] = last
    return out


class LogScans:
    """The scans of a log, read from the file each time they are iterated, never held: an export
    of a long log reads it twice (here to count, then to localize) in the memory of one scan.

    Offers what a one-way consumer needs: ``len``, iteration, ``[0]``, ``[-1]`` and ``[:n]``.
    """

    def __init__(self, path: str | Path, *, _known: tuple[int, Scan, Scan | None, str] | None = None) -> None:
        from vecloc.logs import ScanStream

        self.path = Path(path)
        if _known is None:
            n, first, last = 0, None, None
            with ScanStream(self.path) as stream:
                for scan in stream:
                    first = first or scan
                    last = scan
                    n += 1
                summary = stream.stats.summary()
            assert first is not None  # a log without scans raised LogError
            _known = (n, first, last, summary)
        self._n, self._first, self._last, self.summary = _known

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[Scan]:
        from vecloc.logs import ScanStream

        with ScanStream(self.path) as stream:
            yield from itertools.islice(stream, self._n)

    def __getitem__(self, i):
        if isinstance(i, slice) and i.start in (None, 0) and i.step in (None, 1):
            n = self._n if i.stop is None else max(0, min(self._n, i.stop))
            if n == 0:
                return []
            return LogScans(self.path, _known=(n, self._first, self._last if n == self._n else None, self.summary))
        if i == 0:
            return self._first
        if i == -1 and self._last is not None:
            return self._last
        raise TypeError("the scans of a streamed log are read in order: only [0], [-1] and [:n]")


def log_topics(path: str | Path) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
    """A ROS bag's laser scan and odometry topics (sorted), or None for a log of another format."""
    from vecloc.io.rosbag import LASER_SCAN, ODOMETRY, bag_topics, is_rosbag

    p = Path(path)
    head = b""
    if p.is_file():
        with open(p, "rb") as f:
            head = f.read(16)
    if not is_rosbag(p, head):
        return None
    topics = bag_topics(p)
    return (
        tuple(sorted(t for t, m in topics.items() if m == LASER_SCAN)),
        tuple(sorted(t for t, m in topics.items() if m == ODOMETRY)),
    )


def load_replay(
    path: str | Path,
    *,
    init_pose=None,
    stream: bool = False,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    odometry: bool = True,
) -> Replay:
    """A replay of any log vecloc reads (CARMEN, ROS bag, LMS200 capture, a dashboard recording).

    ``init_pose``: (x, y, theta), None (the first odometry pose) or ``"global"`` (no start pose:
    global localization finds it). ``stream``: the scans are a :class:`LogScans` (read in order,
    never held: for an export), not a list. ``scan_topic`` / ``odom_topic``: a ROS bag's topics
    (None: found by type, as ``vecloc localize`` does); ``odometry=False``: the scans without their
    odometry (the laser alone)."""
    options = {k: v for k, v in (("scan_topic", scan_topic), ("odom_topic", odom_topic)) if v}
    if stream:
        if options or not odometry:
            raise SourceError("a streamed replay reads a log as it is (no topic choice, odometry kept)")
        streamed = LogScans(path)
        scans: list[Scan] | LogScans = streamed
        summary = streamed.summary
    else:
        from vecloc.logs import read_scans

        scans, stats = read_scans(path, **options)
        summary = stats.summary()
        if not odometry:
            scans = [dataclasses.replace(s, odom_pose=None) for s in scans]
            summary += "; odometry left out (laser only)"
    if isinstance(init_pose, str):
        if init_pose != "global":
            raise SourceError(f"initial pose must be x,y,theta or 'global', got {init_pose!r}")
        return Replay(Path(path).name, scans, None, None, None, summary, init_global=True)  # type: ignore[arg-type]
    return Replay(Path(path).name, scans, None, init_pose, None, summary)  # type: ignore[arg-type]


@functools.lru_cache(maxsize=2)
def _corridor_world(speed_mps: float):
    """The corridor of ``maps/corridor.dxf`` as a simulated world, with a few people along it.

    The laser sees walls and doors but passes through glass; the localizer gets the whole map.
    """
    from vecloc.sim.worlds import World, circle_xy

    vm = load_map(MAPS_DIR / "corridor.dxf")
    opaque = [i for i, n in enumerate(vm.layer_names) if n.upper() != "GLASS"]
    seen = vm.subset(np.isin(vm.layer_ids, opaque))
    rng = np.random.default_rng(7)
    path = np.asarray(CORRIDOR_PATH_XY)
    people = []
    for a, b in itertools.pairwise(path):
        d = b - a
        n = np.array([-d[1], d[0]]) / np.hypot(*d)
        for u in rng.uniform(0.1, 0.9, size=3):
            c = a + u * d + n * rng.choice([-0.7, 0.7])
            ring = circle_xy(float(c[0]), float(c[1]), 0.2, 10)
            people += [[*ring[i], *ring[(i + 1) % len(ring)]] for i in range(len(ring))]
    world = World(seen, np.asarray(people, float).reshape(-1, 4), path, "corridor")
    return world, vm


def builtin_trial(name: str = "corridor", *, speed_mps: float = 0.3, max_scans: int | None = None, seed: int = 0):
    """A simulated trial: ``corridor`` (``maps/corridor.dxf``), ``clean`` or ``cluttered`` (paper Figs. 12-13).

    Falls back to the clean world when the corridor map is not in the tree.
    """
    from vecloc.sim.simulate import SimConfig, simulate_run
    from vecloc.sim.worlds import clean_world, cluttered_world

    if name not in BUILTIN_TRIALS:
        raise SourceError(f"no built-in trial {name!r} (choose from {', '.join(BUILTIN_TRIALS)})")
    if name == "corridor":
        try:
            world, vm = _corridor_world(speed_mps)
        except MapError as err:
            log.warning("corridor map unavailable (%s); using the clean world", err)
            name = "clean"
    if name != "corridor":
        world = clean_world() if name == "clean" else cluttered_world()
        vm = world.map
    run = simulate_run(world, SimConfig(speed_mps=speed_mps, seed=seed), max_scans=max_scans)
    truth = np.asarray(run.truth_xyt, np.float64)
    summary = f"simulated {name} world, {len(run.scans)} scans, obstacle ratio {100 * run.obstacle_ratio:.1f} %"
    return Replay(f"sim:{name}", run.scans, truth, tuple(truth[0]), vm, summary)


def wall_period_s(scans: list[Scan]) -> float:
    """Median time between scans [s] (the LMS200's 26.64 ms when unknown)."""
    if len(scans) < 2:
        return 0.02664
    dt = np.diff([s.t for s in scans])
    dt = dt[np.isfinite(dt) & (dt > 0)]
    return float(np.median(dt)) if dt.size else 0.02664


def check_file(path: str | Path, what: str) -> Path:
    p = Path(path).expanduser()
    if not p.exists():
        raise LogError(f"{what} {p} does not exist")
    return p


# the live sources (imported last: they raise SourceError, defined above)
from app.sources_live import LatestSlot, LiveSource, lms200_scans  # noqa: E402
