"""Tilted-scanner correction (paper Sec. 3.2): a tilted scan of a room, corrected, lies on the room's
walls; beams that reach the floor are removed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vecloc.errors import ParameterError
from vecloc.lms200.tilt import FLAG_FLOOR, TiltCorrection, TiltParams, correct_points_xy, correct_scan
from vecloc.scan import FLAG_OK, Scan, scan_points_xy


def _tilted_scan(tilt: float, h: float, front_m: float, half_width_m: float) -> tuple[Scan, np.ndarray]:
    """Ray-cast a scanner at height h, scan plane pitched down by ``tilt``, in a corridor with a
    front wall x = front_m and side walls y = +-half_width_m; returns the scan and the floor mask."""
    a = -np.pi / 2 + np.pi / 360 * np.arange(361)
    d = np.column_stack([np.cos(a) * np.cos(tilt), np.sin(a), -np.cos(a) * np.sin(tilt)])  # world direction
    with np.errstate(divide="ignore", invalid="ignore"):
        t_front = np.where(d[:, 0] > 1e-12, front_m / d[:, 0], np.inf)
        t_side = np.where(np.abs(d[:, 1]) > 1e-12, half_width_m / np.abs(d[:, 1]), np.inf)
        t_floor = np.where(d[:, 2] < -1e-12, h / -d[:, 2], np.inf)
    r = np.minimum(np.minimum(t_front, t_side), t_floor)
    floor = t_floor < np.minimum(t_front, t_side)
    return Scan.uniform(0.0, r, max_range_m=80.0), floor


def test_paper_geometry_floor_distance() -> None:
    p = TiltParams()  # 25 deg, 1.69 m
    assert p.floor_distance_m == pytest.approx(1.69 / math.tan(math.radians(25)))
    assert TiltParams(tilt_rad=0.0).floor_distance_m == math.inf


@settings(max_examples=60, deadline=None)
@given(
    tilt_deg=st.floats(5.0, 40.0),
    h=st.floats(0.5, 2.0),
    front=st.floats(1.0, 6.0),
    half=st.floats(0.8, 3.0),
)
def test_corrected_points_lie_on_the_walls_and_floor_hits_go(
    tilt_deg: float, h: float, front: float, half: float
) -> None:
    tilt = math.radians(tilt_deg)
    scan, floor = _tilted_scan(tilt, h, front, half)
    params = TiltParams(tilt_rad=tilt, mount_height_m=h, floor_margin_m=1e-6)
    out = correct_scan(scan, params)
    removed = out.flags == FLAG_FLOOR
    np.testing.assert_array_equal(removed, floor)  # exactly the beams that reached the floor
    kept = ~removed
    x = out.ranges_m[kept] * np.cos(out.angles_rad[kept])
    y = out.ranges_m[kept] * np.sin(out.angles_rad[kept])
    on_front = np.isclose(x, front, atol=1e-9)
    on_side = np.isclose(np.abs(y), half, atol=1e-9)
    assert np.all(on_front | on_side)
    assert out.meta["floor_hits"] == int(floor.sum())
    # without the correction the front wall appears 1/cos(tilt) too far
    raw_x = (scan.ranges_m * np.cos(scan.angles_rad))[kept]
    np.testing.assert_allclose(raw_x[on_front], front / math.cos(tilt), atol=1e-9)


def test_floor_hits_drop_out_of_the_points() -> None:
    tilt = math.radians(25)
    scan, floor = _tilted_scan(tilt, 1.69, 6.0, 1.5)  # the front wall is beyond F = 3.62 m
    assert floor.any()
    out = TiltCorrection(TiltParams(tilt_rad=tilt, mount_height_m=1.69))(scan)
    pts = scan_points_xy(out, 0.0, 80.0)
    assert pts.shape[0] == int((out.flags == FLAG_OK).sum())
    assert np.all(pts[:, 0] < TiltParams().floor_distance_m)
    assert np.allclose(np.abs(pts[:, 1]), 1.5, atol=1e-9)  # only the side walls remain


def test_level_scanner_is_unchanged() -> None:
    scan = Scan.uniform(0.0, np.linspace(1, 5, 361))
    out = correct_scan(scan, TiltParams(tilt_rad=0.0))
    np.testing.assert_allclose(out.ranges_m, scan.ranges_m)
    np.testing.assert_allclose(out.angles_rad, scan.angles_rad, atol=1e-12)
    assert out.meta["floor_hits"] == 0
    pts, floor = correct_points_xy(np.array([[1.0, 2.0]]), TiltParams(tilt_rad=math.radians(60), remove_floor=False))
    assert pts == pytest.approx(np.array([[0.5, 2.0]])) and not floor.any()


def test_params_are_validated() -> None:
    for kw in ({"tilt_rad": math.pi / 2}, {"tilt_rad": -0.1}, {"mount_height_m": 0.0}, {"floor_margin_m": -1.0}):
        with pytest.raises(ParameterError):
            TiltParams(**kw)
    with pytest.raises(ParameterError, match=r"\(N, 2\)"):
        correct_points_xy(np.zeros(3), TiltParams())
