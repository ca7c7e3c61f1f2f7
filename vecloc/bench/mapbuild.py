"""``vecloc bench mapbuild --out DIR``: maps built from logs, measured against the issue's targets.

1. **Real logs.** A map is built (:func:`vecloc.mapbuild.build_map_from_log`, default parameters)
   from each corrected log (``corrected/aces-corrected.log.gz``, ``corrected/csail-corrected.log.gz``:
   GMapping-corrected keyframes, in the frame of ``real/*/``); the raw log is localized on it and on
   the reference map ``real/*/map.dxf`` with :class:`~vecloc.localizer.Localizer` and default
   parameters from ``init.txt``, and both are scored by the relation error
   (:func:`vecloc.evaluation.evaluate`, Kuemmerle et al. 2009). aces' 180 beams are put at 1 deg
   steps (``segmentation.beam_step_rad``; the data README and ``vecloc calibrate``).
2. **Wall lines.** A simulated world from a DXF (a corridor, a room, two boxes), a run on its true
   poses: the largest distance of a built end point to its world wall's line, how far built
   vectors run past their wall's ends, and vectors that lie on no wall.
3. **Speed and memory.** ``vecloc map build`` in a fresh process on a simulated CARMEN log of
   ``--scans`` scans of 361 beams (every scan a pose: ``min_move_m`` 0), its wall time and peak RSS.

Writes ``DIR/results.json`` and ``DIR/figures/*.png``; prints the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["REAL_SETS", "corridor_world", "main", "wall_accuracy"]

#: name: (corrected log, raw log, relations, reference folder)
REAL_SETS = {
    "aces": ("corrected/aces-corrected.log.gz", "rosbag/aces.sort.bag", "rosbag/aces.relations", "real/aces"),
    "mit-csail": (
        "corrected/csail-corrected.log.gz",
        "carmen/mit-csail.clf",
        "carmen/mit-csail.relations",
        "real/mit-csail",
    ),
}
#: beam step of each corrected log where its header is wrong [rad] (data README; vecloc calibrate finds it)
BEAM_STEP_RAD = {"aces": math.radians(1.0)}
TARGET_GAIN = 0.10


def corridor_world(tmp_dir: Path):
    """A corridor 16 x 3 m with a side room (6..10 x 3..6) and two boxes, through a DXF file."""
    from vecloc.sim.worlds import World, load_world, rect_xy, save_world_dxf
    from vecloc.vmap import VectorMap

    outline = np.array([(0, 0), (16, 0), (16, 3), (10, 3), (10, 6), (6, 6), (6, 3), (0, 3)], float)
    walls = np.hstack([outline, np.roll(outline, -1, axis=0)])
    boxes = [rect_xy(3.0, 0.6, 0.8, 0.5), rect_xy(12.5, 2.4, 1.0, 0.5)]
    box_seg = np.vstack([b[:, [2, 3, 0, 1]] for b in boxes])
    vm = VectorMap.from_segments(np.vstack([walls, box_seg]), layer_names=("WALLS",))
    path = np.array([[1.0, 1.5], [8.0, 1.5], [8.0, 4.5], [8.0, 1.5], [15.0, 1.5]])
    save_world_dxf(World(vm, np.zeros((0, 4)), path, "corridor"), tmp_dir / "world.dxf")
    return load_world(tmp_dir / "world.dxf")


def wall_accuracy(built_segments: np.ndarray, world_segments: np.ndarray) -> dict:
    """For each built vector, the world wall of its direction nearest it: largest end-point distance
    to that wall's line [m], largest run past the wall's ends [m], vectors on no wall (> 5 cm)."""
    perp, over = [], []
    for v in built_segments:
        vd = v[2:] - v[:2]
        best = (math.inf, math.inf)
        for s in world_segments:
            d = s[2:] - s[:2]
            length = math.hypot(*d)
            u = d / length
            if u @ vd < 0.98 * math.hypot(*vd):
                continue
            n = np.array([-u[1], u[0]])
            e = max(abs(n @ (v[:2] - s[:2])), abs(n @ (v[2:] - s[:2])))
            t0, t1 = u @ (v[:2] - s[:2]), u @ (v[2:] - s[:2])
            o = max(-t0, t1 - length, 0.0)
            if e + o < sum(best):
                best = (e, o)
        perp.append(best[0])
        over.append(best[1])
    p, o = np.asarray(perp), np.asarray(over)
    return {
        "vectors": int(p.size),
        "max_line_error_m": float(p.max()) if p.size else None,
        "median_line_error_m": float(np.median(p)) if p.size else None,
        "max_run_past_end_m": float(o.max()) if o.size else None,
        "vectors_on_no_wall": int(np.count_nonzero((p > 0.05) | (o > 0.05))),
    }


def _localize(vm, scans, init, rel, truth) -> dict:
    from vecloc.bench.real import finite_rows, run_tracker
    from vecloc.evaluation import evaluate

    traj, times = run_tracker(vm, scans, init)
    traj, _ = finite_rows(traj)
    ev = evaluate(
        traj.t_s,
        traj.poses,
        est_cov=traj.cov,
        status=traj.status,
        relations=(rel.t1_s, rel.t2_s, rel.delta),
        truth=(truth.t_s, truth.poses),
        align="none",
        lost_m=0.5,
    )
    s = ev.summary()
    return {
        "relation_trans_m": s["relations"]["trans_error_m"]["mean"],
        "relation_rot_deg": s["relations"]["rot_error_deg"]["mean"],
        "keyframe_mean_m": s["absolute"]["position_error_m"]["mean"],
        "lost": s["absolute"]["lost"],
        "median_ms_per_scan": float(np.nanmedian(times) * 1e3),
    }


def _real(data: Path, out: Path, log) -> dict:
    from vecloc.bench.real import _read_init
    from vecloc.io.trajectory import read_relations, read_trajectory
    from vecloc.logs import read_scans
    from vecloc.mapbuild import KIND_DROPPED, build_map_from_log, save_built_map
    from vecloc.params import SegmentationParams
    from vecloc.vmap import load_map

    res = {}
    for name, (corrected, raw, relations, ref) in REAL_SETS.items():
        t0 = time.perf_counter()
        sp = SegmentationParams(beam_step_rad=BEAM_STEP_RAD[name]) if name in BEAM_STEP_RAD else SegmentationParams()
        built = build_map_from_log(data / corrected, segmentation=sp, progress_label=None)
        t_build = time.perf_counter() - t0
        save_built_map(built, out / f"{name}-built.dxf", overwrite=True)
        vm = save_built_map(built, out / f"{name}-built.json", overwrite=True)
        ref_map = load_map(data / ref / "map.dxf")
        scans, _ = read_scans(data / raw)
        rel = read_relations(data / relations)
        truth = read_trajectory(data / ref / "keyframes.csv")
        init = _read_init(data / ref / "init.txt")
        on_built = _localize(vm, scans, init, rel, truth)
        log(f"{name}: built map localized")
        on_ref = _localize(ref_map, scans, init, rel, truth)
        gain = 1.0 - on_built["relation_trans_m"] / on_ref["relation_trans_m"]
        res[name] = {
            "built_vectors": len(vm),
            "built_walls": built.count(0),
            "built_furniture": built.count(1),
            "dropped": built.count(KIND_DROPPED),
            "reference_vectors": len(ref_map),
            "build_s": t_build,
            "built": on_built,
            "reference": on_ref,
            "relation_gain": gain,
            "target_met": bool(gain >= TARGET_GAIN),
        }
        _figure(built, ref_map, out / "figures" / f"{name}-built.png", name, _scan_points(data / corrected, sp))
    return res


def _scan_points(log_path: Path, sp) -> np.ndarray:
    """The corrected log's scan points in the map frame (every scan at its own pose)."""
    from vecloc.calibrate import apply_sensor_params
    from vecloc.logs import ScanStream
    from vecloc.scan import scan_points_xy

    out = []
    with ScanStream(log_path) as stream:
        for scan in stream:
            x, y, th = scan.odom_pose
            pts = scan_points_xy(apply_sensor_params(scan, sp), sp.min_range_m, 30.0)
            c, s = math.cos(th), math.sin(th)
            out.append(pts @ np.array([[c, s], [-s, c]]) + (x, y))
    return np.vstack(out)


def _figure(built, ref_map, path: Path, title: str, points_xy: np.ndarray | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from vecloc.mapbuild import KIND_DROPPED

    fig, ax = plt.subplots(figsize=(9, 9))
    if points_xy is not None:
        ax.scatter(points_xy[:, 0], points_xy[:, 1], s=0.2, c="#909090", linewidths=0)
    ax.add_collection(LineCollection(ref_map.segments.reshape(-1, 2, 2), colors="#e08080", linewidths=3, alpha=0.5))
    for kind, colour in ((KIND_DROPPED, "#d0b000"), (1, "#2060d0"), (0, "black")):
        seg = built.segments[built.kind == kind]
        ax.add_collection(LineCollection(seg.reshape(-1, 2, 2), colors=colour, linewidths=0.9))
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_title(
        f"{title}: built walls (black), furniture (blue), dropped (yellow); reference map (red); scans (grey)",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _walls(tmp: Path) -> dict:
    from vecloc.mapbuild import KIND_DROPPED, MapBuildParams, PoseLookup, build_map
    from vecloc.sim.simulate import SimConfig, simulate_run

    world = corridor_world(tmp)
    run = simulate_run(world, SimConfig(seed=0, odom_noise_frac=0.0), max_scans=1800)
    built = build_map(
        run.scans, PoseLookup(run.times_s, run.truth_xyt), MapBuildParams(min_move_m=0.0, min_turn_rad=0.0)
    )
    acc = wall_accuracy(built.segments[built.kind != KIND_DROPPED], world.map.segments)
    acc["scans"] = len(run.scans)
    acc["target_met"] = bool(
        acc["max_line_error_m"] <= 0.01 and acc["max_run_past_end_m"] <= 0.05 and acc["vectors_on_no_wall"] == 0
    )
    return acc


def _speed(tmp: Path, n_scans: int) -> dict:
    from vecloc.sim.output import write_carmen
    from vecloc.sim.simulate import SimConfig, simulate_run
    from vecloc.sim.worlds import clean_world

    run = simulate_run(clean_world(), SimConfig(seed=3), max_scans=n_scans)
    # the log's own poses are the truth: a corrected log
    import dataclasses

    from vecloc.sim.simulate import SimRun

    scans = [dataclasses.replace(s, odom_pose=tuple(p)) for s, p in zip(run.scans, run.truth_xyt.tolist())]
    log_path = tmp / "speed.clf"
    write_carmen(SimRun(scans, run.truth_xyt, run.times_s, run.obstacle_ratio, run.map), log_path)
    code = (
        "import sys, time, resource\n"
        "from vecloc.mapbuild import MapBuildParams, build_map_from_log\n"
        "t = time.perf_counter()\n"
        f"b = build_map_from_log({str(log_path)!r}, params=MapBuildParams(min_move_m=0.0, min_turn_rad=0.0), "
        "progress_label=None)\n"
        "print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, b.stats['scans_used'], "
        "len(b))\n"
    )
    # compile the kernels once so that the timed run measures the work, not the first-run compilation
    subprocess.run([sys.executable, "-c", "import vecloc.extraction"], check=True)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.split()
    wall = time.perf_counter() - t0
    build_s, rss_kb, used, vectors = float(out[0]), int(out[1]), int(out[2]), int(out[3])
    return {
        "scans": len(scans),
        "beams": scans[0].n_beams,
        "scans_used": used,
        "vectors": vectors,
        "build_s": build_s,
        "process_wall_s": wall,
        "peak_rss_mb": rss_kb / 1024.0,
        "target_met": bool(wall <= 60.0 and rss_kb / 1024.0 <= 1024.0),
    }


def main(args: argparse.Namespace) -> int:
    from vecloc.atomic import AtomicFile
    from vecloc.bench.machine import commit, machine_info
    from vecloc.errors import LogError, OutputError

    data = Path(args.data) if getattr(args, "data", None) else Path.cwd() / ".." / "shared" / "data"
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file; give a folder")
    if (out / "results.json").exists() and not getattr(args, "force", False):
        raise OutputError(f"{out / 'results.json'} exists; refusing to overwrite it (use --force or another --out)")
    (out / "figures").mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(f"bench: {msg}", file=sys.stderr, flush=True)

    res: dict = {"machine": machine_info(), "commit": commit()}
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        res["walls"] = _walls(tmp)
        w = res["walls"]
        print(
            f"wall lines (simulated corridor, {w['scans']} scans, true poses): {w['vectors']} vectors, line error max "
            f"{w['max_line_error_m'] * 100:.2f} cm (median {w['median_line_error_m'] * 1000:.1f} mm), run past a "
            f"wall's end max {w['max_run_past_end_m'] * 100:.2f} cm, {w['vectors_on_no_wall']} on no wall: "
            f"{'met' if w['target_met'] else 'MISSED'} (<= 1 cm, <= 5 cm, 0)"
        )
        res["speed"] = _speed(tmp, int(getattr(args, "scans", 5000)))
        sp = res["speed"]
        print(
            f"speed: map build of {sp['scans']} scans x {sp['beams']} beams ({sp['scans_used']} used) in "
            f"{sp['process_wall_s']:.1f} s (build {sp['build_s']:.1f} s), peak RSS {sp['peak_rss_mb']:.0f} MB: "
            f"{'met' if sp['target_met'] else 'MISSED'} (<= 60 s, <= 1 GB)"
        )
    if not getattr(args, "no_real", False):
        if not data.is_dir():
            raise LogError(f"data folder {data} does not exist; give it with --data DIR (or --no-real)")
        res["real"] = _real(data, out, log)
        for name, r in res["real"].items():
            b, f = r["built"], r["reference"]
            print(
                f"{name}: built map {r['built_vectors']} vectors ({r['built_walls']} walls, {r['built_furniture']} "
                f"furniture; {r['dropped']} dropped) vs reference {r['reference_vectors']}: relation error "
                f"{b['relation_trans_m']:.4f} m / {b['relation_rot_deg']:.3f} deg vs {f['relation_trans_m']:.4f} m / "
                f"{f['relation_rot_deg']:.3f} deg ({r['relation_gain'] * 100:+.1f} % lower; target >= 10 %: "
                f"{'met' if r['target_met'] else 'MISSED'}); keyframe error {b['keyframe_mean_m']:.3f} vs "
                f"{f['keyframe_mean_m']:.3f} m, lost {b['lost']} vs {f['lost']}"
            )
    with AtomicFile(out / "results.json", overwrite=True) as fh:
        fh.fh.write(json.dumps(res, indent=2) + "\n")
    log(f"wrote {out / 'results.json'}")
    return 0
