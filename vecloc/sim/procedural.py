"""Procedural floor plans for the wide simulated suite: offices, long corridors, halls, open plans.

:func:`generate_world` builds a :class:`~vecloc.sim.worlds.World` from a kind, a seed and a target
obstacle ratio; the same ``(kind, seed)`` is the same floor plan and path at every ratio.

- ``office``: a corridor with rooms off both sides and a second corridor branching from its end,
  open doors and closed ones (shallow recesses); the path visits two rooms.
- ``corridor``: one long corridor (30-80 m) with a door or a niche every 8-20 m and a short dead-end
  branch, so that for long stretches only its two parallel walls are in range.
- ``hall``: a large hall (up to about 45 m x 38 m) with a grid of square or round pillars 5-8 m
  apart, door niches in its walls, few walls in range.
- ``openplan``: an open-plan floor with desk blocks, cabinets and partitions on a grid of aisles,
  and meeting rooms along one side; the path starts in a meeting room.

A plan is drawn on a 5 cm grid: free space is carved out of solid (corridors, rooms, doors,
recesses) and solid put back (pillars, blocks, partitions). The map is the outline of the free
space, one vector per straight stretch, each directed with free space on its left (outer walls
counter-clockwise, pillars and blocks clockwise, as in :mod:`vecloc.sim.worlds`); round pillars
are 16-gons. The world is then turned by a random angle so that no plan is aligned with the axes.

The path keeps ``MIN_CLEARANCE_M + 0.1`` from the map and ``MIN_CLEARANCE_M + 0.05`` from every
obstacle, both along its polyline and along the curve the simulator drives with
:func:`suite_config` (corner arcs of 0.65 m, turn rate limit 90 deg/s). Every path has 90 deg
corners and a reversal, a 180 deg turn in place (the office path has one in each room it visits);
halls and open plans also have 45 deg and other corners.

Obstacles (boxes, cabinets, chairs, bins, people, tables: objects absent from the map) are placed
one after the other near points drawn evenly along the path (against the wall a ray from the point
hits, within 7 m, or free-standing on the ray within 4 m), not overlapping; the world keeps
the shortest prefix of that order whose obstacle ratio, measured with
:func:`measure_obstacle_ratio` (:func:`~vecloc.sim.simulate.simulate_run`'s own measure on a
coarse run), is nearest the target.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from vecloc.errors import MapError
from vecloc.sim.raycast import raycast
from vecloc.sim.simulate import SimConfig, _pose_on, _smooth_path, simulate_run
from vecloc.sim.worlds import LAYER_WALLS, MIN_CLEARANCE_M, World, circle_xy, rect_xy
from vecloc.vmap import VectorMap

__all__ = [
    "KINDS",
    "MAP_CLEARANCE_M",
    "MAX_TURN_RATE_RADPS",
    "OBSTACLE_CLEARANCE_M",
    "PATH_TURN_RADIUS_M",
    "generate_world",
    "measure_obstacle_ratio",
    "path_samples_xy",
    "suite_config",
]

KINDS = ("office", "corridor", "hall", "openplan")

#: grid cell [m]
RES_M = 0.05
#: wall thickness between rooms [m]
WALL_M = 0.2
#: corner arc radius of the suite's runs: 1 m/s at 90 deg/s needs at least 0.64 m [m]
PATH_TURN_RADIUS_M = 0.65
#: turn rate limit of the suite's runs (arcs and turns in place) [rad/s]
MAX_TURN_RATE_RADPS = math.radians(90.0)
#: smallest distance between the driven path and the map [m]
MAP_CLEARANCE_M = MIN_CLEARANCE_M + 0.1
#: smallest distance between the driven path and an obstacle [m]
OBSTACLE_CLEARANCE_M = MIN_CLEARANCE_M + 0.05
#: the obstacle ratio a world must reach: target minus this at the most (or the generator fails)
RATIO_TOLERANCE = 0.03
_RATIO_DONE = 0.004  # the search stops this close to the target

_KIND_ID = {k: i for i, k in enumerate(KINDS)}
_SAMPLE_STEP_M = 0.05
_NEAR_WALL_M = 7.0  # obstacles against walls: within this distance of the path [m]
_NEAR_FREE_M = 4.0  # free-standing obstacles: within this distance of the path [m]


def suite_config(**overrides) -> SimConfig:
    """The :class:`SimConfig` the generated paths are built for (corner radius, turn rate limit);
    ``overrides`` set any other field (speed, scan period, noise, seed)."""
    return SimConfig(**{"turn_radius_m": PATH_TURN_RADIUS_M, "max_turn_rate_radps": MAX_TURN_RATE_RADPS, **overrides})


def path_samples_xy(path_xy: np.ndarray, *, step_m: float = _SAMPLE_STEP_M) -> np.ndarray:
    """(N, 2) points every ``step_m`` along the waypoint polyline and along the curve that
    :func:`suite_config` drives (corners rounded with ``PATH_TURN_RADIUS_M``)."""
    p = np.asarray(path_xy, float)
    out = [p]
    for a, b in itertools.pairwise(p):
        n = max(math.ceil(np.hypot(*(b - a)) / step_m), 1)
        out.append(a + (b - a) * (np.arange(n)[:, None] / n))
    pieces = _smooth_path(p, PATH_TURN_RADIUS_M, in_place_turns=True)
    total = pieces[-1].s0 + pieces[-1].length
    s = np.linspace(0.0, total, max(int(total / step_m), 1) + 1)
    out.append(np.array([_pose_on(pieces, float(v))[:2] for v in s]))
    return np.vstack(out)


def measure_obstacle_ratio(world: World, *, step_m: float = 0.15) -> float:
    """The share of returns on obstacles along the world's path, as :func:`simulate_run` measures
    it, from a noise-free run of 1 deg scans every ``step_m`` along the path."""
    cfg = suite_config(
        speed_mps=0.3, scan_period_s=step_m / 0.3, angular_res_deg=1.0, range_noise_m=0.0, dropout_prob=0.0
    )
    return simulate_run(world, cfg).obstacle_ratio


# -- the grid ----------------------------------------------------------------------------------------
def _r(rng: np.random.Generator, lo: float, hi: float, step: float = RES_M) -> float:
    """A uniform draw in [lo, hi] rounded to ``step``."""
    return round(float(rng.uniform(lo, hi)) / step) * step


class _Plan:
    """A floor plan being drawn: the free-space grid, round pillars and the path's waypoints."""

    def __init__(self, xmin: float, ymin: float, xmax: float, ymax: float) -> None:
        self.x0 = math.floor(xmin / RES_M) * RES_M - 1.0
        self.y0 = math.floor(ymin / RES_M) * RES_M - 1.0
        nx = math.ceil((xmax - self.x0 + 1.0) / RES_M)
        ny = math.ceil((ymax - self.y0 + 1.0) / RES_M)
        self.free = np.zeros((ny, nx), bool)
        self.round_pillars: list[tuple[float, float, float]] = []
        self.path: list[tuple[float, float]] = []

    def rect(self, xa: float, ya: float, xb: float, yb: float, *, free: bool = True) -> None:
        """Set the cells of the rectangle with corners (xa, ya), (xb, yb) free (or solid)."""
        i0, i1 = sorted((round((xa - self.x0) / RES_M), round((xb - self.x0) / RES_M)))
        j0, j1 = sorted((round((ya - self.y0) / RES_M), round((yb - self.y0) / RES_M)))
        self.free[max(j0, 0) : max(j1, 0), max(i0, 0) : max(i1, 0)] = free

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        ny, nx = self.free.shape
        return self.x0 + RES_M * (np.arange(nx) + 0.5), self.y0 + RES_M * (np.arange(ny) + 0.5)

    def open_mask(self) -> np.ndarray:
        """Free cells outside the round pillars."""
        mask = self.free.copy()
        xc, yc = self.centres()
        for cx, cy, r in self.round_pillars:
            i0, i1 = np.searchsorted(xc, [cx - r - RES_M, cx + r + RES_M])
            j0, j1 = np.searchsorted(yc, [cy - r - RES_M, cy + r + RES_M])
            gx, gy = np.meshgrid(xc[i0:i1], yc[j0:j1])
            mask[j0:j1, i0:i1] &= np.hypot(gx - cx, gy - cy) > r
        return mask


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row, first and past-the-last column of each run of True cells along the rows of ``mask``."""
    d = np.diff(np.pad(mask, ((0, 0), (1, 1))).astype(np.int8), axis=1)
    r0, c0 = np.nonzero(d == 1)
    _, c1 = np.nonzero(d == -1)
    return r0, c0, c1


def _outline(free: np.ndarray, x0: float, y0: float) -> np.ndarray:
    """(M, 4) segments between free and solid cells, free space on each segment's left, one
    segment per straight run (the grid is surrounded by solid)."""
    f = np.pad(free, 1)
    ox, oy = x0 - RES_M, y0 - RES_M
    out = []
    below, above = f[:-1, :], f[1:, :]  # boundary r lies between rows r and r + 1, at y = oy + (r + 1) res
    for mask, forward in ((above & ~below, True), (below & ~above, False)):
        r, c0, c1 = _runs(mask)
        y = oy + (r + 1) * RES_M
        xa, xb = ox + c0 * RES_M, ox + c1 * RES_M
        out.append(np.column_stack([xa, y, xb, y] if forward else [xb, y, xa, y]))
    west, east = f[:, :-1], f[:, 1:]  # boundary c lies between columns c and c + 1, at x = ox + (c + 1) res
    for mask, north in ((west & ~east, True), (east & ~west, False)):
        c, r0, r1 = _runs(mask.T)
        x = ox + (c + 1) * RES_M
        ya, yb = oy + r0 * RES_M, oy + r1 * RES_M
        out.append(np.column_stack([x, ya, x, yb] if north else [x, yb, x, ya]))
    return np.vstack(out)


# -- rooms and doors ----------------------------------------------------------------------------------
@dataclass
class _Room:
    along: tuple[float, float]  # extent along the corridor wall [m]
    across: tuple[float, float]  # extent away from it [m]
    door: float  # door centre along the wall [m]
    open: bool


def _door(plan: _Plan, axis: str, c: float, width: float, face: float, depth: float) -> None:
    """Carve a door opening (or recess) of ``width`` centred at ``c`` along the wall whose
    corridor face is at ``face``, ``depth`` into the wall (signed: towards the room)."""
    a, b = c - width / 2, c + width / 2
    if axis == "x":
        plan.rect(a, face, b, face + depth)
    else:
        plan.rect(face, a, face + depth, b)


def _room_row(
    plan: _Plan, rng: np.random.Generator, *, axis: str, a0: float, a1: float, face: float, side: int, depth: float
) -> list[_Room]:
    """Rooms side by side along a corridor wall from ``a0`` to ``a1`` (along ``axis``), the wall's
    corridor face at ``face`` and the rooms on ``side`` (+1: towards +y or +x). Each has a door:
    open (0.9-1.3 m) or closed (a 0.9 m recess 0.1 m deep)."""
    rooms = []
    a = a0
    while a1 - a >= 2.5:
        w = _r(rng, 3.0, 5.5, 0.1)
        if a + w > a1 - 2.5:
            w = a1 - a
        n0, n1 = face + side * WALL_M, face + side * (WALL_M + depth)
        if axis == "x":
            plan.rect(a, n0, a + w, n1)
        else:
            plan.rect(n0, a, n1, a + w)
        is_open = bool(rng.random() < 0.65)
        dw = _r(rng, 0.9, 1.3) if is_open else 0.9
        c = _r(rng, a + 0.3 + 0.65, a + w - 0.3 - 0.65)
        _door(plan, axis, c, dw, face, side * (WALL_M if is_open else 0.1))
        rooms.append(_Room((a, a + w), (min(n0, n1), max(n0, n1)), c, is_open))
        a += w + WALL_M
    return rooms


def _visit(plan: _Plan, room: _Room, axis: str, face: float, side: int) -> tuple[float, float]:
    """Open the room's door 1.2 m wide (the path goes through it); the room's centre on the
    door's line."""
    _door(plan, axis, room.door, 1.2, face, side * WALL_M)
    mid = 0.5 * (room.across[0] + room.across[1])
    return (room.door, mid) if axis == "x" else (mid, room.door)


# -- the kinds ----------------------------------------------------------------------------------------
def _office(rng: np.random.Generator) -> _Plan:
    w1, l1 = _r(rng, 1.8, 2.4, 0.1), _r(rng, 15.0, 22.0, 0.5)
    w2, l2 = _r(rng, 1.8, 2.4, 0.1), _r(rng, 6.5, 10.0, 0.5)
    ds, dn, de, dw = (_r(rng, 3.5, 5.0, 0.1) for _ in range(4))
    t = WALL_M
    plan = _Plan(-1.0, -w1 / 2 - t - ds - 1.0, l1 + t + de + 1.0, w1 / 2 + l2 + 1.0)
    plan.rect(0.0, -w1 / 2, l1, w1 / 2)  # corridor A, east from x = 0
    plan.rect(l1 - w2, 0.0, l1, w1 / 2 + l2)  # corridor B, north from A's east end
    south = _room_row(plan, rng, axis="x", a0=0.0, a1=l1, face=-w1 / 2, side=-1, depth=ds)
    _room_row(plan, rng, axis="x", a0=0.0, a1=l1 - w2 - t, face=w1 / 2, side=1, depth=dn)
    east = _room_row(plan, rng, axis="y", a0=w1 / 2, a1=w1 / 2 + l2, face=l1, side=1, depth=de)
    _room_row(plan, rng, axis="y", a0=w1 / 2 + t + dn + t, a1=w1 / 2 + l2, face=l1 - w2, side=-1, depth=dw)
    xb = l1 - w2 / 2  # corridor B's middle
    s_ok = [r for r in south if 3.0 <= r.door <= xb - 2.0]
    e_ok = [r for r in east if w1 / 2 + 1.5 <= r.door <= w1 / 2 + l2 - 2.0]
    if not s_ok or not e_ok:
        raise _Retry
    r1, r2 = s_ok[rng.integers(len(s_ok))], e_ok[rng.integers(len(e_ok))]
    x1, y1 = _visit(plan, r1, "x", -w1 / 2, -1)
    x2, y2 = _visit(plan, r2, "y", l1, 1)
    plan.path = [(1.0, 0.0), (x1, 0.0), (x1, y1), (x1, 0.0), (xb, 0.0), (xb, y2), (x2, y2), (xb, y2)]
    plan.path.append((xb, w1 / 2 + l2 - 1.0))
    return plan


def _corridor(rng: np.random.Generator) -> _Plan:
    length, w, lb = _r(rng, 30.0, 80.0, 1.0), _r(rng, 1.6, 2.2, 0.1), _r(rng, 4.0, 6.0, 0.5)
    t = WALL_M
    plan = _Plan(-1.0, -w / 2 - t - 4.0, length + 1.0, w / 2 + lb + 4.0)
    plan.rect(0.0, -w / 2, length, w / 2)
    plan.rect(length - w, 0.0, length, w / 2 + lb)  # the dead-end branch
    x = _r(rng, 4.0, 10.0)
    while x < length - w - 5.0:
        side = 1 if rng.random() < 0.5 else -1
        face = side * w / 2
        u = rng.random()
        if u < 0.45:  # a closed door: a shallow recess
            _door(plan, "x", x, 0.9, face, side * _r(rng, 0.05, 0.15))
        elif u < 0.8:  # an open door into a small room
            rw, rd = _r(rng, 2.5, 3.5, 0.1), _r(rng, 2.5, 3.5, 0.1)
            a = x - _r(rng, 0.6, rw - 0.6)
            plan.rect(a, face + side * t, a + rw, face + side * (t + rd))
            _door(plan, "x", x, 0.9, face, side * t)
        else:  # a niche (a lift lobby, a cupboard)
            _door(plan, "x", x, _r(rng, 1.5, 3.0, 0.1), face, side * _r(rng, 0.3, 0.6))
        x += _r(rng, 8.0, 20.0, 0.5)
    xb = length - w / 2
    plan.path = [(1.0, 0.0), (xb, 0.0), (xb, w / 2 + lb - 0.9), (xb, w / 2 + 0.3)]
    return plan


_MOVES = [(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]
_MOVES += [(a * i, b * j) for a, b in ((2, 1), (1, 2)) for i in (1, -1) for j in (1, -1)]


def _lattice_walk(
    rng: np.random.Generator,
    plan: _Plan,
    nodes_xy,
    n_i: int,
    n_j: int,
    start: tuple[int, int],
    length_m: float,
    clearance_m: float,
) -> list[tuple[float, float]]:
    """A random walk over the lattice nodes ``nodes_xy(i, j)``: legs clear of solid by
    ``clearance_m``, no leg driven twice, turns of at most 135 deg, and one reversal half way."""
    dist = ndimage.distance_transform_edt(plan.open_mask()) * RES_M
    xc, yc = plan.centres()

    def clear(a, b) -> bool:
        a, b = np.asarray(a), np.asarray(b)
        n = max(int(np.hypot(*(b - a)) / 0.1), 1)
        p = a + (b - a) * (np.arange(n + 1)[:, None] / n)
        i = np.clip(np.searchsorted(xc, p[:, 0]), 0, len(xc) - 1)
        j = np.clip(np.searchsorted(yc, p[:, 1]), 0, len(yc) - 1)
        return bool((dist[j, i] >= clearance_m).all())

    cur, heading = start, None
    nodes = [cur]
    used: set[frozenset] = set()
    total, reversed_ = 0.0, False
    for _ in range(400):
        if total >= length_m:
            break
        if not reversed_ and total >= 0.5 * length_m and heading is not None:
            prev = nodes[-2]
            nodes.append(prev)
            total += float(np.hypot(*np.subtract(nodes_xy(*prev), nodes_xy(*cur))))
            heading = math.atan2(*np.subtract(nodes_xy(*prev), nodes_xy(*cur))[::-1])
            cur, reversed_ = prev, True
            continue
        cands, weights = [], []
        for di, dj in _MOVES:
            nb = (cur[0] + di, cur[1] + dj)
            if not (0 <= nb[0] <= n_i and 0 <= nb[1] <= n_j) or frozenset((cur, nb)) in used:
                continue
            d = np.subtract(nodes_xy(*nb), nodes_xy(*cur))
            h = math.atan2(d[1], d[0])
            turn = (
                0.0 if heading is None else abs(math.degrees(math.atan2(math.sin(h - heading), math.cos(h - heading))))
            )
            if turn > 135.5 or not clear(nodes_xy(*cur), nodes_xy(*nb)):
                continue
            cands.append((nb, h, float(np.hypot(*d))))
            weights.append(4.0 if turn < 1 else 2.0 if abs(turn - 90) < 1 else 1.0 if abs(turn - 45) < 1 else 0.6)
        if not cands:
            break
        k = rng.choice(len(cands), p=np.asarray(weights) / sum(weights))
        nb, heading, leg = cands[k]
        used.add(frozenset((cur, nb)))
        nodes.append(nb)
        total += leg
        cur = nb
    if not reversed_ or total < 0.6 * length_m:
        raise _Retry
    return [(float(nodes_xy(*n)[0]), float(nodes_xy(*n)[1])) for n in nodes]


def _niches(
    plan: _Plan, rng: np.random.Generator, box: tuple[float, float, float, float], n: int, sides=(0, 1, 2, 3)
) -> None:
    """``n`` door niches (0.9-2 m wide, 0.1-0.3 m deep) in the walls of the rectangle ``box``
    (sides 0 south, 1 north, 2 west, 3 east)."""
    x0, y0, x1, y1 = box
    for _ in range(n):
        side = int(sides[rng.integers(len(sides))])
        w, d = _r(rng, 0.9, 2.0, 0.1), _r(rng, 0.1, 0.3)
        if side in (0, 1):  # south, north
            c = _r(rng, x0 + 1.0 + w / 2, x1 - 1.0 - w / 2)
            _door(plan, "x", c, w, y0 if side == 0 else y1, -d if side == 0 else d)
        else:  # west, east
            c = _r(rng, y0 + 1.0 + w / 2, y1 - 1.0 - w / 2)
            _door(plan, "y", c, w, x0 if side == 2 else x1, -d if side == 2 else d)


def _hall(rng: np.random.Generator) -> _Plan:
    px, py = _r(rng, 5.0, 8.0, 0.1), _r(rng, 5.0, 8.0, 0.1)
    ni, nj = int(rng.integers(3, 6)), int(rng.integers(2, 5))
    m = _r(rng, 1.5, 3.0, 0.1)
    box = (-m, -m, ni * px + m, nj * py + m)
    plan = _Plan(box[0] - 1.0, box[1] - 1.0, box[2] + 1.0, box[3] + 1.0)
    plan.rect(*box)
    _niches(plan, rng, box, int(rng.integers(3, 7)))
    round_ = bool(rng.random() < 0.5)
    size = _r(rng, 0.2, 0.4) if round_ else _r(rng, 0.4, 0.8, 0.1)
    for i in range(ni):
        for j in range(nj):
            if rng.random() < 0.15:
                continue
            cx, cy = (i + 0.5) * px, (j + 0.5) * py
            if round_:
                plan.round_pillars.append((cx, cy, size))
            else:
                plan.rect(cx - size / 2, cy - size / 2, cx + size / 2, cy + size / 2, free=False)
    start = (int(rng.integers(ni + 1)), 0)
    plan.path = _lattice_walk(rng, plan, lambda i, j: (i * px, j * py), ni, nj, start, _r(rng, 30.0, 40.0, 1.0), 0.9)
    return plan


def _openplan(rng: np.random.Generator) -> _Plan:
    px, py, aisle = _r(rng, 4.2, 5.6, 0.1), _r(rng, 3.4, 4.4, 0.1), _r(rng, 1.8, 2.2, 0.1)
    ni, nj = int(rng.integers(3, 6)), int(rng.integers(3, 5))
    m = _r(rng, 1.0, 1.6, 0.1)
    depth = _r(rng, 3.0, 4.5, 0.1)
    box = (-m, -m, ni * px + m, nj * py + m)
    plan = _Plan(box[0] - 1.0, box[1] - 1.0, box[2] + 1.0, box[3] + WALL_M + depth + 1.0)
    plan.rect(*box)
    _niches(plan, rng, box, int(rng.integers(2, 5)), sides=(0, 2, 3))
    bw, bh = px - aisle, py - aisle
    for i in range(ni):
        for j in range(nj):
            cx, cy = (i + 0.5) * px, (j + 0.5) * py
            u = rng.random()
            if u < 0.55:  # a desk block
                plan.rect(cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2, free=False)
            elif u < 0.75:  # a partition, 0.1 m thick
                if rng.random() < 0.5:
                    plan.rect(cx - bw / 2, cy - 0.05, cx + bw / 2, cy + 0.05, free=False)
                else:
                    plan.rect(cx - 0.05, cy - bh / 2, cx + 0.05, cy + bh / 2, free=False)
            elif u < 0.85:  # a row of cabinets
                plan.rect(cx - bw / 2, cy - 0.3, cx + bw / 2, cy + 0.3, free=False)
    rooms = _room_row(plan, rng, axis="x", a0=box[0], a1=box[2], face=box[3], side=1, depth=depth)
    doors = [(i, r) for i in range(1, ni) for r in rooms if r.along[0] + 1.0 <= i * px <= r.along[1] - 1.0]
    if not doors:
        raise _Retry
    i, room = doors[rng.integers(len(doors))]
    room.door = i * px
    xd, yd = _visit(plan, room, "x", box[3], 1)
    walk = _lattice_walk(
        rng, plan, lambda a, b: (a * px, b * py), ni, nj, (i, nj), _r(rng, 30.0, 40.0, 1.0), aisle / 2 - 0.1
    )
    plan.path = [(xd, yd), *walk]
    return plan


class _Retry(Exception):
    """This draw of a plan does not work out (no room to visit, a walk that ends early)."""


_BUILDERS = {"office": _office, "corridor": _corridor, "hall": _hall, "openplan": _openplan}


# -- the layout (plan + map + path), shared by every obstacle ratio ----------------------------------
@dataclass(frozen=True, eq=False)
class _Layout:
    plan: _Plan
    segments: np.ndarray  # (M, 4) map, plan frame
    path: np.ndarray  # (P, 2) waypoints, plan frame
    samples: np.ndarray  # (N, 2) points along the path
    angle_rad: float  # the world is the plan turned by this
    open_mask: np.ndarray = field(repr=False)
    dist_path_m: np.ndarray = field(repr=False)  # per cell: distance to the path [m]


def _polygon_cw(cx: float, cy: float, r: float, n: int = 16) -> np.ndarray:
    """(n, 4) segments of a round pillar, clockwise (free space outside, on the left)."""
    seg = circle_xy(cx, cy, r, n)[::-1]
    return seg[:, [2, 3, 0, 1]]


def _seg_dist(points: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """(N,) distance of each point to the nearest of the segments (M, 4)."""
    a, e = seg[:, :2], seg[:, 2:] - seg[:, :2]
    ll = np.maximum((e * e).sum(1), 1e-18)
    best = np.full(points.shape[0], np.inf)
    for k in range(0, seg.shape[0], 256):
        ak, ek, lk = a[k : k + 256], e[k : k + 256], ll[k : k + 256]
        d = points[:, None, :] - ak[None]
        u = np.clip((d * ek[None]).sum(-1) / lk, 0.0, 1.0)
        best = np.minimum(best, np.hypot(*(d - u[..., None] * ek[None]).transpose(2, 0, 1)).min(1))
    return best


@functools.lru_cache(maxsize=8)
def _layout(kind: str, seed: int) -> _Layout:
    for attempt in range(50):
        rng = np.random.default_rng((_KIND_ID[kind], int(seed), attempt))
        try:
            plan = _BUILDERS[kind](rng)
        except _Retry:
            continue
        seg = _outline(plan.free, plan.x0, plan.y0)
        if plan.round_pillars:
            seg = np.vstack([seg, *(_polygon_cw(*p) for p in plan.round_pillars)])
        path = np.asarray(plan.path, float)
        samples = path_samples_xy(path)
        if _seg_dist(samples, seg).min() < MAP_CLEARANCE_M:
            continue
        mask = plan.open_mask()
        on_path = np.zeros_like(mask)
        ix = np.clip(((samples[:, 0] - plan.x0) / RES_M).astype(int), 0, mask.shape[1] - 1)
        iy = np.clip(((samples[:, 1] - plan.y0) / RES_M).astype(int), 0, mask.shape[0] - 1)
        on_path[iy, ix] = True
        dist = ndimage.distance_transform_edt(~on_path) * RES_M
        angle = float(rng.uniform(-np.pi, np.pi))
        return _Layout(plan, seg, path, samples, angle, mask, dist)
    raise MapError(f"no {kind} floor plan came out for seed {seed}")


# -- obstacles ------------------------------------------------------------------------------------------
def _shape(rng: np.random.Generator, kind: str) -> tuple[str, float, float]:
    """(outline, length along a wall, depth) [m] of an object: ``rect`` or ``round``."""
    if kind == "box":
        return "rect", float(rng.uniform(0.3, 0.9)), float(rng.uniform(0.3, 0.7))
    if kind == "cabinet":
        return "rect", float(rng.uniform(0.8, 1.8)), float(rng.uniform(0.4, 0.6))
    if kind == "table":
        return "rect", float(rng.uniform(0.8, 1.6)), float(rng.uniform(0.6, 0.9))
    if kind == "chair":
        w = float(rng.uniform(0.42, 0.55))
        return "rect", w, w
    r = float(rng.uniform(0.18, 0.25) if kind == "person" else rng.uniform(0.14, 0.2))
    return "round", 2 * r, 2 * r


_WALL_KINDS = (("box", "cabinet", "chair", "bin", "person"), (0.35, 0.25, 0.15, 0.1, 0.15))
_FREE_KINDS = (("person", "chair", "box", "table", "bin"), (0.35, 0.25, 0.2, 0.1, 0.1))


def _candidate(rng: np.random.Generator, lay: _Layout):
    """One object's segments (K, 4) near a point drawn along the path: against the wall a ray
    from that point hits (60 %) or free-standing on the ray short of the wall; None if neither fits."""
    p = lay.samples[rng.integers(lay.samples.shape[0])]
    a = float(rng.uniform(-np.pi, np.pi))
    r, ids = raycast((p[0], p[1], a), np.zeros(1), lay.segments, _NEAR_WALL_M)
    ray = np.array([math.cos(a), math.sin(a)])
    if rng.random() < 0.6:
        if ids[0] < 0:
            return None
        kind = _WALL_KINDS[0][rng.choice(5, p=_WALL_KINDS[1])]
        outline, length, depth = _shape(rng, kind)
        x1, y1, x2, y2 = lay.segments[ids[0]]
        u = np.array([x2 - x1, y2 - y1]) / math.hypot(x2 - x1, y2 - y1)
        left = np.array([-u[1], u[0]])
        c = p + r[0] * ray + rng.uniform(-0.5, 0.5) * length * u + (rng.uniform(0.02, 0.06) + depth / 2) * left
        ang = math.atan2(u[1], u[0]) + rng.uniform(-0.06, 0.06)
    else:
        kind = _FREE_KINDS[0][rng.choice(5, p=_FREE_KINDS[1])]
        outline, length, depth = _shape(rng, kind)
        reach = min(float(r[0]), _NEAR_FREE_M) - 0.3 - max(length, depth) / 2
        near = OBSTACLE_CLEARANCE_M + max(length, depth) / 2
        if reach <= near:
            return None
        c = p + rng.uniform(near, reach) * ray
        ang = rng.uniform(0.0, np.pi)
    if outline == "round":
        return circle_xy(c[0], c[1], length / 2, 12 if kind == "person" else 8)
    return rect_xy(c[0], c[1], length, depth, ang)


def _cells_inside(plan: _Plan, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Grid cells (rows, columns) whose centres lie inside the convex counter-clockwise polygon."""
    v = seg[:, :2]
    i0 = math.floor((v[:, 0].min() - plan.x0) / RES_M)
    i1 = math.ceil((v[:, 0].max() - plan.x0) / RES_M)
    j0 = math.floor((v[:, 1].min() - plan.y0) / RES_M)
    j1 = math.ceil((v[:, 1].max() - plan.y0) / RES_M)
    ny, nx = plan.free.shape
    if i0 < 0 or j0 < 0 or i1 > nx or j1 > ny:
        return None
    gx = plan.x0 + RES_M * (np.arange(i0, i1) + 0.5)
    gy = plan.y0 + RES_M * (np.arange(j0, j1) + 0.5)
    e = seg[:, 2:] - seg[:, :2]
    inside = np.ones((gy.shape[0], gx.shape[0]), bool)
    for k in range(v.shape[0]):
        inside &= e[k, 0] * (gy[:, None] - v[k, 1]) - e[k, 1] * (gx[None, :] - v[k, 0]) >= 0
    jj, ii = np.nonzero(inside)
    return jj + j0, ii + i0


def _placements(lay: _Layout, rng: np.random.Generator, *, max_failures: int = 2000):
    """Objects in the order they are placed, each clear of the path, of the walls and of the
    objects before it; ends after ``max_failures`` attempts in a row that do not fit."""
    plan = lay.plan
    taken = ~lay.open_mask | (lay.dist_path_m < OBSTACLE_CLEARANCE_M + RES_M)
    tree = cKDTree(lay.samples)
    failures = 0
    while failures < max_failures:
        failures += 1
        obj = _candidate(rng, lay)
        if obj is None:
            continue
        centre = obj[:, :2].mean(axis=0)
        cj, ci = int((centre[1] - plan.y0) / RES_M), int((centre[0] - plan.x0) / RES_M)
        if not (0 <= cj < taken.shape[0] and 0 <= ci < taken.shape[1]) or taken[cj, ci]:
            continue
        cells = _cells_inside(plan, obj)
        if cells is None or cells[0].size == 0 or taken[cells].any():
            continue
        radius = float(np.hypot(*(obj[:, :2] - centre).T).max())
        near = tree.query_ball_point(centre, radius + OBSTACLE_CLEARANCE_M)
        if near and _seg_dist(lay.samples[near], obj).min() < OBSTACLE_CLEARANCE_M:
            continue
        taken[cells] = True
        failures = 0
        yield obj


def _clutter(lay: _Layout, vm: VectorMap, target: float, rng: np.random.Generator, name: str) -> np.ndarray:
    """The shortest prefix of the placements whose obstacle ratio is nearest ``target``: grown by
    doubling until it reaches the target, then bisected."""
    gen = _placements(lay, rng)
    pool: list[np.ndarray] = []

    def ratio(n: int) -> float:
        obs = np.vstack(pool[:n]) if n else np.zeros((0, 4))
        return measure_obstacle_ratio(World(vm, obs, lay.path, name))

    lo, r_lo, want = 0, 0.0, 16
    while True:
        pool.extend(itertools.islice(gen, want - len(pool)))
        hi, r_hi = len(pool), ratio(len(pool))
        if r_hi >= target:
            break
        if hi < want:  # nothing more fits
            if r_hi < target - RATIO_TOLERANCE:
                raise MapError(f"{name}: the obstacles that fit reach an obstacle ratio of {r_hi:.1%} only")
            return np.vstack(pool) if pool else np.zeros((0, 4))
        lo, r_lo, want = hi, r_hi, 2 * want
    # false position on the count (the ratio grows with every object added), then the nearer end
    for _ in range(12):
        if hi - lo <= 1 or min(r_hi - target, target - r_lo) <= _RATIO_DONE:
            break
        mid = lo + round((target - r_lo) / max(r_hi - r_lo, 1e-9) * (hi - lo))
        mid = min(max(mid, lo + 1), hi - 1)
        r_mid = ratio(mid)
        if r_mid >= target:
            hi, r_hi = mid, r_mid
        else:
            lo, r_lo = mid, r_mid
    n = hi if r_hi - target <= target - r_lo else lo
    return np.vstack(pool[:n]) if n else np.zeros((0, 4))


def _rotate(xy: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    pts = np.asarray(xy, float).reshape(-1, 2)
    return (pts @ np.array([[c, s], [-s, c]])).reshape(np.shape(xy))


def generate_world(kind: str, seed: int, *, obstacle_ratio: float) -> World:
    """A procedural world: ``kind`` in :data:`KINDS`, its floor plan and path drawn from ``seed``,
    with objects absent from the map until the obstacle ratio is nearest ``obstacle_ratio``
    (a share, 0 to 0.9). Deterministic; named ``KIND-SEED-PERCENT``. Drive it with
    :func:`suite_config` (its turn in place needs the turn rate limit)."""
    if kind not in _BUILDERS:
        raise MapError(f"unknown world kind {kind!r}; choose one of {', '.join(KINDS)}")
    if not 0.0 <= obstacle_ratio <= 0.9:
        raise MapError(f"obstacle ratio {obstacle_ratio!r} is outside 0 to 0.9")
    lay = _layout(kind, int(seed))
    name = f"{kind}-{int(seed)}-{round(obstacle_ratio * 100)}"
    vm = VectorMap.from_segments(
        lay.segments, layer_names=(LAYER_WALLS,), meta={"source": f"vecloc.sim.procedural:{name}", "units": "m"}
    )
    obstacles = np.zeros((0, 4))
    if obstacle_ratio > 0:
        rng = np.random.default_rng((_KIND_ID[kind], int(seed), round(obstacle_ratio * 1000), 1))
        obstacles = _clutter(lay, vm, obstacle_ratio, rng, name)
    a = lay.angle_rad
    vm_rot = VectorMap.from_segments(_rotate(lay.segments, a), layer_names=(LAYER_WALLS,), meta=vm.meta)
    return World(vm_rot, _rotate(obstacles, a), _rotate(lay.path, a), name)
