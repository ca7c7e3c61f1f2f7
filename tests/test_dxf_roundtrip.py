"""DXF -> JSON -> DXF keeps every vector and its direction; DXF writing is atomic and careful."""

from __future__ import annotations

import os
from pathlib import Path

import ezdxf
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vecloc.dxf import read_dxf, write_dxf
from vecloc.errors import MapError
from vecloc.vmap import VectorMap, load_map, save_map

MAPS = Path(__file__).resolve().parents[1] / "maps"


def _same(a: VectorMap, b: VectorMap) -> None:
    """Same vectors with the same directions and layers (order may differ)."""
    assert len(a) == len(b)

    def key(vm):
        rows = [(vm.layer_names[li], *np.round(s, 9)) for s, li in zip(vm.segments.tolist(), vm.layer_ids.tolist())]
        return sorted(rows)

    assert key(a) == key(b)


@pytest.mark.parametrize("name", ["corridor.dxf", "office.dxf"])
def test_builtin_maps_survive_dxf_json_dxf(tmp_path, name):
    vm = read_dxf(MAPS / name)
    save_map(vm, tmp_path / "m.json")
    vm_json = load_map(tmp_path / "m.json")
    save_map(vm_json, tmp_path / "m.dxf")
    vm_dxf = load_map(tmp_path / "m.dxf")
    _same(vm, vm_json)
    _same(vm, vm_dxf)
    np.testing.assert_array_equal(vm.segments, vm_dxf.segments)  # even the order survives


def test_curves_blocks_and_twins_survive_a_round_trip(tmp_path):
    doc = ezdxf.new("R2010")
    doc.header["$INSUNITS"] = 5  # cm
    msp = doc.modelspace()
    blk = doc.blocks.new("B")
    blk.add_arc((0, 0), 50, 0, 180)
    msp.add_blockref("B", (300, 300), dxfattribs={"rotation": 30})
    msp.add_line((0, 0), (1000, 0), dxfattribs={"layer": "W"})
    msp.add_circle((500, 500), 20, dxfattribs={"layer": "P"})
    doc.saveas(tmp_path / "in.dxf")
    vm = read_dxf(tmp_path / "in.dxf", both_sides=True)
    write_dxf(vm, tmp_path / "out.dxf")
    again = read_dxf(tmp_path / "out.dxf")
    _same(vm, again)
    assert again.meta["dxf"]["units"] == "m"
    assert again.meta["dxf"]["cleanup"]["output_vectors"] == len(vm)  # nothing left to clean


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.lists(
        st.tuples(*[st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)] * 4, st.integers(0, 2)),
        min_size=1,
        max_size=40,
    )
)
def test_any_vectors_survive_write_and_read_exactly(tmp_path, rows):
    seg = np.array([r[:4] for r in rows], float)
    ids = np.array([r[4] for r in rows])
    vm = VectorMap.from_segments(seg, layer_ids=ids, layer_names=("A", "B b", "c-3"), drop_invalid=True)
    if len(vm) == 0:
        return
    p = tmp_path / "h.dxf"
    write_dxf(vm, p, overwrite=True)
    back = read_dxf(p, clean=False, orient_outlines=False)
    _same(vm.subset(np.ones(len(vm), bool)), back)
    np.testing.assert_array_equal(np.sort(vm.segments, axis=0), np.sort(back.segments, axis=0))  # bit-exact


def test_write_refuses_to_overwrite_and_leaves_no_temp_files(tmp_path):
    vm = VectorMap.from_segments([[0, 0, 1, 0]], layer_names=("WALLS",))
    p = tmp_path / "m.dxf"
    write_dxf(vm, p)
    before = p.read_bytes()
    with pytest.raises(MapError, match="refusing to overwrite"):
        write_dxf(vm, p)
    assert p.read_bytes() == before
    write_dxf(VectorMap.from_segments([[0, 0, 2, 0]], layer_names=("WALLS",)), p, overwrite=True)
    assert read_dxf(p).bbox_m[2] == 2.0
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.dxf"]
    umask = os.umask(0)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask  # a plain file's mode, not the temp file's 0600


def test_write_renames_bad_layer_names_and_refuses_non_finite(tmp_path):
    # issue 13, item 10: a layer name DXF does not allow is written under a valid one, reported
    vm = VectorMap.from_segments([[0, 0, 1, 0], [0, 1, 1, 1]], layer_ids=[0, 1], layer_names=("a/b", "a_b"))
    renamed = write_dxf(vm, tmp_path / "x.dxf")
    assert renamed == {"a/b": "a_b-2"}  # "a_b" is taken by the other layer
    back = read_dxf(tmp_path / "x.dxf", clean=False, orient_outlines=False)
    assert sorted(back.layer_names) == ["a_b", "a_b-2"]
    (tmp_path / "x.dxf").unlink()
    bad = VectorMap(np.array([[0.0, 0.0]]), np.array([[np.nan, 1.0]]))
    with pytest.raises(MapError, match="non-finite"):
        write_dxf(bad, tmp_path / "y.dxf")
    assert not any(tmp_path.iterdir())
