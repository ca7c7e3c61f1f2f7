"""DXF import: each entity type, block expansion, layers, units, orientation rules, bad input.

The test files are written with ezdxf itself into ``tmp_path`` and read back.
"""

from __future__ import annotations

import math

import ezdxf
import numpy as np
import pytest

from vecloc.dxf import DxfReport, list_layers, read_dxf
from vecloc.errors import MapError
from vecloc.vmap import load_map


def _doc(insunits: int = 6):
    doc = ezdxf.new("R2010")
    doc.header["$INSUNITS"] = insunits
    return doc, doc.modelspace()


def _save(doc, tmp_path, name="t.dxf"):
    p = tmp_path / name
    doc.saveas(p)
    return p


def _rows(vm) -> set[tuple[float, ...]]:
    return {tuple(np.round(r, 6)) for r in vm.segments.tolist()}


def _on_circle(vm, cx, cy, r, tol):
    pts = np.vstack([vm.start_xy, vm.end_xy])
    np.testing.assert_allclose(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy), r, atol=1e-6)
    mid = 0.5 * (vm.start_xy + vm.end_xy)  # the chord's middle is where it strays most from the arc
    sagitta = r - np.hypot(mid[:, 0] - cx, mid[:, 1] - cy)
    assert sagitta.max() <= tol + 1e-9


# -- entity types --------------------------------------------------------------------------------
def test_line_keeps_its_drawn_direction(tmp_path):
    doc, msp = _doc()
    msp.add_line((1, 2), (4, 6))
    msp.add_line((10, 0), (0, 0))
    vm = read_dxf(_save(doc, tmp_path))
    assert _rows(vm) == {(1, 2, 4, 6), (10, 0, 0, 0)}
    assert vm.meta["dxf"]["entities_used"] == {"LINE": 2}


def test_open_and_closed_lwpolylines(tmp_path):
    doc, msp = _doc()
    msp.add_lwpolyline([(0, 0), (5, 0), (5, 5)], dxfattribs={"layer": "A"})  # open: 2 vectors as drawn
    msp.add_lwpolyline([(20, 0), (30, 0), (30, 10), (20, 10)], close=True, dxfattribs={"layer": "B"})
    vm = read_dxf(_save(doc, tmp_path))
    a = vm.subset(vm.layer_ids == vm.layer_names.index("A"))
    b = vm.subset(vm.layer_ids == vm.layer_names.index("B"))
    assert _rows(a) == {(0, 0, 5, 0), (5, 0, 5, 5)}
    assert len(b) == 4  # the closing edge is there
    assert vm.meta["dxf"]["orientation"]["outlines"] == 1


def test_lwpolyline_bulge_becomes_chords_within_tolerance(tmp_path):
    doc, msp = _doc()
    # a half circle of radius 1 around (1, 0): from (0, 0) to (2, 0), bulge 1 (180 deg, counter-clockwise)
    msp.add_lwpolyline([(0, 0, 1.0), (2, 0, 0.0)], format="xyb")
    vm = read_dxf(_save(doc, tmp_path), chord_tol_m=0.005)
    _on_circle(vm, 1.0, 0.0, 1.0, 0.005)
    assert len(vm) >= 8  # sagitta 5 mm on r = 1 m needs at least ~9 chords for 180 deg
    assert np.allclose(vm.start_xy.min(axis=0), [0, -1], atol=1e-6)  # counter-clockwise: below the chord


def test_polyline_2d_closed_and_3d(tmp_path):
    doc, msp = _doc()
    msp.add_polyline2d([(0, 0), (4, 0), (4, 3)], close=True, dxfattribs={"layer": "P2"})
    msp.add_polyline3d([(10, 0, 1), (12, 0, 2), (12, 2, 3)], dxfattribs={"layer": "P3"})
    vm = read_dxf(_save(doc, tmp_path))
    p3 = vm.subset(vm.layer_ids == vm.layer_names.index("P3"))
    assert _rows(p3) == {(10, 0, 12, 0), (12, 0, 12, 2)}  # z dropped
    assert (vm.layer_ids == vm.layer_names.index("P2")).sum() == 3
    assert vm.meta["dxf"]["entities_used"] == {"POLYLINE": 2}


def test_polyface_mesh_is_counted_not_converted(tmp_path):
    doc, msp = _doc()
    msp.add_line((0, 0), (1, 0))
    mesh = msp.add_polyface()
    mesh.append_face([(0, 0, 0), (1, 0, 0), (1, 1, 0)])
    vm = read_dxf(_save(doc, tmp_path))
    assert vm.meta["dxf"]["unsupported"] == {"POLYLINE (mesh)": 1}


def test_arc_chords_follow_the_arc_from_start_to_end(tmp_path):
    doc, msp = _doc()
    msp.add_arc((0, 0), radius=2.0, start_angle=0, end_angle=90)
    vm = read_dxf(_save(doc, tmp_path), chord_tol_m=0.002)
    _on_circle(vm, 0, 0, 2.0, 0.002)
    # a chain from (2, 0) to (0, 2), counter-clockwise
    starts = {tuple(np.round(p, 6)) for p in vm.start_xy.tolist()}
    ends = {tuple(np.round(p, 6)) for p in vm.end_xy.tolist()}
    assert (2.0, 0.0) in starts - ends and (0.0, 2.0) in ends - starts
    n_expected = math.ceil((math.pi / 2) / (2 * math.acos(1 - 0.002 / 2.0)))
    assert n_expected <= len(vm) <= n_expected + 2


def test_circle_is_a_closed_outline_a_pillar_inside_a_room(tmp_path):
    doc, msp = _doc()
    msp.add_lwpolyline([(0, 0), (10, 0), (10, 8), (0, 8)], close=True, dxfattribs={"layer": "WALLS"})
    msp.add_circle((5, 4), radius=0.3, dxfattribs={"layer": "PILLARS"})
    vm = read_dxf(_save(doc, tmp_path), chord_tol_m=0.005)
    pillar = vm.subset(vm.layer_ids == vm.layer_names.index("PILLARS"))
    _on_circle(pillar, 5, 4, 0.3, 0.005)
    # outward: the free side (left) of every chord is away from the centre
    mid = 0.5 * (pillar.start_xy + pillar.end_xy)
    d = pillar.end_xy - pillar.start_xy
    left = np.stack([-d[:, 1], d[:, 0]], axis=1)
    assert (np.einsum("ij,ij->i", left, mid - [5, 4]) > 0).all()
    assert vm.meta["dxf"]["orientation"]["rooms"] == 1 and vm.meta["dxf"]["orientation"]["obstacles"] == 1


def test_ellipse_and_spline_become_chords(tmp_path):
    doc, msp = _doc()
    msp.add_ellipse((0, 0), major_axis=(2, 0), ratio=0.5)  # full ellipse: closed
    msp.add_spline([(10, 0), (11, 1), (12, 0), (13, 1)])
    vm = read_dxf(_save(doc, tmp_path), orient_outlines=False)
    rep = vm.meta["dxf"]
    assert rep["entities_used"] == {"ELLIPSE": 1, "SPLINE": 1}
    e = vm.subset(vm.start_xy[:, 0] < 5)
    pts = e.start_xy
    np.testing.assert_allclose((pts[:, 0] / 2) ** 2 + pts[:, 1] ** 2, 1.0, atol=1e-6)


def test_other_entities_are_counted_and_reported(tmp_path):
    doc, msp = _doc()
    msp.add_line((0, 0), (1, 0))
    msp.add_text("hello")
    msp.add_text("again")
    msp.add_point((3, 3))
    msp.add_mtext("notes")
    hatch = msp.add_hatch()
    hatch.paths.add_polyline_path([(0, 0), (1, 0), (1, 1)])
    vm = read_dxf(_save(doc, tmp_path))
    rep = DxfReport.from_dict(vm.meta["dxf"])
    assert rep.unsupported == {"HATCH": 1, "MTEXT": 1, "POINT": 1, "TEXT": 2}
    assert any(p["kind"] == "unsupported_entities" and "TEXT x2" in p["detail"] for p in rep.problems)


# -- blocks --------------------------------------------------------------------------------------
def test_insert_expands_with_translation_rotation_and_scale(tmp_path):
    doc, msp = _doc()
    blk = doc.blocks.new("DESK")
    blk.add_line((0, 0), (2, 0))
    blk.add_line((2, 0), (2, 1), dxfattribs={"layer": "EDGE"})
    msp.add_blockref("DESK", (10, 5), dxfattribs={"rotation": 90, "xscale": 2, "yscale": 2, "layer": "FURN"})
    vm = read_dxf(_save(doc, tmp_path))
    rows = {(vm.layer_names[li], *np.round(s, 6)) for s, li in zip(vm.segments.tolist(), vm.layer_ids.tolist())}
    # scaled by 2, turned by 90 deg, moved to (10, 5); the layer-0 line takes the reference's layer
    assert rows == {("FURN", 10, 5, 10, 9), ("EDGE", 10, 9, 8, 9)}
    assert vm.meta["dxf"]["inserts_expanded"] == 1 and vm.meta["dxf"]["block_depth"] == 1


def test_nested_blocks_and_minsert_grid(tmp_path):
    doc, msp = _doc()
    leg = doc.blocks.new("LEG")
    leg.add_line((0, 0), (0.1, 0))
    table = doc.blocks.new("TABLE")
    table.add_blockref("LEG", (0, 0))
    table.add_blockref("LEG", (1, 0))
    room = doc.blocks.new("ROOM")
    room.add_blockref("TABLE", (0, 0), dxfattribs={"rotation": 90})
    msp.add_blockref("ROOM", (100, 0), dxfattribs={"layer": "T"})
    grid = msp.add_blockref("LEG", (0, 50), dxfattribs={"layer": "G"})
    grid.grid(size=(2, 3), spacing=(1, 5))  # MINSERT: 2 rows x 3 columns
    vm = read_dxf(_save(doc, tmp_path), clean=False)
    t = vm.subset(vm.layer_ids == vm.layer_names.index("T"))
    assert _rows(t) == {(100, 0, 100, 0.1), (100, 1, 100, 1.1)}  # legs turned by the room's 90 deg
    g = vm.subset(vm.layer_ids == vm.layer_names.index("G"))
    assert len(g) == 6
    assert vm.meta["dxf"]["block_depth"] == 3


def test_block_reference_cycle_is_not_followed_forever(tmp_path):
    doc, msp = _doc()
    a = doc.blocks.new("A")
    a.add_line((0, 0), (1, 0))
    a.add_blockref("A", (2, 0))  # refers to itself
    msp.add_blockref("A", (0, 0))
    try:
        vm = read_dxf(_save(doc, tmp_path))
    except MapError as err:  # the audit may also drop the cyclic reference: either way, no hang
        assert "\n" not in str(err)
    else:
        assert len(vm) >= 1


# -- layers --------------------------------------------------------------------------------------
def _layered(tmp_path):
    doc, msp = _doc()
    for k, layer in enumerate(("A-WALL", "A-WALL-EXT", "Furniture", "TEXT")):
        msp.add_line((0, k), (5, k), dxfattribs={"layer": layer})
    msp.add_text("x", dxfattribs={"layer": "TEXT"})
    return _save(doc, tmp_path)


def test_layer_include_exclude_and_glob_case_insensitive(tmp_path):
    p = _layered(tmp_path)
    assert read_dxf(p, layers=["a-wall*"]).layer_names == ("A-WALL", "A-WALL-EXT")
    assert read_dxf(p, layers="A-WALL*", exclude_layers=["*EXT"]).layer_names == ("A-WALL",)
    assert read_dxf(p, layers=["furniture", "A-WALL"]).layer_names == ("A-WALL", "Furniture")
    assert read_dxf(p, exclude_layers=["TEXT"]).layer_names == ("A-WALL", "A-WALL-EXT", "Furniture")
    vm = read_dxf(p, layers=["A-WALL", "NOPE"])
    assert any("'NOPE' matches no layer" in w for w in vm.meta["dxf"]["warnings"])
    table = vm.meta["dxf"]["layers"]
    assert table["TEXT"]["entities"] == {"LINE": 1, "TEXT": 1} and table["TEXT"]["chosen"] is False
    assert table["A-WALL"]["vectors"] == 1


def test_no_lines_on_the_chosen_layers_is_one_line_error_and_fills_the_report(tmp_path):
    p = _layered(tmp_path)
    report: dict = {}
    with pytest.raises(MapError, match=r"no lines on the chosen layers; layers with lines: .*A-WALL") as err:
        read_dxf(p, layers=["WALLS"], report=report)
    assert "\n" not in str(err.value)
    assert set(report["layers"]) >= {"A-WALL", "TEXT"}  # the report tells the user what there is


def test_list_layers_counts_entities_with_blocks_expanded(tmp_path):
    doc, msp = _doc()
    blk = doc.blocks.new("B")
    blk.add_line((0, 0), (1, 0))
    blk.add_circle((0, 0), 1, dxfattribs={"layer": "C"})
    msp.add_blockref("B", (0, 0), dxfattribs={"layer": "R"})
    msp.add_blockref("B", (5, 0), dxfattribs={"layer": "R"})
    layers = list_layers(_save(doc, tmp_path))
    assert layers["R"] == {"INSERT": 2, "LINE": 2}
    assert layers["C"] == {"CIRCLE": 2}


# -- units ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("code", "name", "scale"), [(4, "mm", 0.001), (5, "cm", 0.01), (1, "in", 0.0254), (2, "ft", 0.3048)]
)
def test_insunits_scale_to_metres(tmp_path, code, name, scale):
    doc, msp = _doc(code)
    msp.add_line((0, 0), (4000, 3000))
    vm = read_dxf(_save(doc, tmp_path))
    assert vm.meta["dxf"]["units"] == name and vm.meta["dxf"]["units_source"] == "$INSUNITS"
    np.testing.assert_allclose(vm.segments[0], [0, 0, 4000 * scale, 3000 * scale])
    assert vm.meta["units"] == "m" and vm.meta["scale_to_m"] == scale


def test_units_override_and_implausible_header(tmp_path):
    doc, msp = _doc(4)  # claims mm, drawn in inches: a 40 ft house
    msp.add_lwpolyline([(0, 0), (480, 0), (480, 360), (0, 360)], close=True)
    p = _save(doc, tmp_path)
    vm = read_dxf(p)
    assert vm.bbox_m[2] == pytest.approx(0.48)
    assert "implausible" in vm.meta["dxf"]["warnings"][0]
    vm = read_dxf(p, units="in")
    assert vm.bbox_m[2:] == pytest.approx((480 * 0.0254, 360 * 0.0254))
    assert vm.meta["dxf"]["units_source"] == "override" and not vm.meta["dxf"]["warnings"]
    with pytest.raises(MapError, match="unknown units"):
        read_dxf(p, units="furlong")


def test_unitless_drawing_is_taken_as_metres_with_a_warning(tmp_path):
    doc, msp = _doc(0)
    msp.add_line((0, 0), (12, 0))
    vm = read_dxf(_save(doc, tmp_path))
    assert vm.meta["dxf"]["units_source"] == "assumed" and vm.bbox_m[2] == 12
    assert any("assumed metres" in w for w in vm.meta["dxf"]["warnings"])


def test_seeds_are_in_metres_after_scaling(tmp_path):
    doc, msp = _doc(4)
    msp.add_lwpolyline([(0, 0), (0, 8000), (10000, 8000), (10000, 0)])  # walls in mm, clockwise: facing out
    msp.add_line((10000, 0), (0, 0))
    vm = read_dxf(_save(doc, tmp_path), orient_from=[(5.0, 4.0)])
    d = vm.end_xy - vm.start_xy
    mid = 0.5 * (vm.start_xy + vm.end_xy)
    left = np.stack([-d[:, 1], d[:, 0]], axis=1)
    assert (np.einsum("ij,ij->i", left, [5.0, 4.0] - mid) > 0).all()  # all face the seed now
    assert vm.meta["dxf"]["orientation"]["seeded"]["flipped_vectors"] == 4


def test_both_sides_without_seeds_doubles_open_lines(tmp_path):
    doc, msp = _doc()
    msp.add_line((0, 0), (3, 0))
    msp.add_lwpolyline([(10, 0), (11, 0), (11, 1)], close=True)
    vm = read_dxf(_save(doc, tmp_path), both_sides=True)
    assert len(vm) == 2 + 3
    assert {(0, 0, 3, 0), (3, 0, 0, 0)} <= _rows(vm)


# -- bad input -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"", "is empty"),
        (b"   \n\n", "is empty"),
        (b"hello, this is not a drawing\n", "not a DXF file"),
        (bytes(range(256)) * 4, "not a DXF file"),
    ],
)
def test_not_a_dxf_is_one_line_error(tmp_path, content, match):
    p = tmp_path / "bad.dxf"
    p.write_bytes(content)
    with pytest.raises(MapError, match=match) as err:
        read_dxf(p)
    assert "\n" not in str(err.value)


def test_missing_file_and_non_finite_coordinates(tmp_path):
    with pytest.raises(MapError, match="does not exist"):
        read_dxf(tmp_path / "nope.dxf")
    doc, msp = _doc()
    msp.add_line((0, 0), (1, 1))
    msp.add_line((0, 0), (float("nan"), 1), dxfattribs={"layer": "BAD"})
    p = _save(doc, tmp_path)
    with pytest.raises(MapError, match="1 entity has non-finite coordinates"):
        read_dxf(p)
    assert len(read_dxf(p, exclude_layers=["BAD"])) == 1  # only the chosen layers count


def test_load_map_passes_dxf_options(tmp_path):
    p = _layered(tmp_path)
    assert load_map(p, layers=["Furniture"]).layer_names == ("Furniture",)


def test_mirrored_object_coordinate_systems_land_in_world_xy(tmp_path):
    doc, msp = _doc()
    # extrusion (0, 0, -1): the OCS x axis points to world -x (common in mirrored CAD drawings)
    msp.add_lwpolyline([(0, 0), (1, 0), (1, 1)], dxfattribs={"extrusion": (0, 0, -1), "layer": "L"})
    msp.add_arc((5, 0), radius=1, start_angle=0, end_angle=90, dxfattribs={"extrusion": (0, 0, -1), "layer": "A"})
    vm = read_dxf(_save(doc, tmp_path), chord_tol_m=0.001)
    lw = vm.subset(vm.layer_ids == vm.layer_names.index("L"))
    assert _rows(lw) == {(0, 0, -1, 0), (-1, 0, -1, 1)}
    arc = vm.subset(vm.layer_ids == vm.layer_names.index("A"))
    _on_circle(arc, -5, 0, 1, 0.001)


def test_polyline2d_negative_bulge_is_a_clockwise_arc(tmp_path):
    doc, msp = _doc()
    pl = msp.add_polyline2d([(0, 0), (2, 0)])
    pl.vertices[0].dxf.bulge = -1.0  # half circle, clockwise: above the chord
    vm = read_dxf(_save(doc, tmp_path), chord_tol_m=0.002)
    _on_circle(vm, 1, 0, 1, 0.002)
    assert vm.bbox_m[3] == pytest.approx(1.0, abs=0.01) and vm.bbox_m[1] == pytest.approx(0.0)
