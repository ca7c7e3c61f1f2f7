"""A cache of DXF plans read as vector maps (with the matcher's view of them), so that a plan is
parsed and cleaned once per content and reading options, not at every start (``ezdxf``, the clean-up and their compiled kernels take
most of a second even for a small plan).

Entries live in ``$XDG_CACHE_HOME/vecloc/maps`` (default ``~/.cache/vecloc/maps``; ``VECLOC_CACHE=0``
turns the cache off), one ``.npz`` per key: the SHA-256 of the file's bytes, the reading options
and the source of the reader itself (a new reader never serves an old entry). Entries hold arrays
and JSON only (no pickles), are written to a temporary file and renamed, and a cache that cannot
be read or written is skipped: the plan is then read as usual.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path

import numpy as np

from vecloc.vmap import VectorMap, restore_matching_view

__all__ = ["cache_dir", "cached_read"]

log = logging.getLogger(__name__)


def cache_dir() -> Path | None:
    """Where the entries go, or None when the cache is off (``VECLOC_CACHE=0``)."""
    if os.environ.get("VECLOC_CACHE", "1") == "0":
        return None
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "vecloc" / "maps"


@functools.lru_cache(maxsize=1)
def _reader_stamp() -> str:
    """The source of the DXF reader and the clean-up: any change to them is another key."""
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in ("dxf.py", "mapclean.py", "vmap.py", "mapcache.py"):
        h.update((here / name).read_bytes())
    return h.hexdigest()


def _key(path: Path, options: dict) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    opts = json.dumps(options, sort_keys=True, default=lambda v: np.asarray(v).tolist())
    h.update(opts.encode())
    h.update(_reader_stamp().encode())
    return h.hexdigest()[:40]


def _load(entry: Path, source: Path) -> VectorMap | None:
    try:
        with np.load(entry, allow_pickle=False) as z:
            seg = np.asarray(z["segments"], np.float64)
            ids = np.asarray(z["layer_ids"], np.int32)
            names = tuple(json.loads(str(z["layer_names"])))
            meta = json.loads(str(z["meta"]))
            view = np.asarray(z["view_segments"], np.float64) if bool(z["view_merged"]) else None
            origin = np.asarray(z["view_origin"], np.int64)
    except Exception as err:  # a damaged or foreign entry is a miss, never an error
        log.debug("map cache entry %s not used: %s", entry, err)
        return None
    meta["source"] = str(source)  # the same content may be read from another path
    vm = VectorMap(seg[:, :2], seg[:, 2:], ids, names, meta)
    if origin.shape != (len(vm),) or (view is not None and (view.ndim != 2 or view.shape[1] != 4)):
        return None
    restore_matching_view(vm, view, origin)
    return vm


def _store(entry: Path, vm: VectorMap) -> None:
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        meta = json.dumps(vm.meta, default=lambda v: np.asarray(v).tolist() if isinstance(v, np.ndarray) else str(v))
        fd, tmp = tempfile.mkstemp(dir=entry.parent, prefix=".tmp-", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as f:
                view = vm.matching_view  # the matcher's view too: a hit needs no clean-up code
                np.savez(
                    f,
                    segments=vm.segments,
                    layer_ids=vm.layer_ids,
                    layer_names=np.array(json.dumps(list(vm.layer_names))),
                    meta=np.array(meta),
                    view_merged=np.array(view.merged is not vm),
                    view_segments=view.merged.segments,
                    view_origin=view.origin,
                )
            os.replace(tmp, entry)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except Exception as err:  # a read-only or full disk: no cache, the map is read all the same
        log.debug("map cache entry %s not written: %s", entry, err)


def cached_read(path: Path, read, **options) -> VectorMap:
    """``read(path, **options)`` (:func:`vecloc.dxf.read_dxf`), or its result from the cache."""
    folder = cache_dir()
    if folder is None:
        return read(path, **options)
    try:
        entry = folder / f"{_key(path, options)}.npz"
    except OSError:
        return read(path, **options)
    if entry.is_file():
        vm = _load(entry, path)
        if vm is not None:
            return vm
    vm = read(path, **options)
    _store(entry, vm)
    return vm
