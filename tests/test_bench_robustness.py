"""``vecloc bench robustness``: its metrics on runs with known errors, its targets, a tiny suite."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from vecloc.bench import robustness
from vecloc.bench.machine import machine_info
from vecloc.bench.robustness import Group, check_targets, kidnap_metrics, run_group, run_metrics
from vecloc.cli import main


def _truth(n: int = 200) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)
    return np.column_stack([3.0 * t, np.sin(t), np.pi * (2 * t - 1)])  # headings across +-pi


def test_truth_as_estimate_scores_zero():
    truth = _truth()
    cov = np.tile(np.diag([1e-4, 1e-4, 1e-6]), (len(truth), 1, 1))
    m = run_metrics(truth, truth.copy(), cov, ["ok"] * 150 + ["singular"] * 50, np.full(len(truth), 2e-4))
    assert m["scans"] == 200
    assert m["mean_position_error_m"] == m["max_position_error_m"] == m["mean_heading_error_deg"] == 0.0
    assert m["inside_3sigma"] == {"x": 1.0, "y": 1.0, "theta": 1.0, "all": 1.0}
    assert m["lost_scans"] == 0
    assert m["status"] == {"ok": 150, "singular": 50}
    assert m["step_ms"]["median"] == pytest.approx(0.2) and m["step_ms"]["max"] == pytest.approx(0.2)


def test_known_errors_give_known_figures():
    truth = _truth()
    est = truth.copy()
    est[:100, 0] += 0.24
    est[:100, 1] += 0.32  # 0.4 m off: not lost
    est[150:, 0] += 0.6  # 0.6 m off: lost
    est[:, 2] += math.radians(1.0)  # wraps past +pi for the last scans
    sigma = 0.1
    cov = np.tile(np.diag([sigma**2, sigma**2, math.radians(0.5) ** 2]), (len(truth), 1, 1))
    m = run_metrics(truth, est, cov, ["ok"] * 200, np.arange(200) * 1e-5)
    assert m["mean_position_error_m"] == pytest.approx((100 * 0.4 + 50 * 0.6) / 200)
    assert m["max_position_error_m"] == pytest.approx(0.6)
    assert m["mean_heading_error_deg"] == pytest.approx(1.0)
    assert m["lost_scans"] == 50
    # 3 sigma = 0.3 m: 0.24 is inside, 0.32 and 0.6 are not; 1 deg is inside 1.5 deg
    assert m["inside_3sigma"]["x"] == pytest.approx(150 / 200)
    assert m["inside_3sigma"]["y"] == pytest.approx(100 / 200)
    assert m["inside_3sigma"]["theta"] == 1.0
    assert m["inside_3sigma"]["all"] == pytest.approx(50 / 200)
    assert m["step_ms"]["median"] == pytest.approx(np.median(np.arange(200) * 1e-2))
    assert m["step_ms"]["p99"] == pytest.approx(np.percentile(np.arange(200) * 1e-2, 99))


def test_kidnap_metrics_count_from_the_put_down():
    t = np.round(np.arange(0.0, 10.0, 0.1), 6)
    err = np.where(t < 3.5, 5.0, 0.1)
    err[(t >= 8.0)] = 0.4  # loses it again later
    status = np.where((t >= 2.4) & (t < 3.5), "lost", "ok")
    m = kidnap_metrics(t, err, list(status), 2.0, 7.0)
    assert m["time_to_lost_s"] == pytest.approx(0.4)
    assert m["time_to_recovered_s"] == pytest.approx(1.5)
    # up to the end of the run it is not back for good
    assert kidnap_metrics(t, err, list(status), 2.0)["time_to_recovered_s"] is None
    # never lost, never off: reported as such
    m = kidnap_metrics(t, np.zeros_like(t), ["ok"] * len(t), 2.0)
    assert m == {"time_to_lost_s": None, "time_to_recovered_s": 0.0}


def _rec(suite, **kw):
    base = {
        "id": f"w/{suite}",
        "suite": suite,
        "target_ratio": 0.15,
        "mean_position_error_m": 0.005,
        "max_position_error_m": 0.05,
        "mean_heading_error_deg": 0.1,
        "inside_3sigma": {"all": 0.99},
        "lost_scans": 0,
        "kidnaps": [],
    }
    return base | kw


def test_targets_pass_and_fail_per_run():
    runs = [
        _rec("odom", id="a"),
        _rec("odom", id="b", target_ratio=0.7, mean_position_error_m=0.02),  # 2 cm at 70 %: passes
        _rec("odom", id="c", mean_position_error_m=0.02),  # 2 cm at 15 %: fails
        _rec("odom", id="d", error="RuntimeError: boom"),
        _rec("bare", id="e", mean_position_error_m=0.019),
        _rec("kidnap", id="f", kidnaps=[{"time_to_lost_s": 0.5, "time_to_recovered_s": 2.0}]),
        _rec("kidnap", id="g", kidnaps=[{"time_to_lost_s": None, "time_to_recovered_s": 2.0}]),
        # lost already before it was lifted: no pass for reporting it
        _rec("kidnap", id="h", kidnaps=[{"error_at_lift_m": 2.0, "time_to_lost_s": 0.0, "time_to_recovered_s": 1.0}]),
    ]
    res = {(t["suite"], t["target"]): t for t in check_targets(runs)}
    assert res[("odom", "mean")]["failed_runs"] == ["c", "d"] and not res[("odom", "mean")]["pass"]
    assert res[("odom", "max")]["failed_runs"] == ["d"]
    assert res[("bare", "mean")]["pass"] and res[("bare", "lost")]["pass"]
    assert res[("kidnap", "lost_1s")]["failed_runs"] == ["g", "h"]
    assert res[("kidnap", "recovered_3s")]["failed_runs"] == ["h"] and res[("kidnap", "recovered_3s")]["runs"] == 3


def test_run_group_scores_a_perfect_localizer_perfectly(monkeypatch):
    """The bench's plumbing: with the truth as the estimate every figure is exact."""

    def perfect(run, budget_s=math.inf):
        n = len(run.scans) if budget_s > 1 else len(run.scans) // 2 if budget_s > 0.1 else 0  # out of time
        return {
            "pose": run.truth_xyt[:n].copy(),
            "cov": np.tile(np.eye(3) * 1e-6, (n, 1, 1)),
            "status": ["ok"] * n,
            "step_s": np.full(n, 1e-4),
            "scans": n,
        }

    monkeypatch.setattr(robustness, "_localize", perfect)
    done = run_group(Group("corridor", 1, 0.15, ("odom", "kidnap"), noises=(0.05, 0.2), max_scans=1800))
    recs = done["runs"]
    assert done["world"] == "corridor-1-15" and done["simulate_s"] > 0
    assert done["localize_s"] == pytest.approx(sum(r["scans"] for r in recs) * 1e-4)
    assert [r["id"] for r in recs] == ["corridor-1-15/odom5", "corridor-1-15/odom20", "corridor-1-15/kidnap"]
    for r in recs:
        assert r["mean_position_error_m"] == r["max_position_error_m"] == 0.0
        assert r["inside_3sigma"]["all"] == 1.0 and r["status"] == {"ok": r["scans"]}
        assert abs(r["obstacle_ratio"] - 0.15) < 0.15
    assert recs[0]["scans"] == 1800 and recs[0]["scan_rate_hz"] == pytest.approx(37.54, abs=0.01)
    (k,) = recs[2]["kidnaps"]
    assert 2.0 <= k["distance_m"] <= 10.0 and k["t_put_down_s"] > k["t_lift_s"]
    assert k["time_to_recovered_s"] == 0.0 and k["time_to_lost_s"] is None and k["error_at_lift_m"] == 0.0
    assert recs[2]["scans"] < 1800  # the carried stretch is cut out
    res = {(t["suite"], t["target"]): t["pass"] for t in check_targets(recs)}
    assert all(v for (s, _), v in res.items() if s == "odom")
    assert not res[("kidnap", "lost_1s")] and res[("kidnap", "recovered_3s")]
    # out of time: scored on the scans it did, and failing every target
    (late,) = run_group(Group("corridor", 1, 0.15, ("odom",), noises=(0.1,), max_scans=400, budget_s=0.5))["runs"]
    assert late["timed_out"] == {"after_scans": 200, "of": 400, "budget_s": 0.5} and late["scans"] == 200
    assert not any(t["pass"] for t in check_targets([late]))
    # out of time before its first scan: no figures, failed, and the report still renders
    (none,) = run_group(Group("corridor", 1, 0.15, ("kidnap",), max_scans=1800, budget_s=0.01))["runs"]
    assert none["scans"] == 0 and "mean_position_error_m" not in none
    assert not any(t["pass"] for t in check_targets([none]))
    res = {"machine": machine_info(), "command": "x", "workers": 1, "commit": "c", "wall_time_s": 1.0, "seeds": [1]}
    res |= {"noises": [0.1], "max_scans": 1800, "cpu_s": {"world_s": 0, "simulate_s": 0, "localize_s": 0}}
    res |= {"run_budget_s": 0.01, "targets": check_targets([none, late]), "runs": [late, none]}
    md = robustness.report_md(res)
    assert "out of time before its first scan" in md and "out of time after 200 of 400 scans" in md


def test_localizer_budget_stops_the_run():
    from vecloc.sim.simulate import SimConfig, simulate_run
    from vecloc.sim.worlds import clean_world

    run = simulate_run(clean_world(), SimConfig(seed=1), max_scans=30)
    assert robustness._localize(run)["scans"] == 30
    est = robustness._localize(run, budget_s=0.0)
    assert est["scans"] == 1 and est["pose"].shape == (1, 3) and len(est["status"]) == 1


def test_time_limit_cuts_a_long_step_short():
    t0 = time.perf_counter()
    with pytest.raises(robustness._OutOfTime), robustness._time_limit(0.05):
        while time.perf_counter() - t0 < 5.0:
            pass
    assert time.perf_counter() - t0 < 1.0
    with robustness._time_limit(0.05):  # disarmed when the block ends in time
        pass
    time.sleep(0.1)


def test_command_writes_results_and_report(tmp_path, capsys):
    out = tmp_path / "rob"
    argv = ["bench", "robustness", "--out", str(out), "--suite", "bare", "--worlds", "hall-1"]
    argv += ["--max-scans", "120", "--workers", "1", "--no-cache"]
    assert main(argv) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["suites"] == ["bare"] and res["max_scans"] == 120
    assert sorted(r["id"] for r in res["runs"]) == [
        "hall-1-15/bare10Hz",
        "hall-1-15/bare37.5Hz",
        "hall-1-70/bare10Hz",
        "hall-1-70/bare37.5Hz",
    ]
    for r in res["runs"]:
        assert r["scans"] == 120 and r["odom_noise"] is None
        assert r["mean_position_error_m"] >= 0.0 and r["max_position_error_m"] >= r["mean_position_error_m"]
        assert sum(r["status"].values()) == 120
        assert r["step_ms"]["median"] <= r["step_ms"]["p99"] <= r["step_ms"]["max"]
    assert {t["target"] for t in res["targets"]} == {"mean", "lost"}
    report = (out / "report.md").read_text()
    assert "## bare" in report and "hall-1-70/bare37.5Hz" in report and "## odom" not in report
    assert "PASS" in capsys.readouterr().out or "FAIL" in report
    # an earlier report is kept unless --force
    assert main(argv) == 1
    assert "exists" in capsys.readouterr().err
