"""Simulated indoor worlds: a vector map, objects missing from it, and the path a robot drives.

Both built-in worlds share one floor plan: a 2.4 m corridor running east for 22 m, a corner, a
second corridor running north, and a 10 m x 6 m room at its end, with door recesses in the walls.
The map is the free space's outline traversed counter-clockwise, so each map vector has free
space on its left (paper Sec. 2.1). The path (about 37 m) runs down the corridors' middles and
into the room.

- :func:`clean_world` adds a few objects (a cabinet, boxes, a table with chairs, people): about
  15.67 % of the scan returns along the path hit them (the paper's clean world, Fig. 12).
- :func:`cluttered_world` lines the corridors with boxes, cabinets, chairs and people and fills
  the room, keeping the path clear: about 69.11 % of the returns hit clutter (the paper's Fig. 13).

The obstacle ratio itself is measured by :func:`vecloc.sim.simulate.simulate_run`.
:func:`load_world` reads a world back from the DXF files that ``tools/make_sim_worlds.py`` writes.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vecloc.errors import MapError
from vecloc.vmap import VectorMap

__all__ = [
    "LAYER_OBSTACLES",
    "LAYER_PATH",
    "LAYER_WALLS",
    "World",
    "clean_world",
    "cluttered_world",
    "load_world",
    "path_clearance_m",
    "world_by_name",
]

LAYER_WALLS = "WALLS"
LAYER_OBSTACLES = "OBSTACLES"
LAYER_PATH = "PATH"

#: smallest distance between the path and any object (half the robot's width plus a margin) [m]
MIN_CLEARANCE_M = 0.45


@dataclass(frozen=True, eq=False)
class World:
    """A simulated world: ``map`` (map vectors only), ``obstacles_xy`` (K, 4) segments of objects
    absent from the map, ``path_xy`` (P, 2) waypoints [m] the robot follows, and a ``name``."""

    map: VectorMap
    obstacles_xy: np.ndarray
    path_xy: np.ndarray
    name: str

    def __post_init__(self) -> None:
        obs = np.ascontiguousarray(np.asarray(self.obstacles_xy, np.float64).reshape(-1, 4))
        path = np.ascontiguousarray(np.asarray(self.path_xy, np.float64).reshape(-1, 2))
        if path.shape[0] < 2:
            raise MapError(f"world {self.name!r}: a path needs at least two waypoints")
        if not (np.isfinite(obs).all() and np.isfinite(path).all()):
            raise MapError(f"world {self.name!r}: non-finite obstacle or path coordinates")
        obs.setflags(write=False)
        path.setflags(write=False)
        object.__setattr__(self, "obstacles_xy", obs)
        object.__setattr__(self, "path_xy", path)

    @property
    def segments_xy(self) -> np.ndarray:
        """(M + K, 4) map segments first, then obstacle segments (what a scan can hit)."""
        return np.vstack([self.map.segments, self.obstacles_xy])

    @property
    def n_map(self) -> int:
        return len(self.map)

    @property
    def path_length_m(self) -> float:
        return float(np.hypot(*np.diff(self.path_xy, axis=0).T).sum())


# -- geometry helpers ------------------------------------------------------------------------------
def _wall(p0, p1, recesses=()) -> list[tuple[float, float]]:
    """Vertices of a straight wall ``p0 -> p1`` (p1 excluded) with recesses into the wall side.

    The wall side is on the right of the direction of travel (free space is on the left). Each
    recess is ``(s, width, depth)`` [m]: it opens at distance ``s`` from ``p0``.
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    u = d / np.linalg.norm(d)
    right = np.array([u[1], -u[0]])
    out = [tuple(p0)]
    for s, w, depth in sorted(recesses):
        a, b = p0 + s * u, p0 + (s + w) * u
        out += [tuple(a), tuple(a + depth * right), tuple(b + depth * right), tuple(b)]
    return out


def _closed(vertices) -> np.ndarray:
    """(N, 4) segments of a closed polygon, in vertex order."""
    v = np.asarray(vertices, float)
    return np.hstack([v, np.roll(v, -1, axis=0)])


def rect_xy(cx: float, cy: float, w: float, h: float, angle_rad: float = 0.0) -> np.ndarray:
    """(4, 4) segments of a w x h rectangle centred at (cx, cy), rotated by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    corners = [(-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)]
    return _closed([(cx + c * x - s * y, cy + s * x + c * y) for x, y in corners])


def circle_xy(cx: float, cy: float, r: float, n: int = 12) -> np.ndarray:
    """(n, 4) segments of a regular n-gon of circumradius r (a person, a pillar, a bin)."""
    a = 2 * np.pi * np.arange(n) / n
    return _closed(np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)]))


def _point_seg_dist(p: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Distance of points p (N, 2) to one segment (4,)."""
    a, b = seg[:2], seg[2:]
    e = b - a
    ll = float(e @ e)
    u = np.clip(((p - a) @ e) / ll, 0.0, 1.0) if ll > 0 else np.zeros(len(p))
    return np.hypot(*(a + u[:, None] * e - p).T)


def _seg_seg_dist(s1: np.ndarray, s2: np.ndarray) -> float:
    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    p, q, r, t = s1[:2], s1[2:], s2[:2], s2[2:]
    d1, d2, d3, d4 = cross(r, t, p), cross(r, t, q), cross(p, q, r), cross(p, q, t)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return 0.0
    return float(
        min(
            _point_seg_dist(s1[None, :2], s2)[0],
            _point_seg_dist(s1[None, 2:], s2)[0],
            _point_seg_dist(s2[None, :2], s1)[0],
            _point_seg_dist(s2[None, 2:], s1)[0],
        )
    )


def path_clearance_m(path_xy: np.ndarray, segments_xy: np.ndarray) -> float:
    """Smallest distance between the path polyline and any segment [m] (inf without segments)."""
    path = np.asarray(path_xy, float)
    legs = np.hstack([path[:-1], path[1:]])
    best = math.inf
    for seg in np.asarray(segments_xy, float).reshape(-1, 4):
        for leg in legs:
            best = min(best, _seg_seg_dist(seg, leg))
    return best


# -- the floor plan ----------------------------------------------------------------------------------
_DOOR_W, _DOOR_D = 0.9, 0.25


def _floor_plan() -> np.ndarray:
    """Map segments (M, 4) of the shared floor plan, counter-clockwise around the free space."""
    walls = [
        _wall((-1.0, -1.2), (21.2, -1.2), [(4.0, _DOOR_W, _DOOR_D), (9.5, _DOOR_W, _DOOR_D), (15.0, _DOOR_W, _DOOR_D)]),
        _wall((21.2, -1.2), (21.2, 14.0), [(4.2, _DOOR_W, _DOOR_D), (11.0, 1.2, 0.35)]),
        _wall((21.2, 14.0), (11.0, 14.0), [(3.0, 1.0, 0.3), (7.0, _DOOR_W, _DOOR_D)]),
        _wall((11.0, 14.0), (11.0, 8.0), [(2.0, _DOOR_W, _DOOR_D)]),
        _wall((11.0, 8.0), (18.8, 8.0), [(2.5, _DOOR_W, _DOOR_D)]),
        _wall((18.8, 8.0), (18.8, 1.2), [(3.0, _DOOR_W, _DOOR_D)]),
        _wall((18.8, 1.2), (-1.0, 1.2), [(2.5, _DOOR_W, _DOOR_D), (7.0, _DOOR_W, _DOOR_D), (12.5, _DOOR_W, _DOOR_D)]),
        _wall((-1.0, 1.2), (-1.0, -1.2)),
    ]
    return _closed([v for w in walls for v in w])


_PATH_XY = np.array([(0.5, 0.0), (20.0, 0.0), (20.0, 11.0), (13.0, 11.0)])


def _map(name: str) -> VectorMap:
    return VectorMap.from_segments(
        _floor_plan(), layer_names=(LAYER_WALLS,), meta={"source": f"vecloc.sim.worlds:{name}", "units": "m"}
    )


def clean_world() -> World:
    """The floor plan with a few objects: obstacle ratio near the paper's 15.67 % (Fig. 12)."""
    objects = [
        rect_xy(7.6, 0.93, 1.2, 0.5),  # cabinet against the north corridor wall
        rect_xy(12.4, -0.95, 0.7, 0.45, 0.1),  # boxes against the south wall
        rect_xy(13.2, -0.98, 0.5, 0.4),
        circle_xy(19.25, 4.8, 0.25),  # a person in the north corridor
        rect_xy(2.6, -0.97, 0.9, 0.42),  # a box against the south wall
        circle_xy(9.6, 0.72, 0.22),  # a person by the north wall
        rect_xy(15.5, 12.9, 1.6, 0.8),  # table with two chairs in the room
        rect_xy(15.0, 12.15, 0.45, 0.45),
        rect_xy(16.1, 12.15, 0.45, 0.45),
        circle_xy(17.0, 9.3, 0.25),  # a person in the room
        rect_xy(12.0, 9.0, 0.8, 0.6, 0.3),  # a crate in the room's corner
    ]
    return World(_map("clean"), np.vstack(objects), _PATH_XY.copy(), "clean")


def _line_corridor_side(rng, start, end, inward, *, gap_m, depth_m, out: list) -> None:
    """Objects along one corridor wall from ``start`` to ``end`` (points 0.05 m off the wall),
    protruding ``depth_m`` towards the corridor's middle (unit vector ``inward``)."""
    start, end, inward = np.asarray(start, float), np.asarray(end, float), np.asarray(inward, float)
    along = end - start
    total = float(np.linalg.norm(along))
    u = along / total
    ang = math.atan2(u[1], u[0])
    s = float(rng.uniform(0.0, gap_m[1]))
    while True:
        kind = rng.choice(["box", "cabinet", "chair", "person", "bin"], p=[0.35, 0.2, 0.2, 0.15, 0.1])
        if kind == "box":
            length, depth = rng.uniform(0.4, 0.9), rng.uniform(0.3, depth_m)
        elif kind == "cabinet":
            length, depth = rng.uniform(0.8, 1.6), rng.uniform(0.35, depth_m)
        elif kind == "chair":
            length = depth = rng.uniform(0.4, 0.5)
        else:
            length = depth = 2 * (0.25 if kind == "person" else 0.18)
        if s + length > total:
            break
        c = start + (s + length / 2) * u + (depth / 2) * inward
        if kind in ("person", "bin"):
            out.append(circle_xy(c[0], c[1], length / 2, 12 if kind == "person" else 8))
        else:
            out.append(rect_xy(c[0], c[1], length, depth, ang + rng.uniform(-0.08, 0.08)))
        s += length + rng.uniform(*gap_m)


def _scatter(rng, box, n, path, out: list) -> None:
    """Up to ``n`` objects at random in ``box`` = (xmin, ymin, xmax, ymax), clear of the path."""
    tries = 0
    placed: list[np.ndarray] = []
    while len(placed) < n and tries < 50 * n:
        tries += 1
        x, y = rng.uniform(box[0], box[2]), rng.uniform(box[1], box[3])
        kind = rng.choice(["box", "chair", "person"], p=[0.4, 0.3, 0.3])
        if kind == "box":
            obj = rect_xy(x, y, rng.uniform(0.4, 1.0), rng.uniform(0.4, 0.8), rng.uniform(0, np.pi))
        elif kind == "chair":
            w = rng.uniform(0.4, 0.5)
            obj = rect_xy(x, y, w, w, rng.uniform(0, np.pi))
        else:
            obj = circle_xy(x, y, 0.25)
        if path_clearance_m(path, obj) < MIN_CLEARANCE_M + 0.05:
            continue
        if any(np.hypot(x - p[0, 0], y - p[0, 1]) < 1.2 for p in placed):
            continue
        placed.append(obj)
    out.extend(placed)


def cluttered_world() -> World:
    """The floor plan lined and filled with clutter: obstacle ratio near the paper's 69.11 % (Fig. 13).

    Generated from a fixed seed, so the world is the same on every call.
    """
    rng = np.random.default_rng(20_070_301)
    out: list[np.ndarray] = []
    gap, depth = (0.3, 0.9), 0.5
    # east corridor: both walls, from behind the start to the corner
    _line_corridor_side(rng, (-0.9, -1.15), (18.6, -1.15), (0, 1), gap_m=gap, depth_m=depth, out=out)
    _line_corridor_side(rng, (18.6, 1.15), (-0.9, 1.15), (0, -1), gap_m=gap, depth_m=depth, out=out)
    # north corridor
    _line_corridor_side(rng, (21.15, 1.5), (21.15, 7.8), (-1, 0), gap_m=gap, depth_m=depth, out=out)
    _line_corridor_side(rng, (18.85, 7.8), (18.85, 1.5), (1, 0), gap_m=gap, depth_m=depth, out=out)
    # the room: along its walls and scattered
    _line_corridor_side(rng, (11.1, 13.95), (21.1, 13.95), (0, -1), gap_m=gap, depth_m=depth, out=out)
    _line_corridor_side(rng, (11.05, 8.2), (11.05, 13.8), (1, 0), gap_m=gap, depth_m=depth, out=out)
    _line_corridor_side(rng, (11.2, 8.05), (18.6, 8.05), (0, 1), gap_m=gap, depth_m=depth, out=out)
    _scatter(rng, (11.8, 8.6, 20.6, 13.4), 14, _PATH_XY, out)
    return World(_map("cluttered"), np.vstack(out), _PATH_XY.copy(), "cluttered")


def world_by_name(name: str) -> World:
    """``clean`` or ``cluttered`` (built in code), or a path to a world DXF file."""
    builtin = {"clean": clean_world, "cluttered": cluttered_world}
    if name in builtin:
        return builtin[name]()
    return load_world(name)


# -- DXF ---------------------------------------------------------------------------------------------
def load_world(
    path_dxf: str | os.PathLike[str], *, path_xy: np.ndarray | None = None, map_layers: tuple[str, ...] = (LAYER_WALLS,)
) -> World:
    """A world from a DXF file: layer ``WALLS`` (or ``map_layers``) = map, layers ``OBSTACLES*`` =
    objects absent from the map, an optional polyline on layer ``PATH`` = the path (or ``path_xy``).

    LINE entities, units metres; a LINE's start -> end is the map vector's direction. Polylines on
    the obstacle layers are read as their segments. The map is read by :func:`vecloc.dxf.read_dxf`.
    """
    import ezdxf

    p = Path(path_dxf)
    if not p.is_file():
        raise MapError(f"world file {p} does not exist")
    try:
        doc = ezdxf.readfile(p)
    except (OSError, ezdxf.DXFError) as err:
        raise MapError(f"world file {p} is not a readable DXF file: {err}") from err
    walls: list[list[float]] = []
    obstacles: list[list[float]] = []
    path: list[tuple[float, float]] = []
    for e in doc.modelspace():
        layer = e.dxf.layer.upper()
        kind = e.dxftype()
        segs: list[list[float]] = []
        if kind == "LINE":
            segs = [[e.dxf.start.x, e.dxf.start.y, e.dxf.end.x, e.dxf.end.y]]
        elif kind == "LWPOLYLINE":
            pts = [(float(x), float(y)) for x, y, *_ in e.get_points()]
            if layer == LAYER_PATH:
                path = pts
                continue
            if e.closed:
                pts = [*pts, pts[0]]
            segs = [[*a, *b] for a, b in itertools.pairwise(pts)]
        if layer in {m.upper() for m in map_layers}:
            walls += segs
        elif layer.startswith(LAYER_OBSTACLES):
            obstacles += segs
    if not walls:
        raise MapError(f"world file {p} has no LINE entities on layer(s) {', '.join(map_layers)}")
    if path_xy is None:
        if len(path) < 2:
            raise MapError(f"world file {p} has no path (a polyline on layer {LAYER_PATH}); give one")
        path_xy = np.asarray(path)
    try:  # the project's DXF reader (units, blocks, polylines) when it is installed
        from vecloc.dxf import read_dxf
    except ImportError:
        read_dxf = None
    if read_dxf is not None:
        vm = read_dxf(p, layers=list(map_layers))
    else:
        vm = VectorMap.from_segments(
            np.asarray(walls), layer_names=(LAYER_WALLS,), meta={"source": str(p), "units": "m"}, drop_invalid=True
        )
    return World(vm, np.asarray(obstacles, float).reshape(-1, 4), np.asarray(path_xy, float), p.stem)


def save_world_dxf(world: World, path_dxf: str | os.PathLike[str]) -> None:
    """Write a world as DXF (R2010, metres): map LINEs on ``WALLS``, obstacle LINEs on ``OBSTACLES``,
    the path as a polyline on ``PATH``. Byte-for-byte the same file for the same world."""
    import ezdxf
    from ezdxf import units

    ezdxf.options.write_fixed_meta_data_for_testing = True
    try:
        doc = ezdxf.new("R2010")
        doc.units = units.M
        doc.header["$INSUNITS"] = units.M
        doc.layers.add(LAYER_WALLS, color=7)
        doc.layers.add(LAYER_OBSTACLES, color=1)
        doc.layers.add(LAYER_PATH, color=3)
        msp = doc.modelspace()
        for x1, y1, x2, y2 in world.map.segments.tolist():
            msp.add_line((x1, y1), (x2, y2), dxfattribs={"layer": LAYER_WALLS})
        for x1, y1, x2, y2 in world.obstacles_xy.tolist():
            msp.add_line((x1, y1), (x2, y2), dxfattribs={"layer": LAYER_OBSTACLES})
        msp.add_lwpolyline(world.path_xy.tolist(), dxfattribs={"layer": LAYER_PATH})
        doc.saveas(Path(path_dxf))
    finally:
        ezdxf.options.write_fixed_meta_data_for_testing = False
