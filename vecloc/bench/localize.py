"""``vecloc bench localize``: the core's accuracy, consistency and speed figures (issue targets).

Accuracy and consistency are measured in the project's simulated worlds (clean, ~15 % of scan
points on objects absent from the map; cluttered, ~70 %), with 361-beam scans at 0.5 deg, 8 m
range, 1 cm range noise and odometry with 10 % wheel noise at 0.3 m/s. Speed is the median of
the whole per-scan pipeline (extract, match, estimate, covariance) on one core, for a ~200-vector
map and for a 100,000-vector map, plus the paper's Tables 2 and 3.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from vecloc.bench.machine import commit, machine_info, pin_one_core
from vecloc.extraction import extract_vectors, split_and_merge
from vecloc.geometry import wrap_angle
from vecloc.localizer import Localizer, Status, process_scan
from vecloc.matching import candidate_box, match_full_search, match_vectors
from vecloc.params import LocalizerParams, MatchingParams, SegmentationParams
from vecloc.progress import progress
from vecloc.vmap import VectorMap

__all__ = ["accuracy", "extraction_timing", "main", "matching_timing", "pipeline_speed", "tiled_map"]


#: the corridor trial of maps/README.md: 135 m, two corners, 41 doors (closed ones drawn flush), glass
CORRIDOR_PATH = ((0.0, 0.0), (60.0, 0.0), (60.0, 30.0), (15.0, 30.0))


def _world(name: str):
    from vecloc.sim.worlds import clean_world, cluttered_world, load_world

    if name == "corridor":
        path = Path(__file__).resolve().parents[2] / "maps" / "corridor.dxf"
        return load_world(path, path_xy=np.array(CORRIDOR_PATH), map_layers=("WALLS", "DOORS", "GLASS"))
    return {"clean": clean_world, "cluttered": cluttered_world}[name]()


def accuracy(
    world_name: str, *, seed: int = 1, max_scans: int | None = None, params: LocalizerParams | None = None
) -> dict:
    """Run the localizer through a simulated trial; error and consistency statistics."""
    from vecloc.sim.simulate import SimConfig, simulate_run

    world = _world(world_name)
    run = simulate_run(world, SimConfig(seed=seed), max_scans=max_scans)
    loc = Localizer(run.map, params or LocalizerParams(), init_pose=run.truth_xyt[0])
    err, sig, status, times, odo = [], [], [], [], []
    for scan, truth in progress(list(zip(run.scans, run.truth_xyt, strict=True)), label=f"accuracy {world_name}"):
        r = loc.step(scan)
        e = r.pose - truth
        e[2] = wrap_angle(e[2])
        err.append(e)
        sig.append(np.sqrt(np.maximum(np.diag(r.cov), 0.0)))
        status.append(r.status.value)
        times.append(r.timings_s["total"])
        o = np.asarray(scan.odom_pose) - truth
        odo.append(math.hypot(o[0], o[1]))
    e_arr = np.array(err)
    s_arr = np.array(sig)
    pos = np.hypot(e_arr[:, 0], e_arr[:, 1])
    inside = (np.abs(e_arr) <= 3 * s_arr).mean(axis=0)
    return {
        "world": world_name,
        "scans": len(pos),
        "path_m": float(np.hypot(*np.diff(run.truth_xyt[:, :2], axis=0).T).sum()),
        "obstacle_ratio": float(run.obstacle_ratio),
        "map_vectors": len(run.map),
        "mean_position_error_m": float(pos.mean()),
        "max_position_error_m": float(pos.max()),
        "mean_heading_error_deg": float(np.degrees(np.abs(e_arr[:, 2]).mean())),
        "lost_scans": int((pos > 0.5).sum()),
        "inside_3sigma": {"x": float(inside[0]), "y": float(inside[1]), "theta": float(inside[2])},
        "rms_error_over_sigma": dict(
            zip(
                ("x", "y", "theta"),
                np.sqrt(np.mean((e_arr / np.maximum(s_arr, 1e-12)) ** 2, axis=0)).round(3).tolist(),
                strict=True,
            )
        ),
        "status": {s.value: status.count(s.value) for s in Status},
        "odometry_final_error_m": float(odo[-1]),
        "odometry_max_error_m": float(max(odo)),
        "median_time_ms": float(np.median(times) * 1e3),
    }


def tiled_map(base: VectorMap, n_vectors: int, *, spacing_m: float = 60.0) -> VectorMap:
    """``base`` plus copies of it on a grid far from it (beyond sensing range), ``n_vectors`` in all."""
    seg = base.segments
    out = [seg]
    total = len(seg)
    k = 1
    side = math.ceil(math.sqrt(n_vectors / max(len(seg), 1))) + 1
    while total < n_vectors:
        i, j = divmod(k, side)
        k += 1
        shift = np.array([i * spacing_m, j * spacing_m, i * spacing_m, j * spacing_m])
        take = min(len(seg), n_vectors - total)
        out.append(seg[:take] + shift)
        total += take
    return VectorMap.from_segments(np.vstack(out))


def pipeline_speed(*, seed: int = 1, n_scans: int = 1500, big: int = 100_000) -> dict:
    """Median per-scan pipeline time on one core, ~200 vs ``big`` map vectors, same scans and poses."""
    from vecloc.sim.simulate import SimConfig, simulate_run
    from vecloc.sim.worlds import clean_world

    run = simulate_run(clean_world(), SimConfig(seed=seed), max_scans=n_scans)
    params = LocalizerParams()
    small = tiled_map(run.map, 200)
    large = tiled_map(run.map, big)
    loc = Localizer(small, params, init_pose=run.truth_xyt[0])
    steps = [loc.step(s) for s in run.scans]
    out: dict = {}
    for name, vm in (("map_200", small), (f"map_{big}", large)):
        _ = vm.index  # the index is built with the map, not per scan
        for s, r in zip(run.scans[:50], steps[:50], strict=True):  # warm up
            process_scan(s, vm, params, r.predicted_pose, r.predicted_cov, view_share=r.view_share)
        times = []
        for _rep in range(3):
            for s, r in zip(run.scans, steps, strict=True):
                t0 = time.perf_counter()
                process_scan(s, vm, params, r.predicted_pose, r.predicted_cov, view_share=r.view_share)
                times.append(time.perf_counter() - t0)
        out[name] = {
            "vectors": len(vm),
            "median_ms": float(np.median(times) * 1e3),
            "p95_ms": float(np.percentile(times, 95) * 1e3),
        }
    out["growth"] = out[f"map_{big}"]["median_ms"] / out["map_200"]["median_ms"] - 1.0
    return out


def _fan_scan(n_segments: int, rng: np.random.Generator) -> np.ndarray:
    """Points of a 361-beam scan that sees ``n_segments`` separate facets (Fig. 4-like clutter)."""
    angles = np.linspace(-np.pi / 2, np.pi / 2, 361)
    edges = np.linspace(0, 361, n_segments + 1).astype(int)
    r = np.empty(361)
    for k in range(n_segments):
        a0, a1 = edges[k], edges[k + 1]
        mid = 0.5 * (angles[a0] + angles[a1 - 1])
        dist = 2.5 + 1.5 * (k % 2) + rng.uniform(-0.2, 0.2)
        tilt = rng.uniform(-0.5, 0.5)
        # a facet perpendicular to the direction mid + tilt, at distance ``dist`` along mid
        r[a0:a1] = dist * np.cos(tilt) / np.cos(angles[a0:a1] - mid - tilt)
    r += rng.normal(0, 0.01, r.shape)
    return np.stack([r * np.cos(angles), r * np.sin(angles)], axis=1)


def _best_mean_us(fn, items, repeats: int = 5) -> float:
    """Mean time per item [us] of ``fn`` over ``items``: the best of ``repeats`` passes (as timeit
    does), so that other processes on the machine inflate the figure as little as possible."""
    fn(items[0])
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for it in items:
            fn(it)
        best = min(best, (time.perf_counter() - t0) / len(items))
    return best * 1e6


def _kernel_sequential(points: np.ndarray, p: SegmentationParams) -> int:
    from vecloc.extraction import _NCOL, _sequential

    tab = np.empty((points.shape[0] // 3 + 1, _NCOL))
    px, py = np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1])
    return _sequential(
        px, py, p.max_gap_m, p.max_seed_sigma_m**2, p.max_point_line_m, p.min_points, p.min_length_m, tab
    )


def _kernel_split_merge(points: np.ndarray, p: SegmentationParams) -> int:
    from vecloc.extraction import _NCOL, _split_merge

    tab = np.empty((points.shape[0] + 1, _NCOL))
    px, py = np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1])
    return _split_merge(
        px, py, p.max_gap_m, p.split_merge_split_m, p.split_merge_merge_rad, p.min_points, p.min_length_m, tab
    )


def extraction_timing(segments=(10, 20, 30, 40, 50), runs: int = 1000, seed: int = 0) -> list[dict]:
    """Table 2: mean time of sequential vs split-and-merge segmentation, ``runs`` scans per point."""
    rng = np.random.default_rng(seed)
    p = SegmentationParams(min_points=3, min_length_m=0.0)
    rows = []
    for n in segments:
        scans = [_fan_scan(n, rng) for _ in range(runs)]
        found = {}
        times = {}
        for name, fn in (("sequential", extract_vectors), ("split_and_merge", split_and_merge)):
            found[name] = float(np.mean([len(fn(s, p)) for s in scans]))
            times[name] = _best_mean_us(lambda s, fn=fn: fn(s, p), scans)
        # the segmentation kernels alone (without the covariances and the result table, common to both)
        kern = {}
        for name, kfn in (("sequential", _kernel_sequential), ("split_and_merge", _kernel_split_merge)):
            kern[name] = _best_mean_us(lambda s, kfn=kfn: kfn(s, p), scans)
        rows.append(
            {
                "segments": n,
                "sequential_us": times["sequential"],
                "split_and_merge_us": times["split_and_merge"],
                "sequential_kernel_us": kern["sequential"],
                "split_and_merge_kernel_us": kern["split_and_merge"],
                "vectors_found": found,
            }
        )
    return rows


def matching_timing(sizes=(100, 1_000, 10_000, 100_000), repeats: int = 200, seed: int = 1) -> list[dict]:
    """Table 3: matching time, full search vs candidate region, as the map grows."""
    from vecloc.scan import scan_points_xy
    from vecloc.sim.simulate import SimConfig, simulate_run
    from vecloc.sim.worlds import clean_world

    run = simulate_run(clean_world(), SimConfig(seed=seed), max_scans=repeats)
    mp = MatchingParams()
    sp = SegmentationParams()
    prepared = []
    for s, truth in zip(run.scans, run.truth_xyt, strict=True):
        v = extract_vectors(scan_points_xy(s, sp.min_range_m, sp.max_range_m), sp)
        prepared.append((v.transformed(truth), candidate_box(truth, mp, max_range_m=sp.max_range_m)))
    rows = []
    for n in sizes:
        vm = tiled_map(run.map, n)
        _ = vm.index
        t = {}
        t["full_search"] = _best_mean_us(lambda vb, vm=vm: match_full_search(vb[0], vm, mp), prepared)
        t["candidate_region"] = _best_mean_us(lambda vb, vm=vm: match_vectors(vb[0], vm, vb[1], mp), prepared)
        rows.append(
            {"map_vectors": len(vm), "full_search_us": t["full_search"], "candidate_region_us": t["candidate_region"]}
        )
    return rows


WORLDS = ("clean", "cluttered", "corridor")


def _aggregate(runs: list[dict]) -> dict:
    status: dict[str, int] = {}
    for r in runs:
        for k, v in r["status"].items():
            status[k] = status.get(k, 0) + v
    return {
        "seeds": len(runs),
        "scans": sum(r["scans"] for r in runs),
        "obstacle_ratio": float(np.mean([r["obstacle_ratio"] for r in runs])),
        "mean_position_error_m": float(np.mean([r["mean_position_error_m"] for r in runs])),
        "worst_seed_mean_position_error_m": max(r["mean_position_error_m"] for r in runs),
        "max_position_error_m": max(r["max_position_error_m"] for r in runs),
        "mean_heading_error_deg": float(np.mean([r["mean_heading_error_deg"] for r in runs])),
        "lost_scans": sum(r["lost_scans"] for r in runs),
        "inside_3sigma": {a: min(r["inside_3sigma"][a] for r in runs) for a in ("x", "y", "theta")},
        "status": status,
    }


def main(args: argparse.Namespace) -> int:
    pin_one_core()
    res: dict = {"machine": machine_info(), "commit": commit()}
    seeds = [args.seed + k for k in range(3)]
    for world in WORLDS:
        runs = [accuracy(world, seed=s, max_scans=args.scans) for s in (seeds if world != "corridor" else seeds[:1])]
        res[world] = {"per_seed": runs, **_aggregate(runs)}
    res["speed"] = pipeline_speed(seed=args.seed, n_scans=min(args.scans or 1500, 1500))
    res["table2_extraction"] = extraction_timing(runs=200 if args.scans else 1000)
    res["table3_matching"] = matching_timing(repeats=50 if args.scans else 200)
    m = res["machine"]
    print(
        f"machine: {m['cpu']}, {m['cores']} cores, load {m['load_average_1_5_15min']}; commit {res['commit']}; one core"
    )
    for world in WORLDS:
        a = res[world]
        ins = a["inside_3sigma"]
        print(
            f"{world:9s} obstacle ratio {a['obstacle_ratio'] * 100:5.2f} %  {a['seeds']} seed(s), {a['scans']} scans  "
            f"mean {a['mean_position_error_m'] * 1e3:.2f} mm (worst seed {a['worst_seed_mean_position_error_m'] * 1e3:.2f})  "
            f"max {a['max_position_error_m'] * 1e3:.1f} mm  heading {a['mean_heading_error_deg']:.3f} deg  "
            f"lost {a['lost_scans']}  inside 3 sigma x {ins['x'] * 100:.1f} % y {ins['y'] * 100:.1f} % "
            f"theta {ins['theta'] * 100:.1f} %  status {a['status']}"
        )
    sp = res["speed"]
    big = next(k for k in sp if k.startswith("map_") and k != "map_200")
    print(
        f"pipeline  median {sp['map_200']['median_ms']:.3f} ms ({sp['map_200']['vectors']} vectors)  "
        f"{sp[big]['median_ms']:.3f} ms ({sp[big]['vectors']} vectors)  growth {sp['growth'] * 100:+.1f} %"
    )
    print("table 2   segments  sequential [us]  split-and-merge [us]  (kernels alone: sequential, split-and-merge)")
    for row in res["table2_extraction"]:
        print(
            f"          {row['segments']:8d}  {row['sequential_us']:15.1f}  {row['split_and_merge_us']:20.1f}"
            f"  ({row['sequential_kernel_us']:.1f}, {row['split_and_merge_kernel_us']:.1f})"
        )
    print("table 3   map vectors  full search [us]  candidate region [us]")
    for row in res["table3_matching"]:
        print(f"          {row['map_vectors']:11d}  {row['full_search_us']:16.1f}  {row['candidate_region_us']:21.1f}")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "localize.json").write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {args.out / 'localize.json'}")
    return 0
