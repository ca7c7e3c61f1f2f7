"""``vecloc bench quick``: results.json, report.md and figures with the paper's structure and numbers."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from vecloc.bench.paper import METHODS, PAPER, main, method_metrics


def test_method_metrics_numbers():
    truth = np.zeros((4, 3))
    poses = np.array([[0.003, 0.004, 0.0], [0.0, 0.0, 0.01], [0.6, 0.0, 0.0], [0.0, 0.0, 2 * np.pi]])
    covs = np.tile(np.diag([1e-4, 1e-4, 1e-4]), (4, 1, 1))
    m = method_metrics(poses, covs, truth, np.array([1e-3, 2e-3, 3e-3, 4e-3]), ["ok", "ok", "singular", "ok"])
    assert m["mean_position_error_m"] == pytest.approx((0.005 + 0.6) / 4)
    assert m["max_position_error_m"] == pytest.approx(0.6)
    assert m["lost_share"] == pytest.approx(0.25)
    assert m["mean_heading_error_deg"] == pytest.approx(np.degrees(0.01) / 4, abs=1e-9)  # 2 pi wraps to 0
    assert m["inside_3sigma"] == {"x": 0.75, "y": 1.0, "theta": 1.0}
    assert m["status"] == {"ok": 3, "singular": 1}
    assert m["median_time_ms"] == pytest.approx(2.5)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    assert main(argparse.Namespace(out=out, quick=True, seed=1, pin_core=False)) == 0
    return out, json.loads((out / "results.json").read_text())


def test_quick_results_structure(quick):
    _, res = quick
    for w in ("clean", "cluttered"):
        assert abs(res["obstacle_ratio"][w] - PAPER["obstacle_ratio"][w]) <= 0.03
        assert set(res["table5"][w]) == set(METHODS)
        for m in METHODS:
            v = res["table5"][w][m]
            assert np.isfinite(v) and v > 0
            assert res["table5_detail"][w][m]["mean_position_error_m"] == v
        assert set(res["table6"][w]) >= {"extract", "match", "estimate", "total", "lms200_transfer_ms"}
        assert res["table6"][w]["lms200_transfer_ms"] == pytest.approx(14.66)
    assert [r["segments"] for r in res["table2"]] == [10, 20, 30, 40, 50]
    for r in res["table2"]:
        assert r["sequential_us"] > 0 and r["split_and_merge_us"] > 0
    sizes = [r["map_vectors"] for r in res["table3"]]
    assert sizes == sorted(sizes) and sizes[-1] >= 10_000


def test_quick_localizes_the_clean_world(quick):
    _, res = quick
    # in the clean world every method tracks the robot to well under a centimetre on average
    for m in METHODS:
        assert res["table5"]["clean"][m] < 0.01


def test_quick_report_and_figures(quick):
    out, res = quick
    report = (out / "report.md").read_text()
    for heading in ("## Table 5", "## Table 2", "## Table 3", "## Table 6", "## Obstacle ratio"):
        assert heading in report
    assert res["commit"] in report and res["machine"]["cpu"] in report
    for name in res["figures"]:
        data = (out / "figures" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert f"figures/{name}" in report
    assert {"fig5_extraction_time.png", "fig7_matching_time.png"} <= set(res["figures"])
    assert any(n.startswith("fig14_") for n in res["figures"]) and any(n.startswith("fig18_") for n in res["figures"])
