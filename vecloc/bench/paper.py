"""``vecloc bench quick|paper --out DIR``: the paper's experiments, reproduced on this machine.

- Table 5 / Fig. 14: the proposed method, WLS (Borges & Aldon) and IDC (Lu & Milios) localize a
  robot through the clean (~15.67 % obstacle ratio) and cluttered (~69.11 %) simulated worlds; mean
  position error per method, and the proposed method's error with its +-3 sigma bounds over time.
- Table 2 / Fig. 5: extraction time vs number of segments, sequential vs split-and-merge.
- Table 3 / Fig. 7: matching time vs map size, full search vs candidate region.
- Table 6: time per localization step (extract, match, estimate) against the LMS200's scan period.
- Fig. 18: the trajectory and the scans, placed at the estimated poses, over the map.

``paper`` runs the worlds' whole paths with three seeds and 1,000 extractions per point; ``quick``
the whole paths with one seed, localizing one scan in six, with fewer timing runs and maps up to
10,000 vectors, as a check that the bench still runs. Both write
``results.json``, ``report.md`` and ``figures/*.png`` in DIR.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from vecloc.bench.machine import commit, machine_info, pin_one_core
from vecloc.errors import OutputError

__all__ = ["PAPER", "main", "method_metrics"]

#: the paper's figures, for the report
PAPER = {"obstacle_ratio": {"clean": 0.1567, "cluttered": 0.6911}, "lms200_period_s": 0.026}

#: LMS200 telegram of one 361-beam scan: 733 bytes at 500 kbaud, 10 bits per byte (8N1) [s]
LMS200_TRANSFER_S = 733 * 10 / 500_000

METHODS = ("proposed", "wls", "idc")


# -- metrics ----------------------------------------------------------------------------------------
def method_metrics(poses: np.ndarray, covs: np.ndarray | None, truth: np.ndarray, times_s: np.ndarray, status) -> dict:
    """Error statistics of one method on one run."""
    err = poses - truth
    err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
    pos = np.hypot(err[:, 0], err[:, 1])
    out = {
        "scans": int(pos.shape[0]),
        "mean_position_error_m": float(pos.mean()),
        "median_position_error_m": float(np.median(pos)),
        "max_position_error_m": float(pos.max()),
        "mean_heading_error_deg": float(np.degrees(np.abs(err[:, 2]).mean())),
        "lost_share": float((pos > 0.5).mean()),
        "median_time_ms": float(np.median(times_s) * 1e3),
        "mean_time_ms": float(np.mean(times_s) * 1e3),
        "status": {s: int(c) for s, c in zip(*np.unique(np.asarray(status), return_counts=True))},
    }
    if covs is not None and np.isfinite(covs).all():
        sig = np.sqrt(np.maximum(np.diagonal(covs, axis1=1, axis2=2), 0.0))
        inside = (np.abs(err) <= 3 * sig).mean(axis=0)
        out["inside_3sigma"] = dict(zip(("x", "y", "theta"), inside.round(4).tolist()))
    return out


def _average(rows: list[dict]) -> dict:
    """Mean over seeds of the mean-type figures, max of the maxima."""
    out = {"runs": len(rows), "per_seed_mean_position_error_m": [r["mean_position_error_m"] for r in rows]}
    for k in ("mean_position_error_m", "median_position_error_m", "mean_heading_error_deg", "lost_share"):
        out[k] = float(np.mean([r[k] for r in rows]))
    out["max_position_error_m"] = float(max(r["max_position_error_m"] for r in rows))
    out["median_time_ms"] = float(np.median([r["median_time_ms"] for r in rows]))
    out["mean_time_ms"] = float(np.mean([r["mean_time_ms"] for r in rows]))
    if all("inside_3sigma" in r for r in rows):
        out["inside_3sigma"] = {a: float(np.mean([r["inside_3sigma"][a] for r in rows])) for a in ("x", "y", "theta")}
    status: dict[str, int] = {}
    for r in rows:
        for s, c in r["status"].items():
            status[s] = status.get(s, 0) + c
    out["status"] = status
    return out


# -- experiments ------------------------------------------------------------------------------------------
def _localization(quick: bool, seed: int, log) -> tuple[dict, dict, dict]:
    """Table 5 for both worlds; returns (obstacle ratios, per-world per-method metrics, kept runs for figures)."""
    from vecloc.baselines.common import run_proposed
    from vecloc.baselines.idc import run_idc
    from vecloc.baselines.wls import run_wls
    from vecloc.progress import progress
    from vecloc.sim.simulate import SimConfig, simulate_run
    from vecloc.sim.worlds import clean_world, cluttered_world

    seeds = [seed] if quick else [seed, seed + 1, seed + 2]
    # quick: the whole path is simulated (so the obstacle ratio is the whole path's), one scan in
    # six is localized (the odometry between them is integrated at the full rate)
    stride = 6 if quick else 1
    runners = {"proposed": run_proposed, "wls": run_wls, "idc": run_idc}
    ratios: dict[str, float] = {}
    detail: dict[str, dict] = {}
    keep: dict[str, dict] = {}
    for world in (clean_world(), cluttered_world()):
        per_method: dict[str, list[dict]] = {m: [] for m in METHODS}
        world_ratios = []
        for k, s in enumerate(seeds):
            run = simulate_run(world, SimConfig(seed=s))
            world_ratios.append(run.obstacle_ratio)
            view = {
                "scans": run.scans[::stride],
                "truth": run.truth_xyt[::stride],
                "times": run.times_s[::stride],
                "odom": run.odom_xyt[::stride],
            }
            init = tuple(run.truth_xyt[0])
            results = {}
            if k == 0:  # compile and warm every method once, so that no timing includes it
                for m in METHODS:
                    runners[m](run.map, view["scans"][:20], None, init)
            for m in METHODS:
                label = f"{world.name} seed {s} {m}"
                res = runners[m](run.map, progress(view["scans"], label=f"{label:<24}"), None, init)
                results[m] = res
                met = method_metrics(res.poses, res.covs, view["truth"], res.times_s, res.status)
                per_method[m].append(met)
                log(
                    f"{label}: mean {met['mean_position_error_m'] * 1e3:.2f} mm, "
                    f"max {met['max_position_error_m'] * 1e3:.1f} mm"
                )
            if k == 0:
                keep[world.name] = {"world": world, "run": run, "results": results, **view}
        ratios[world.name] = float(np.mean(world_ratios))
        detail[world.name] = {m: _average(rows) for m, rows in per_method.items()}
        detail[world.name]["obstacle_ratio_per_seed"] = world_ratios
    return ratios, detail, keep


#: the project's map of the paper's real run and the path its README gives (maps/README.md)
CORRIDOR_DXF = Path(__file__).resolve().parents[2] / "maps" / "corridor.dxf"
CORRIDOR_LAYERS = ("WALLS", "DOORS", "GLASS")
CORRIDOR_PATH_XY = ((0.0, 0.0), (60.0, 0.0), (60.0, 30.0), (15.0, 30.0))


def _corridor(quick: bool, seed: int, log) -> tuple[dict | None, dict | None]:
    """The proposed method through ``maps/corridor.dxf``, the stand-in for the paper's real run
    (135 m, two corners, 41 doors); None when the map is not there (an installed package)."""
    from vecloc.baselines.common import run_proposed
    from vecloc.progress import progress
    from vecloc.sim.simulate import SimConfig, simulate_run
    from vecloc.sim.worlds import load_world

    if not CORRIDOR_DXF.is_file():
        log(f"{CORRIDOR_DXF} not found: no corridor run")
        return None, None
    stride = 6 if quick else 1
    world = load_world(CORRIDOR_DXF, path_xy=np.array(CORRIDOR_PATH_XY), map_layers=CORRIDOR_LAYERS)
    run = simulate_run(world, SimConfig(seed=seed))
    view = {
        "scans": run.scans[::stride],
        "truth": run.truth_xyt[::stride],
        "times": run.times_s[::stride],
        "odom": run.odom_xyt[::stride],
    }
    label = "corridor proposed"
    res = run_proposed(run.map, progress(view["scans"], label=f"{label:<24}"), None, tuple(run.truth_xyt[0]))
    met = method_metrics(res.poses, res.covs, view["truth"], res.times_s, res.status)
    met |= {
        "map": "maps/corridor.dxf",
        "map_layers": list(CORRIDOR_LAYERS),
        "path_m": world.path_length_m,
        "map_vectors": len(world.map),
        "obstacle_ratio": run.obstacle_ratio,
        "scans_simulated": len(run.scans),
    }
    log(f"corridor: mean {met['mean_position_error_m'] * 1e3:.2f} mm, max {met['max_position_error_m'] * 1e3:.1f} mm")
    return met, {"world": world, "run": run, "results": {"proposed": res}, **view}


def _table6(keep: dict) -> dict:
    """Per-step times of the proposed method (ms) and the LMS200 transfer, per world."""
    out = {}
    for name, k in keep.items():
        t = k["results"]["proposed"].meta["timings_s"]
        row = {
            step: {
                "mean_ms": float(np.mean(v) * 1e3),
                "median_ms": float(np.median(v) * 1e3),
                "p95_ms": float(np.percentile(v, 95) * 1e3),
            }
            for step, v in t.items()
        }
        row["lms200_transfer_ms"] = LMS200_TRANSFER_S * 1e3
        row["transfer_plus_localization_ms"] = LMS200_TRANSFER_S * 1e3 + row["total"]["mean_ms"]
        row["scan_period_ms"] = k["run"].config.scan_period_s * 1e3
        out[name] = row
    return out


# -- figures ---------------------------------------------------------------------------------------------------
def _figures(fig_dir: Path, keep: dict, table2: list[dict], table3: list[dict]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vecloc.scan import scan_points_xy

    names = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        fig.savefig(fig_dir / name, dpi=110)
        plt.close(fig)
        names.append(name)

    # Fig. 5: extraction time vs segments
    fig, ax = plt.subplots(figsize=(6, 4))
    seg = [r["segments"] for r in table2]
    ax.plot(seg, [r["sequential_us"] for r in table2], "o-", label="sequential (proposed)")
    ax.plot(seg, [r["split_and_merge_us"] for r in table2], "s--", label="split-and-merge")
    ax.set(xlabel="segments per scan", ylabel="mean extraction time [us]", title="Vector extraction (Fig. 5)")
    ax.grid(alpha=0.3)
    ax.legend()
    save(fig, "fig5_extraction_time.png")

    # Fig. 7: matching time vs map size
    fig, ax = plt.subplots(figsize=(6, 4))
    mv = [r["map_vectors"] for r in table3]
    ax.loglog(mv, [r["full_search_us"] for r in table3], "s--", label="full search")
    ax.loglog(mv, [r["candidate_region_us"] for r in table3], "o-", label="candidate region (proposed)")
    ax.set(xlabel="map vectors", ylabel="mean matching time per scan [us]", title="Vector matching (Fig. 7)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    save(fig, "fig7_matching_time.png")

    for name, k in keep.items():
        res = k["results"]
        t, truth, odom = k["times"], k["truth"], k["odom"]
        # Fig. 14: error with +-3 sigma bounds, proposed method
        p = res["proposed"]
        err = p.poses - truth
        err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
        sig = np.sqrt(np.maximum(np.diagonal(p.covs, axis1=1, axis2=2), 0.0))
        fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for i, (lab, scale, unit) in enumerate((("x", 1e3, "mm"), ("y", 1e3, "mm"), ("theta", 180 / np.pi, "deg"))):
            axs[i].fill_between(
                t, -3 * sig[:, i] * scale, 3 * sig[:, i] * scale, color="C0", alpha=0.2, label="+-3 sigma"
            )
            axs[i].plot(t, err[:, i] * scale, "C3", lw=0.8, label="error")
            axs[i].set_ylabel(f"{lab} error [{unit}]")
            axs[i].grid(alpha=0.3)
            lim = np.percentile(np.abs(np.r_[err[:, i], 3 * sig[:, i]]) * scale, 99.5) * 1.2
            axs[i].set_ylim(-lim, lim)
        axs[0].legend(loc="upper right")
        fig_no = "Fig. 19" if name == "corridor" else "Fig. 14"
        axs[0].set_title(f"Proposed method, {name} world: error and +-3 sigma bounds ({fig_no})")
        axs[-1].set_xlabel("time [s]")
        save(fig, f"fig14_error_bounds_{name}.png" if name != "corridor" else "fig19_bounds_corridor.png")

        # position error of the three methods
        fig, ax = plt.subplots(figsize=(8, 3.5))
        for m, style in zip(METHODS, ("C0-", "C1-", "C2-")):
            if m not in res:
                continue
            e = np.hypot(*(res[m].poses[:, :2] - truth[:, :2]).T)
            ax.semilogy(t, np.maximum(e, 1e-5), style, lw=0.8, label=f"{m} (mean {e.mean() * 1e3:.1f} mm)")
        ax.set(xlabel="time [s]", ylabel="position error [m]", title=f"{name} world: position error")
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="lower right")
        save(fig, f"table5_error_{name}.png" if name != "corridor" else "error_corridor.png")

        # Fig. 18: trajectory and scans at the estimated poses over the map
        w = k["world"]
        fig, ax = plt.subplots(figsize=(9, 6.5))
        step = max(1, len(k["scans"]) // 300)
        for i, scan in enumerate(k["scans"][::step]):
            pose = p.poses[i * step]
            pts = scan_points_xy(scan, 0.05, 7.9)
            c, s = math.cos(pose[2]), math.sin(pose[2])
            ax.plot(
                pose[0] + c * pts[:, 0] - s * pts[:, 1],
                pose[1] + s * pts[:, 0] + c * pts[:, 1],
                ",",
                color="C0",
                alpha=0.25,
            )
        for x1, y1, x2, y2 in w.obstacles_xy:
            ax.plot([x1, x2], [y1, y2], color="0.6", lw=0.8)
        for x1, y1, x2, y2 in w.map.segments:
            ax.plot([x1, x2], [y1, y2], "k-", lw=1.2)
        ax.plot(truth[:, 0], truth[:, 1], "g-", lw=1.5, label="true path")
        ax.plot(p.poses[:, 0], p.poses[:, 1], "r--", lw=1.0, label="estimated (proposed)")
        ax.plot(odom[:, 0], odom[:, 1], ":", color="C1", lw=1.0, label="odometry")
        ax.set_aspect("equal")
        ax.set(xlabel="x [m]", ylabel="y [m]", title=f"{name} world: scans at the estimated poses (Fig. 18)")
        ax.legend(loc="upper left", fontsize=8)
        save(fig, f"fig18_trajectory_{name}.png")
    return names


# -- report -------------------------------------------------------------------------------------------------------
def _report(res: dict, figures: list[str]) -> str:
    mm = 1e3
    lines = [
        f"# vecloc bench {res['mode']}: the paper's experiments",
        "",
        f"Machine: {res['machine']['cpu']} ({res['machine']['cores']} cores, {res['machine']['system']}, "
        f"Python {res['machine']['python']}, numpy {res['machine']['numpy']}); timings on one core; "
        f"load average at the start {res['machine']['load_average_1_5_15min']} (1, 5, 15 min) on this shared "
        "machine. "
        f"Commit {res['commit']}. Wall time {res['wall_time_s']:.0f} s. Seeds {res['seeds']}.",
        "",
        "Simulation (paper Sec. 3.1): SICK LMS200, 180 deg at 0.5 deg (361 beams), 8 m mode, 1 cm range noise, "
        "mm resolution, one scan every 26.64 ms; differential-drive robot at 0.3 m/s, odometry noise 10 % of "
        f"each wheel's rotation. Scans localized per run: {res['scans_per_run']}"
        + (
            f" (one in {res['localized_every_nth_scan']}; odometry integrated at the full rate)."
            if res["localized_every_nth_scan"] > 1
            else "."
        ),
        "",
        "## Obstacle ratio",
        "",
        "| world | this bench | paper |",
        "|---|---|---|",
    ]
    for w in ("clean", "cluttered"):
        lines.append(f"| {w} | {res['obstacle_ratio'][w] * 100:.2f} % | {PAPER['obstacle_ratio'][w] * 100:.2f} % |")
    lines += [
        "",
        "## Table 5: position error",
        "",
        "| world | method | mean [mm] | per seed [mm] | median [mm] | max [mm] | mean heading [deg] | "
        "lost (>0.5 m) | inside 3 sigma x / y / theta | median time [ms] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for w in ("clean", "cluttered"):
        for m in METHODS:
            d = res["table5_detail"][w][m]
            ins = d.get("inside_3sigma")
            ins_s = f"{ins['x'] * 100:.1f} / {ins['y'] * 100:.1f} / {ins['theta'] * 100:.1f} %" if ins else "-"
            lines.append(
                f"| {w} | {m} | {d['mean_position_error_m'] * mm:.2f} | "
                + " / ".join(f"{v * mm:.1f}" for v in d["per_seed_mean_position_error_m"])
                + f" | {d['median_position_error_m'] * mm:.2f} | "
                f"{d['max_position_error_m'] * mm:.1f} | {d['mean_heading_error_deg']:.3f} | "
                f"{d['lost_share'] * 100:.1f} % | {ins_s} | {d['median_time_ms']:.2f} |"
            )
    best = {w: min(METHODS, key=lambda m, w=w: res["table5"][w][m]) for w in ("clean", "cluttered")}
    lines += [
        "",
        "Lowest mean error: " + ", ".join(f"{w}: **{m}**" for w, m in best.items()) + ". "
        "WLS: Borges & Aldon's weighted least squares on split-and-merge lines and corner points, fused with "
        "the same odometry prediction as the proposed method. IDC: Lu & Milios' iterative dual correspondence "
        "against a virtual scan ray-cast from the map at the predicted pose (odometry only as its start).",
        "",
        "## Table 2: vector extraction time (mean per scan)",
        "",
        "| segments | sequential [us] | split-and-merge [us] | kernels alone: sequential / split-and-merge [us] | "
        "vectors found (seq / s&m) |",
        "|---|---|---|---|---|",
    ]
    for r in res["table2"]:
        f = r["vectors_found"]
        lines.append(
            f"| {r['segments']} | {r['sequential_us']:.1f} | {r['split_and_merge_us']:.1f} | "
            f"{r['sequential_kernel_us']:.1f} / {r['split_and_merge_kernel_us']:.1f} | "
            f"{f['sequential']:.1f} / {f['split_and_merge']:.1f} |"
        )
    lines += [
        "",
        f"{res['table2_runs']} scans per point.",
        "",
        "## Table 3: vector matching time (mean per scan)",
        "",
        "| map vectors | full search [us] | candidate region [us] |",
        "|---|---|---|",
    ]
    for r in res["table3"]:
        lines.append(f"| {r['map_vectors']:,} | {r['full_search_us']:.1f} | {r['candidate_region_us']:.1f} |")
    lines += [
        "",
        "## Table 6: time per localization step (proposed method)",
        "",
        "| world | extract [ms] | match [ms] | estimate [ms] | total mean / median / p95 [ms] | "
        "LMS200 transfer [ms] | transfer + localization [ms] | scan period [ms] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for w, r in res["table6"].items():
        lines.append(
            f"| {w} | {r['extract']['mean_ms']:.3f} | {r['match']['mean_ms']:.3f} | {r['estimate']['mean_ms']:.3f} | "
            f"{r['total']['mean_ms']:.3f} / {r['total']['median_ms']:.3f} / {r['total']['p95_ms']:.3f} | "
            f"{r['lms200_transfer_ms']:.2f} | {r['transfer_plus_localization_ms']:.2f} | {r['scan_period_ms']:.2f} |"
        )
    c = res["corridor"]
    if c is not None:
        ins = c.get("inside_3sigma", {"x": np.nan, "y": np.nan, "theta": np.nan})
        share = {s: n / max(c["scans"], 1) for s, n in c["status"].items()}
        lines += [
            "",
            "## The real run's stand-in: maps/corridor.dxf (Table 6, Figs. 18, 19)",
            "",
            "The paper's real run (135 m, two corners, 41 doors, 14,838 scans) has no public data; the project's "
            f"map of such a corridor ({c['map']}, layers {', '.join(c['map_layers'])}, {c['map_vectors']} map "
            f"vectors) is driven along the path of maps/README.md ({c['path_m']:.0f} m, "
            f"{c['scans_simulated']:,} scans, no objects outside the map). Proposed method: mean position error "
            f"{c['mean_position_error_m'] * mm:.2f} mm, max {c['max_position_error_m'] * mm:.1f} mm, "
            f"lost (>0.5 m) on {c['lost_share'] * 100:.1f} % of the scans; status "
            + ", ".join(f"{s} {v * 100:.1f} %" for s, v in sorted(share.items()))
            + f"; true error inside the 3-sigma bounds on {ins['x'] * 100:.1f} / {ins['y'] * 100:.1f} / "
            f"{ins['theta'] * 100:.1f} % of the scans (x / y / theta).",
        ]
    lines += [
        "",
        "The transfer time is the LMS200's 733-byte scan telegram at 500 kbaud (10 bits per byte); the paper "
        "reports under 1 ms of localization and 17.33 ms in all on a Pentium III 1 GHz.",
        "",
        "## Figures",
        "",
    ]
    lines += [f"![{f}](figures/{f})" for f in figures]
    return "\n".join(lines) + "\n"


def main(args: argparse.Namespace) -> int:
    """Run the bench; ``args.out`` (directory), ``args.quick``, ``args.seed`` (and optionally
    ``args.pin_core``, default true: time on one core, restored afterwards)."""
    t_start = time.perf_counter()
    out: Path = Path(args.out)
    try:
        (out / "figures").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create {out}: {err.strerror}") from err
    quick = bool(args.quick)
    core, affinity = pin_one_core() if getattr(args, "pin_core", True) else (None, None)
    try:
        return _main(args, out, quick, core, t_start)
    finally:
        if affinity is not None:
            os.sched_setaffinity(0, affinity)


def _main(args: argparse.Namespace, out: Path, quick: bool, core: int | None, t_start: float) -> int:
    from vecloc.bench.localize import extraction_timing, matching_timing

    def log(msg: str) -> None:
        print(f"bench: {msg}", file=sys.stderr, flush=True)

    ratios, detail, keep = _localization(quick, int(args.seed), log)
    corridor, corridor_keep = _corridor(quick, int(args.seed), log)
    if corridor_keep is not None:
        keep["corridor"] = corridor_keep
    log("table 2 (extraction timing)")
    runs2 = 100 if quick else 1000
    table2 = extraction_timing(runs=runs2, seed=int(args.seed))
    log("table 3 (matching timing)")
    sizes = (100, 1_000, 10_000) if quick else (100, 1_000, 10_000, 100_000)
    table3 = matching_timing(sizes=sizes, repeats=30 if quick else 200, seed=int(args.seed))
    table6 = _table6(keep)
    log("figures")
    figures = _figures(out / "figures", keep, table2, table3)
    res = {
        "mode": "quick" if quick else "paper",
        "machine": machine_info() | {"pinned_core": core},
        "commit": commit(),
        "seeds": [int(args.seed)] if quick else [int(args.seed) + i for i in range(3)],
        "scans_per_run": {w: len(k["scans"]) for w, k in keep.items()},
        "localized_every_nth_scan": 6 if quick else 1,
        "obstacle_ratio": ratios,
        "table5": {w: {m: detail[w][m]["mean_position_error_m"] for m in METHODS} for w in detail},
        "table5_detail": detail,
        "table2": table2,
        "table2_runs": runs2,
        "table3": table3,
        "table6": table6,
        "corridor": corridor,
        "sim_config": asdict(next(iter(keep.values()))["run"].config),
        "figures": figures,
    }
    res["wall_time_s"] = time.perf_counter() - t_start
    (out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    (out / "report.md").write_text(_report(res, figures))
    for w in ("clean", "cluttered"):
        t5 = res["table5"][w]
        log(
            f"{w}: obstacle ratio {ratios[w] * 100:.2f} %; mean position error proposed {t5['proposed'] * 1e3:.2f} mm, "
            f"WLS {t5['wls'] * 1e3:.2f} mm, IDC {t5['idc'] * 1e3:.2f} mm"
        )
    log(f"wrote {out / 'results.json'}, {out / 'report.md'} and {len(figures)} figures in {res['wall_time_s']:.0f} s")
    return 0
