"""vecloc map build: walls fused from scans at trusted poses (simulated worlds with known walls)."""

import json
import math

import numpy as np
import pytest

from vecloc.mapbuild import KIND_DROPPED, MapBuildParams, PoseLookup, build_map, save_built_map
from vecloc.sim.simulate import SimConfig, simulate_run
from vecloc.sim.worlds import World, load_world, rect_xy, save_world_dxf
from vecloc.vmap import VectorMap, load_map


def _ring(vertices) -> np.ndarray:
    v = np.asarray(vertices, float)
    return np.hstack([v, np.roll(v, -1, axis=0)])


def _world(tmp_path, *, extra_boxes=()) -> World:
    """A corridor 16 x 3 m with a side room and two boxes, written to DXF and read back."""
    outline = [(0, 0), (16, 0), (16, 3), (10, 3), (10, 6), (6, 6), (6, 3), (0, 3)]  # counter-clockwise
    walls = _ring(outline)
    boxes = [rect_xy(3.0, 0.6, 0.8, 0.5), rect_xy(12.5, 2.4, 1.0, 0.5), *extra_boxes]
    box_seg = np.vstack([b[:, [2, 3, 0, 1]] for b in boxes])  # clockwise: free space outside on the left
    vm = VectorMap.from_segments(np.vstack([walls, box_seg]), layer_names=("WALLS",))
    path = np.array([[1.0, 1.5], [8.0, 1.5], [8.0, 4.5], [8.0, 1.5], [15.0, 1.5]])
    w = World(vm, np.zeros((0, 4)), path, "test")
    save_world_dxf(w, tmp_path / "world.dxf")
    return load_world(tmp_path / "world.dxf")


def _seen_extents(run, seg, *, min_scans: int) -> dict[int, tuple[float, float]]:
    """Along-wall stretch [m from the start point] of each world wall hit densely by at least ``min_scans`` scans."""
    counts: dict[int, np.ndarray] = {}
    for k, scan in enumerate(run.scans):
        x, y, th = run.truth_xyt[k]
        ids = run.hit_ids[k]
        for j in np.unique(ids[ids >= 0]).tolist():
            if j >= len(seg):
                continue
            r = scan.ranges_m[ids == j]
            a = scan.angles_rad[ids == j] + th
            pts = np.column_stack([x + r * np.cos(a), y + r * np.sin(a)])
            s = seg[j]
            length = math.hypot(*(s[2:] - s[:2]))
            u = (s[2:] - s[:2]) / length
            t = np.sort(np.clip((pts - s[:2]) @ u, 0, length))
            # only where the beams fall densely (a vector can be fitted there; not grazing glimpses)
            dense = np.zeros(t.size, bool)
            close = np.diff(t) <= 0.05
            dense[:-1] |= close
            dense[1:] |= close
            t = t[dense]
            c = counts.setdefault(j, np.zeros(int(length / 0.02) + 1, int))
            c[np.unique((t / 0.02).astype(int))] += 1
    out = {}
    for j, c in counts.items():
        idx = np.flatnonzero(c >= min_scans)
        if idx.size:
            out[j] = (idx.min() * 0.02, (idx.max() + 1) * 0.02)
    return out


def _run(world, n=1800, seed=0):
    return simulate_run(world, SimConfig(seed=seed, odom_noise_frac=0.0), max_scans=n)


def _nearest(seg_built: np.ndarray, seg_world: np.ndarray):
    """For each built vector: the world segment of the same direction nearest it, the largest
    distance of its end points to that line, and how far it runs past the segment's ends."""
    out = []
    for v in seg_built:
        best = (math.inf, math.inf, -1)
        vd = v[2:] - v[:2]
        for j, s in enumerate(seg_world):
            d = s[2:] - s[:2]
            length = math.hypot(*d)
            u = d / length
            if u @ vd < 0.98 * math.hypot(*vd):
                continue  # other direction: the other side of the wall
            n = np.array([-u[1], u[0]])
            perp = max(abs(n @ (v[:2] - s[:2])), abs(n @ (v[2:] - s[:2])))
            t0, t1 = u @ (v[:2] - s[:2]), u @ (v[2:] - s[:2])
            over = max(-t0, t1 - length, 0.0)
            if perp + over < best[0] + best[1]:
                best = (perp, over, j)
        out.append(best)
    return np.array(out)


def test_walls_are_reproduced_within_a_centimetre_and_nothing_is_invented(tmp_path):
    world = _world(tmp_path)
    run = _run(world)
    every_scan = MapBuildParams(min_move_m=0.0, min_turn_rad=0.0)  # the same scans as the extents below
    built = build_map(run.scans, PoseLookup(run.times_s, run.truth_xyt), every_scan)
    keep = built.kind != KIND_DROPPED
    assert keep.sum() >= 10
    near = _nearest(built.segments[keep], world.map.segments)
    # every kept vector lies on a world wall of the same direction (free space on its left) ...
    assert (near[:, 2] >= 0).all()
    assert near[:, 0].max() <= 0.01, near[:, 0].max()
    # ... and does not run past the wall's ends by more than 5 cm
    assert near[:, 1].max() <= 0.05, near[:, 1].max()
    # end points within 5 cm of the stretch of each wall that at least 3 scans hit
    seen = _seen_extents(run, world.map.segments, min_scans=3)
    for j, (t0, t1) in seen.items():
        s = world.map.segments[j]
        mine = built.segments[keep][near[:, 2] == j]
        if t1 - t0 < 1.0:
            continue
        assert len(mine), s
        u = (s[2:] - s[:2]) / math.hypot(*(s[2:] - s[:2]))
        along = np.concatenate([(mine[:, :2] - s[:2]) @ u, (mine[:, 2:] - s[:2]) @ u])
        length = math.hypot(*(s[2:] - s[:2]))
        # an end seen sparsely close to the wall's real end (a corner far away) may reach the corner
        ok0 = abs(along.min() - t0) <= 0.05 or (t0 <= 0.3 and abs(along.min()) <= 0.05)
        ok1 = abs(along.max() - t1) <= 0.05 or (length - t1 <= 0.3 and abs(along.max() - length) <= 0.05)
        assert ok0 and ok1, (s, t0, t1, along.min(), along.max())
    # the sigma of a fused wall is the sensor's 1 cm noise, not more
    assert np.median(built.sigma_m[keep]) < 0.015


def test_a_person_seen_briefly_is_dropped_and_reported(tmp_path):
    world = _world(tmp_path)
    person = rect_xy(5.0, 2.3, 0.6, 0.3)
    crowded = World(world.map, person, world.path_xy, "crowded")
    clear, busy = _run(world, n=900), _run(crowded, n=900)
    # the person stands there for 6 scans (0.16 s) of the run only
    scans = [busy.scans[k] if 300 <= k < 306 else s for k, s in enumerate(clear.scans)]
    built = build_map(scans, PoseLookup(clear.times_s, clear.truth_xyt))

    def on_person(seg):
        mid = 0.5 * (seg[:2] + seg[2:])
        return abs(mid[0] - 5.0) <= 0.35 and abs(mid[1] - 2.3) <= 0.2

    dropped = [s for s, k in zip(built.segments, built.kind) if k == KIND_DROPPED and on_person(s)]
    kept = [s for s, k in zip(built.segments, built.kind) if k != KIND_DROPPED and on_person(s)]
    assert dropped and not kept
    always = build_map(busy.scans, PoseLookup(busy.times_s, busy.truth_xyt))
    assert any(on_person(s) for s, k in zip(always.segments, always.kind) if k != KIND_DROPPED)


def test_more_views_need_more_scans_min_views_prunes():
    from vecloc.sim.worlds import clean_world

    run = simulate_run(clean_world(), SimConfig(seed=2, odom_noise_frac=0.0), max_scans=600)
    lookup = PoseLookup(run.times_s, run.truth_xyt)
    few = build_map(run.scans, lookup, MapBuildParams(min_views=1))
    many = build_map(run.scans, lookup, MapBuildParams(min_views=20))
    assert few.count(KIND_DROPPED) < many.count(KIND_DROPPED)
    assert (len(few) - few.count(KIND_DROPPED)) > (len(many) - many.count(KIND_DROPPED))
    assert many.views[many.kind != KIND_DROPPED].min() >= 20


def test_json_keeps_views_and_sigma_and_load_map_reads_it(tmp_path):
    world = _world(tmp_path)
    run = _run(world, n=600)
    built = build_map(run.scans, PoseLookup(run.times_s, run.truth_xyt))
    save_built_map(built, tmp_path / "m.json")
    save_built_map(built, tmp_path / "m.dxf")
    data = json.loads((tmp_path / "m.json").read_text())
    vm = load_map(tmp_path / "m.json")
    n_kept = int((built.kind != KIND_DROPPED).sum())
    assert len(vm) == n_kept == len(data["meta"]["views"]) == len(data["meta"]["sigma_m"])
    assert min(data["meta"]["views"]) >= 3
    dxf = load_map(tmp_path / "m.dxf")
    assert len(dxf) == len(built)
    assert set(dxf.layer_names) >= {"WALLS", "DROPPED_TRANSIENT"}
    with pytest.raises(Exception, match="exists"):
        save_built_map(built, tmp_path / "m.json")


def test_pose_lookup_interpolates_and_refuses_gaps():
    lk = PoseLookup([0.0, 1.0, 5.0], [[0, 0, 0], [1, 2, 0.2], [9, 9, 0]], max_gap_s=1.0)
    assert lk.at(0.5) == pytest.approx((0.5, 1.0, 0.1))
    assert lk.at(3.0) is None
    assert lk.at(-1.0) is None
