import csv
import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import cast, room_segments

from vecloc.cli import main
from vecloc.commands.localize import CSV_HEADER
from vecloc.geometry import compose
from vecloc.io.carmen import CarmenWriter
from vecloc.scan import Scan
from vecloc.vmap import VectorMap, save_map

ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 361)


@pytest.fixture
def trial(tmp_path):
    segs = room_segments(10, 6)
    save_map(VectorMap.from_segments(segs), tmp_path / "room.json")
    rng = np.random.default_rng(0)
    truth = [(2.0 + 0.01 * i, 2.0 + 0.005 * i, math.atan2(0.005, 0.01)) for i in range(150)]
    odom = (0.0, 0.0, 0.0)  # the odometry frame is not the map frame here: --init says where we start
    with CarmenWriter(tmp_path / "run.clf") as w:
        for i, p in enumerate(truth):
            if i:
                odom = compose(odom, (math.hypot(0.01, 0.005) * 1.05, 0.0, 0.0))
            r = cast(p, ANGLES, segs) + rng.normal(0, 0.01, 361)
            w.write(Scan(10.0 + 0.02664 * i, ANGLES, r, odom_pose=odom))
    return tmp_path, truth


def test_localize_writes_one_row_per_scan_and_a_tum_file(trial):
    d, truth = trial
    init = f"2.0,2.0,{math.atan2(0.005, 0.01)}"
    rc = main(
        [
            "localize",
            "--map",
            str(d / "room.json"),
            "--log",
            str(d / "run.clf"),
            "--init",
            init,
            "--out",
            str(d / "out.csv"),
            "--tum",
            str(d / "out.tum"),
        ]
    )
    assert rc == 0
    rows = list(csv.reader(open(d / "out.csv")))
    assert rows[0] == CSV_HEADER and len(rows) == 151
    assert float(rows[1][0]) == pytest.approx(10.0) and float(rows[2][0]) == pytest.approx(10.02664)
    last = rows[-1]
    assert math.hypot(float(last[1]) - truth[-1][0], float(last[2]) - truth[-1][1]) < 0.02
    assert {r[12] for r in rows[1:]} <= {"ok", "singular", "too_few_matches", "rejected"}
    tum = open(d / "out.tum").read().splitlines()
    assert len(tum) == 150 and len(tum[0].split()) == 8


def test_missing_inputs_exit_1_with_one_line_and_write_nothing(trial):
    d, _ = trial
    for args in (
        ["--map", str(d / "nope.json"), "--log", str(d / "run.clf")],
        ["--map", str(d / "room.json"), "--log", str(d / "nope.clf")],
        ["--map", str(d / "run.clf"), "--log", str(d / "run.clf")],
    ):
        p = subprocess.run(
            [sys.executable, "-m", "vecloc.cli", "localize", *args, "--out", str(d / "x.csv")],
            capture_output=True,
            text=True,
        )
        assert p.returncode == 1
        assert p.stderr.count("\n") == 1 and p.stderr.startswith("vecloc: error:")
        assert not (d / "x.csv").exists()
        assert not list(d.glob(".x.csv*"))


def test_existing_output_is_not_overwritten_without_force(trial):
    d, _ = trial
    (d / "out.csv").write_text("precious\n")
    args = [
        "localize",
        "--map",
        str(d / "room.json"),
        "--log",
        str(d / "run.clf"),
        "--init",
        "2,2,0.46",
        "--out",
        str(d / "out.csv"),
    ]
    assert main(args) == 1
    assert (d / "out.csv").read_text() == "precious\n"
    assert main([*args, "--force"]) == 0
    assert (d / "out.csv").read_text().startswith("t,x,y,theta")


def test_outputs_that_clash_with_inputs_or_each_other_are_refused(trial):
    d, _ = trial
    base = ["localize", "--map", str(d / "room.json"), "--log", str(d / "run.clf"), "--init", "2,2,0.46"]
    before = (d / "run.clf").read_bytes()
    assert main([*base, "--out", str(d / "run.clf"), "--force"]) == 1  # the log itself
    assert (d / "run.clf").read_bytes() == before
    assert main([*base, "--out", str(d / "same.x"), "--tum", str(d / "same.x")]) == 1
    assert not (d / "same.x").exists()
    (d / "t.tum").write_text("keep\n")
    assert main([*base, "--out", str(d / "a.csv"), "--tum", str(d / "t.tum")]) == 1
    assert (d / "t.tum").read_text() == "keep\n" and not (d / "a.csv").exists()
    assert not list(d.glob(".*.part"))
    # DXF options on a JSON map are an error, not silently ignored
    assert main([*base, "--out", str(d / "b.csv"), "--layers", "WALLS"]) == 1


def test_a_misspelt_dxf_layer_is_an_error(trial):
    d, _ = trial
    from pathlib import Path

    corridor = Path(__file__).resolve().parents[1] / "maps" / "corridor.dxf"
    args = ["localize", "--map", str(corridor), "--layers", "WALLS", "DORS", "--log", str(d / "run.clf")]
    assert main([*args, "--out", str(d / "c.csv")]) == 1
    assert not (d / "c.csv").exists()
