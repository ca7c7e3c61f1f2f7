"""``vecloc locate``: hypotheses for one place of a log, as text and JSON; accumulated over scans."""

import json
import math

import numpy as np
import pytest
from conftest import cast

from vecloc.cli import main
from vecloc.geometry import compose, relative
from vecloc.io.carmen import CarmenWriter
from vecloc.scan import Scan
from vecloc.sim.worlds import clean_world
from vecloc.vmap import save_map

ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 361)

#: 10 scans at the corridors' corner (distinctive), then 20 driving through the room (look-alike from one scan)
CORNER = [(20.0, 0.0 + 0.02 * i, 2.0) for i in range(10)]
ROOM = [(14.0 + 0.08 * i, 10.0 + 0.04 * i, 0.2 + 0.02 * i) for i in range(20)]


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    d = tmp_path_factory.mktemp("locate")
    world = clean_world()
    save_map(world.map, d / "clean.json")
    rng = np.random.default_rng(0)
    truth = CORNER + ROOM
    odom = (5.0, -3.0, 1.0)  # the odometry frame is not the map frame: locate must not care
    with CarmenWriter(d / "run.clf") as w:
        for i, p in enumerate(truth):
            if i and i != len(CORNER):  # the room part starts a new stretch (no motion across the jump)
                odom = compose(odom, relative(truth[i - 1], p))
            r = cast(p, ANGLES, world.segments_xy, 8.0) + rng.normal(0, 0.005, ANGLES.size)
            w.write(Scan(100.0 + 0.1 * i, ANGLES, r, max_range_m=8.0, odom_pose=odom))
    return d, truth


def _run_json(capsys, *argv):
    capsys.readouterr()
    assert main(["locate", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _err(h, truth):
    return math.hypot(h["x"] - truth[0], h["y"] - truth[1]), abs(math.remainder(h["theta"] - truth[2], 2 * math.pi))


def test_one_scan_as_json(trial, capsys):
    d, truth = trial
    out = _run_json(capsys, "--map", str(d / "clean.json"), "--log", str(d / "run.clf"), "--scan", "3", "--top", "3")
    assert out["status"] == "found" and out["scan"] == 3 and out["scans_used"] == 1
    assert 1 <= len(out["hypotheses"]) <= 3 and out["index"]["pairs"] > 0
    e_m, e_rad = _err(out["hypotheses"][0], truth[3])
    assert e_m < 0.05 and e_rad < math.radians(1.0)
    h = out["hypotheses"][0]
    assert 0.0 < h["score"] <= 1.0 and h["explained_fraction"] > 0.6 and np.shape(h["cov"]) == (3, 3)


def test_scans_accumulate_with_the_logs_odometry(trial, capsys):
    d, truth = trial
    first = len(CORNER)
    args = ["--map", str(d / "clean.json"), "--log", str(d / "run.clf"), "--scan", str(first)]
    one = _run_json(capsys, *args)
    many = _run_json(capsys, *args, "--scans", "20")
    # the room alone looks like other places; driving through it, the evidence settles it
    assert one["status"] in ("ambiguous", "found") and many["status"] == "found"
    used = many["scans_used"]
    assert 1 <= used <= 20 and many["hypotheses"][0]["n_scans"] == used
    e_m, e_rad = _err(many["hypotheses"][0], truth[first + used - 1])
    assert e_m < 0.05 and e_rad < math.radians(1.0)


def test_text_output_and_negative_scan_index(trial, capsys):
    d, truth = trial
    capsys.readouterr()
    assert main(["locate", "--map", str(d / "clean.json"), "--log", str(d / "run.clf"), "--scan", "-30"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("found (scan 0 of 30")
    row = lines[2].split()
    assert row[0] == "1" and abs(float(row[1]) - truth[0][0]) < 0.05 and abs(float(row[2]) - truth[0][1]) < 0.05


def test_errors_are_one_line_and_exit_1(trial, capsys):
    d, _ = trial
    capsys.readouterr()
    assert main(["locate", "--map", str(d / "clean.json"), "--log", str(d / "run.clf"), "--scan", "30"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "outside the log's 30 scans" in err
    with pytest.raises(SystemExit) as exc:
        main(["locate", "--map", str(d / "clean.json"), "--log", str(d / "run.clf"), "--top", "0"])
    assert exc.value.code == 1 and "positive whole number" in capsys.readouterr().err


def test_cache_index_beside_the_map(trial, capsys, tmp_path):
    d, _ = trial
    map_path = tmp_path / "clean.json"
    map_path.write_bytes((d / "clean.json").read_bytes())
    args = ["--map", str(map_path), "--log", str(d / "run.clf"), "--scan", "3", "--cache-index"]
    first = _run_json(capsys, *args)
    cached = list(tmp_path.glob("clean.json.pairs-*.npz"))
    assert len(cached) == 1
    stamp = cached[0].stat().st_mtime_ns
    again = _run_json(capsys, *args)
    assert cached[0].stat().st_mtime_ns == stamp and again["index"]["pairs"] == first["index"]["pairs"]
    assert again["hypotheses"][0] == first["hypotheses"][0]
