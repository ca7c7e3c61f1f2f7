import json

import numpy as np
import pytest

from vecloc.errors import MapError, ParameterError
from vecloc.params import LocalizerParams, MatchingParams, SegmentationParams, field_specs, load_params, save_params
from vecloc.vmap import VectorMap, load_map, save_map


def test_every_field_has_unit_range_and_a_valid_default():
    specs = field_specs()
    assert len(specs) >= 25
    for s in specs:
        assert s.unit and s.doc and s.min <= s.default <= s.max, s
    assert {s.stage for s in specs} == {"segmentation", "matching", "estimation", "motion", "tracking"}


def test_out_of_range_values_raise_never_clamp():
    with pytest.raises(ParameterError, match=r"max_gap_m = -1 m is outside"):
        SegmentationParams(max_gap_m=-1)
    with pytest.raises(ParameterError, match="must be an integer"):
        SegmentationParams(min_points=3.5)
    with pytest.raises(ParameterError, match="must be a number"):
        MatchingParams(max_angle_rad="0.1")
    with pytest.raises(ParameterError, match="outside"):
        MatchingParams(max_distance_m=float("nan"))


def test_params_file_roundtrip_and_partial_files(tmp_path):
    p = LocalizerParams().replace("matching", max_angle_rad=0.12).replace("segmentation", min_points=8)
    path = tmp_path / "p.json"
    save_params(p, path)
    assert load_params(path) == p
    with pytest.raises(ParameterError, match="exists"):
        save_params(p, path)
    (tmp_path / "part.toml").write_text("[matching]\nmax_distance_m = 0.5\n")
    q = load_params(tmp_path / "part.toml")
    assert q.matching.max_distance_m == 0.5 and q.segmentation == SegmentationParams()
    (tmp_path / "bad.json").write_text(json.dumps({"matching": {"no_such": 1}}))
    with pytest.raises(ParameterError, match="unknown parameter"):
        load_params(tmp_path / "bad.json")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ParameterError, match="not valid"):
        load_params(tmp_path / "broken.json")


def test_map_validation():
    with pytest.raises(MapError, match="invalid vector"):
        VectorMap.from_segments([[0, 0, 1, 0], [1, 1, 1, 1]])
    vm = VectorMap.from_segments(
        [[0, 0, 1, 0], [1, 1, 1, 1], [0, 0, 1, 0], [np.nan, 0, 1, 1], [1, 0, 0, 0]], drop_invalid=True
    )
    # zero length, duplicate and non-finite dropped; the reversed vector is another vector
    assert len(vm) == 2 and len(vm.meta["dropped"]) == 3
    assert vm.bbox_m == (0.0, 0.0, 1.0, 0.0)
    np.testing.assert_allclose(np.degrees(vm.directions_rad), [0, 180])


def test_json_map_roundtrip_keeps_direction_and_layers(tmp_path):
    vm = VectorMap.from_segments(
        [[0, 0, 4, 0], [4, 0, 4, 3], [2, 2, 1, 1]], layer_ids=[0, 0, 1], layer_names=("WALLS", "GLASS")
    )
    path = tmp_path / "m.json"
    save_map(vm, path)
    back = load_map(path)
    np.testing.assert_array_equal(back.segments, vm.segments)
    assert back.layer_names == ("WALLS", "GLASS") and back.layer_ids.tolist() == [0, 0, 1]
    with pytest.raises(MapError, match="refusing to overwrite"):
        save_map(vm, path)


def test_bad_map_files_raise_one_line_errors(tmp_path):
    with pytest.raises(MapError, match="does not exist"):
        load_map(tmp_path / "none.json")
    (tmp_path / "a.json").write_text("not json")
    with pytest.raises(MapError, match="not readable JSON"):
        load_map(tmp_path / "a.json")
    (tmp_path / "b.json").write_text(json.dumps({"format": "vecloc-map", "version": 1, "vectors": [[0, 0, 0, 0]]}))
    with pytest.raises(MapError, match="no valid vectors"):
        load_map(tmp_path / "b.json")
    (tmp_path / "c.json").write_text(json.dumps({"format": "vecloc-map", "version": 1, "vectors": [["a", 0, 1, 1]]}))
    with pytest.raises(MapError, match="not a number"):
        load_map(tmp_path / "c.json")
