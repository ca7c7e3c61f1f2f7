"""The cache of DXF plans read as maps: a hit gives the same map as a fresh read, without
importing the DXF reader; another content, other options or a damaged entry never serve a stale
map; the cache turned off or unwritable changes nothing but the time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import ezdxf
import numpy as np
import pytest

from vecloc.vmap import load_map

ROOT = Path(__file__).resolve().parents[1]


def _plan(path: Path, width: float = 9.0) -> None:
    doc = ezdxf.new()
    doc.header["$INSUNITS"] = 6  # metres
    msp = doc.modelspace()
    c = [(0, 0), (width, 0), (width, 6), (0, 6)]
    for i in range(4):
        msp.add_line(c[i], c[(i + 1) % 4], dxfattribs={"layer": "WALLS"})
    msp.add_line((3, 0), (3, 4), dxfattribs={"layer": "WALLS"})
    msp.add_line((5, 1), (7, 1), dxfattribs={"layer": "FURNITURE"})
    doc.saveas(path)


def _probe(code: str, plan: Path, cache: Path, home: Path) -> str:
    """``code`` run in a fresh interpreter on ``plan`` with the cache at ``cache``: its output."""
    env = {"XDG_CACHE_HOME": str(cache.parents[1]), "PATH": "/usr/bin:/bin", "HOME": str(home)}
    out = subprocess.run([sys.executable, "-c", code, str(plan)], capture_output=True, text=True, env=env, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    return out.stdout


def _same(a, b) -> None:
    assert np.array_equal(a.segments, b.segments)
    assert np.array_equal(a.layer_ids, b.layer_ids) and a.layer_names == b.layer_names
    assert json.dumps(a.meta, sort_keys=True, default=str) == json.dumps(b.meta, sort_keys=True, default=str)


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("VECLOC_CACHE", raising=False)
    return tmp_path / "cache" / "vecloc" / "maps"


def test_a_second_read_is_the_first_ones_map_from_the_cache(tmp_path, cache, monkeypatch):
    plan = tmp_path / "plan.dxf"
    _plan(plan)
    monkeypatch.setenv("VECLOC_CACHE", "0")
    fresh = load_map(plan)
    assert not cache.exists()  # off: nothing written
    monkeypatch.delenv("VECLOC_CACHE")
    first = load_map(plan)
    assert len(list(cache.glob("*.npz"))) == 1
    second = load_map(plan)
    _same(fresh, first)
    _same(first, second)
    assert len(second) == len(fresh) > 0 and "dxf" in second.meta


def test_a_hit_does_not_import_the_dxf_reader(tmp_path, cache):
    plan = tmp_path / "plan.dxf"
    _plan(plan)
    load_map(plan)  # fills the cache
    probe = (
        "import sys; from vecloc.vmap import load_map; vm = load_map(sys.argv[1]); "
        "print(len(vm), 'ezdxf' in sys.modules, 'vecloc.dxf' in sys.modules)"
    )
    n, ezdxf_loaded, reader_loaded = _probe(probe, plan, cache, tmp_path).split()
    assert int(n) == len(load_map(plan)) and ezdxf_loaded == "False" and reader_loaded == "False"


def test_other_content_other_options_and_a_damaged_entry_are_misses(tmp_path, cache):
    plan = tmp_path / "plan.dxf"
    _plan(plan)
    all_layers = load_map(plan)
    walls = load_map(plan, layers=["WALLS"])
    assert len(walls) < len(all_layers)  # the options are part of the key
    assert len(list(cache.glob("*.npz"))) == 2
    _plan(plan, width=12.0)  # the same path, another plan
    wider = load_map(plan)
    assert wider.segments[:, [0, 2]].max() == pytest.approx(12.0)
    assert len(list(cache.glob("*.npz"))) == 3
    for entry in cache.glob("*.npz"):
        entry.write_bytes(b"not an npz")  # damaged entries: read afresh
    _same(load_map(plan), wider)


def test_an_unwritable_cache_changes_nothing(tmp_path, cache):
    plan = tmp_path / "plan.dxf"
    _plan(plan)
    cache.parent.mkdir(parents=True)
    cache.write_text("a file where the folder would be")  # the cache cannot be made
    vm = load_map(plan)
    assert len(vm) > 0 and cache.is_file()


def test_a_hit_brings_the_matchers_view_without_the_clean_up_code(tmp_path, cache):
    plan = tmp_path / "plan.dxf"
    doc = ezdxf.new()
    doc.header["$INSUNITS"] = 6
    msp = doc.modelspace()
    # one wall in three touching pieces on three layers: the plan keeps them, the matcher merges them
    for (x0, x1), layer in zip(((0, 2), (2, 4), (4, 7)), ("WALLS", "DOORS", "GLASS")):
        msp.add_line((x0, 0), (x1, 0), dxfattribs={"layer": layer})
    msp.add_line((7, 0), (7, 5), dxfattribs={"layer": "WALLS"})
    doc.saveas(plan)
    fresh = load_map(plan).matching_view
    assert len(fresh.merged) < len(fresh.source)  # something merged
    probe = (
        "import sys, json; from vecloc.vmap import load_map; v = load_map(sys.argv[1]).matching_view; "
        "print(json.dumps([v.merged.segments.tolist(), v.origin.tolist(), 'vecloc.mapclean' in sys.modules]))"
    )
    seg, origin, clean_up_loaded = json.loads(_probe(probe, plan, cache, tmp_path))
    assert np.array_equal(np.asarray(seg), fresh.merged.segments) and origin == fresh.origin.tolist()
    assert not clean_up_loaded
