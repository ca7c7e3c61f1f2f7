"""Vector extraction on every scan of the real CARMEN logs (no maps exist for these buildings)."""

import numpy as np
import pytest

from vecloc.extraction import extract_vectors, split_and_merge
from vecloc.logs import read_scans
from vecloc.params import SegmentationParams
from vecloc.scan import scan_points_xy


@pytest.mark.parametrize("name,n_scans", [("mit-csail.clf", 1988), ("csail.log", 686)])
def test_extract_vectors_from_every_real_scan(shared_data, name, n_scans):
    scans, stats = read_scans(shared_data / "carmen" / name)
    assert len(scans) == n_scans and stats.skipped == 0
    p = SegmentationParams()
    counts = []
    for s in scans:
        pts = scan_points_xy(s, p.min_range_m, p.max_range_m)
        v = extract_vectors(pts, p)
        counts.append(len(v))
        assert np.isfinite(v.start_xy).all() and np.isfinite(v.start_cov).all()
        assert (v.length_m >= p.min_length_m).all() and (v.n_points >= p.min_points).all()
        # every vector's end points lie on its line, and its points are a contiguous run of the scan
        assert np.allclose(
            v.start_xy @ np.array([[1.0], [0.0]]) * np.cos(v.theta_rad)[:, None]
            + v.start_xy[:, 1:] * np.sin(v.theta_rad)[:, None],
            v.rho_m[:, None],
            atol=1e-9,
        )
        assert (v.last_index - v.first_index + 1 == v.n_points).all()
        # split-and-merge runs on the same input too
        split_and_merge(pts, p)
    counts = np.array(counts)
    # indoor scans: most show several walls
    assert np.median(counts) >= 3 and counts.max() < 100
