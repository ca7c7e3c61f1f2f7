"""The built-in maps drawn by tools/make_maps.py: content, orientation, and that the files are up to date."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vecloc.dxf import read_dxf

ROOT = Path(__file__).resolve().parents[1]
MAPS = ROOT / "maps"
sys.path.insert(0, str(ROOT / "tools"))
import make_maps  # noqa: E402


def _layer(vm, name):
    return vm.subset(vm.layer_ids == vm.layer_names.index(name))


def _crosses(p, q, seg) -> np.ndarray:
    r = np.asarray(q, float) - p
    a, s = seg[:, :2] - p, seg[:, 2:] - seg[:, :2]
    den = r[0] * s[:, 1] - r[1] * s[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (a[:, 0] * s[:, 1] - a[:, 1] * s[:, 0]) / den
        u = (a[:, 0] * r[1] - a[:, 1] * r[0]) / den
    return (np.abs(den) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)


def test_generator_reproduces_the_committed_files(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "tools" / "make_maps.py"), "--out-dir", str(tmp_path)], check=True)
    for name in ("corridor.dxf", "office.dxf"):
        assert (tmp_path / name).read_bytes() == (MAPS / name).read_bytes(), f"maps/{name} is out of date"


def test_corridor_like_the_papers_real_run():
    vm = read_dxf(MAPS / "corridor.dxf")
    rep = vm.meta["dxf"]
    assert rep["units"] == "m" and rep["insunits"] == 6
    assert vm.layer_names == ("DOORS", "GLASS", "WALLS")
    path = np.asarray(make_maps.CORRIDOR_PATH_XY)
    legs = np.diff(path, axis=0)
    assert np.hypot(*legs.T).sum() == pytest.approx(135.0)
    turns = np.degrees(np.diff(np.arctan2(legs[:, 1], legs[:, 0])))
    assert np.allclose(np.abs(turns), 90.0) and len(turns) == 2  # two corners
    # 41 doors: closed ones flush on DOORS, open ones as recesses 0.2-0.3 m deep on WALLS
    doors = _layer(vm, "DOORS")
    walls = _layer(vm, "WALLS")
    short = walls.lengths_m < 0.31
    depth = walls.lengths_m[short]
    assert ((depth >= 0.2 - 1e-9) & (depth <= 0.3 + 1e-9)).all()
    n_open = int(short.sum()) // 2  # two sides per recess
    assert len(doors) + n_open == make_maps.N_DOORS == 41
    assert 0.2 * 41 < len(doors) < 0.6 * 41
    assert ((doors.lengths_m >= 0.9 - 1e-9) & (doors.lengths_m <= 1.1 + 1e-9)).all()
    assert len(_layer(vm, "GLASS")) == 3
    # the path runs inside: no wall, door or glass crosses it
    for a, b in itertools.pairwise(path):
        assert not _crosses(a, b, vm.segments).any()


def test_corridor_free_space_is_on_the_left_of_every_vector():
    vm = read_dxf(MAPS / "corridor.dxf")
    x, y, _ = make_maps.CORRIDOR_START_POSE
    seeded = read_dxf(MAPS / "corridor.dxf", orient_from=[(x, y)])
    np.testing.assert_array_equal(seeded.segments, vm.segments)
    rep = seeded.meta["dxf"]["orientation"]["seeded"]
    assert rep["flipped_vectors"] == 0 and rep["unreached"] == 0 and rep["two_sided"] == 0


def test_office_outlines_face_the_right_way():
    vm = read_dxf(MAPS / "office.dxf")
    o = vm.meta["dxf"]["orientation"]
    assert o["rooms"] == 1 and o["obstacles"] == o["outlines"] - 1 and o["flipped_vectors"] == 0
    assert vm.layer_names == ("FURNITURE", "WALLS")
    x, y, _ = make_maps.OFFICE_START_POSE
    seeded = read_dxf(MAPS / "office.dxf", orient_from=[(x, y)])
    assert seeded.meta["dxf"]["orientation"]["seeded"]["flipped_vectors"] == 0
    np.testing.assert_array_equal(seeded.segments, vm.segments)
    w, h = make_maps.OFFICE_SIZE_M
    assert vm.bbox_m[2] == pytest.approx(w + 0.25) and vm.bbox_m[3] == pytest.approx(h + 0.25)


def test_office_scan_at_the_start_pose_is_cut_into_many_vectors():
    from vecloc.extraction import extract_vectors
    from vecloc.sim.raycast import raycast

    vm = read_dxf(MAPS / "office.dxf")
    pose = make_maps.OFFICE_START_POSE
    angles = np.deg2rad(np.arange(361) * 0.5 - 90.0)
    r, hit = raycast(pose, angles, vm.segments, 8.0)
    assert np.isfinite(r).all() and r.min() > 1.0  # the robot stands clear, the room is closed
    pts = np.stack([r * np.cos(angles), r * np.sin(angles)], axis=1)
    n = len(extract_vectors(pts))
    assert 35 <= n <= 60  # the paper's Fig. 4: 50
    assert len(np.unique(hit)) >= n
    assert math.isclose(pose[2], math.pi / 2)
