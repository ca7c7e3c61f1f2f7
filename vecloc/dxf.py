"""DXF floor plans to vector maps and back (ezdxf).

The paper's map is "built from a CAD layout of the indoor environment" (Sec. 2.1). Real DXF files
have walls on some layers and text, dimensions and furniture on others, odd units, block
references, arcs and damaged sections. :func:`read_dxf` turns one into a :class:`VectorMap`:

1. read in ezdxf's recover mode (a truncated file is closed first), collecting what was repaired;
2. walk model space, expanding block references (INSERT, nested, MINSERT grids) with their
   transforms; entities on layer ``0`` inside a block take the layer of the reference, as in CAD;
3. LINE, LWPOLYLINE/POLYLINE (bulges), ARC, CIRCLE, ELLIPSE and SPLINE become chains of chords
   within ``chord_tol_m`` of the curve; every other entity type is counted and reported;
4. keep the chosen layers (names or glob patterns, case-insensitive), scale to metres from
   ``$INSUNITS`` or the ``units`` override;
5. orient (:mod:`vecloc.mapclean`): open entities as drawn, closed outlines by nesting and
   winding, then free-space seed points if given; clean up; report everything in ``vm.meta["dxf"]``.

:func:`write_dxf` writes one LINE per vector (start to end, so the direction survives), on the
vector's layer, in metres (``$INSUNITS`` = 6), atomically. A layer name DXF does not allow
(``Couch/Benches``: ``<>/\":;?*|=``` and control characters) is written under a valid one
(``Couch_Benches``), reported, so every map that was read can be written.
"""

from __future__ import annotations

import io
import logging
import math
import os
import re
import tempfile
from collections import Counter
from collections.abc import Iterable, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from fnmatch import fnmatchcase
from pathlib import Path

import ezdxf
import numpy as np
from ezdxf import recover
from ezdxf.lldxf.const import DXFError
from ezdxf.lldxf.validator import is_valid_layer_name
from ezdxf.math import Vec3

from vecloc import mapclean
from vecloc.errors import MapError
from vecloc.vmap import VectorMap

__all__ = [
    "CURVE_TYPES",
    "LINEAR_TYPES",
    "TRUNCATED",
    "UNITS_TO_M",
    "DxfReport",
    "dxf_layer_names",
    "layer_matches",
    "layer_patterns",
    "list_layers",
    "read_dxf",
    "write_dxf",
]

UNITS_TO_M = {"mm": 0.001, "cm": 0.01, "m": 1.0, "in": 0.0254, "ft": 0.3048}
"""The unit names accepted as an override, and their size [m]."""

# $INSUNITS codes (DXF reference, header variables) -> short name; their sizes come from ezdxf
_INSUNITS_NAMES = {
    0: "unitless",
    1: "in",
    2: "ft",
    3: "mi",
    4: "mm",
    5: "cm",
    6: "m",
    7: "km",
    8: "uin",
    9: "mil",
    10: "yd",
    11: "angstrom",
    12: "nm",
    13: "um",
    14: "dm",
    15: "dam",
    16: "hm",
    17: "Gm",
    18: "au",
    19: "ly",
    20: "pc",
    21: "us-ft",
}
LINEAR_TYPES = frozenset({"LINE", "LWPOLYLINE", "POLYLINE"})
CURVE_TYPES = frozenset({"ARC", "CIRCLE", "ELLIPSE", "SPLINE"})
_MAX_BLOCK_DEPTH = 16
_PLAUSIBLE_SIZE_M = (1.0, 20_000.0)  # a floor plan is wider than 1 m and narrower than 20 km
# what ezdxf may raise on a broken entity or block (its own errors and plain Python ones)
_ENTITY_ERRORS = (DXFError, ValueError, ArithmeticError, AttributeError, TypeError, KeyError, IndexError)


@dataclass(frozen=True)
class DxfReport:
    """What :func:`read_dxf` found, used, skipped and repaired. ``vm.meta["dxf"]`` holds it as a dict."""

    source: str
    dxf_version: str
    units: str  # the drawing unit used for scaling (mm, cm, m, in, ft, ...)
    units_source: str  # "override", "$INSUNITS" or "assumed" (unitless or unknown header)
    insunits: int  # the header's $INSUNITS code
    scale_to_m: float  # one drawing unit [m]
    layers: dict  # every layer: {"entities": {type: count}, "vectors": n}, blocks expanded
    layers_used: tuple[str, ...]  # layers the map's vectors come from
    entities_used: dict  # by type, on the chosen layers, converted to vectors
    unsupported: dict  # by type, on the chosen layers: counted, not converted (TEXT, HATCH, ...)
    excluded_entities: int  # entities on layers that were not chosen
    inserts_expanded: int
    block_depth: int  # deepest block nesting met
    repairs: tuple[str, ...]  # what recover mode (and the truncation fix) repaired
    errors: tuple[str, ...]  # what the audit found and could not repair
    warnings: tuple[str, ...]  # implausible units, patterns matching no layer, broken blocks, ...
    orientation: dict = field(default_factory=dict)
    cleanup: dict = field(default_factory=dict)
    vectors: int = 0
    bbox_m: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    truncated: bool = False  # the file ends without EOF: its last part is missing

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("layers_used", "repairs", "errors", "warnings", "bbox_m"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> DxfReport:
        names = set(cls.__dataclass_fields__)
        kw = {k: v for k, v in d.items() if k in names}
        for k in ("layers_used", "repairs", "errors", "warnings", "bbox_m"):
            if k in kw:
                kw[k] = tuple(kw[k])
        return cls(**kw)

    @property
    def problems(self) -> list[dict]:
        """Findings a user should look at: repairs, audit errors, warnings, unsupported entities."""
        out = [{"kind": "repaired", "detail": r} for r in self.repairs]
        out += [{"kind": "dxf_error", "detail": e} for e in self.errors]
        out += [{"kind": "warning", "detail": w} for w in self.warnings]
        if self.unsupported:
            detail = ", ".join(f"{t} x{n}" for t, n in sorted(self.unsupported.items(), key=lambda kv: -kv[1]))
            out.append({"kind": "unsupported_entities", "detail": detail})
        return out


# -- reading -------------------------------------------------------------------------------------
class _Messages(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


@contextmanager
def _ezdxf_messages():
    """Collect ezdxf's warnings for the report instead of letting them reach the terminal."""
    logger = logging.getLogger("ezdxf")
    handler = _Messages()
    propagate = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield handler.messages
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


TRUNCATED = "file ends without EOF"
"""How the repair of a truncated file starts (``DxfReport.truncated``)."""


def _close_truncated(data: bytes) -> tuple[bytes, str | None]:
    """A text DXF cut short (no EOF tag) loses its last section in recover mode: close it first.

    The incomplete last entity is dropped: the data is cut before the last group-code-0 tag and
    ``ENDSEC`` / ``EOF`` are appended.
    """
    lines = data.split(b"\n")
    while lines and not lines[-1].strip():
        lines.pop()
    if lines and lines[-1].strip() == b"EOF":
        return data, None
    n_pairs = len(lines) // 2
    codes = [lines[2 * k].strip() for k in range(n_pairs)]
    last = max((k for k, c in enumerate(codes) if c == b"0"), default=None)
    if last is None:
        return data, None
    fixed = b"\n".join(lines[: 2 * last]) + b"\n  0\nENDSEC\n  0\nEOF\n"
    return (
        fixed,
        f"{TRUNCATED} (truncated?): dropped the incomplete entity at line {2 * last + 1} and closed it",
    )


def _sniff(path: Path, data: bytes) -> None:
    if not data.strip():
        raise MapError(f"{path} is empty")
    if data.startswith(b"AutoCAD Binary DXF"):
        return
    head = data[:65536]
    first = head.lstrip().split(b"\n", 1)[0].strip()
    if not first.isdigit() or b"SECTION" not in head:
        raise MapError(f"{path} is not a DXF file (no DXF group codes and SECTION at its start)")


def _open(path: Path):
    """(doc, repairs, errors, warnings) from ezdxf's recover mode."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise MapError(f"cannot read {path}: {err.strerror or err}") from err
    _sniff(path, data)
    repairs: list[str] = []
    if not data.startswith(b"AutoCAD Binary DXF"):
        data, fix = _close_truncated(data)
        if fix:
            repairs.append(fix)
    with _ezdxf_messages() as messages:
        try:
            doc, auditor = recover.read(io.BytesIO(data))
        except Exception as err:
            # ezdxf's recover mode and audit raise their own errors and any plain Python one (even
            # AssertionError) on damaged bytes: all of them mean the file cannot be read
            first = (str(err).splitlines() or [type(err).__name__])[0]
            raise MapError(f"{path} is damaged beyond repair: {first}") from err
    repairs += [f.message for f in auditor.fixes]
    errors = [e.message for e in auditor.errors]
    return doc, repairs, errors, _few(messages)


def _few(messages: Sequence[str], n: int = 5) -> list[str]:
    """The first ``n`` distinct messages, and how many more there were."""
    unique = list(dict.fromkeys(messages))
    return unique[:n] + ([f"... and {len(unique) - n} more like these"] if len(unique) > n else [])


@dataclass
class _Walk:
    """Accumulator of one pass over model space (internal, mutable)."""

    chord_tol: float  # in drawing units
    layer: list[str] = field(default_factory=list)
    kind: list[str] = field(default_factory=list)
    points: list[np.ndarray] = field(default_factory=list)
    closed: list[bool] = field(default_factory=list)
    counts: dict[str, Counter] = field(default_factory=dict)
    unsupported: dict[str, Counter] = field(default_factory=dict)
    nonfinite: dict[str, Counter] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    inserts: int = 0
    depth: int = 0

    def count(self, table: dict[str, Counter], layer: str, kind: str) -> None:
        table.setdefault(layer, Counter())[kind] += 1


def _xy(vertices: Iterable) -> np.ndarray:
    return np.array([(v[0], v[1]) for v in vertices], np.float64).reshape(-1, 2)


def _bulge_chain(xyb: np.ndarray, closed: bool, tol: float) -> np.ndarray:
    """Vertices of a polyline with bulges (K, 3: x, y, bulge), each arc replaced by chords on it.

    The bulge of vertex i is tan(theta / 4), theta the signed included angle of the arc to vertex
    i + 1 (positive: counter-clockwise). A chord over an angle phi of radius r strays
    r (1 - cos(phi / 2)) from the arc; phi is chosen so that this stays within ``tol``.
    """
    xy, bulge = xyb[:, 0:2], xyb[:, 2]
    k = xy.shape[0]
    if k < 2 or not np.any(np.abs(bulge[: k if closed else k - 1]) > 1e-12):
        return xy.copy()
    out = [xy[0]]
    for i in range(k if closed else k - 1):
        p, q, b = xy[i], xy[(i + 1) % k], bulge[i]
        c = float(np.hypot(*(q - p)))
        if abs(b) <= 1e-12 or c == 0.0:
            out.append(q)
            continue
        theta = 4.0 * math.atan(b)
        r = c / (2.0 * abs(math.sin(theta / 2.0)))
        u = (q - p) / c
        centre = 0.5 * (p + q) + np.array([-u[1], u[0]]) * (0.5 * c / math.tan(theta / 2.0))
        a0 = math.atan2(p[1] - centre[1], p[0] - centre[0])
        step = 2.0 * math.acos(max(-1.0, 1.0 - tol / r)) if tol < r else math.pi
        n = max(1, math.ceil(abs(theta) / step))
        a = a0 + theta * np.arange(1, n) / n
        out.extend(centre + r * np.stack([np.cos(a), np.sin(a)], axis=1))
        out.append(q)  # the vertex itself, exactly
    return np.asarray(out, np.float64).reshape(-1, 2)


def _to_wcs(e, xy_ocs: np.ndarray, elevation: float) -> np.ndarray:
    """Polyline vertices from the entity's object coordinate system (OCS) to world XY."""
    ocs = e.ocs()
    if not ocs.transform:
        return xy_ocs
    return _xy(ocs.points_to_wcs(Vec3(x, y, elevation) for x, y in xy_ocs.tolist()))


def _chords(e, kind: str, tol: float) -> tuple[np.ndarray, bool] | None:
    """Vertices (K, 2) in WCS and whether the chain is closed; None for an unsupported entity."""
    if kind == "LINE":
        s, t = e.dxf.start, e.dxf.end
        return np.array([[s.x, s.y], [t.x, t.y]]), False
    if kind == "LWPOLYLINE":
        closed = bool(e.closed)
        xyb = np.array([(x, y, b) for x, y, b in e.get_points("xyb")], np.float64).reshape(-1, 3)
        return _to_wcs(e, _bulge_chain(xyb, closed, tol), float(e.dxf.elevation)), closed
    if kind == "POLYLINE":
        if e.is_3d_polyline:
            return _xy(v.dxf.location for v in e.vertices), bool(e.is_closed)
        if not e.is_2d_polyline:
            return None  # polygon and polyface meshes
        closed = bool(e.is_closed)
        xyb = np.array(
            [(v.dxf.location.x, v.dxf.location.y, v.dxf.get("bulge", 0.0)) for v in e.vertices], np.float64
        ).reshape(-1, 3)
        return _to_wcs(e, _bulge_chain(xyb, closed, tol), float(e.dxf.elevation.z)), closed
    if kind in ("ARC", "CIRCLE"):
        r = float(e.dxf.radius)
        if not math.isfinite(r) or r <= 0:
            return np.full((2, 2), np.nan if not math.isfinite(r) else 0.0), False
        return _xy(e.flattening(min(tol, 0.5 * r))), kind == "CIRCLE"
    if kind == "ELLIPSE":
        span = (float(e.dxf.end_param) - float(e.dxf.start_param)) % (2 * math.pi)
        full = span < 1e-9 or abs(span - 2 * math.pi) < 1e-9
        return _xy(e.flattening(tol, segments=8)), full
    if kind == "SPLINE":
        return _xy(e.flattening(tol, segments=4)), bool(e.closed)
    return None


def _walk(entities, parent_layer: str | None, depth: int, acc: _Walk) -> None:
    for e in entities:
        kind = e.dxftype()
        try:
            layer = str(e.dxf.get("layer", "0") or "0")
        except _ENTITY_ERRORS:  # an entity of an unknown (damaged) type has no layer attribute
            layer = "0"
        if parent_layer is not None and layer == "0":
            layer = parent_layer  # CAD rule: layer-0 entities in a block take the reference's layer
        acc.count(acc.counts, layer, kind)
        if kind == "INSERT":
            acc.inserts += 1
            name = e.dxf.get("name", "?")
            if depth >= _MAX_BLOCK_DEPTH:
                acc.warnings.append(f"block {name}: nested deeper than {_MAX_BLOCK_DEPTH} levels, not expanded")
                continue
            acc.depth = max(acc.depth, depth + 1)

            def skipped(entity, reason, name=name):
                acc.warnings.append(f"block {name}: {entity.dxftype()} skipped ({reason})")

            try:
                refs = list(e.multi_insert()) if e.mcount > 1 else [e]
                for ref in refs:
                    _walk(ref.virtual_entities(skipped_entity_callback=skipped), layer, depth + 1, acc)
            except _ENTITY_ERRORS as err:
                acc.warnings.append(f"block {name} could not be expanded: {err}")
            continue
        if kind not in LINEAR_TYPES and kind not in CURVE_TYPES:
            acc.count(acc.unsupported, layer, kind)
            continue
        try:
            got = _chords(e, kind, acc.chord_tol)
        except _ENTITY_ERRORS as err:
            acc.warnings.append(f"{kind} #{e.dxf.get('handle', '?')} on layer {layer} is broken: {err}")
            acc.count(acc.unsupported, layer, kind)
            continue
        if got is None:
            acc.count(acc.unsupported, layer, f"{kind} (mesh)")
            continue
        pts, closed = got
        if not np.isfinite(pts).all():
            acc.count(acc.nonfinite, layer, kind)
            continue
        if pts.shape[0] >= 2 and np.allclose(pts[0], pts[-1], rtol=0, atol=1e-9 * (1 + np.abs(pts[0]).max())):
            if pts.shape[0] >= 4:
                closed = True
            if closed:
                pts = pts[:-1]
        if pts.shape[0] < 2:
            continue
        acc.layer.append(layer)
        acc.kind.append(kind)
        acc.points.append(pts)
        acc.closed.append(closed and pts.shape[0] >= 3)


def _units(doc, units: str | None) -> tuple[str, str, int, float, list[str]]:
    code = doc.header.get("$INSUNITS", 0)
    try:
        code = int(code)
    except (TypeError, ValueError):
        code = 0
    if units is not None:
        key = units.strip().lower()
        if key not in UNITS_TO_M:
            raise MapError(f"unknown units {units!r}; use one of {', '.join(UNITS_TO_M)}")
        return key, "override", code, UNITS_TO_M[key], []
    name = _INSUNITS_NAMES.get(code, f"code {code}")
    if name in UNITS_TO_M:
        return name, "$INSUNITS", code, UNITS_TO_M[name], []
    per_m = ezdxf.units.METER_FACTOR[code] if 0 <= code < len(ezdxf.units.METER_FACTOR) else None
    if per_m:
        return name, "$INSUNITS", code, 1.0 / per_m, []
    warn = f"$INSUNITS is {code} ({name}): assumed metres; pass --units if that is wrong"
    return "m", "assumed", code, 1.0, [warn]


def layer_matches(name: str, patterns: Sequence[str]) -> bool:
    """Whether a layer name matches any of the names or glob patterns (case-insensitive, as in DXF)."""
    low = name.casefold()
    return any(fnmatchcase(low, p.casefold()) for p in patterns)


def layer_patterns(value) -> tuple[str, ...] | None:
    """Layer patterns from a string or a list of strings, each may hold several separated by commas."""
    if value is None:
        return None
    if isinstance(value, str):
        value = [value]
    out = tuple(p.strip() for v in value for p in str(v).split(",") if p.strip())
    return out or None


def list_layers(path: str | os.PathLike[str], *, chord_tol_m: float = 0.01) -> dict[str, dict[str, int]]:
    """Every layer of a DXF file with its entity counts by type (block references expanded)."""
    p = Path(path)
    if not p.is_file():
        raise MapError(f"map file {p} does not exist" if not p.exists() else f"map path {p} is not a file")
    doc, _, _, _ = _open(p)
    acc = _Walk(chord_tol=chord_tol_m)
    with _ezdxf_messages():
        _walk(doc.modelspace(), None, 0, acc)
    out = {str(layer.dxf.name): {} for layer in doc.layers}
    for layer, c in acc.counts.items():
        out[layer] = dict(sorted(c.items()))
    return dict(sorted(out.items(), key=lambda kv: kv[0].casefold()))


def read_dxf(
    path: str | os.PathLike[str],
    *,
    layers: Sequence[str] | str | None = None,
    exclude_layers: Sequence[str] | str | None = None,
    units: str | None = None,
    orient_from: Sequence[Sequence[float]] | np.ndarray | None = None,
    both_sides: bool = False,
    clean: bool = True,
    report: dict | None = None,
    orient_outlines: bool = True,
    chord_tol_m: float = 0.01,
    clean_params: mapclean.CleanParams | None = None,
    split_intersections: bool = False,
    seed_cell_m: float = 0.05,
) -> VectorMap:
    """Read a DXF floor plan as a vector map [m] (see the module notes for the steps).

    ``layers`` / ``exclude_layers``: layer names or glob patterns (``"A-WALL*"``), case-insensitive;
    ``None`` keeps every layer. ``units`` overrides ``$INSUNITS`` (mm, cm, m, in, ft).
    ``orient_from``: free-space seed points [m, map frame] (:func:`vecloc.mapclean.orient_from_seeds`).
    ``both_sides``: a line seen from both sides becomes two opposite vectors (with seeds: where
    free space is found on both sides; without: every open line). ``orient_outlines``: turn closed
    outlines by nesting and winding (:func:`vecloc.mapclean.orient_outlines`); else all as drawn.
    ``report``: a dict filled with the :class:`DxfReport` fields as they become known, so it is
    useful even when reading fails. Bad input raises :class:`MapError` with a one-line message.
    """
    p = Path(path)
    rep = report if report is not None else {}
    rep["source"] = str(p)
    if not p.is_file():
        raise MapError(f"map file {p} does not exist" if not p.exists() else f"map path {p} is not a file")
    if not (1e-4 <= chord_tol_m < 10.0):
        # finer chords than 0.1 mm are shorter than the clean-up's same-point tolerance and would vanish
        raise MapError(f"chord tolerance must be in [0.0001, 10) m, got {chord_tol_m}")
    include = layer_patterns(layers)
    exclude = layer_patterns(exclude_layers) or ()
    doc, repairs, errors, messages = _open(p)
    unit_name, unit_source, code, scale, warnings = _units(doc, units)
    rep.update(
        dxf_version=str(doc.dxfversion),
        units=unit_name,
        units_source=unit_source,
        insunits=code,
        scale_to_m=scale,
        repairs=list(repairs),
        errors=list(errors),
        truncated=any(r.startswith(TRUNCATED) for r in repairs),
    )
    acc = _Walk(chord_tol=chord_tol_m / scale)
    with _ezdxf_messages() as walk_messages:
        _walk(doc.modelspace(), None, 0, acc)
    warnings += messages + _few(walk_messages) + _few(acc.warnings, 20)
    all_layers = {str(layer.dxf.name) for layer in doc.layers} | set(acc.counts)
    for pat in (include or ()) + tuple(exclude):
        if not any(layer_matches(name, (pat,)) for name in all_layers):
            warnings.append(f"layer pattern {pat!r} matches no layer")

    def chosen(name: str) -> bool:
        return (include is None or layer_matches(name, include)) and not layer_matches(name, exclude)

    layer_table = {
        name: {"entities": dict(sorted(acc.counts.get(name, Counter()).items())), "vectors": 0, "chosen": chosen(name)}
        for name in sorted(all_layers, key=str.casefold)
    }
    used_types: Counter = Counter()
    unsupported: Counter = Counter()
    excluded = 0
    for name, c in acc.counts.items():
        if not chosen(name):
            excluded += sum(c.values())
    for name, c in acc.unsupported.items():
        if chosen(name):
            unsupported.update(c)
    rep.update(
        layers=layer_table,
        unsupported=dict(sorted(unsupported.items())),
        excluded_entities=excluded,
        inserts_expanded=acc.inserts,
        block_depth=acc.depth,
        warnings=list(warnings),
    )
    bad = {name: c for name, c in acc.nonfinite.items() if chosen(name)}
    if bad:
        n = sum(sum(c.values()) for c in bad.values())
        first_layer, c = next(iter(bad.items()))
        raise MapError(
            f"{p}: {n} entit{'y has' if n == 1 else 'ies have'} non-finite coordinates on the chosen layers "
            f"(first: {next(iter(c))} on layer {first_layer})"
        )
    keep = [k for k, name in enumerate(acc.layer) if chosen(name)]
    if not keep:
        with_lines = Counter(acc.layer).most_common()
        avail = ", ".join(f"{n} ({k})" for n, k in with_lines[:8]) + (" ..." if len(with_lines) > 8 else "")
        which = "any layer" if include is None and not exclude else "the chosen layers"
        raise MapError(f"{p}: no lines on {which}" + (f"; layers with lines: {avail}" if avail else ""))
    # -- segments, in metres
    names = sorted({acc.layer[k] for k in keep}, key=str.casefold)
    lid = {n: i for i, n in enumerate(names)}
    seg_parts, layer_parts, loop_parts = [], [], []
    for k in keep:
        pts = acc.points[k] * scale
        a, b = pts[:-1], pts[1:]
        if acc.closed[k]:
            a, b = pts, np.roll(pts, -1, axis=0)
        seg_parts.append(np.hstack([a, b]))
        layer_parts.append(np.full(a.shape[0], lid[acc.layer[k]], np.int32))
        loop_parts.append(np.full(a.shape[0], k if acc.closed[k] else -1, np.int64))
        used_types[acc.kind[k]] += 1
    seg = np.vstack(seg_parts)
    layer_ids = np.concatenate(layer_parts)
    loop_ids = np.concatenate(loop_parts)
    rep["entities_used"] = dict(sorted(used_types.items()))
    # -- orientation: as drawn, closed outlines by nesting and winding, then seeds
    orientation: dict = {"outlines": "nesting" if orient_outlines else "as drawn"}
    if orient_outlines:
        # zero-length edges (repeated vertices) have no direction and would spoil the probes
        ok = mapclean.drop_zero_length(seg, 1e-9)
        seg, layer_ids, loop_ids = seg[ok], layer_ids[ok], loop_ids[ok]
        res = mapclean.orient_outlines(seg, loop_ids)
        seg, loop_ids = res.segments_m, res.loop_ids
        orientation.update(res.report)
    seeds = None if orient_from is None else np.asarray(orient_from, np.float64).reshape(-1, 2)
    if seeds is not None and seeds.shape[0]:
        res = mapclean.orient_from_seeds(
            seg, seeds, layer_ids=layer_ids, loop_ids=loop_ids, both_sides=both_sides, cell_m=seed_cell_m
        )
        seg, layer_ids, loop_ids = res.segments_m, res.layer_ids, res.loop_ids
        orientation["seeded"] = res.report
    elif both_sides:
        open_lines = loop_ids < 0
        seg, layer_ids, loop_ids = mapclean.add_twins(seg, layer_ids, loop_ids, open_lines)
        orientation["twins_added"] = int(open_lines.sum())
    rep["orientation"] = orientation
    # -- clean-up
    cleanup: dict = {}
    if clean:
        params = clean_params or mapclean.CleanParams(split_intersections=split_intersections)
        if split_intersections and not params.split_intersections:
            params = mapclean.CleanParams(params.dist_tol_m, params.angle_tol_rad, params.merge_collinear, True)
        cres = mapclean.clean_segments(seg, layer_ids, params)
        seg, layer_ids = cres.segments_m, cres.layer_ids
        cleanup = cres.report.to_dict()
    rep["cleanup"] = cleanup
    vm = VectorMap.from_segments(seg, layer_ids=layer_ids, layer_names=names, drop_invalid=True)
    if len(vm) == 0:
        raise MapError(f"{p}: no vectors left on the chosen layers after clean-up")
    counts = np.bincount(vm.layer_ids, minlength=len(names))
    for n, c in zip(names, counts):
        layer_table[n]["vectors"] = int(c)
    x0, y0, x1, y1 = vm.bbox_m
    if unit_source != "override":
        size = max(x1 - x0, y1 - y0)
        if not (_PLAUSIBLE_SIZE_M[0] <= size <= _PLAUSIBLE_SIZE_M[1]):
            warnings.insert(
                0,
                f"map is {x1 - x0:.3g} x {y1 - y0:.3g} m with units {unit_name} from {unit_source}: "
                "implausible for a floor plan, pass --units",
            )
    rep.update(
        layers_used=list(names), vectors=len(vm), bbox_m=[x0, y0, x1, y1], warnings=list(warnings), layers=layer_table
    )
    final = DxfReport.from_dict(rep)
    meta = dict(vm.meta)
    meta.update(source=str(p), units="m", drawing_units=unit_name, scale_to_m=scale, dxf=final.to_dict())
    return VectorMap(vm.start_xy, vm.end_xy, vm.layer_ids, vm.layer_names, meta)


# -- writing -------------------------------------------------------------------------------------
_BAD_LAYER_CHARS = re.compile(r'[<>/\\":;?*|=`\x00-\x1f\x7f]')


def dxf_layer_names(names: Sequence[str]) -> dict[str, str]:
    """For each layer name, the name it gets in a DXF file: itself when DXF allows it, else with
    every character DXF does not allow replaced by ``_`` (``"Couch/Benches"`` -> ``"Couch_Benches"``),
    made unique (case-insensitively, as DXF compares layer names) with ``-2``, ``-3``, ...; an
    empty name becomes ``"0"`` unless taken."""
    out: dict[str, str] = {}
    taken = {n.casefold() for n in names if n and is_valid_layer_name(n) and not _BAD_LAYER_CHARS.search(n)}
    for name in names:
        if name in out:
            continue
        if name and is_valid_layer_name(name) and not _BAD_LAYER_CHARS.search(name):
            out[name] = name
            continue
        base = _BAD_LAYER_CHARS.sub("_", name).strip() or "0"
        new, k = base, 1
        while new.casefold() in taken:
            k += 1
            new = f"{base}-{k}"
        taken.add(new.casefold())
        out[name] = new
    return out


def write_dxf(vm: VectorMap, path: str | os.PathLike[str], *, overwrite: bool = False) -> dict[str, str]:
    """Write a map as DXF R2010: one LINE per vector (start -> end) on its layer, metres, atomically.

    Returns the layers written under another name (``{map name: DXF name}``, see
    :func:`dxf_layer_names`); each is also logged as a warning.
    """
    p = Path(path)
    if p.exists() and not overwrite:
        raise MapError(f"{p} exists; refusing to overwrite it (use --force)")
    seg = vm.segments
    if not np.isfinite(seg).all():
        raise MapError("the map has non-finite coordinates; nothing written")
    mapping = dxf_layer_names(vm.layer_names)
    renamed = {a: b for a, b in mapping.items() if a != b}
    for a, b in renamed.items():
        logging.getLogger(__name__).warning("%s: layer %r is written as %r (not a valid DXF layer name)", p, a, b)
    names = tuple(mapping[n] for n in vm.layer_names)
    with _ezdxf_messages():  # ezdxf logs what it sets up; nothing for the user
        doc = ezdxf.new("R2010", setup=False)
        doc.units = 6  # $INSUNITS: metres
        doc.header["$MEASUREMENT"] = 1  # metric
        for name in names:
            if name not in doc.layers:
                doc.layers.add(name)
        msp = doc.modelspace()
        for (x1, y1, x2, y2), li in zip(seg.tolist(), vm.layer_ids.tolist()):
            msp.add_line((x1, y1), (x2, y2), dxfattribs={"layer": names[li]})
        if len(vm):
            x0, y0, xe, ye = vm.bbox_m
            doc.header["$EXTMIN"] = (x0, y0, 0.0)
            doc.header["$EXTMAX"] = (xe, ye, 0.0)
    directory = p.parent if str(p.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{p.name}.", suffix=".tmp")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(tmp, 0o666 & ~umask)  # the permissions of a plainly created file, not mkstemp's 0600
        with _ezdxf_messages():
            doc.saveas(tmp)
        os.replace(tmp, p)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        raise MapError(f"cannot write {p}: {err.strerror or err}") from err
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return renamed
