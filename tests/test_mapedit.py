"""The map editor's model (app.mapedit): every edit operation, undo/redo, validation, import and save."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import room_segments
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app import mapedit as me
from vecloc.dxf import read_dxf
from vecloc.errors import MapError, ParameterError
from vecloc.vmap import VectorMap, load_map

ROOT = Path(__file__).resolve().parents[1]


def room_map() -> VectorMap:
    """A 10 x 6 m room (counter-clockwise, inside on the left) and a 1 x 1 m pillar (clockwise) inside it."""
    pillar = np.array([[4, 2, 4, 3], [4, 3, 5, 3], [5, 3, 5, 2], [5, 2, 4, 2]], float)
    seg = np.vstack([room_segments(10, 6), pillar])
    return VectorMap.from_segments(
        seg, layer_ids=[0, 0, 0, 0, 1, 1, 1, 1], layer_names=("WALLS", "FURN"), meta={"source": "/nowhere/room.dxf"}
    )


def free_on_left(vm: VectorMap, inside_xy) -> np.ndarray:
    """For the room-and-pillar map: does each vector have ``inside_xy``'s region on its left (probe 5 cm off)?"""
    mid = 0.5 * (vm.start_xy + vm.end_xy)
    u = vm.unit_directions
    left = mid + 0.05 * np.stack([-u[:, 1], u[:, 0]], axis=1)
    in_room = (left[:, 0] > 0) & (left[:, 0] < 10) & (left[:, 1] > 0) & (left[:, 1] < 6)
    in_pillar = (left[:, 0] > 4) & (left[:, 0] < 5) & (left[:, 1] > 2) & (left[:, 1] < 3)
    return in_room & ~in_pillar


# -- picking and snapping ------------------------------------------------------------------------
def test_nearest_vector_picks_the_closest_wall_within_the_radius():
    vm = room_map()
    pick = me.nearest_vector(vm, (3.0, 0.2), 0.5)
    assert pick.index == 0 and pick.distance_m == pytest.approx(0.2) and pick.foot_xy == pytest.approx((3.0, 0.0))
    assert pick.t == pytest.approx(0.3)
    assert me.nearest_vector(vm, (3.0, 0.6), 0.5) is None  # too far from every vector
    assert me.nearest_vector(vm, (4.5, 3.1), 0.5).index == 5  # the pillar's top
    assert me.nearest_vector(vm, (-3.0, -4.0), 6.0).distance_m == pytest.approx(5.0)  # beyond the corner: end point


@settings(max_examples=60, deadline=None)
@given(st.floats(-2, 12), st.floats(-2, 8))
def test_nearest_vector_is_the_brute_force_minimum(x, y):
    vm = room_map()
    pick = me.nearest_vector(vm, (x, y), 100.0)
    brute = []
    for s in vm.segments:
        a, b = s[:2], s[2:]
        t = np.clip(np.dot((x, y) - a, b - a) / np.dot(b - a, b - a), 0, 1)
        brute.append(np.hypot(*((x, y) - (a + t * (b - a)))))
    assert pick.distance_m == pytest.approx(min(brute), abs=1e-12)
    assert brute[pick.index] == pytest.approx(min(brute), abs=1e-12)


def test_snap_point_moves_to_an_end_point_within_the_tolerance_only():
    vm = room_map()
    p, k = me.snap_point(vm, (10.05, 5.96), 0.1)
    assert k is not None and tuple(p) == (10.0, 6.0)
    p, k = me.snap_point(vm, (10.2, 5.7), 0.1)
    assert k is None and tuple(p) == (10.2, 5.7)


def test_vector_info_reports_layer_length_direction_and_end_points():
    info = me.vector_info(room_map(), 5)
    assert info == {
        "index": 5,
        "layer": "FURN",
        "length_m": 1.0,
        "direction_deg": 0.0,
        "start_xy": (4.0, 3.0),
        "end_xy": (5.0, 3.0),
    }
    with pytest.raises(me.EditError, match="does not exist"):
        me.vector_info(room_map(), 8)


# -- the pure edits ------------------------------------------------------------------------------
def test_flip_reverses_only_that_vector():
    vm = room_map()
    out = me.flipped(vm, 1)
    assert out.segments[1].tolist() == [10, 6, 10, 0] and vm.segments[1].tolist() == [10, 0, 10, 6]
    others = np.arange(len(vm)) != 1
    assert np.array_equal(out.segments[others], vm.segments[others])
    assert np.array_equal(out.layer_ids, vm.layer_ids) and out.meta == vm.meta


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(0, 7), min_size=1, max_size=8, unique=True))
def test_flip_twice_is_the_identity(indices):
    vm = room_map()
    once = me.flipped(vm, indices)
    assert not np.array_equal(once.segments, vm.segments)
    assert me.same_vectors(me.flipped(once, indices), vm)


def test_delete_removes_the_vector_and_keeps_the_order():
    vm = room_map()
    out = me.deleted(vm, 1)
    assert len(out) == 7
    assert np.array_equal(out.segments, np.delete(vm.segments, 1, axis=0))
    assert out.layer_ids.tolist() == [0, 0, 0, 1, 1, 1, 1]


def test_split_cuts_at_the_projected_point_keeping_direction_and_layer():
    vm = room_map()
    out, t = me.split(vm, 0, (2.5, 0.3), 0.01)  # a point 0.3 m off the bottom wall
    assert t == pytest.approx(0.25) and len(out) == 9
    assert out.segments[0].tolist() == [0, 0, 2.5, 0] and out.segments[1].tolist() == [2.5, 0, 10, 0]
    assert out.layer_ids[:2].tolist() == [0, 0]
    assert np.array_equal(out.segments[2:], vm.segments[1:])
    assert out.lengths_m[:2].sum() == pytest.approx(vm.lengths_m[0])
    with pytest.raises(me.EditError, match=r"within 0\.01 m of an end"):
        me.split(vm, 0, (0.005, 0.0), 0.01)
    with pytest.raises(me.EditError, match="beyond"):
        me.split(vm, 0, (12.0, 0.0), 0.01)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 7), st.floats(0.05, 0.95))
def test_split_then_merge_restores_the_vector(index, t):
    vm = room_map()
    s, e = vm.start_xy[index], vm.end_xy[index]
    cut, _ = me.split(vm, index, s + t * (e - s), 0.01)
    merged, k, n = me.merged_collinear(cut, index + (t > 0.5), 0.002, math.radians(0.5))
    assert n == 1 and k == index
    assert np.allclose(merged.segments, vm.segments, atol=1e-12) and np.array_equal(merged.layer_ids, vm.layer_ids)


def test_merge_collinear_joins_a_chain_but_not_across_junctions_layers_or_directions():
    chain = np.array(
        [
            [0, 0, 1, 0],
            [1, 0, 2.5, 0],
            [2.5, 0, 4, 0],  # three pieces of one wall
            [4, 0, 5, 0],  # continues, but a T-junction stands at x = 4
            [4, 0, 4, 2],  # the T
            [6, 0, 5, 0],  # collinear and touching, but pointing the other way
            [0, 1, 2, 1],
            [2, 1, 3, 1],  # collinear and touching, on another layer
        ],
        float,
    )
    vm = VectorMap.from_segments(chain, layer_ids=[0, 0, 0, 0, 0, 0, 0, 1], layer_names=("A", "B"))
    out, k, n = me.merged_collinear(vm, 1, 0.002, math.radians(0.5))  # select the middle piece
    assert n == 2 and k == 0 and len(out) == 6
    assert out.segments[0].tolist() == [0, 0, 4, 0]
    assert np.array_equal(out.segments[1:], vm.segments[3:])
    for i in (3, 5, 6):
        same, k, n = me.merged_collinear(vm, i, 0.002, math.radians(0.5))
        assert n == 0 and same is vm and k == i


def test_merge_all_collinear_uses_the_clean_up_rule():
    vm = VectorMap.from_segments([[0, 0, 1, 0], [1, 0, 2, 0], [2, 0, 3, 0], [0, 1, 0, 2]])
    out, n = me.merged_all_collinear(vm, 0.002, math.radians(0.5))
    assert n == 2 and sorted(out.segments.tolist()) == [[0, 0, 3, 0], [0, 1, 0, 2]]


def test_moved_endpoints_sets_both_ends_and_refuses_a_point_vector():
    vm = room_map()
    out = me.moved_endpoints(vm, 4, (4.0, 1.9), (4.0, 3.1))
    assert out.segments[4].tolist() == [4.0, 1.9, 4.0, 3.1]
    assert np.array_equal(np.delete(out.segments, 4, 0), np.delete(vm.segments, 4, 0))
    with pytest.raises(me.EditError, match="apart"):
        me.moved_endpoints(vm, 4, (1, 1), (1, 1))
    with pytest.raises(me.EditError, match="finite"):
        me.moved_endpoints(vm, 4, (1, math.nan), (1, 1))


def test_added_appends_on_a_layer_and_creates_new_layer_names():
    vm = room_map()
    out = me.added(vm, (1, 1), (2, 1), layer="FURN")
    assert len(out) == 9 and out.segments[8].tolist() == [1, 1, 2, 1] and out.layer_ids[8] == 1
    out = me.added(vm, (1, 1), (2, 1), layer="DOORS")
    assert out.layer_names == ("WALLS", "FURN", "DOORS") and out.layer_ids[8] == 2
    with pytest.raises(me.EditError, match="apart"):
        me.added(vm, (1, 1), (1.001, 1), min_length_m=0.01)


def test_reoriented_turns_every_wall_to_face_the_seed_and_no_more():
    vm = room_map()
    rng = np.random.default_rng(4)
    scrambled = me.flipped(vm, np.flatnonzero(rng.random(len(vm)) < 0.5))
    assert not free_on_left(scrambled, (1, 1)).all()
    out, report = me.reoriented(scrambled, (1.0, 1.0), 0.05)
    assert free_on_left(out, (1, 1)).all()  # room walls face in, pillar faces out
    assert report["flipped_vectors"] == int((~free_on_left(scrambled, (1, 1))).sum())
    assert len(out) == len(vm) and np.array_equal(out.layer_ids, vm.layer_ids)
    # a seed outside the room reaches the room's outside only: the walls turn outward, the pillar is unreached
    out2, _ = me.reoriented(vm, (-1.0, -1.0), 0.05)
    assert np.array_equal(out2.segments[:4], me.flipped(vm, [0, 1, 2, 3]).segments[:4])
    assert np.array_equal(out2.segments[4:], vm.segments[4:])
    with pytest.raises(me.EditError, match="finite"):
        me.reoriented(vm, (5.0, math.inf), 0.05)


# -- validation ----------------------------------------------------------------------------------
def test_validate_finds_zero_length_duplicates_and_crossings_but_not_junctions():
    seg = np.array(
        [
            [0, 0, 4, 0],
            [4, 0, 4, 3],  # shares an end point with 0: fine
            [2, 0, 2, 2],  # T-junction on 0: fine
            [1, -1, 3, 1],  # crosses 0 (and its copies) at (2, 0), which is only an end point of 2
            [5, 5, 5, 5],  # zero length
            [0, 0, 4, 0],  # duplicate of 0
            [4, 0, 0, 0],  # opposite twin of 0: allowed
        ],
        float,
    )
    vm = VectorMap(seg[:, :2], seg[:, 2:])
    found = me.validate(vm)
    kinds = sorted((f.kind, f.index, f.other) for f in found)
    assert ("zero_length", 4, -1) in kinds
    assert ("duplicate", 5, 0) in kinds
    crossing = {(f.index, f.other) for f in found if f.kind == "crossing"}
    assert crossing == {(0, 3), (3, 5), (3, 6)}
    assert all(f.xy == pytest.approx((2.0, 0.0)) for f in found if f.kind == "crossing")
    assert me.validate(room_map()) == ()
    assert "crossing: vectors 0 and 3 at (2.000, 0.000)" in [str(f) for f in found]


def test_crossings_of_every_pair_equal_those_of_the_grid(monkeypatch):
    # small maps test every pair directly (no scipy at start-up); large ones go through the
    # clean-up's grid: both give the same pairs and points, on a random tangle with shared ends
    from app import mapedit_validate as mv

    rng = np.random.default_rng(7)
    ends = rng.uniform(0.0, 10.0, (40, 2))
    seg = np.hstack([ends[rng.integers(0, 40, 300)], ends[rng.integers(0, 40, 300)]])
    seg = np.vstack([seg, rng.uniform(0.0, 10.0, (300, 4)), [[np.nan, 0, 1, 1]]])
    direct = mv.crossings(seg, 1e-6)
    monkeypatch.setattr(mv, "_ALL_PAIRS_MAX", 0)
    grid = mv.crossings(seg, 1e-6)
    assert direct[0].shape[0] > 1000  # a real tangle
    assert np.array_equal(direct[0], grid[0])
    np.testing.assert_allclose(direct[1], grid[1], atol=1e-12)


# -- the editor: every edit, undo and redo -------------------------------------------------------
def test_every_edit_is_undone_and_redone_exactly():
    vm = room_map()
    ed = me.MapEditor(vm)
    maps = [ed.map]
    ed.select_at((5.0, 0.1))
    for op in (
        ed.flip,
        lambda: ed.split_at((7.0, 0.0)),
        ed.merge_collinear,
        lambda: ed.reorient_from((1.0, 1.0)),  # turns the flipped wall back
        lambda: ed.set_endpoints((0.0, 0.0), (10.0, -0.5)),
        lambda: ed.add_vector((2.02, 6.03), (2.0, 4.0), layer="DOORS"),
        ed.delete,
        lambda: ed.replace(VectorMap.from_segments(room_segments(3, 3)), "import small"),
    ):
        res = op()
        assert res.changed, res
        maps.append(ed.map)
    assert len(ed.history) == 8
    assert ed.history[:4] == ["flip 0", "split 0", "merge 0", "re-orient"]
    assert ed.history[4:] == ["move end points of 0", "add 8", "delete 8", "import small"]
    for k in range(8, 0, -1):
        ed.undo()
        assert ed.map is maps[k - 1]
    assert ed.map is vm and not ed.can_undo and ed.selection == 0  # the selection before the first edit
    for k in range(1, 9):
        ed.redo()
        assert ed.map is maps[k]
    assert not ed.can_redo
    with pytest.raises(me.EditError, match="nothing to redo"):
        ed.redo()


def test_editor_edits_do_what_they_say():
    ed = me.MapEditor(room_map())
    assert ed.select_at((5.0, 0.1)).index == 0
    ed.flip()
    assert ed.map.segments[0].tolist() == [10, 0, 0, 0]
    ed.split_at((7.0, 0.0))
    assert ed.map.segments[:2].tolist() == [[10, 0, 7, 0], [7, 0, 0, 0]] and ed.selection == 0
    ed.merge_collinear()
    assert ed.map.segments[0].tolist() == [10, 0, 0, 0] and len(ed.map) == 8
    res = ed.add_vector((2.02, 6.03), (2.0, 4.0), layer="DOORS")  # the start snaps onto nothing (no end point there)
    assert res.report["snapped"] == 0 and ed.map.segments[8].tolist() == [2.02, 6.03, 2.0, 4.0]
    ed.undo()
    res = ed.add_vector((9.93, 6.05), (4.04, 2.97))  # snaps to the room corner and the pillar's corner
    assert res.report["snapped"] == 2 and ed.map.segments[8].tolist() == [10, 6, 4, 3]
    assert ed.map.layer_names[ed.map.layer_ids[8]] == "WALLS"  # the selected vector's layer
    assert ed.selection == 8
    ed.delete()
    assert len(ed.map) == 8 and ed.selection is None
    with pytest.raises(me.EditError, match="no vector selected"):
        ed.flip()
    res = ed.merge_all_collinear()
    assert not res.changed and len(ed.history) == 5


def test_a_new_edit_clears_redo_and_history_depth_is_bounded():
    ed = me.MapEditor(room_map(), me.EditParams(history_depth=3))
    for i in range(5):
        ed.flip(i)
    assert len(ed.history) == 3
    ed.undo()
    assert ed.can_redo
    ed.delete(0)
    assert not ed.can_redo
    big = VectorMap.from_segments(np.column_stack([np.arange(40_000.0), np.zeros((40_000, 2)), np.ones(40_000)]))
    ed = me.MapEditor(big, me.EditParams(history_mb=5.0))  # 1.44 MB per step: three steps fit
    for i in range(6):
        ed.flip(i)
    assert len(ed.history) == 3


def test_a_refused_edit_changes_nothing():
    ed = me.MapEditor(room_map())
    ed.select(0)
    before = ed.map
    with pytest.raises(me.EditError):
        ed.split_at((0.001, 0.0))
    with pytest.raises(me.EditError):
        ed.set_endpoints((1, 1), (1, 1))
    with pytest.raises(me.EditError):
        ed.reorient_from((5.0, math.nan))
    with pytest.raises(me.EditError):
        ed.add_vector((1, 1), (1.001, 1))
    assert ed.map is before and ed.history == [] and ed.selection == 0


_ops = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 40)),
    st.tuples(st.just("delete"), st.integers(0, 40)),
    st.tuples(st.just("split"), st.integers(0, 40), st.floats(0.1, 0.9)),
    st.tuples(st.just("merge"), st.integers(0, 40)),
    st.tuples(st.just("move"), st.integers(0, 40), st.floats(-1, 1), st.floats(-1, 1)),
    st.tuples(st.just("add"), st.floats(0, 10), st.floats(0, 6), st.floats(0, 10), st.floats(0, 6)),
    st.tuples(st.just("reorient"), st.floats(0.3, 3.7), st.floats(0.3, 5.7)),
    st.tuples(st.just("undo")),
)


def _run(ed: me.MapEditor, op) -> None:
    n = len(ed.map)
    kind = op[0]
    try:
        if kind == "undo":
            if ed.can_undo:
                ed.undo()
        elif kind == "add":
            ed.add_vector(op[1:3], op[3:5])
        elif kind == "reorient":
            ed.reorient_from(op[1:3])
        elif n == 0:
            return
        elif kind == "flip":
            ed.flip(op[1] % n)
        elif kind == "delete":
            ed.delete(op[1] % n)
        elif kind == "merge":
            ed.merge_collinear(op[1] % n)
        elif kind == "split":
            i = op[1] % n
            s, e = ed.map.start_xy[i], ed.map.end_xy[i]
            ed.split_at(s + op[2] * (e - s), i)
        elif kind == "move":
            i = op[1] % n
            ed.set_endpoints(ed.map.start_xy[i] + op[2:4], ed.map.end_xy[i], i)
    except MapError:
        pass  # a refused edit (too short, seed on a wall): nothing changes


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_ops, min_size=1, max_size=12))
def test_random_edit_sequences_undo_to_the_original_and_redo_to_the_result(ops):
    vm = room_map()
    ed = me.MapEditor(vm)
    for op in ops:
        before = ed.map
        _run(ed, op)
        if ed.map is not before and op[0] != "undo":
            assert ed.history and not ed.can_redo
    final, depth = ed.map, len(ed.history)
    while ed.can_undo:
        ed.undo()
    assert ed.map is vm  # exactly the original object
    assert np.array_equal(ed.map.segments, room_map().segments)
    for _ in range(depth):
        ed.redo()
    assert ed.map is final


# -- import and save -----------------------------------------------------------------------------
def test_parse_layers_and_points():
    assert me.parse_layers(" A-WALL*, GLASS ;DOORS") == ("A-WALL*", "GLASS", "DOORS")
    assert me.parse_layers("  ") is None
    assert me.parse_points("1.5,2; -3 4\n(0.5, -1)").tolist() == [[1.5, 2], [-3, 4], [0.5, -1]]
    assert me.parse_points("").shape == (0, 2)
    with pytest.raises(me.EditError, match="X,Y"):
        me.parse_points("1,2,3")
    with pytest.raises(me.EditError, match="X,Y"):
        me.parse_points("a,b")


def test_import_from_a_path_and_from_uploaded_bytes_with_options():
    path = ROOT / "maps" / "corridor.dxf"
    full = me.import_map(path)
    assert full.meta["source"] == str(path.resolve())
    walls = me.import_map(path, me.ImportOptions(layers=("WALLS",)))
    assert walls.layer_names == ("WALLS",) and 0 < len(walls) < len(full)
    up = me.import_map(path.read_bytes(), me.ImportOptions(layers=("WALLS",)), name="../../corridor.dxf")
    assert up.meta["source"] == "upload:corridor.dxf" and me.same_vectors(up, walls)
    cm = me.import_map(path.read_bytes(), me.ImportOptions(units="cm"), name="c.dxf")
    assert cm.bbox_m[2] - cm.bbox_m[0] == pytest.approx(0.01 * (full.bbox_m[2] - full.bbox_m[0]))
    with pytest.raises(me.EditError, match=r"\.dxf or \.json"):
        me.import_map(b"hello", name="notes.txt")
    with pytest.raises(MapError):
        me.import_map(b"this is not a dxf", name="bad.dxf")


def test_import_with_a_seed_orients_toward_it():
    vm = VectorMap.from_segments(me.flipped(room_map(), [0, 2, 5]).segments)
    data = me.map_bytes(vm, "dxf")
    out = me.import_map(data, me.ImportOptions(orient_from=((1.0, 1.0),), clean=False), name="room.dxf")
    assert free_on_left(out, (1, 1)).all() and len(out) == 8


def test_save_refuses_the_source_and_existing_files_unless_confirmed(tmp_path):
    src = tmp_path / "plan.dxf"
    vm0 = room_map()
    me.save_edited(vm0, src)
    ed = me.MapEditor(me.import_map(src, me.ImportOptions(clean=False)))
    ed.flip(3)
    with pytest.raises(me.EditError, match="source file"):
        ed.save(src)
    with pytest.raises(me.EditError, match="source file"):
        ed.save(tmp_path / "." / "plan.dxf")
    assert me.same_vectors(read_dxf(src, clean=False), vm0)  # untouched
    out = ed.save(tmp_path / "edited.dxf")
    with pytest.raises(me.EditError, match="exists"):
        ed.save(out)
    with pytest.raises(me.EditError, match=r"\.dxf or \.json"):
        ed.save(tmp_path / "edited.txt")
    with pytest.raises(me.EditError, match="not a folder"):
        ed.save(tmp_path / "missing" / "x.json")
    ed.save(src, confirm=True)
    assert me.same_vectors(read_dxf(src, clean=False), me.flipped(vm0, 3))


def test_saved_dxf_and_json_reimport_to_the_same_vectors_and_directions(tmp_path):
    ed = me.MapEditor(room_map())
    ed.flip(1)
    ed.add_vector((1, 1), (2, 1.5), layer="DOORS")
    ed.split_at((5.0, 6.0), 2)
    for suffix in ("dxf", "json"):
        p = ed.save(tmp_path / f"m.{suffix}")
        back = read_dxf(p, clean=False) if suffix == "dxf" else load_map(p)
        assert back.segments.tolist() == ed.map.segments.tolist()
        assert [back.layer_names[i] for i in back.layer_ids] == [ed.map.layer_names[i] for i in ed.map.layer_ids]
        data = me.map_bytes(ed.map, suffix)
        assert me.same_vectors(me.import_map(data, me.ImportOptions(clean=False), name=f"d.{suffix}"), ed.map)
    assert json.loads(me.map_bytes(ed.map, "json"))["format"] == "vecloc-map"
    with pytest.raises(me.EditError, match="unknown map format"):
        me.map_bytes(ed.map, "svg")


def test_uploaded_maps_have_no_source_to_protect_and_reset_clears_history(tmp_path):
    up = me.import_map(me.map_bytes(room_map(), "json"), name="room.json")
    ed = me.MapEditor(up)
    assert ed.protected == []
    ed.flip(0)
    ed.reset(room_map())
    assert not ed.can_undo and ed.selection is None and ed.protected == ["/nowhere/room.dxf"]


def test_edit_params_are_validated():
    with pytest.raises(ParameterError, match="pick_radius_m"):
        me.EditParams(pick_radius_m=0)
    with pytest.raises(ParameterError, match="history_depth"):
        me.EditParams(history_depth=0)


def test_real_floor_plan_edits_and_saves(shared_data, tmp_path):
    path = shared_data / "dxf" / "floorplan-inches.dxf"
    vm = me.import_map(path, me.ImportOptions(units="in"))
    ed = me.MapEditor(vm)
    x0, y0, x1, y1 = vm.bbox_m
    assert 1.0 < x1 - x0 < 500.0 and 1.0 < y1 - y0 < 500.0
    i = int(np.argmax(vm.lengths_m))
    mid = 0.5 * (vm.start_xy[i] + vm.end_xy[i])
    assert ed.select_at(mid).index == i
    ed.flip()
    out = ed.save(tmp_path / "plan.dxf")
    back = read_dxf(out, clean=False)
    assert np.array_equal(back.segments, me.flipped(vm, i).segments)


# -- the panel, driven without a browser -------------------------------------------------------
class FakeResult:
    """The parts of a StepResult the panel reads."""

    def __init__(self, map_index):
        self.matches = type("M", (), {"map_index": np.asarray(map_index)})()
        self.n_matches = len(map_index)
        self.n_scan_vectors = 7
        self.status = "ok"


class Host:
    def __init__(self, vm):
        self.vm, self.reasons, self.notes = vm, [], []

    def get_map(self):
        return self.vm

    def set_map(self, vm, reason):
        self.vm = vm
        self.reasons.append(reason)

    def notify(self, title, body, level):
        self.notes.append((level, body))


@pytest.fixture(scope="module")
def viser_server():
    import socket

    import viser

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    yield server
    server.stop()


@pytest.fixture
def panel(viser_server):
    from app.mapedit_gui import MapEditorPanel

    host = Host(room_map())
    p = MapEditorPanel(
        viser_server, host.get_map, host.set_map, host.notify, lambda: FakeResult([0, 0, 5]), pick_radius_px=0.0
    )
    p.host = host
    yield p
    p.close()


def test_panel_click_selects_and_shows_the_properties(panel):
    assert panel.click((3.0, 0.2))
    assert panel.editor.selection == 0
    assert "Vector 0" in panel.gui_selection.content and "matched by 2 scan vector(s)" in panel.gui_selection.content
    assert (panel.gui_x1.value, panel.gui_y1.value, panel.gui_x2.value, panel.gui_y2.value) == (0, 0, 10, 0)
    assert not panel.gui_flip.disabled and "/edit/selection/line" in panel._nodes
    assert "3 matches" in panel.gui_status.content
    panel.click((3.0, 3.0))  # nowhere near a vector
    assert panel.editor.selection is None and panel.gui_flip.disabled
    assert "/edit/selection/line" not in panel._nodes
    # the pick radius grows to pick_radius_px pixels of the view
    panel.pick_radius_px = 10.0
    panel.click((3.0, 1.0), pixel_m=0.11)
    assert panel.editor.selection == 0


def test_panel_edits_reach_the_host_and_undo_redo(panel):
    host = panel.host
    original = host.vm
    panel.click((5.0, 6.1))
    assert panel.run("flip")
    assert host.reasons == ["flip 2"] and host.vm.segments[2].tolist() == [0, 6, 10, 6]
    assert panel.run("undo") and host.vm is original and host.reasons[-1] == "undo flip 2"
    assert panel.run("redo") and host.vm.segments[2].tolist() == [0, 6, 10, 6]
    assert panel.run("split_at_click") and panel.mode == "split"
    panel.click((4.0, 6.0))
    assert host.reasons[-1] == "split 2" and len(host.vm) == 9 and panel.mode == "select"
    assert panel.run("merge") and len(host.vm) == 8 and host.reasons[-1] == "merge 2"
    panel.gui_x1.value, panel.gui_y1.value = -1.0, 6.5
    assert panel.run("set_endpoints") and host.vm.segments[2].tolist() == [-1, 6.5, 10, 6]
    assert panel.run("delete") and len(host.vm) == 7 and panel.editor.selection is None
    while panel.editor.can_undo:
        assert panel.run("undo")
    assert host.vm is original and panel.gui_undo.disabled and not panel.gui_redo.disabled


def test_panel_draws_with_snapping_and_reorients_from_a_click(panel):
    host = panel.host
    assert panel.run("draw")
    panel.click((9.9, 5.93))  # snaps to the room corner (10, 6)
    assert panel.mode == "draw2" and "/edit/draw/first" in panel._nodes
    panel.click((4.05, 3.02))  # snaps to the pillar's corner (4, 3)
    assert host.vm.segments[-1].tolist() == [10, 6, 4, 3] and panel.editor.selection == 8
    panel.run("undo")
    host_flipped = me.flipped(host.vm, [0, 5])
    host.set_map(host_flipped, "outside")  # the host switched maps: the editor follows
    assert panel.sync() and panel.editor.map is host_flipped and not panel.editor.can_undo
    host.set_map(me.flipped(host_flipped, 6), "outside again")  # without sync(): at the next action
    host_flipped = host.vm
    assert panel.run("reorient_from_click")
    panel.click((1.0, 1.0))
    assert ("info", "the map was changed outside the editor; edit history cleared") in host.notes
    assert free_on_left(host.vm, (1, 1)).all() and host.reasons[-1] == "re-orient"
    assert panel.editor.history == ["re-orient"]


def test_panel_import_preview_apply_and_seed_by_click(panel):
    host = panel.host
    original = host.vm
    data = me.map_bytes(me.flipped(room_map(), [0, 2, 5]), "dxf")
    panel.gui_layers.value = "WALLS"
    panel.gui_clean.value = False
    assert panel.upload("plan.dxf", data)
    assert panel.preview is not None and len(panel.preview) == 4 and host.vm is original  # a preview only
    assert "/edit/preview" in panel._nodes and "`WALLS`" in panel.gui_import_info.content
    assert not panel.gui_apply.disabled
    assert panel.run("seed_by_click")
    panel.click((1.0, 1.0))
    assert panel.gui_seeds.value == "1.000,1.000" and panel.preview is not None
    assert free_on_left(panel.preview, (1, 1)).all()
    assert panel.run("apply")
    assert len(host.vm) == 4 and host.reasons[-1] == "import plan.dxf" and "/edit/preview" not in panel._nodes
    assert host.vm.meta["source"] == "upload:plan.dxf"
    assert panel.run("undo") and host.vm is original
    assert not panel.upload("notes.txt", b"hello")
    assert host.notes[-1][0] == "error" and ".dxf or .json" in host.notes[-1][1]


def test_panel_save_refuses_the_source_until_confirmed_and_download_needs_a_browser(panel, tmp_path):
    from app.security import Workspace

    host = panel.host
    panel.workspace = Workspace.at(tmp_path)  # the Path and Save as boxes resolve in there
    src = tmp_path / "room.json"
    me.save_edited(room_map(), src)
    panel.gui_path.value = str(src)
    assert panel.run("read_path") and panel.run("apply")
    panel.editor.select(1)
    panel.run("flip")
    panel.gui_save_path.value = str(src)
    assert not panel.run("save")
    assert "source file" in host.notes[-1][1] and me.same_vectors(load_map(src), room_map())
    panel.gui_confirm.value = True
    assert panel.run("save") and me.same_vectors(load_map(src), me.flipped(room_map(), 1))
    assert panel.gui_confirm.value is False  # the confirmation is used once
    assert not panel.run("download_dxf")
    assert "no browser" in host.notes[-1][1]
    assert panel.download_name("dxf") == "room-edited.dxf"


def test_panel_refusals_are_notifications(panel):
    host = panel.host
    original = host.vm

    def refuse(vm, reason):
        if len(vm) < 8:
            raise MapError("the map has too few vectors")
        host.vm = vm

    panel._set_map = refuse
    panel.editor.select(3)
    assert not panel.run("delete")
    assert host.notes[-1] == ("error", "the map has too few vectors")
    assert panel.editor.map is original and panel.editor.selection == 3 and not panel.editor.can_undo
    panel.editor.select(None)
    assert not panel.run("flip")
    assert host.notes[-1] == ("error", "no vector selected")
    assert not panel.run("split_at_click")
    assert not panel.run("apply")
    assert not panel.run("undo")
    assert sorted(panel.actions) == sorted(
        "read_path seed_by_click preview apply discard set_endpoints flip delete split_at_click merge draw "
        "reorient_from_click merge_all cancel undo redo save download_dxf download_json".split()
    )


def test_ray_to_plane():
    from app.mapedit_gui import ray_to_plane_xy

    assert ray_to_plane_xy((1, 2, 10), (0.1, -0.2, -1)).tolist() == pytest.approx([2.0, 0.0])
    assert ray_to_plane_xy((1, 2, 10), (0, 0, 1)) is None  # pointing away
    assert ray_to_plane_xy((1, 2, 10), (1, 0, 0)) is None  # parallel
