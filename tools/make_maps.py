"""Draw the project's built-in maps as DXF: ``maps/corridor.dxf`` and ``maps/office.dxf``.

Deterministic: running it again gives the same bytes (fixed pseudo-random draws, fixed DXF meta
data). Units: metres (``$INSUNITS`` = 6). Every vector has the free space on its left (paper
Sec. 2.1): a LINE runs from start to end in the vector's direction; a closed outline runs
counter-clockwise around a room and clockwise around furniture and pillars.

- ``corridor.dxf``, like the paper's real run (Sec. 4): a 2 m wide corridor whose centre line is
  135 m long with two corners, 41 doors (recesses 0.20-0.30 m deep; about a third closed, drawn
  flush with the wall on layer ``DOORS``) and three glass sections (layer ``GLASS``); walls on
  ``WALLS``. Start pose and centre-line waypoints: :data:`CORRIDOR_START_POSE`, :data:`CORRIDOR_PATH_XY`.
- ``office.dxf``, a cluttered office like the paper's Fig. 4: the room outline on ``WALLS``,
  desks, cabinets, chairs and pillars as closed outlines on ``FURNITURE``. Start pose:
  :data:`OFFICE_START_POSE`.

    python tools/make_maps.py [--out-dir maps] [--check]

``--check`` also simulates one LMS200 scan (361 beams over 180 deg, 8 m) at each start pose and
prints how many vectors the core's extraction finds in it.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import ezdxf
import numpy as np

CORRIDOR_WIDTH_M = 2.0
#: centre line of the corridor [m]: east 60 m, corner, north 30 m, corner, west 45 m = 135 m
CORRIDOR_PATH_XY = ((0.0, 0.0), (60.0, 0.0), (60.0, 30.0), (15.0, 30.0))
#: where a trial starts: x [m], y [m], theta [rad] (on the centre line, 1 m from the west end wall, facing east)
CORRIDOR_START_POSE = (0.0, 0.0, 0.0)
N_DOORS = 41

OFFICE_SIZE_M = (10.0, 7.5)
#: where the office scan is taken: x [m], y [m], theta [rad] (facing north, into the clutter)
OFFICE_START_POSE = (5.0, 2.5, math.pi / 2)
#: clutter in front of the office start pose: count, distances [m] (in turn), width [m]
OFFICE_CLUTTER = (25, (2.5, 3.0), 0.2)


@dataclass(frozen=True)
class Door:
    """A door in a wall run: opens ``s_m`` from the run's start, ``width_m`` wide. An open door
    is a recess ``depth_m`` deep behind the wall line; a closed one is flush with it."""

    s_m: float
    width_m: float
    depth_m: float
    closed: bool


def _r(v: float) -> float:
    return round(float(v), 3)  # millimetres: clean numbers in the file


def _run_pieces(p0, p1, doors: list[Door], glass: list[tuple[float, float]]) -> list[tuple[tuple, str]]:
    """Directed pieces ``((x1, y1, x2, y2), layer)`` of one straight wall run p0 -> p1.

    Free space is on the left of p0 -> p1; recesses go to the right (into the wall side), and are
    traversed so that their free side faces the recess too.
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    length = float(np.linalg.norm(p1 - p0))
    u = (p1 - p0) / length
    right = np.array([u[1], -u[0]])
    events = [(d.s_m, d.s_m + d.width_m, "door", d) for d in doors] + [(a, b, "glass", None) for a, b in glass]
    events.sort(key=lambda e: e[0])
    out: list[tuple[tuple, str]] = []
    s = 0.0

    def seg(a, b, layer):
        out.append(((_r(a[0]), _r(a[1]), _r(b[0]), _r(b[1])), layer))

    for a_s, b_s, kind, door in events:
        if a_s < s + 0.3 or b_s > length - 0.3:
            raise ValueError(f"wall run {p0} -> {p1}: features overlap or touch a corner at s = {a_s:.2f} m")
        a, b = p0 + a_s * u, p0 + b_s * u
        seg(p0 + s * u, a, "WALLS")
        if kind == "glass":
            seg(a, b, "GLASS")
        elif door.closed:
            seg(a, b, "DOORS")
        else:
            deep_a, deep_b = a + door.depth_m * right, b + door.depth_m * right
            seg(a, deep_a, "WALLS")
            seg(deep_a, deep_b, "WALLS")
            seg(deep_b, b, "WALLS")
        s = b_s
    seg(p0 + s * u, p1, "WALLS")
    return out


def corridor_pieces() -> list[tuple[tuple, str]]:
    """The corridor as directed pieces, counter-clockwise around its inside (free space on the left)."""
    rng = random.Random(135)  # Mersenne Twister: the same draws on every Python version
    h = CORRIDOR_WIDTH_M / 2
    # the outline, counter-clockwise: (start, end, doors on this run); end walls 1 m beyond the path ends
    runs = [
        ((-1.0, -h), (60.0 + h, -h), 10),  # leg 1, south wall
        ((60.0 + h, -h), (60.0 + h, 30.0 + h), 5),  # leg 2, east wall (outer side of both corners)
        ((60.0 + h, 30.0 + h), (14.0, 30.0 + h), 7),  # leg 3, north wall
        ((14.0, 30.0 + h), (14.0, 30.0 - h), 0),  # end wall of leg 3
        ((14.0, 30.0 - h), (60.0 - h, 30.0 - h), 6),  # leg 3, south wall
        ((60.0 - h, 30.0 - h), (60.0 - h, h), 4),  # leg 2, west wall (inner side)
        ((60.0 - h, h), (-1.0, h), 9),  # leg 1, north wall
        ((-1.0, h), (-1.0, -h), 0),  # end wall of leg 1, behind the start
    ]
    assert sum(n for *_, n in runs) == N_DOORS
    glass_runs = {4: 5.0, 5: 6.0, 6: 7.5}  # run index -> glass length [m], put in the run's widest gap
    pieces: list[tuple[tuple, str]] = []
    for k, (p0, p1, n) in enumerate(runs):
        length = math.dist(p0, p1)
        doors: list[Door] = []
        if n:
            margin = 2.5
            slot = (length - 2 * margin) / n
            for i in range(n):
                width = round(rng.uniform(0.9, 1.1) / 0.05) * 0.05
                depth = round(rng.uniform(0.2, 0.3), 2)
                closed = rng.random() < 0.33
                centre = margin + (i + 0.5) * slot + rng.uniform(-0.25, 0.25) * slot
                doors.append(Door(round(centre - width / 2, 2), width, depth, closed))
        glass: list[tuple[float, float]] = []
        if k in glass_runs:
            edges = [0.0] + [x for d in doors for x in (d.s_m, d.s_m + d.width_m)] + [length]
            gaps = [(edges[i], edges[i + 1]) for i in range(0, len(edges), 2)]
            a, b = max(gaps, key=lambda g: g[1] - g[0])
            g = min(glass_runs[k], b - a - 2.0)
            mid = round((a + b) / 2, 2)
            glass.append((round(mid - g / 2, 2), round(mid + g / 2, 2)))
        pieces += _run_pieces(p0, p1, doors, glass)
    return pieces


def _rect(x0: float, y0: float, w: float, h: float, *, clockwise: bool) -> list[tuple[float, float]]:
    ccw = [(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h)]
    pts = ccw[::-1] if clockwise else ccw
    return [(_r(x), _r(y)) for x, y in pts]


def office_outlines() -> tuple[list[tuple[float, float]], list[list[tuple[float, float]]]]:
    """The office: the room outline (counter-clockwise) and furniture outlines (clockwise)."""
    w, h = OFFICE_SIZE_M
    # room, counter-clockwise from the south-west corner: window niches in the north wall, a
    # pilaster on the south wall and a door recess in the east wall
    room = [
        (0.0, 0.0),
        (4.6, 0.0),
        (4.6, 0.3),  # pilaster, 0.3 m into the room
        (5.2, 0.3),
        (5.2, 0.0),
        (w, 0.0),
        (w, 3.0),
        (w + 0.25, 3.0),  # door recess in the east wall
        (w + 0.25, 4.0),
        (w, 4.0),
        (w, h),
        (7.8, h),
        (7.8, h + 0.25),  # window niches in the north wall
        (6.6, h + 0.25),
        (6.6, h),
        (4.2, h),
        (4.2, h + 0.25),
        (3.0, h + 0.25),
        (3.0, h),
        (0.0, h),
    ]
    cw = {"clockwise": True}
    furniture = [
        _rect(1.6, 4.6, 0.5, 0.5, **cw),  # pillars
        _rect(8.0, 4.6, 0.5, 0.5, **cw),
        # desks behind the robot, along the south wall, and a printer
        _rect(0.6, 0.6, 1.6, 0.8, **cw),
        _rect(7.8, 0.6, 1.6, 0.8, **cw),
        _rect(0.6, 6.3, 0.6, 0.6, **cw),
        # an L-shaped counter in the north-east corner
        _clockwise([(8.6, 6.3), (9.1, 6.3), (9.1, 7.0), (9.95, 7.0), (9.95, 7.45), (8.6, 7.45)]),
    ]
    # cabinets and shelves of staggered depths along the south (behind the robot) and west walls
    furniture += _wall_row((2.6, 0.05), (4.5, 0.05), (0.9, 0.9), (0.45, 0.6))  # west of the pilaster
    furniture += _wall_row((5.3, 0.05), (7.4, 0.05), (0.8, 0.6, 0.6), (0.35, 0.6))  # east of it
    furniture += _wall_row((0.05, 5.8), (0.05, 2.0), (0.8, 0.7, 0.9, 0.8), (0.4, 0.55))
    # the clutter in front of the start pose, like the paper's segmentation test (Fig. 4): small
    # upright boards (0.2 m x 0.05 m: chair backs, screens, boxes on edge) at 2.5 m and 3 m in turn,
    # each facing the scanner, with gaps through which the room behind is seen
    x0, y0, th0 = OFFICE_START_POSE
    n, dists_m, width_m = OFFICE_CLUTTER
    for k in range(n):
        bearing = th0 + math.radians(-86.0 + 172.0 * k / (n - 1))
        dist = dists_m[k % len(dists_m)]
        cx, cy = x0 + dist * math.cos(bearing), y0 + dist * math.sin(bearing)
        furniture.append(_box(cx, cy, 0.05, width_m, bearing))
    return room, furniture


def _box(cx: float, cy: float, w: float, d: float, angle_rad: float) -> list[tuple[float, float]]:
    """A w x d box centred at (cx, cy), turned by angle_rad, clockwise."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    pts = [
        (cx + c * x - s * y, cy + s * x + c * y)
        for x, y in ((-w / 2, -d / 2), (w / 2, -d / 2), (w / 2, d / 2), (-w / 2, d / 2))
    ]
    return _clockwise(pts)


def _wall_row(p0, p1, widths_m, depths_m) -> list[list[tuple[float, float]]]:
    """Boxes along a wall from p0 to p1 (the wall on the right of p0 -> p1, the room on the left):
    widths along the wall, depths into the room taken in turn, 5 cm apart."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    n = np.array([-u[1], u[0]])  # into the room
    out, s = [], 0.0
    for k, width in enumerate(widths_m):
        depth = depths_m[k % len(depths_m)]
        a = p0 + s * u
        corners = [a, a + width * u, a + width * u + depth * n, a + depth * n]
        out.append(_clockwise(corners))
        s += width + 0.05
    if s - 0.05 > np.linalg.norm(p1 - p0) + 1e-9:
        raise ValueError(f"wall row {tuple(p0)} -> {tuple(p1)} is {s - 0.05:.2f} m long, more than the wall")
    return out


def _signed_area(pts) -> float:
    p = np.asarray(pts, float)
    q = np.roll(p, -1, axis=0)
    return 0.5 * float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]))


def _clockwise(pts) -> list[tuple[float, float]]:
    out = [(_r(x), _r(y)) for x, y in pts]
    return out[::-1] if _signed_area(out) > 0 else out


# -- DXF ---------------------------------------------------------------------------------------
def _new_doc(layers: dict[str, int]):
    doc = ezdxf.new("R2010")
    doc.units = ezdxf.units.M
    doc.header["$INSUNITS"] = ezdxf.units.M
    doc.header["$MEASUREMENT"] = 1
    for name, color in layers.items():
        doc.layers.add(name, color=color)
    return doc


@contextmanager
def _fixed_meta_data():
    """No time stamps or random ids in the DXF (creation marker included): the same bytes every run."""
    ezdxf.options.write_fixed_meta_data_for_testing = True
    try:
        yield
    finally:
        ezdxf.options.write_fixed_meta_data_for_testing = False


def write_corridor(path: Path) -> list[tuple[tuple, str]]:
    pieces = corridor_pieces()
    with _fixed_meta_data():
        doc = _new_doc({"WALLS": 7, "DOORS": 3, "GLASS": 5})
        msp = doc.modelspace()
        for (x1, y1, x2, y2), layer in pieces:
            msp.add_line((x1, y1), (x2, y2), dxfattribs={"layer": layer})
        doc.saveas(path)
    return pieces


def write_office(path: Path):
    room, furniture = office_outlines()
    with _fixed_meta_data():
        doc = _new_doc({"WALLS": 7, "FURNITURE": 30})
        msp = doc.modelspace()
        msp.add_lwpolyline(room, close=True, dxfattribs={"layer": "WALLS"})
        for outline in furniture:
            msp.add_lwpolyline(outline, close=True, dxfattribs={"layer": "FURNITURE"})
        doc.saveas(path)
    return room, furniture


def _extracted_at(path: Path, pose) -> tuple[int, int]:
    """(map vectors, vectors extracted from one simulated LMS200 scan at ``pose``)."""
    from vecloc.dxf import read_dxf
    from vecloc.extraction import extract_vectors
    from vecloc.sim.raycast import raycast

    vm = read_dxf(path)
    angles = np.deg2rad(np.arange(361) * 0.5 - 90.0)
    ranges, _ = raycast(pose, angles, vm.segments, 8.0)
    ok = np.isfinite(ranges)
    pts = np.stack([ranges[ok] * np.cos(angles[ok]), ranges[ok] * np.sin(angles[ok])], axis=1)
    return len(vm), len(extract_vectors(pts))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", type=Path, default=Path(__file__).resolve().parent.parent / "maps")
    ap.add_argument("--check", action="store_true", help="simulate one scan at each start pose and count vectors")
    args = ap.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    corridor = args.out_dir / "corridor.dxf"
    pieces = write_corridor(corridor)
    layers = {name: sum(1 for _, layer in pieces if layer == name) for name in ("WALLS", "DOORS", "GLASS")}
    print(f"{corridor}: {len(pieces)} LINEs {layers}, path {CORRIDOR_PATH_XY}, start {CORRIDOR_START_POSE}")
    office = args.out_dir / "office.dxf"
    room, furniture = write_office(office)
    n_furn = sum(len(f) for f in furniture)
    print(f"{office}: room outline {len(room)} vectors, {len(furniture)} furniture outlines ({n_furn} vectors)")
    if args.check:
        for path, pose in ((corridor, CORRIDOR_START_POSE), (office, OFFICE_START_POSE)):
            n_map, n_scan = _extracted_at(path, pose)
            print(f"{path.name}: {n_map} map vectors; one scan at {pose} gives {n_scan} extracted vectors")
    return 0


if __name__ == "__main__":
    if os.environ.get("PYTHONHASHSEED") != "0":
        # ezdxf orders a few DXF objects by hash: a fixed hash seed makes the bytes repeatable
        os.execve(sys.executable, [sys.executable, *sys.argv], {**os.environ, "PYTHONHASHSEED": "0"})
    raise SystemExit(main())
