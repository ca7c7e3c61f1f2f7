"""Issue 13, items 6, 7, 9 and 10: inputs that used to cost a traceback, memory or data.

6: the matcher's merged view of a map with long lines over many short ones is built from the
   merge itself (the pair search is in tests/test_mapclean.py; figures: ``vecloc bench mapclean``);
7: JSON maps with a bad version, layers, layer ids or nesting give one line;
9: CARMEN lines whose reading count does not match, absurd poses and times, negative ranges are
   counted skips; a JSON map's ``units`` scales it;
10: ``map convert`` of a truncated DXF refuses (or warns with ``--accept-truncated``), and layer
   names DXF does not allow are written under valid ones, so every map read can be written.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vecloc.cli import main
from vecloc.dxf import read_dxf, write_dxf
from vecloc.errors import MapError
from vecloc.io.carmen import CarmenReader
from vecloc.vmap import VectorMap, load_map


def _one_line_error(capsys, *words: str) -> str:
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if ln.startswith("vecloc: error:")]
    assert len(errors) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in errors[0], errors[0]
    return errors[0]


def _doc(**kw) -> dict:
    d = {"format": "vecloc-map", "version": 1, "units": "m", "layers": ["W"], "vectors": [[0, 0, 4, 0, 0]]}
    d.update(kw)
    return d


# -- item 7 ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "words"),
    [
        (json.dumps(_doc(version="abc")), "'version' must be an integer"),
        (json.dumps(_doc(version=None)), "'version' must be an integer"),
        (json.dumps(_doc(version=[1])), "'version' must be an integer"),
        (json.dumps(_doc(version=True)), "'version' must be an integer"),
        (json.dumps(_doc(version=2)), "newer than this vecloc"),
        (json.dumps(_doc(layers=5)), "'layers' must be a list"),
        (json.dumps(_doc(layers=["W", 5])), "'layers' must be a list"),
        (json.dumps(_doc(layers="W")), "'layers' must be a list"),
        (json.dumps(_doc(vectors=[[0, 0, 4, 0, 10**400]])), "an integer of about 400 digits"),
        (json.dumps(_doc(vectors=[[0, 0, 4, 0, 3]])), "layer 3 is not an index"),
        (json.dumps(_doc(vectors=[[0, 0, 4, 0, -1]])), "layer -1 is not an index"),
        (json.dumps(_doc(vectors=[[0, 0, 4, 0, "W"]])), "not a number"),
        (json.dumps(_doc(vectors=[[0, 0, True, 0]])), "not a number"),
        (json.dumps(_doc(vectors=[[0, 0, 10**400, 0]])), "beyond any map"),
        (json.dumps(_doc(units="furlong")), "'units' must be one of"),
        (json.dumps(_doc(units=1)), "'units' must be one of"),
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
        ('{"format": "vecloc-map", "vectors": ' + "[" * 50_000 + "]" * 50_000 + "}", "nested too deeply"),
    ],
)
def test_bad_json_maps_are_one_line(tmp_path, capsys, text, words):
    p = tmp_path / "bad.json"
    p.write_text(text)
    with pytest.raises(MapError, match=None) as err:
        load_map(p)
    assert words in str(err.value) and "\n" not in str(err.value)
    assert main(["map", "info", str(p)]) == 1
    _one_line_error(capsys, words)
    assert main(["localize", "--map", str(p), "--log", str(p), "--out", str(tmp_path / "o.csv")]) == 1
    _one_line_error(capsys)


def test_layer_ids_written_as_whole_floats_still_read(tmp_path):
    p = tmp_path / "m.json"
    p.write_text(json.dumps(_doc(layers=["A", "B"], vectors=[[0, 0, 4, 0, 1.0]])))
    assert load_map(p).layer_ids.tolist() == [1]


# -- item 9: a JSON map's units ----------------------------------------------------------------------------
@pytest.mark.parametrize(("units", "scale"), [("mm", 0.001), ("cm", 0.01), ("m", 1.0), ("in", 0.0254), ("ft", 0.3048)])
def test_json_map_units_scale_to_metres(tmp_path, capsys, units, scale):
    p = tmp_path / "m.json"
    p.write_text(json.dumps(_doc(units=units, vectors=[[0, 0, 4000, 0, 0], [4000, 0, 4000, 3000, 0]])))
    vm = load_map(p)
    assert vm.bbox_m == pytest.approx((0, 0, 4000 * scale, 3000 * scale))
    assert main(["map", "info", str(p), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["units"] == units and info["scale_to_m"] == scale
    # written back in metres, read back the same
    out = tmp_path / "back.json"
    assert main(["map", "convert", str(p), str(out)]) == 0
    back = json.loads(out.read_text())
    assert back["units"] == "m" and "units_read" not in back["meta"]
    np.testing.assert_allclose(load_map(out).segments, vm.segments)


# -- item 9: CARMEN ------------------------------------------------------------------------------------
def _flaser(n_said: int, ranges, pose=(1.0, 2.0, 0.5), t=10.0) -> str:
    r = " ".join(f"{v:.3f}" for v in ranges)
    p = " ".join(f"{v:g}" for v in pose)
    return f"FLASER {n_said} {r} {p} {p} {t:g} host {t:g}"


def _read(path: Path) -> tuple[list, CarmenReader]:
    with CarmenReader(path) as reader:
        recs = list(reader.records())
    return recs, reader


def test_carmen_reading_count_mismatch_absurd_values_and_negative_ranges_are_counted(tmp_path):
    good = np.full(361, 3.0)
    lines = [
        _flaser(361, good, t=1.0),
        _flaser(200, good, t=2.0),  # says 200, holds 361: the pose would be read from ranges 201-206
        _flaser(361, good[:300], t=3.0),  # says 361, holds 300 (+ the 9 pose fields counted as readings)
        _flaser(361, good, pose=(1e300, 0, 0), t=4.0),
        _flaser(361, good, pose=(0, 0, 1e300), t=5.0),
        _flaser(361, good, t=1e300),
        _flaser(361, np.r_[good[:100], -2.5, good[101:]], t=6.0),
        _flaser(361, np.r_[good[:100], 1e300, good[101:]], t=7.0),
        "ODOM 1e300 0 0 0 0 0 8.0 host 8.0",
        "ODOM 0 0 0 0 0 0 1e300 host 1e300",
        "ODOM 1 2 0.1 0 0 0 9.0 host 9.0",
        _flaser(361, good, t=10.0),
    ]
    p = tmp_path / "bad.clf"
    p.write_text("\n".join(lines) + "\n")
    recs, reader = _read(p)
    assert [r.t for r in recs] == [1.0, 9.0, 10.0]  # only the sound lines
    assert reader.stats.skipped == len(lines) - 3 and reader.stats.scans == 2 and reader.stats.odometry == 1
    problems = " ".join(reader.stats.first_problems)
    assert "200 readings announced, but 361 values before the pose fields" in problems
    assert "implausible laser pose" in problems and "implausible timestamp" in problems
    for scan in (recs[0], recs[2]):
        assert scan.odom_pose == (1.0, 2.0, 0.5) and scan.n_beams == 361


def test_carmen_robotlaser_and_rawlaser_must_add_up(tmp_path):
    from vecloc.io.carmen import format_scan
    from vecloc.scan import Scan

    angles = np.linspace(-math.pi / 2, math.pi / 2, 181)
    ok = format_scan(
        Scan(1.0, angles, np.full(181, 2.0), max_range_m=8.0, odom_pose=(1, 2, 0), sensor_offset=(0.1, 0, 0))
    )
    raw = format_scan(Scan(2.0, angles, np.full(181, 2.0), max_range_m=8.0))
    assert ok.startswith("ROBOTLASER1") and raw.startswith("RAWLASER1")
    f = ok.split()
    short = " ".join([*f[:8], "150", *f[9:]])  # says 150 readings, holds 181
    fr = raw.split()
    raw_short = " ".join([*fr[:8], "150", *fr[9:]])
    p = tmp_path / "r.clf"
    p.write_text("\n".join([ok, short, raw, raw_short, ok.replace(" 8.000000 ", " 1e300 ", 1)]) + "\n")
    recs, reader = _read(p)
    assert [r.t for r in recs] == [1.0, 2.0] and reader.stats.skipped == 3


@pytest.mark.realdata
def test_the_real_logs_read_as_before(shared_data):
    _, reader = _read(shared_data / "carmen" / "mit-csail.clf")
    assert reader.stats.scans == 1988 and reader.stats.skipped == 0
    _, reader = _read(shared_data / "carmen" / "csail.log")
    assert reader.stats.scans == 686 and reader.stats.skipped == 0


# -- item 10: truncated DXF, layer names --------------------------------------------------------------------
def _plan(n: int = 400) -> VectorMap:
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 50, (n, 2))
    a = rng.uniform(0, 2 * np.pi, n)
    seg = np.hstack([p, p + 0.5 * np.stack([np.cos(a), np.sin(a)], axis=1)])
    return VectorMap.from_segments(seg, layer_ids=np.arange(n) % 2, layer_names=("Walls", "Couch_Benches"))


def test_map_convert_of_a_truncated_dxf_refuses_or_warns(tmp_path, capsys, caplog):
    full = tmp_path / "plan.dxf"
    write_dxf(_plan(), full)
    data = full.read_bytes()
    cut = tmp_path / "cut.dxf"
    cut.write_bytes(data[: int(0.9 * len(data))])
    n_full = len(read_dxf(full, clean=False))
    assert main(["map", "convert", str(cut), str(tmp_path / "cut.json")]) == 1
    _one_line_error(capsys, "ends without EOF", "--accept-truncated")
    assert not (tmp_path / "cut.json").exists()
    assert main(["map", "convert", str(cut), str(tmp_path / "cut.json"), "--accept-truncated", "--no-clean"]) == 0
    capsys.readouterr()
    warned = " ".join(r.getMessage() for r in caplog.records if r.levelname == "WARNING")
    assert "file ends without EOF" in warned and "is truncated" in warned
    n_cut = len(load_map(tmp_path / "cut.json"))
    assert 0.8 * n_full < n_cut < n_full
    assert main(["map", "info", str(cut), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert any("ends without EOF" in p["detail"] for p in info["problems"])


def test_layer_names_dxf_does_not_allow_are_mapped_on_writing(tmp_path, capsys):
    good = tmp_path / "good.dxf"
    write_dxf(_plan(40), good)
    plan = tmp_path / "plan.dxf"  # a real plan's layer name that DXF does not allow
    plan.write_bytes(good.read_bytes().replace(b"Couch_Benches", b"Couch/Benches"))
    vm = read_dxf(plan, clean=False)
    assert "Couch/Benches" in vm.layer_names
    out = tmp_path / "out.dxf"
    assert main(["map", "convert", str(plan), str(out), "--no-clean", "--as-drawn"]) == 0
    assert "layer 'Couch/Benches' written as 'Couch_Benches'" in capsys.readouterr().out
    back = read_dxf(out, clean=False, orient_outlines=False)
    assert sorted(back.layer_names) == ["Couch_Benches", "Walls"]
    assert len(back) == len(vm)
    # through JSON and back to DXF as well: every name DXF refuses
    names = ("a<b", 'q"uote', "semi;colon", "x=y", "back\\slash", "tab\there", "")
    odd = VectorMap.from_segments(
        [[k, 0, k, 1] for k in range(len(names))], layer_ids=range(len(names)), layer_names=names
    )
    renamed = write_dxf(odd, tmp_path / "odd.dxf")
    assert set(renamed) == set(names)
    written = read_dxf(tmp_path / "odd.dxf", clean=False, orient_outlines=False)
    assert len(written) == len(names) and len(set(written.layer_names)) == len(names)


# -- item 6: the matcher's view -------------------------------------------------------------------------
def test_matching_view_maps_every_vector_to_the_merged_one_holding_it():
    rng = np.random.default_rng(2)
    pieces = []
    for _ in range(60):  # walls drawn in touching collinear pieces, and lone short lines
        x0, y0 = rng.uniform(0, 100, 2)
        a = rng.uniform(0, np.pi)
        u = np.array([math.cos(a), math.sin(a)])
        cuts = np.sort(rng.uniform(0, 6, rng.integers(1, 5)))
        s = np.r_[0.0, cuts, 6.0]
        pieces += [[*(np.array([x0, y0]) + s[k] * u), *(np.array([x0, y0]) + s[k + 1] * u)] for k in range(len(s) - 1)]
    vm = VectorMap.from_segments(np.asarray(pieces), drop_invalid=True)
    view = vm.matching_view
    assert len(view.merged) < len(vm)
    mm = view.merged
    a = mm.start_xy[view.origin]
    d = mm.end_xy[view.origin] - a
    for end in (vm.start_xy, vm.end_xy):  # both end points of every original lie on its merged vector
        lam = np.einsum("ij,ij->i", end - a, d) / np.einsum("ij,ij->i", d, d)
        dist = np.hypot(*(a + np.clip(lam, 0, 1)[:, None] * d - end).T)
        assert dist.max() < 0.011 and lam.min() > -1e-6 and lam.max() < 1 + 1e-6
    assert np.einsum("ij,ij->i", mm.unit_directions[view.origin], vm.unit_directions).min() > 0.999
    assert sorted(i for g in view.members for i in g) == list(range(len(vm)))


def test_anything_ezdxf_raises_on_damaged_bytes_is_one_line(tmp_path, monkeypatch, capsys):
    """Found by ``vecloc bench fuzz``: ezdxf's recover mode raised AttributeError and AssertionError
    (from its audit of layouts) on mutated files."""
    from ezdxf import recover

    good = tmp_path / "p.dxf"
    write_dxf(_plan(10), good)
    for exc in (AttributeError("'DXFLayout' object has no attribute 'dxf'"), AssertionError("<class 'type'>")):

        def broken(*a, exc=exc, **k):
            raise exc

        monkeypatch.setattr(recover, "read", broken)
        with pytest.raises(MapError, match="damaged beyond repair"):
            read_dxf(good)
        assert main(["map", "info", str(good)]) == 1
        _one_line_error(capsys, "damaged beyond repair")


def test_an_entity_of_an_unknown_type_is_counted_not_a_crash(tmp_path, capsys):
    """Found by ``vecloc bench fuzz``: an entity whose type name is damaged has no layer attribute."""
    from vecloc.bench.fuzz import _dxf_seed

    seed = _dxf_seed()  # a room, a pillar, an arc, a circle and a block reference, written by ezdxf
    bad = tmp_path / "bad.dxf"
    bad.write_bytes(seed.replace(b"\nLWPOLYLINE\n", b"\nLWPOLYLINEX\n", 1))
    good = tmp_path / "good.dxf"
    good.write_bytes(seed)
    vm, ref = read_dxf(bad), read_dxf(good)
    assert vm.meta["dxf"]["unsupported"] == {"LWPOLYLINEX": 1}
    assert len(vm) == len(ref) - 4  # the pillar's four sides are gone, nothing else
    assert main(["map", "info", str(bad)]) == 0
    assert "LWPOLYLINEX x1" in capsys.readouterr().out
