"""``vecloc map info`` and ``vecloc map convert``: outputs, round trips, and bad input (exit 1, nothing written)."""

from __future__ import annotations

import json
from pathlib import Path

import ezdxf
import numpy as np
import pytest

from vecloc.cli import main
from vecloc.dxf import read_dxf
from vecloc.vmap import VectorMap, load_map, save_map

ROOT = Path(__file__).resolve().parents[1]
MAPS = ROOT / "maps"
DXF_DIR = ROOT / ".." / "shared" / "data" / "dxf"


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _info(capsys, *argv) -> dict:
    code, out, err = _run(capsys, "map", "info", *argv, "--json")
    assert code == 0, err
    return json.loads(out)


def test_info_json_of_a_builtin_map(capsys):
    d = _info(capsys, MAPS / "corridor.dxf")
    assert d["vectors"] == 144 and d["units"] == "m" and d["format"] == "dxf"
    assert d["bbox_m"] == pytest.approx([-1.0, -1.28, 61.23, 31.28], abs=1e-6)
    assert d["layers"]["DOORS"]["vectors"] == 17 and d["layers"]["WALLS"]["entities"] == {"LINE": 124}
    assert d["problems"] == []
    assert set(d) >= {"vectors", "bbox_m", "units", "layers", "problems"}


def test_info_layers_and_units_options(capsys, tmp_path):
    doc = ezdxf.new("R2010")
    doc.header["$INSUNITS"] = 4
    msp = doc.modelspace()
    msp.add_line((0, 0), (100, 0), dxfattribs={"layer": "A"})
    msp.add_line((0, 0), (0, 50), dxfattribs={"layer": "B"})
    msp.add_text("t", dxfattribs={"layer": "B"})
    doc.saveas(tmp_path / "u.dxf")
    d = _info(capsys, tmp_path / "u.dxf", "--layers", "A")
    assert d["vectors"] == 1 and d["bbox_m"] == pytest.approx([0, 0, 0.1, 0]) and d["units"] == "mm"
    assert d["layers"]["B"]["chosen"] is False and d["layers"]["B"]["entities"] == {"LINE": 1, "TEXT": 1}
    assert any(p["kind"] == "warning" and "implausible" in p["detail"] for p in d["problems"])
    d = _info(capsys, tmp_path / "u.dxf", "--units", "ft")
    assert d["bbox_m"] == pytest.approx([0, 0, 30.48, 15.24]) and d["units"] == "ft"
    assert any(p["kind"] == "unsupported_entities" for p in d["problems"])
    code, out, _ = _run(capsys, "map", "info", tmp_path / "u.dxf", "--units", "cm")
    assert code == 0 and "2 vectors" in out and "units: cm" in out


def test_info_of_a_json_map(capsys, tmp_path):
    vm = VectorMap.from_segments([[0, 0, 3, 0], [3, 0, 3, 4]], layer_ids=[0, 1], layer_names=("W", "G"))
    save_map(vm, tmp_path / "m.json")
    d = _info(capsys, tmp_path / "m.json")
    assert d["vectors"] == 2 and d["units"] == "m" and d["layers"] == {"W": {"vectors": 1}, "G": {"vectors": 1}}
    assert _info(capsys, tmp_path / "m.json", "--layers", "G")["vectors"] == 1


def test_convert_dxf_json_dxf_keeps_vectors_and_directions(capsys, tmp_path):
    code, out, _ = _run(capsys, "map", "convert", MAPS / "office.dxf", tmp_path / "o.json")
    assert code == 0 and "182 vectors" in out
    assert _run(capsys, "map", "convert", tmp_path / "o.json", tmp_path / "o.dxf")[0] == 0
    a, b = read_dxf(MAPS / "office.dxf"), load_map(tmp_path / "o.dxf")
    np.testing.assert_array_equal(a.segments, b.segments)
    assert a.layer_names == b.layer_names
    np.testing.assert_array_equal(a.layer_ids, b.layer_ids)


def test_convert_with_seed_turns_a_map_drawn_the_wrong_way(capsys, tmp_path):
    walls = np.array([[0, 0, 0, 8], [0, 8, 10, 8], [10, 8, 10, 0], [10, 0, 0, 0]], float)  # clockwise
    save_map(VectorMap.from_segments(walls), tmp_path / "cw.json")
    code, _, err = _run(capsys, "map", "convert", tmp_path / "cw.json", tmp_path / "ccw.dxf", "--orient-from", "5,4")
    assert code == 0, err
    vm = load_map(tmp_path / "ccw.dxf")
    np.testing.assert_array_equal(vm.segments, walls[:, [2, 3, 0, 1]])
    code, _, _ = _run(capsys, "map", "convert", tmp_path / "cw.json", tmp_path / "neg.json", "--orient-from=-5,4")
    assert code == 0  # a seed outside: the walls already face it


def test_convert_never_writes_over_input_or_existing_output_without_force(capsys, tmp_path):
    src = tmp_path / "m.dxf"
    src.write_bytes((MAPS / "corridor.dxf").read_bytes())
    before = src.read_bytes()
    code, _, err = _run(capsys, "map", "convert", src, src)
    assert code == 1 and "is the input file" in err and src.read_bytes() == before
    other = tmp_path / "out.json"
    other.write_text("keep me")
    code, _, err = _run(capsys, "map", "convert", src, other)
    assert code == 1 and "refusing to overwrite" in err and other.read_text() == "keep me"
    assert _run(capsys, "map", "convert", src, other, "--force")[0] == 0
    assert len(load_map(other)) == 144
    assert _run(capsys, "map", "convert", src, src, "--force")[0] == 0  # allowed when asked
    assert len(read_dxf(src)) == 144
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.dxf", "out.json"]  # no temp files left


def _bad_inputs(tmp_path) -> list[tuple[Path, list[str], str]]:
    cases = []
    p = tmp_path / "text.dxf"
    p.write_text("this is a letter, not a drawing\n")
    cases.append((p, [], "not a DXF file"))
    p = tmp_path / "empty.dxf"
    p.write_bytes(b"")
    cases.append((p, [], "is empty"))
    p = tmp_path / "empty.json"
    p.write_bytes(b"")
    cases.append((p, [], "not readable JSON"))
    doc = ezdxf.new("R2010")
    doc.modelspace().add_line((0, 0), (1, 0), dxfattribs={"layer": "A"})
    doc.modelspace().add_text("only text here", dxfattribs={"layer": "T"})
    p = tmp_path / "layers.dxf"
    doc.saveas(p)
    cases.append((p, ["--layers", "WALLS"], "no lines on the chosen layers"))
    cases.append((p, ["--layers", "T"], "no lines on the chosen layers"))
    doc = ezdxf.new("R2010")
    doc.modelspace().add_line((0, 0), (float("inf"), 1))
    p = tmp_path / "inf.dxf"
    doc.saveas(p)
    cases.append((p, [], "non-finite"))
    p = tmp_path / "nan.json"
    p.write_text(json.dumps({"format": "vecloc-map", "version": 1, "vectors": [[0, 0, 1, 0], [0, 0, float("nan"), 1]]}))
    cases.append((p, [], "non-finite"))
    cases.append((tmp_path / "missing.dxf", [], "does not exist"))
    p = tmp_path / "map.txt"
    p.write_text("x")
    cases.append((p, [], "unknown map format"))
    return cases


def test_bad_input_is_one_line_error_exit_1_and_nothing_written(capsys, tmp_path):
    for src, opts, match in _bad_inputs(tmp_path):
        for out_name in ("out.json", "out.dxf"):
            out = tmp_path / "outdir" / out_name
            out.parent.mkdir(exist_ok=True)
            code, _, err = _run(capsys, "map", "convert", src, out, *opts)
            assert code == 1, (src, err)
            assert match in err, (src, err)
            assert err.count("\n") == 1 and err.startswith("vecloc: error: ")
            assert not any(out.parent.iterdir()), f"{src.name}: something was written"
        code, _, err = _run(capsys, "map", "info", src, *opts)
        assert code == 1 and match in err and err.count("\n") == 1


def test_option_errors(capsys, tmp_path):
    save_map(VectorMap.from_segments([[0, 0, 1, 0]]), tmp_path / "m.json")
    code, _, err = _run(capsys, "map", "convert", tmp_path / "m.json", tmp_path / "o.dxf", "--units", "mm")
    assert code == 1 and "--units applies to DXF input only" in err
    code, _, err = _run(capsys, "map", "convert", tmp_path / "m.json", tmp_path / "nodir" / "o.dxf")
    assert code == 1 and "does not exist" in err
    with pytest.raises(SystemExit):
        main(["map", "info", str(tmp_path / "m.json"), "--orient-from", "1;2"])
    assert not (tmp_path / "o.dxf").exists()


@pytest.mark.skipif(not DXF_DIR.is_dir(), reason="../shared/data/dxf is absent")
def test_info_of_the_real_inch_floor_plan(capsys):
    d = _info(capsys, DXF_DIR / "floorplan-inches.dxf", "--units", "in", "--layers", "*A-WALL")
    w, h = d["size_m"]
    assert w == pytest.approx(20.22, abs=0.05) and h == pytest.approx(14.33, abs=0.05)
    assert d["units"] == "in" and d["repairs"] > 0
