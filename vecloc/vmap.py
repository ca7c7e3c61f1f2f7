"""The vector map (paper Sec. 2.1): directed segments q1 -> q2 with free space on their left.

A :class:`VectorMap` is immutable. Derived quantities (direction, unit normal pointing to the
free side, line offset rho, spatial index) are computed once, on first use. Maps load from the
project's JSON format or from DXF (:mod:`vecloc.dxf`), see :func:`load_map`.
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from vecloc.atomic import AtomicFile
from vecloc.errors import MapError, OutputError
from vecloc.spatial import GridIndex, build_grid_index

__all__ = ["JSON_UNITS_TO_M", "MAP_FORMAT", "MapProblem", "VectorMap", "load_map", "save_map"]

MAP_FORMAT = "vecloc-map"
MAP_VERSION = 1
#: length units a JSON map may be written in, and their size [m]
JSON_UNITS_TO_M = {"m": 1.0, "mm": 0.001, "cm": 0.01, "in": 0.0254, "ft": 0.3048}


@dataclass(frozen=True)
class MapProblem:
    """One finding of :meth:`VectorMap.problems` (kind: zero_length, non_finite, duplicate, ...)."""

    kind: str
    index: int
    detail: str = ""

    def __str__(self) -> str:
        return f"{self.kind} at vector {self.index}" + (f": {self.detail}" if self.detail else "")


@dataclass(frozen=True, eq=False)
class VectorMap:
    """Directed map vectors: ``start_xy[i] -> end_xy[i]`` [m], (M, 2) each, map frame.

    ``layer_ids[i]`` indexes ``layer_names``; ``meta`` holds provenance (source file, units, ...).
    """

    start_xy: np.ndarray
    end_xy: np.ndarray
    layer_ids: np.ndarray = None  # type: ignore[assignment]  # None: all on layer 0
    layer_names: tuple[str, ...] = ("0",)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        s = np.ascontiguousarray(np.asarray(self.start_xy, np.float64).reshape(-1, 2))
        e = np.ascontiguousarray(np.asarray(self.end_xy, np.float64).reshape(-1, 2))
        if s.shape != e.shape:
            raise MapError(f"map start points {s.shape} and end points {e.shape} differ in shape")
        ids = np.zeros(s.shape[0], np.int32) if self.layer_ids is None else np.asarray(self.layer_ids, np.int32)
        if ids.shape != (s.shape[0],):
            raise MapError("layer_ids must have one entry per vector")
        if ids.size and (ids.min() < 0 or ids.max() >= len(self.layer_names)):
            raise MapError("layer_ids refer to a layer name that does not exist")
        s.setflags(write=False)
        e.setflags(write=False)
        ids.setflags(write=False)
        object.__setattr__(self, "start_xy", s)
        object.__setattr__(self, "end_xy", e)
        object.__setattr__(self, "layer_ids", ids)
        object.__setattr__(self, "layer_names", tuple(self.layer_names))

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_segments(cls, segments, *, layer_ids=None, layer_names=("0",), meta=None, drop_invalid=False) -> VectorMap:
        """From an (M, 4) array of ``x1, y1, x2, y2``. Invalid vectors raise, or are dropped."""
        seg = np.asarray(segments, np.float64).reshape(-1, 4)
        vm = cls(seg[:, :2], seg[:, 2:], layer_ids, layer_names, dict(meta or {}))
        bad = [p for p in vm.problems() if p.kind in ("non_finite", "zero_length", "duplicate")]
        if bad and not drop_invalid:
            raise MapError(f"{len(bad)} invalid vector(s), first: {bad[0]}")
        if bad:
            keep = np.ones(len(vm), bool)
            keep[[p.index for p in bad]] = False
            vm = vm.subset(keep)
            vm.meta["dropped"] = [str(p) for p in bad]
        return vm

    def subset(self, keep: np.ndarray) -> VectorMap:
        """A map of the vectors selected by a boolean mask or an index array."""
        return VectorMap(
            self.start_xy[keep], self.end_xy[keep], self.layer_ids[keep], self.layer_names, dict(self.meta)
        )

    # -- derived ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.start_xy.shape[0])

    @property
    def segments(self) -> np.ndarray:
        """(M, 4) ``x1, y1, x2, y2``."""
        return np.hstack([self.start_xy, self.end_xy])

    @cached_property
    def lengths_m(self) -> np.ndarray:
        d = self.end_xy - self.start_xy
        return np.hypot(d[:, 0], d[:, 1])

    @cached_property
    def directions_rad(self) -> np.ndarray:
        """Direction of each vector q1 -> q2 [rad]."""
        d = self.end_xy - self.start_xy
        return np.arctan2(d[:, 1], d[:, 0])

    @cached_property
    def unit_directions(self) -> np.ndarray:
        """(M, 2) unit vectors q1 -> q2."""
        d = self.end_xy - self.start_xy
        return np.ascontiguousarray(d / np.maximum(self.lengths_m, 1e-300)[:, None])

    @cached_property
    def normal_theta_rad(self) -> np.ndarray:
        """Angle of the unit normal pointing to the vector's left (free space) [rad]."""
        return self.directions_rad + np.pi / 2

    @cached_property
    def index(self) -> GridIndex:
        return build_grid_index(self.start_xy, self.end_xy)

    @cached_property
    def matching_view(self) -> MatchingView:
        """The map as the matcher sees it: collinear vectors that touch end to end (same direction,
        on any layer, nothing else meeting at the joint) merged into one.

        A wall drawn in pieces (a flush closed door, a glass section, a CAD line broken at a grid
        line) would otherwise leave a long scan vector with no single map vector near both its end
        points, which eq. 7 needs. ``origin`` maps every original vector to its merged vector.
        """
        return _matching_view(self)

    @cached_property
    def bbox_m(self) -> tuple[float, float, float, float]:
        if len(self) == 0:
            return (0.0, 0.0, 0.0, 0.0)
        pts = np.vstack([self.start_xy, self.end_xy])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def problems(self, *, tol_m: float = 1e-6) -> list[MapProblem]:
        """Zero-length, non-finite and duplicate vectors (same end points, same direction)."""
        out: list[MapProblem] = []
        seg = self.segments
        with np.errstate(invalid="ignore"):
            finite = np.isfinite(seg).all(axis=1) & (np.abs(seg) < 1e9).all(axis=1)  # beyond 1e9 m: not a map
        for i in np.flatnonzero(~finite):
            out.append(MapProblem("non_finite", int(i)))
        with np.errstate(invalid="ignore"):
            short = finite & (self.lengths_m <= tol_m)
        for i in np.flatnonzero(short):
            out.append(MapProblem("zero_length", int(i)))
        ok = finite & ~short
        if ok.any():
            keys = np.round(seg[ok] / max(tol_m, 1e-9)).astype(np.int64)
            _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
            ids = np.flatnonzero(ok)
            inverse = inverse.reshape(-1)
            for k in range(ids.shape[0]):
                if first[inverse[k]] != k:
                    out.append(MapProblem("duplicate", int(ids[k]), f"same as vector {int(ids[first[inverse[k]]])}"))
        return out

    # -- JSON -----------------------------------------------------------------------------------
    def to_json_dict(self) -> dict:
        return {
            "format": MAP_FORMAT,
            "version": MAP_VERSION,
            "units": "m",
            "layers": list(self.layer_names),
            "vectors": [
                [float(a), float(b), float(c), float(d), int(li)]
                for (a, b, c, d), li in zip(self.segments.tolist(), self.layer_ids.tolist(), strict=True)
            ],
            "meta": {
                k: v
                for k, v in self.meta.items()
                if isinstance(v, str | int | float | bool | list | dict) and k not in ("units_read", "scale_to_m")
            },
        }

    @classmethod
    def from_json_dict(cls, data: dict, *, drop_invalid: bool = False) -> VectorMap:
        """The map of a ``vecloc-map`` JSON document; every malformed part is a one-line :class:`MapError`.

        ``units`` (default ``m``; ``mm``, ``cm``, ``in``, ``ft``) scales the coordinates to metres.
        """
        if not isinstance(data, dict) or data.get("format") != MAP_FORMAT:
            raise MapError(f"not a {MAP_FORMAT} JSON document")
        version = data.get("version", MAP_VERSION)
        if isinstance(version, bool) or not isinstance(version, int):
            raise MapError(f"map JSON 'version' must be an integer (this vecloc writes {MAP_VERSION})")
        if version > MAP_VERSION:
            raise MapError(f"map format version {version} is newer than this vecloc ({MAP_VERSION})")
        units = data.get("units", "m")
        if not isinstance(units, str) or units.lower() not in JSON_UNITS_TO_M:
            raise MapError(f"map JSON 'units' must be one of {', '.join(JSON_UNITS_TO_M)}")
        scale = JSON_UNITS_TO_M[units.lower()]
        rows = data.get("vectors")
        if not isinstance(rows, list):
            raise MapError("map JSON has no 'vectors' list")
        layers = data.get("layers")
        if layers is None or layers == []:
            layers = ["0"]
        if not isinstance(layers, list) or not all(isinstance(n, str) and n for n in layers):
            raise MapError("map JSON 'layers' must be a list of layer names (strings)")
        seg = np.zeros((len(rows), 4))
        ids = np.zeros(len(rows), np.int32)
        for i, row in enumerate(rows):
            if not isinstance(row, list) or len(row) not in (4, 5):
                raise MapError(f"map vector {i} must be [x1, y1, x2, y2] or [x1, y1, x2, y2, layer]")
            if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in row):
                raise MapError(f"map vector {i} holds a value that is not a number")
            try:
                seg[i] = [float(v) for v in row[:4]]
            except OverflowError as err:  # an integer beyond any float
                raise MapError(f"map vector {i} holds a coordinate beyond any map") from err
            layer = row[4] if len(row) == 5 else 0
            if isinstance(layer, float) and layer.is_integer() and abs(layer) < 2**31:
                layer = int(layer)  # 1.0 from a writer that has no integers
            if not isinstance(layer, int) or not 0 <= layer < len(layers):
                raise MapError(
                    f"map vector {i}: layer {_short(layer)} is not an index into 'layers' (0-{len(layers) - 1})"
                )
            ids[i] = layer
        meta = data.get("meta") or {}
        if not isinstance(meta, dict):
            raise MapError("map JSON 'meta' must be an object")
        meta = {k: v for k, v in meta.items() if k not in ("units_read", "scale_to_m")}  # this file's, not a source's
        if scale != 1.0:
            seg = seg * scale
            meta.update(units_read=units.lower(), scale_to_m=scale)
        return cls.from_segments(seg, layer_ids=ids, layer_names=tuple(layers), meta=meta, drop_invalid=drop_invalid)


def _short(value) -> str:
    """A value for a message: a number of a few digits, or its kind."""
    if isinstance(value, int) and not isinstance(value, bool):
        return (
            str(value) if abs(value) < 10**12 else f"(an integer of about {int(value.bit_length() * 0.30103)} digits)"
        )
    return f"({type(value).__name__})"


@dataclass(frozen=True, eq=False)
class MatchingView:
    """``merged``: the map with touching collinear runs merged; ``origin[i]``: the merged vector
    that holds original vector i (``members`` is the inverse, as lists)."""

    source: VectorMap
    merged: VectorMap
    origin: np.ndarray
    members: tuple[tuple[int, ...], ...]

    def original_index(self, merged_index: np.ndarray, points_xy: np.ndarray) -> np.ndarray:
        """For each merged vector id and a point near it (map frame), the original vector nearest the point."""
        out = np.empty(len(merged_index), np.int64)
        src = self.source
        for k, (j, p) in enumerate(zip(merged_index.tolist(), np.asarray(points_xy, np.float64))):
            group = self.members[j]
            if len(group) == 1:
                out[k] = group[0]
                continue
            g = np.asarray(group)
            a = src.start_xy[g]
            d = src.end_xy[g] - a
            lam = np.clip(np.einsum("ij,ij->i", p - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
            out[k] = g[int(np.argmin(np.hypot(*(a + lam[:, None] * d - p).T)))]
        return out


def _matching_view(vm: VectorMap) -> MatchingView:
    from vecloc.mapclean import merge_collinear_groups

    m = len(vm)
    seg = vm.segments
    if m == 0:
        return MatchingView(vm, vm, np.zeros(0, np.int64), ())
    merged_seg, _, origin, n_in, _ = merge_collinear_groups(seg, np.zeros(m, np.int32), 0.01, math.radians(1.0))
    view_map = vm
    if n_in == 0:
        origin = np.arange(m, dtype=np.int64)
    else:
        view_map = VectorMap.from_segments(merged_seg, drop_invalid=True)
        if len(view_map) != merged_seg.shape[0]:  # a merged vector fell on another one: no merge at all
            view_map, origin = vm, np.arange(m, dtype=np.int64)
    return _view_of(vm, view_map, origin)


def _view_of(vm: VectorMap, view_map: VectorMap, origin) -> MatchingView:
    members: list[list[int]] = [[] for _ in range(len(view_map))]
    for i, j in enumerate(np.asarray(origin).tolist()):
        members[j].append(i)
    return MatchingView(vm, view_map, np.asarray(origin, np.int64), tuple(tuple(g) for g in members))


def restore_matching_view(vm: VectorMap, merged_segments: np.ndarray | None, origin: np.ndarray) -> None:
    """Give ``vm`` the matching view computed before (its merged segments, or None when nothing
    merged, and ``origin``), as :attr:`VectorMap.matching_view` would compute it (a map read from
    the cache does not need the clean-up's code to be matched)."""
    view_map = vm if merged_segments is None else VectorMap(merged_segments[:, :2], merged_segments[:, 2:])
    vm.__dict__["matching_view"] = _view_of(vm, view_map, origin)  # the cached_property's own slot


def load_map(path: str | os.PathLike[str], **dxf_options) -> VectorMap:
    """Load a map from ``.json`` (vecloc format) or ``.dxf`` (see :func:`vecloc.dxf.read_dxf`)."""
    p = Path(path)
    if not p.is_file():
        raise MapError(f"map file {p} does not exist" if not p.exists() else f"map path {p} is not a file")
    if p.suffix.lower() not in (".dxf", ".json"):
        # the same words as ``map convert`` / ``map info``: a log given as a map is named as such
        raise MapError(f"map file {p}: unknown map format {p.suffix or '(none)'!r}; use .dxf or .json")
    if p.suffix.lower() == ".dxf":
        from vecloc.mapcache import cached_read

        def read(path, **options):
            from vecloc.dxf import read_dxf  # ezdxf and the clean-up, only when the plan is not cached

            return read_dxf(path, **options)

        vm = cached_read(p, read, **dxf_options)
        report = vm.meta.get("dxf") or {}
        missing = [w for w in report.get("warnings", []) if "matches no layer" in w]
        if missing:
            names = ", ".join(sorted(report.get("layers", {})))
            raise MapError(f"{p}: {'; '.join(missing)} (layers: {names})")
        for what in ("repairs", "errors", "warnings"):
            for item in report.get(what, []):
                logging.getLogger(__name__).warning("%s: %s", p, item)
        return vm
    given = sorted(k for k, v in dxf_options.items() if v)
    if given:
        raise MapError(f"{p} is a JSON map: option(s) {', '.join(given)} apply to DXF maps only")
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise MapError(f"map file {p} is not readable JSON: {err}") from err
    except RecursionError as err:
        raise MapError(f"map file {p} is not readable JSON: nested too deeply") from err
    vm = VectorMap.from_json_dict(data, drop_invalid=True)
    if len(vm) == 0:
        raise MapError(f"map file {p} holds no valid vectors")
    dropped = vm.meta.get("dropped") or []
    if dropped:
        logging.getLogger(__name__).warning(
            "%s: %d invalid vector(s) skipped (first: %s)", p, len(dropped), "; ".join(dropped[:3])
        )
    vm.meta.setdefault("source", str(p))
    return vm


def save_map(vm: VectorMap, path: str | os.PathLike[str], *, overwrite: bool = False) -> dict[str, str]:
    """Write a map as ``.json`` or ``.dxf``, atomically (temp file + rename); never over a file unless asked.

    Returns the layers a DXF file holds under another name (``{map name: DXF name}``: names DXF
    does not allow, see :func:`vecloc.dxf.dxf_layer_names`); empty for JSON.
    """
    p = Path(path)
    if p.exists() and not overwrite:
        raise MapError(f"{p} exists; refusing to overwrite it (use --force)")
    if p.suffix.lower() == ".dxf":
        from vecloc.dxf import write_dxf

        return write_dxf(vm, p, overwrite=overwrite)
    try:
        with AtomicFile(p, overwrite=overwrite) as out:
            json.dump(vm.to_json_dict(), out.fh)
            out.fh.write("\n")
    except OutputError as err:
        raise MapError(str(err)) from err
    return {}
