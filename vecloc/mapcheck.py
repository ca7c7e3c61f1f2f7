"""A map (a CAD plan) checked against what a robot's scans saw, at trusted poses.

Two findings, each with positions and counts:

- **missing**: map vectors never seen where they should have been visible. Every beam is cast
  through the map from the sensor's pose (:func:`vecloc.sim.raycast.raycast`); a beam that should
  hit a map vector's free side *expects* it. The beam *confirms* it when its return is within
  ``hit_tol_m`` of the expected range, is *occluded* (counts for nothing) when it returns earlier,
  and *passes through* it when it returns later or not at all. A vector expected by at least
  ``min_expected_beams`` beams from ``min_expected_scans`` scans and confirmed by at most
  ``max_confirmed_share`` of them is missing. A vector no beam could reach (out of sight) is never
  reported.
- **unmapped**: walls seen repeatedly that the map lacks. Scan points farther than ``explain_m``
  from every map vector are unexplained; runs of them inside a scan vector become pieces, fused
  across scans exactly as ``vecloc map build`` does (:class:`vecloc.mapbuild.MapBuilder`); those
  seen from ``min_views`` poses are reported.

:meth:`MapCheck.to_vector_map` puts them on layers ``CHECK_MISSING`` and ``CHECK_UNMAPPED`` (map
coordinates, metres), the map editor's suggestion layers.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from vecloc.calibrate import apply_sensor_params
from vecloc.extraction import extract_vectors
from vecloc.geometry import compose
from vecloc.mapbuild import KIND_DROPPED, MapBuilder, MapBuildError, MapBuildParams, PoseLookup
from vecloc.params import SegmentationParams, _p, _Validated
from vecloc.scan import Scan, scan_points_xy
from vecloc.sim.raycast import raycast
from vecloc.vmap import VectorMap

__all__ = ["LAYER_MISSING", "LAYER_UNMAPPED", "MapCheck", "MapCheckParams", "check_map", "check_map_from_log"]

LAYER_MISSING = "CHECK_MISSING"
LAYER_UNMAPPED = "CHECK_UNMAPPED"


@dataclass(frozen=True)
class MapCheckParams(_Validated):
    """Thresholds of ``vecloc map check``."""

    hit_tol_m: float = _p(0.1, "m", 0.005, 2.0, "a beam confirms a map vector when it returns this close to it", 0.005)
    min_expected_beams: int = _p(30, "beams", 1, 100000, "a map vector is judged once this many beams expected it", 1)
    min_expected_scans: int = _p(3, "scans", 1, 100000, "from at least this many scans", 1)
    max_confirmed_share: float = _p(
        0.1, "1", 0.0, 1.0, "missing: at most this share of the beams that expected the vector confirmed it", 0.01
    )
    explain_m: float = _p(0.15, "m", 0.005, 2.0, "a scan point this close to a map vector is explained by it", 0.005)
    min_views: int = _p(3, "views", 1, 10000, "unmapped: a wall seen from this many poses", 1)
    min_length_m: float = _p(0.3, "m", 0.0, 100.0, "unmapped: shortest wall reported", 0.01)
    max_range_m: float = _p(20.0, "m", 0.5, 1000.0, "beams and points beyond this range are not used", 0.5)


@dataclass(frozen=True, eq=False)
class MapCheck:
    """``missing``: one dict per missing map vector (``index``, ``segment_m``, ``expected_beams``,
    ``confirmed_beams``, ``scans``); ``unmapped``: one dict per wall the map lacks (``segment_m``,
    ``views``, ``sigma_m``, ``length_m``); ``stats``: counts of the run."""

    missing: list[dict]
    unmapped: list[dict]
    stats: dict = field(default_factory=dict)

    def to_vector_map(self) -> VectorMap:
        """Both findings as vectors on layers ``CHECK_MISSING`` (0) and ``CHECK_UNMAPPED`` (1)."""
        seg = [m["segment_m"] for m in self.missing] + [u["segment_m"] for u in self.unmapped]
        ids = [0] * len(self.missing) + [1] * len(self.unmapped)
        return VectorMap(
            np.asarray(seg, np.float64).reshape(-1, 4)[:, 0:2],
            np.asarray(seg, np.float64).reshape(-1, 4)[:, 2:4],
            np.asarray(ids, np.int32),
            (LAYER_MISSING, LAYER_UNMAPPED),
            {"map_check": dict(self.stats)},
        )

    def to_dict(self) -> dict:
        return {"missing": self.missing, "unmapped": self.unmapped, "stats": self.stats}


def _point_map_distance(points_xy: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Distance of each point (N, 2) to the nearest segment (M, 4) [m]."""
    if seg.shape[0] == 0:
        return np.full(points_xy.shape[0], np.inf)
    a = seg[:, 0:2]
    d = seg[:, 2:4] - a
    l2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    rel = points_xy[:, None, :] - a[None, :, :]
    lam = np.clip(np.einsum("nmk,mk->nm", rel, d) / l2, 0.0, 1.0)
    foot = rel - lam[..., None] * d[None, :, :]
    return np.sqrt(np.einsum("nmk,nmk->nm", foot, foot).min(axis=1))


class _Checker:
    def __init__(self, vm: VectorMap, params: MapCheckParams, segmentation: SegmentationParams) -> None:
        self.vm, self.p, self.sp = vm, params, segmentation
        self.seg = vm.segments
        m = len(vm)
        self.expected = np.zeros(m, np.int64)
        self.confirmed = np.zeros(m, np.int64)
        self.scans_expected = np.zeros(m, np.int64)
        normal = vm.normal_theta_rad
        self.normal_xy = np.column_stack([np.cos(normal), np.sin(normal)])
        self.builder = MapBuilder(
            MapBuildParams(
                min_views=params.min_views, min_length_m=params.min_length_m, min_move_m=0.0, min_turn_rad=0.0
            ),
            segmentation,
        )
        self.scans = 0

    def add(self, scan: Scan, pose_map_robot) -> None:
        p, sp = self.p, self.sp
        scan = apply_sensor_params(scan, sp)
        pose = tuple(float(v) for v in pose_map_robot)
        if not all(math.isfinite(v) for v in pose):
            return
        self.scans += 1
        sensor = compose(pose, scan.sensor_offset)
        # 1. missing: cast every beam through the map
        r_exp, ids = raycast(sensor, scan.angles_rad, self.seg, p.max_range_m)
        r = scan.ranges_m
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(r) & (r > sp.min_range_m) & (r < min(scan.max_range_m, sp.max_range_m))
        hit = ids >= 0
        world_a = scan.angles_rad + sensor[2]
        beam = np.column_stack([np.cos(world_a), np.sin(world_a)])
        front = np.zeros(r.shape[0], bool)
        front[hit] = np.einsum("ij,ij->i", beam[hit], self.normal_xy[ids[hit]]) < 0.0
        r_meas = np.where(valid, r, np.inf)
        occluded = r_meas < r_exp - p.hit_tol_m
        counted = hit & front & ~occluded
        with np.errstate(invalid="ignore"):  # inf - inf: no return where nothing was expected
            conf = counted & (np.abs(r_meas - r_exp) <= p.hit_tol_m)
        if counted.any():
            np.add.at(self.expected, ids[counted], 1)
            self.scans_expected[np.unique(ids[counted])] += 1
        if conf.any():
            np.add.at(self.confirmed, ids[conf], 1)
        # 2. unmapped: runs of unexplained points inside the scan's vectors
        pts = scan_points_xy(scan, sp.min_range_m, min(sp.max_range_m, p.max_range_m))
        if pts.shape[0] < 3:
            return
        vec = extract_vectors(pts, sp)
        if not len(vec):
            return
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rot = np.array([[c, s], [-s, c]])
        world = pts @ rot + np.array(pose[:2])
        lo, hi = world.min(axis=0) - p.explain_m, world.max(axis=0) + p.explain_m
        near = self.vm.index.query_box(np.array([lo[0], lo[1], hi[0], hi[1]]))
        far = _point_map_distance(world, self.seg[near]) > p.explain_m
        a_w, b_w, sums = [], [], []
        for k in range(len(vec)):
            i0, i1 = int(vec.first_index[k]), int(vec.last_index[k]) + 1
            mask = far[i0:i1]
            if not mask.any():
                continue
            d = np.diff(np.r_[0, mask.astype(np.int8), 0])
            for a, b in zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()):
                if b - a < sp.min_points:
                    continue
                q = world[i0 + a : i0 + b]
                mean = q.mean(axis=0)
                _, _, vt = np.linalg.svd(q - mean, full_matrices=False)
                u = vt[0] if vt[0] @ (q[-1] - q[0]) >= 0 else -vt[0]
                t0, t1 = (q[0] - mean) @ u, (q[-1] - mean) @ u
                if t1 - t0 < max(sp.min_length_m, 1e-6):
                    continue
                a_w.append(mean + t0 * u)
                b_w.append(mean + t1 * u)
                x, y = q[:, 0], q[:, 1]
                sums.append([q.shape[0], x.sum(), y.sum(), (x * x).sum(), (y * y).sum(), (x * y).sum()])
        self.builder.scans_used += 1
        if a_w:
            self.builder.add_pieces(np.asarray(a_w), np.asarray(b_w), np.asarray(sums, np.float64), scan.t, pose[:2])

    def result(self) -> MapCheck:
        p = self.p
        missing = []
        judged = (self.expected >= p.min_expected_beams) & (self.scans_expected >= p.min_expected_scans)
        for i in np.flatnonzero(judged).tolist():
            if self.confirmed[i] <= p.max_confirmed_share * self.expected[i]:
                missing.append(
                    {
                        "index": int(i),
                        "segment_m": [round(float(v), 4) for v in self.seg[i]],
                        "layer": self.vm.layer_names[int(self.vm.layer_ids[i])],
                        "expected_beams": int(self.expected[i]),
                        "confirmed_beams": int(self.confirmed[i]),
                        "scans": int(self.scans_expected[i]),
                    }
                )
        built = self.builder.result() if self.builder.pieces else None
        unmapped = []
        if built is not None:
            for seg, v, sg, k in zip(built.segments, built.views, built.sigma_m, built.kind):
                if k == KIND_DROPPED:
                    continue
                unmapped.append(
                    {
                        "segment_m": [round(float(x), 4) for x in seg],
                        "length_m": round(float(math.hypot(seg[2] - seg[0], seg[3] - seg[1])), 3),
                        "views": int(v),
                        "sigma_m": round(float(sg), 4),
                    }
                )
        stats = {
            "scans": self.scans,
            "map_vectors": len(self.vm),
            "map_vectors_judged": int(judged.sum()),
            "map_vectors_out_of_sight": int((self.expected == 0).sum()),
            "missing": len(missing),
            "unmapped": len(unmapped),
        }
        return MapCheck(missing, unmapped, stats)


def check_map(
    vm: VectorMap,
    scans: Iterable[Scan],
    poses: PoseLookup | None = None,
    params: MapCheckParams | None = None,
    segmentation: SegmentationParams | None = None,
) -> MapCheck:
    """Check ``vm`` against ``scans`` at trusted robot poses: ``poses`` at the scans' times, or
    (None) each scan's own pose (a corrected log)."""
    ch = _Checker(vm, params or MapCheckParams(), segmentation or SegmentationParams())
    for scan in scans:
        pose = scan.odom_pose if poses is None else poses.at(scan.t)
        if pose is not None:
            ch.add(scan, pose)
    if ch.scans == 0:
        raise MapBuildError("no scan has a trusted pose (give --est, or a corrected log whose scans carry poses)")
    return ch.result()


def check_map_from_log(
    vm: VectorMap,
    log_path: str | os.PathLike[str],
    *,
    est_path: str | os.PathLike[str] | None = None,
    params: MapCheckParams | None = None,
    segmentation: SegmentationParams | None = None,
    progress_label: str | None = "map check",
    **log_options,
) -> MapCheck:
    """:func:`check_map` over a log read one scan at a time; ``est_path`` a localize CSV (rows with
    status ok / singular) or TUM trajectory, else the log's own poses."""
    from vecloc.io.trajectory import read_trajectory
    from vecloc.logs import ScanStream
    from vecloc.mapbuild import _trusted_rows
    from vecloc.progress import progress

    lookup = PoseLookup(*_trusted_rows(read_trajectory(est_path))) if est_path is not None else None
    with ScanStream(log_path, **log_options) as stream:
        it = iter(stream)
        if progress_label:
            it = progress(it, stream.expected_scans, label=progress_label)
        return check_map(vm, it, lookup, params, segmentation)
