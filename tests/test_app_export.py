"""``vecloc export``: the recording, the self-contained page, the index, refusal to overwrite."""

from __future__ import annotations

import base64
import json
import re

import pytest

from app.export import export_replay, write_index
from app.sources import builtin_trial
from vecloc.cli import main
from vecloc.errors import OutputError
from vecloc.params import LocalizerParams


@pytest.fixture(scope="module")
def trial():
    return builtin_trial("clean", max_scans=120)


def test_export_writes_recording_page_sidecar_and_index(trial, tmp_path):
    params = LocalizerParams().replace("segmentation", min_points=8)
    res = export_replay(trial, trial.map, params, tmp_path / "run.html", every=3)
    assert res.n_scans == 120
    assert res.n_frames == 41  # scans 0, 3, ..., 117 and the last one
    recording = res.viser_path.read_bytes()
    assert len(recording) > 10_000
    page = res.html_path.read_text()
    # the page carries the very same recording, base64-encoded for the client
    data = re.search(r'window.__VISER_EMBED_DATA__="([A-Za-z0-9+/=]+)"', page).group(1)
    assert base64.b64decode(data) == recording
    assert "<title>vecloc: sim:clean</title>" in page
    meta = json.loads(res.meta_path.read_text())
    assert meta["scans"] == 120 and meta["frames"] == 41 and meta["ground_truth"] is True
    assert meta["params"]["segmentation"]["min_points"] == 8
    assert meta["duration_s"] == pytest.approx(trial.scans[119].t - trial.scans[0].t, abs=1e-3)
    index = res.index_path.read_text()
    assert 'href="run.html"' in index and "sim:clean" in index


def test_export_refuses_to_overwrite_and_checks_the_name(trial, tmp_path):
    out = tmp_path / "run.html"
    export_replay(trial, trial.map, None, out, max_scans=10)
    before = out.read_bytes()
    with pytest.raises(OutputError, match="exists"):
        export_replay(trial, trial.map, None, out, max_scans=10)
    assert out.read_bytes() == before
    with pytest.raises(OutputError, match=r"\.html"):
        export_replay(trial, trial.map, None, tmp_path / "run.viser", max_scans=10)
    res = export_replay(trial, trial.map, None, out, max_scans=20, overwrite=True)
    assert res.n_frames == 20
    assert not list(tmp_path.glob(".*.tmp"))  # nothing half-written left behind


def test_index_lists_every_run_and_skips_stray_json(trial, tmp_path):
    export_replay(trial, trial.map, None, tmp_path / "a.html", max_scans=5)
    export_replay(trial, trial.map, None, tmp_path / "b.html", max_scans=5)
    (tmp_path / "notes.json").write_text('{"unrelated": true}')
    index = write_index(tmp_path).read_text()
    assert index.count("<tr><td><a href=") == 2
    assert "notes" not in index


def test_export_command(tmp_path, capsys):
    out = tmp_path / "static" / "trial.html"
    # a missing folder is refused, as every other command does
    assert main(["export", "--trial", "clean", "--max-scans", "30", "--out", str(out)]) == 1
    assert "does not exist" in capsys.readouterr().err and not out.parent.exists()
    out.parent.mkdir()
    (out.parent / "index.html").write_text("<html>someone's own page</html>")
    assert main(["export", "--trial", "clean", "--max-scans", "30", "--out", str(out)]) == 0
    assert out.is_file() and out.with_suffix(".viser").is_file()
    printed = capsys.readouterr().out
    assert "30 frames of 30 scans" in printed
    # no viser banner (nothing to open), and the foreign index is not called the export's index
    assert "HTTP" not in printed and "Websocket" not in printed and "Server stopped" not in printed
    assert "index.html left as it was" in printed and ", index " not in printed
    assert (out.parent / "index.html").read_text() == "<html>someone's own page</html>"
    assert main(["export", "--trial", "clean", "--max-scans", "30", "--out", str(out)]) == 1
    assert "exists" in capsys.readouterr().err
    assert main(["export", "--log", str(tmp_path / "missing.clf"), "--out", str(out)]) == 1


def test_serve_and_export_take_units_and_exclude_layers():
    import argparse

    from app.commands import map_options, register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    for cmd in ("serve", "export"):
        extra = ["--trial", "clean", "--out", "x.html"] if cmd == "export" else []
        args = parser.parse_args([cmd, *extra, "--units", "in", "--exclude-layers", "FURN*,TEXT", "--layers", "A"])
        assert map_options(args) == {"layers": ["A"], "exclude_layers": ["FURN*", "TEXT"], "units": "in"}


def test_a_port_probe_is_one_quiet_line(caplog):
    """A plain TCP connection to the dashboard's port: no traceback, one debug line at most."""
    import logging
    import socket
    import time

    from app.server import Dashboard, DashboardConfig

    d = Dashboard(DashboardConfig(port=0, trial="clean", max_scans=20, paused=True))
    try:
        with caplog.at_level(logging.DEBUG, logger="websockets"):
            with socket.create_connection(("127.0.0.1", d.server.get_port())) as s:
                s.sendall(b"hello\r\n\r\n")
            time.sleep(0.5)
        noisy = [r for r in caplog.records if r.name.startswith("websockets") and r.levelno >= logging.INFO]
        assert noisy == [] and not any(r.exc_info for r in caplog.records)
        assert any("not a browser" in r.getMessage() for r in caplog.records)
    finally:
        d.stop()
