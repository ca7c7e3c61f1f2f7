"""Map editing, the stateful part: the import options, reading a plan, saving, and :class:`MapEditor`
(the current map, the selection, undo and redo as stacks of immutable maps).

The pure edit operations are in :mod:`app.mapedit`, which re-exports everything here.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.mapedit import (
    MAP_SUFFIXES,
    EditError,
    EditParams,
    EditResult,
    Finding,
    Pick,
    _index,
    _xy,
    added,
    deleted,
    flipped,
    merged_all_collinear,
    merged_collinear,
    moved_endpoints,
    nearest_vector,
    reoriented,
    snap_point,
    split,
)
from app.mapedit_validate import validate
from vecloc.vmap import VectorMap, load_map, save_map

__all__ = ["ImportOptions", "MapEditor", "import_map", "map_bytes", "same_vectors", "save_edited"]


@dataclass(frozen=True)
class ImportOptions:
    """The DXF import options of :func:`vecloc.dxf.read_dxf` the editor offers."""

    layers: tuple[str, ...] | None = None
    exclude_layers: tuple[str, ...] | None = None
    units: str | None = None  # None: from $INSUNITS
    orient_from: tuple[tuple[float, float], ...] = ()
    both_sides: bool = False
    clean: bool = True

    def dxf_kwargs(self) -> dict:
        kw: dict = {"layers": self.layers, "exclude_layers": self.exclude_layers, "units": self.units}
        kw.update(both_sides=self.both_sides, clean=self.clean)
        if self.orient_from:
            kw["orient_from"] = np.asarray(self.orient_from, np.float64)
        return kw


def _safe_name(name: str) -> str:
    base = Path(str(name)).name or "upload"
    return re.sub(r"[^A-Za-z0-9._-]+", "_", base)[:120] or "upload"


def import_map(
    source: str | os.PathLike[str] | bytes, options: ImportOptions | None = None, *, name: str = ""
) -> VectorMap:
    """Read a DXF or JSON map from a path, or from uploaded bytes named ``name`` (the suffix chooses the format).

    Uploaded bytes are read from a private temporary copy, which is removed afterwards; the map's
    ``meta["source"]`` is then ``"upload:<name>"`` (no file on disk to protect).
    """
    opts = options or ImportOptions()
    if isinstance(source, bytes | bytearray):
        fname = _safe_name(name)
        suffix = Path(fname).suffix.lower()
        if suffix not in MAP_SUFFIXES:
            raise EditError(f"{name!r}: expected a .dxf or .json file")
        with tempfile.TemporaryDirectory(prefix="vecloc-upload-") as tmp:
            p = Path(tmp) / fname
            p.write_bytes(bytes(source))
            vm = load_map(p, **(opts.dxf_kwargs() if suffix == ".dxf" else {}))
        meta = dict(vm.meta)
        meta["source"] = f"upload:{fname}"
        if isinstance(meta.get("dxf"), dict):
            meta["dxf"] = {**meta["dxf"], "source": f"upload:{fname}"}
        return VectorMap(vm.start_xy, vm.end_xy, vm.layer_ids, vm.layer_names, meta)
    p = Path(os.path.expanduser(os.fspath(source)))
    if p.suffix.lower() not in MAP_SUFFIXES:
        raise EditError(f"{p}: expected a .dxf or .json file")
    vm = load_map(p, **(opts.dxf_kwargs() if p.suffix.lower() == ".dxf" else {}))
    meta = dict(vm.meta)
    meta["source"] = str(p.resolve())
    return VectorMap(vm.start_xy, vm.end_xy, vm.layer_ids, vm.layer_names, meta)


# -- saving --------------------------------------------------------------------------------------
def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def save_edited(
    vm: VectorMap,
    path: str | os.PathLike[str],
    *,
    protected: Iterable[str | os.PathLike[str]] = (),
    confirm: bool = False,
) -> Path:
    """Write ``vm`` to ``path`` (.dxf or .json), atomically.

    An existing file, and above all a protected one (the file the map was read from), is replaced
    only with ``confirm``. Returns the path written.
    """
    p = Path(os.path.expanduser(os.fspath(path)))
    if p.suffix.lower() not in MAP_SUFFIXES:
        raise EditError(f"{p}: the file name must end in .dxf or .json")
    if not p.parent.is_dir():
        raise EditError(f"{p.parent} is not a folder")
    for src in protected:
        if src and not str(src).startswith("upload:") and _same_file(p, Path(src)) and not confirm:
            raise EditError(f"{p} is the source file of this map; tick 'confirm overwrite' to replace it")
    if p.exists() and not confirm:
        raise EditError(f"{p} exists; tick 'confirm overwrite' to replace it")
    try:
        save_map(vm, p, overwrite=confirm)
    except OSError as err:
        raise EditError(f"cannot write {p}: {err.strerror or err}") from err
    return p


def map_bytes(vm: VectorMap, fmt: str) -> bytes:
    """The map as a DXF or JSON file's bytes (the same content :func:`save_edited` writes)."""
    fmt = fmt.lower().lstrip(".")
    if fmt == "json":
        return (json.dumps(vm.to_json_dict()) + "\n").encode()
    if fmt == "dxf":
        with tempfile.TemporaryDirectory(prefix="vecloc-download-") as tmp:
            p = Path(tmp) / "map.dxf"
            save_map(vm, p)
            return p.read_bytes()
    raise EditError(f"unknown map format {fmt!r}; expected dxf or json")


def same_vectors(a: VectorMap, b: VectorMap) -> bool:
    """Same vectors in the same order with the same layer names (exact)."""
    return (
        len(a) == len(b)
        and np.array_equal(a.start_xy, b.start_xy)
        and np.array_equal(a.end_xy, b.end_xy)
        and [a.layer_names[k] for k in a.layer_ids] == [b.layer_names[k] for k in b.layer_ids]
    )


# -- the stateful editor -------------------------------------------------------------------------
@dataclass(frozen=True)
class _Step:
    label: str
    before: VectorMap
    before_sel: int | None
    after: VectorMap
    after_sel: int | None


class MapEditor:
    """The current map, the selection, and undo/redo as stacks of immutable maps.

    Every edit method returns an :class:`EditResult`; one that changes nothing pushes no step.
    Refusals raise :class:`EditError` and leave everything as it was.
    """

    def __init__(self, vm: VectorMap, params: EditParams | None = None, *, protected: Sequence[str] = ()) -> None:
        self.params = params or EditParams()
        self._map = vm
        self._selection: int | None = None
        self._undo: list[_Step] = []
        self._redo: list[_Step] = []
        self._findings: tuple[Finding, ...] | None = None
        self.protected: list[str] = list(protected)
        self._protect(vm)

    # -- state
    @property
    def map(self) -> VectorMap:
        return self._map

    @property
    def selection(self) -> int | None:
        return self._selection

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    @property
    def history(self) -> list[str]:
        """Labels of the steps that can be undone, oldest first."""
        return [s.label for s in self._undo]

    @property
    def redo_labels(self) -> list[str]:
        return [s.label for s in reversed(self._redo)]

    @property
    def findings(self) -> tuple[Finding, ...]:
        """Validation warnings for the current map (computed once per map)."""
        if self._findings is None:
            self._findings = validate(self._map, self.params.check_tol_m)
        return self._findings

    def _protect(self, vm: VectorMap) -> None:
        src = vm.meta.get("source")
        if isinstance(src, str) and src and not src.startswith("upload:") and src not in self.protected:
            self.protected.append(src)

    def reset(self, vm: VectorMap) -> None:
        """Start over on ``vm`` (a map changed outside the editor): history and selection cleared."""
        self._map = vm
        self._selection = None
        self._undo.clear()
        self._redo.clear()
        self._findings = None
        self._protect(vm)

    def snapshot(self) -> tuple:
        """Everything :meth:`restore` needs to go back to this moment (maps are shared, not copied)."""
        return (self._map, self._selection, list(self._undo), list(self._redo))

    def restore(self, snap: tuple) -> None:
        """Back to a :meth:`snapshot`, e.g. when the host refused the edited map."""
        self._map, self._selection, undo, redo = snap
        self._undo[:], self._redo[:] = undo, redo
        self._findings = None

    def select(self, index: int | None) -> int | None:
        self._selection = None if index is None else _index(self._map, index)
        return self._selection

    def select_at(self, xy, radius_m: float | None = None) -> Pick | None:
        """Select the vector nearest to ``xy`` within ``radius_m`` (default ``params.pick_radius_m``); else none."""
        pick = nearest_vector(self._map, xy, self.params.pick_radius_m if radius_m is None else radius_m)
        self._selection = None if pick is None else pick.index
        return pick

    def _commit(self, label: str, vm: VectorMap, selection: int | None, detail: str = "", report=None) -> EditResult:
        if vm is self._map or same_vectors(vm, self._map):
            return EditResult(label, False, self._selection, detail or "nothing changed", dict(report or {}))
        self._undo.append(_Step(label, self._map, self._selection, vm, selection))
        self._redo.clear()
        del self._undo[: max(0, len(self._undo) - self.params.history_depth)]
        # each step keeps its 'before' map alive: 36 bytes per vector (two points and a layer id)
        budget = self.params.history_mb * 1e6
        used = np.cumsum([36.0 * len(s.before) for s in reversed(self._undo)])
        keep = max(1, int(np.searchsorted(used, budget, side="right")))
        del self._undo[: max(0, len(self._undo) - keep)]
        self._map, self._selection, self._findings = vm, selection, None
        return EditResult(label, True, selection, detail, dict(report or {}))

    def undo(self) -> EditResult:
        if not self._undo:
            raise EditError("nothing to undo")
        step = self._undo.pop()
        self._redo.append(step)
        self._map, self._selection, self._findings = step.before, step.before_sel, None
        return EditResult(f"undo {step.label}", True, self._selection)

    def redo(self) -> EditResult:
        if not self._redo:
            raise EditError("nothing to redo")
        step = self._redo.pop()
        self._undo.append(step)
        self._map, self._selection, self._findings = step.after, step.after_sel, None
        return EditResult(f"redo {step.label}", True, self._selection)

    # -- edits
    def replace(self, vm: VectorMap, label: str = "replace map") -> EditResult:
        """A whole new map (an import), undoable like any edit."""
        self._protect(vm)
        return self._commit(label, vm, None, f"{len(vm)} vectors")

    def flip(self, index: int | None = None) -> EditResult:
        i = _index(self._map, self._selection if index is None else index)
        return self._commit(f"flip {i}", flipped(self._map, i), i)

    def delete(self, index: int | None = None) -> EditResult:
        i = _index(self._map, self._selection if index is None else index)
        return self._commit(f"delete {i}", deleted(self._map, i), None)

    def split_at(self, xy, index: int | None = None) -> EditResult:
        i = _index(self._map, self._selection if index is None else index)
        vm, t = split(self._map, i, xy, self.params.min_length_m)
        return self._commit(f"split {i}", vm, i, f"cut at t = {t:.3f}; pieces {i} and {i + 1}")

    def merge_collinear(self, index: int | None = None) -> EditResult:
        i = _index(self._map, self._selection if index is None else index)
        p = self.params
        vm, k, n = merged_collinear(self._map, i, p.merge_dist_tol_m, p.merge_angle_tol_rad)
        if n == 0:
            return EditResult(f"merge {i}", False, self._selection, "no collinear touching neighbour on the same layer")
        return self._commit(f"merge {i}", vm, k, f"{n} vector(s) merged into {k}")

    def merge_all_collinear(self) -> EditResult:
        p = self.params
        vm, n = merged_all_collinear(self._map, p.merge_dist_tol_m, p.merge_angle_tol_rad)
        return self._commit("merge all collinear", vm, None, f"{n} fewer vectors")

    def set_endpoints(self, start_xy, end_xy, index: int | None = None) -> EditResult:
        i = _index(self._map, self._selection if index is None else index)
        vm = moved_endpoints(self._map, i, start_xy, end_xy, self.params.min_length_m)
        return self._commit(f"move end points of {i}", vm, i)

    def add_vector(self, start_xy, end_xy, *, layer: str | None = None, snap: bool = True) -> EditResult:
        """A new vector ``start_xy`` -> ``end_xy``, each end snapped to an existing end point within ``snap_tol_m``."""
        a, b = _xy(start_xy, "the start point"), _xy(end_xy, "the end point")
        snapped = []
        if snap:
            a, ka = snap_point(self._map, a, self.params.snap_tol_m)
            b, kb = snap_point(self._map, b, self.params.snap_tol_m)
            snapped = [k for k in (ka, kb) if k is not None]
        if layer is None and self._selection is not None:
            layer = self._map.layer_names[int(self._map.layer_ids[self._selection])]
        vm = added(self._map, a, b, layer=layer, min_length_m=self.params.min_length_m)
        n = len(vm) - 1
        return self._commit(f"add {n}", vm, n, f"{len(snapped)} end point(s) snapped", {"snapped": len(snapped)})

    def reorient_from(self, seed_xy) -> EditResult:
        vm, report = reoriented(self._map, seed_xy, self.params.seed_cell_m)
        n = int(report.get("flipped_vectors", 0))
        return self._commit("re-orient", vm, self._selection, f"{n} vector(s) turned", report)

    # -- output
    def save(self, path, *, confirm: bool = False) -> Path:
        return save_edited(self._map, path, protected=self.protected, confirm=confirm)
