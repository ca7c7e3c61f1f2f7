"""The real floor plans in ../shared/data/dxf import with the right size in metres."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vecloc.dxf import list_layers, read_dxf

DXF_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "dxf"

pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not DXF_DIR.is_dir(), reason="../shared/data/dxf is absent"),
]


def _size(vm) -> tuple[float, float]:
    x0, y0, x1, y1 = vm.bbox_m
    return x1 - x0, y1 - y0


def test_floorplan_claims_mm_but_is_drawn_in_inches():
    p = DXF_DIR / "floorplan-inches.dxf"
    vm = read_dxf(p)  # as the header says: a doll's house
    rep = vm.meta["dxf"]
    assert rep["units"] == "mm" and rep["insunits"] == 4
    assert max(_size(vm)) < 1.0
    assert "implausible" in rep["warnings"][0]
    assert rep["repairs"]  # recover mode fixed the file's broken dictionaries
    # the geometry spans 866 x 572 units (963 x 937 with dimensions and text): in inches, 22.0 x 14.5 m
    vm = read_dxf(p, units="in")
    w, h = _size(vm)
    assert w == pytest.approx(866.15 * 0.0254, abs=0.05) and h == pytest.approx(572.0 * 0.0254, abs=0.05)
    assert not any("implausible" in x for x in vm.meta["dxf"]["warnings"])
    assert vm.meta["dxf"]["entities_used"]["LINE"] >= 624 and vm.meta["dxf"]["entities_used"]["LWPOLYLINE"] == 124
    assert vm.meta["dxf"]["inserts_expanded"] == 10


def test_floorplan_walls_layer_by_pattern():
    vm = read_dxf(DXF_DIR / "floorplan-inches.dxf", units="in", layers=["*A-WALL"])
    assert vm.layer_names == ("xref-Bishop-Overland-08$0$A-WALL",)
    w, h = _size(vm)
    assert w == pytest.approx(20.22, abs=0.05) and h == pytest.approx(14.33, abs=0.05)
    assert 150 <= len(vm) <= 200
    assert not vm.problems()


def test_architecture_metres_size_and_block_expansion():
    p = DXF_DIR / "architecture-metres.dxf"
    vm = read_dxf(p)
    rep = vm.meta["dxf"]
    assert rep["units"] == "m" and rep["units_source"] == "$INSUNITS"
    assert rep["entities_used"]["LINE"] == 7340  # 628 in model space + 6,712 from block references
    w, h = _size(vm)
    assert w == pytest.approx(43.1, abs=0.05) and h == pytest.approx(32.6, abs=0.05)
    walls = read_dxf(p, layers=["wall high", "wall low"])
    assert walls.layer_names == ("wall high", "wall low")
    counts = np.bincount(walls.layer_ids)
    assert counts.sum() == len(walls) and 180 <= len(walls) <= 230
    w, h = _size(walls)
    assert w == pytest.approx(34.40, abs=0.05) and h == pytest.approx(22.46, abs=0.05)


def test_list_layers_of_the_real_files():
    layers = list_layers(DXF_DIR / "architecture-metres.dxf")
    assert layers["wall high"] == {"LINE": 99}
    assert layers["wall low"] == {"ARC": 2, "LINE": 92}
    assert sum(c.get("LINE", 0) for c in layers.values()) == 7340
