"""The logs a parameter set is scored on: a log with its map, start pose and truth (relations,
a map-frame truth), or a world of the simulated suite; and the set files that list several.

A set file (TOML) lists logs and worlds; paths are relative to the file::

    [[log]]
    name = "aces"                       # default: the log's file name
    log = "../shared/data/rosbag/aces.sort.bag"
    map = "../shared/data/real/aces/map.dxf"
    relations = "../shared/data/rosbag/aces.relations"
    truth = "../shared/data/real/aces/keyframes.csv"
    init = "../shared/data/real/aces/init.txt"   # or [x, y, theta], or "global"; default: first odometry pose
    max_scans = 3000                    # only the first scans (default: all)
    weight = 1.0                        # its weight in the mean over the logs

    [[world]]                           # a world of the simulated suite (vecloc bench robustness)
    kind = "office"                     # office, corridor, hall, openplan
    seed = 0
    ratio = 0.15                        # obstacle ratio
    noise = 0.10                        # odometry noise (share of the wheel travel)
    max_scans = 2500

:func:`load_case` reads a spec once; the result (scans, map, truth) is what the workers keep.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vecloc.errors import LogError, ParameterError

__all__ = ["Case", "CaseSpec", "load_case", "load_cases", "read_set_file", "world_spec"]


@dataclass(frozen=True)
class CaseSpec:
    """Where one log and its truth come from (files), or which simulated world (``world``)."""

    name: str
    log: Path | None = None
    map: Path | None = None
    relations: Path | None = None
    truth: Path | None = None
    init: tuple[float, float, float] | str | None = None
    max_scans: int | None = None
    weight: float = 1.0
    world: tuple[str, int, float, float] | None = None  # kind, seed, obstacle ratio, odometry noise

    def describe(self) -> dict:
        out: dict[str, Any] = {"name": self.name, "weight": self.weight}
        if self.world is not None:
            kind, seed, ratio, noise = self.world
            out["world"] = {"kind": kind, "seed": seed, "ratio": ratio, "noise": noise}
        for k in ("log", "map", "relations", "truth"):
            v = getattr(self, k)
            if v is not None:
                out[k] = str(v)
        if self.init is not None:
            out["init"] = self.init if isinstance(self.init, str) else list(self.init)
        if self.max_scans is not None:
            out["max_scans"] = self.max_scans
        return out


@dataclass(frozen=True, eq=False)
class Case:
    """A loaded log: scans, map, start pose, relations ``(t1_s, t2_s, delta)`` and a map-frame truth
    ``(t_s, poses)`` when known. Plain data: pickled to worker processes and Ray actors."""

    name: str
    scans: list
    map: Any  # VectorMap
    init: tuple[float, float, float] | str | None
    relations: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    truth: tuple[np.ndarray, np.ndarray] | None
    weight: float = 1.0
    spec: CaseSpec | None = field(default=None, compare=False)

    @property
    def n_scans(self) -> int:
        return len(self.scans)


def _read_init(path: Path) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in path.read_text().strip().split(","))
    except (OSError, ValueError) as err:
        raise LogError(f"{path}: expected X,Y,THETA (m, m, rad)") from err
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise LogError(f"{path}: expected X,Y,THETA (m, m, rad)")
    return vals  # type: ignore[return-value]


def _init_value(value, where: str, root: Path | None):
    if value is None:
        return None
    if isinstance(value, str):
        if value.strip().lower() == "global":
            return "global"
        p = Path(value)
        if root is not None and not p.is_absolute():
            p = root / p
        if p.is_file():
            return _read_init(p)
        try:
            vals = tuple(float(v) for v in value.split(","))
        except ValueError:
            vals = ()
        if len(vals) == 3 and all(math.isfinite(v) for v in vals):
            return vals
        raise ParameterError(f"{where}: init must be [x, y, theta], 'global', X,Y,THETA or a file holding it")
    if isinstance(value, list | tuple) and len(value) == 3 and all(isinstance(v, int | float) for v in value):
        return tuple(float(v) for v in value)
    raise ParameterError(f"{where}: init must be [x, y, theta], 'global', X,Y,THETA or a file holding it")


def world_spec(
    kind: str, seed: int, ratio: float, *, noise: float = 0.10, max_scans: int | None = 2500, weight: float = 1.0
) -> CaseSpec:
    """A world of the simulated suite (:mod:`vecloc.bench.robustness`), driven with odometry."""
    from vecloc.sim.procedural import KINDS

    if kind not in KINDS:
        raise ParameterError(f"world kind must be one of {', '.join(KINDS)}, got {kind!r}")
    name = f"{kind}-{seed}-{round(ratio * 100)}/odom{round(noise * 100)}"
    return CaseSpec(name, max_scans=max_scans, weight=weight, world=(kind, int(seed), float(ratio), float(noise)))


def read_set_file(path: str | os.PathLike[str]) -> list[CaseSpec]:
    """The logs and worlds of a set file (see the module doc); paths relative to the file."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as err:
        raise ParameterError(f"cannot read set file {p}: {err.strerror}") from err
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ParameterError(f"set file {p} is not valid TOML: {err}") from err
    unknown = set(data) - {"log", "world"}
    if unknown:
        raise ParameterError(
            f"set file {p}: unknown table(s) {', '.join(sorted(unknown))} (expected [[log]], [[world]])"
        )
    root = p.parent
    specs: list[CaseSpec] = []
    for k, entry in enumerate(data.get("log", [])):
        where = f"{p} [[log]] #{k + 1}"
        if not isinstance(entry, dict):
            raise ParameterError(f"{where}: must be a table")
        bad = set(entry) - {"name", "log", "map", "relations", "truth", "init", "max_scans", "weight"}
        if bad:
            raise ParameterError(f"{where}: unknown key(s) {', '.join(sorted(bad))}")
        for key in ("log", "map"):
            if key not in entry:
                raise ParameterError(f"{where}: '{key}' is missing")

        def rel(v, _root=root):
            q = Path(v)
            return q if q.is_absolute() else _root / q

        specs.append(
            CaseSpec(
                name=str(entry.get("name") or Path(entry["log"]).name),
                log=rel(entry["log"]),
                map=rel(entry["map"]),
                relations=rel(entry["relations"]) if "relations" in entry else None,
                truth=rel(entry["truth"]) if "truth" in entry else None,
                init=_init_value(entry.get("init"), where, root),
                max_scans=_positive_int(entry.get("max_scans"), where),
                weight=_weight(entry.get("weight", 1.0), where),
            )
        )
    for k, entry in enumerate(data.get("world", [])):
        where = f"{p} [[world]] #{k + 1}"
        bad = set(entry) - {"kind", "seed", "ratio", "noise", "max_scans", "weight"}
        if bad:
            raise ParameterError(f"{where}: unknown key(s) {', '.join(sorted(bad))}")
        specs.append(
            world_spec(
                str(entry.get("kind", "")),
                int(entry.get("seed", 0)),
                float(entry.get("ratio", 0.15)),
                noise=float(entry.get("noise", 0.10)),
                max_scans=_positive_int(entry.get("max_scans", 2500), where),
                weight=_weight(entry.get("weight", 1.0), where),
            )
        )
    if not specs:
        raise ParameterError(f"set file {p} lists no [[log]] or [[world]]")
    names = [s.name for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ParameterError(f"set file {p}: names used twice: {', '.join(dup)} (give each a 'name')")
    return specs


def _positive_int(v, where: str) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ParameterError(f"{where}: max_scans must be a positive integer, got {v!r}")
    return int(v)


def _weight(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0):
        raise ParameterError(f"{where}: weight must be a positive number, got {v!r}")
    return float(v)


def _load_world(spec: CaseSpec) -> Case:
    # the very runs of the simulated suite (issue 11): same worlds (and world cache), seeds and speeds
    from vecloc.bench.robustness import ODOM_PERIOD_S, ODOM_SPEED_MPS, Group, _world, default_cache_dir
    from vecloc.sim.procedural import suite_config
    from vecloc.sim.simulate import simulate_run, with_odometry_noise

    assert spec.world is not None
    kind, seed, ratio, noise = spec.world
    g = Group(kind, seed, ratio, ("odom",))
    world = _world(kind, seed, ratio, str(default_cache_dir()))
    cfg = suite_config(speed_mps=ODOM_SPEED_MPS, scan_period_s=ODOM_PERIOD_S, odom_noise_frac=0.1, seed=g.sim_seed)
    run = with_odometry_noise(simulate_run(world, cfg, max_scans=spec.max_scans), noise)
    truth = (np.asarray(run.times_s, np.float64), np.asarray(run.truth_xyt, np.float64))
    init = tuple(float(v) for v in run.truth_xyt[0])
    return Case(spec.name, list(run.scans), world.map, init, None, truth, spec.weight, spec)  # type: ignore[arg-type]


def load_case(spec: CaseSpec) -> Case:
    """Read a log, its map and truth (or simulate a world) once; raises LogError / MapError."""
    if spec.world is not None:
        return _load_world(spec)
    from vecloc.io.trajectory import read_relations, read_trajectory
    from vecloc.logs import read_scans
    from vecloc.vmap import load_map

    assert spec.log is not None and spec.map is not None
    for what, p in (("log", spec.log), ("map", spec.map), ("relations", spec.relations), ("truth", spec.truth)):
        if p is not None and not Path(p).is_file():
            raise LogError(f"{spec.name}: {what} file {p} does not exist")
    scans, _ = read_scans(spec.log)
    if spec.max_scans is not None:
        scans = scans[: spec.max_scans]
    vm = load_map(spec.map)
    rel = None
    if spec.relations is not None:
        r = read_relations(spec.relations)
        rel = (r.t1_s, r.t2_s, r.delta)
    truth = None
    if spec.truth is not None:
        tr = read_trajectory(spec.truth)
        truth = (tr.t_s, tr.poses)
    return Case(spec.name, scans, vm, spec.init, rel, truth, spec.weight, spec)


def load_cases(specs: Sequence[CaseSpec]) -> list[Case]:
    return [load_case(s) for s in specs]
