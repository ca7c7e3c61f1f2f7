"""The dashboard server without a browser: GUI generated from the parameter specs, change -> redraw,
map switching (the map editor's contract), errors as notifications, export of the run on screen."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from app.server import Dashboard, DashboardConfig
from app.sources import load_replay
from vecloc.params import field_specs
from vecloc.vmap import VectorMap


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    out = tmp_path_factory.mktemp("static")
    d = Dashboard(
        DashboardConfig(port=_free_port(), trial="clean", max_scans=200, paused=True, export_dir=str(out))
    ).start()
    d.state.wait_rerun(60.0)
    yield d
    d.stop()


def test_every_parameter_has_a_control_with_its_range(dash):
    specs = field_specs()
    assert set(dash._param_inputs) == {(s.stage, s.name) for s in specs}
    for s in specs:
        h = dash._param_inputs[(s.stage, s.name)]
        assert h.value == s.default
        if hasattr(h, "min") and h.min is not None:
            assert (h.min, h.max) == (s.min, s.max)
        assert (s.unit in h.label) if s.kind is not bool else h.label == s.name  # a checkbox: on/off


def test_a_change_redraws_and_is_timed(dash):
    st = dash.state
    dash._show(st.seek(100))
    before = st.frame.result.n_scan_vectors
    n_lat = len(dash.latencies_ms)
    dash._apply_params(lambda: st.set_param("segmentation", "min_points", 40))
    assert st.frame.result.n_scan_vectors < before
    assert len(dash.latencies_ms) == n_lat + 1 and dash.latencies_ms[-1] > 0
    # the scene node of the scan vectors holds the new vectors
    node = dash.view._handles["/scan/vectors"]
    n_drawn = node.points.shape[0] if node.visible else 0
    assert n_drawn == st.frame.result.n_scan_vectors
    # the control shows the value, and the status line the counts
    assert dash._param_inputs[("segmentation", "min_points")].value == 40
    assert f"{st.frame.result.n_scan_vectors} vectors" in dash.gui_status.content
    dash._apply_params(st.reset_params)
    assert dash._param_inputs[("segmentation", "min_points")].value == 6
    assert st.frame.result.n_scan_vectors == before


def test_set_map_applies_at_once_and_redraws_the_map_layer(dash):
    st = dash.state
    old = st.map
    dash._show(st.seek(50))
    assert st.frame.result.n_matches > 0
    far = VectorMap.from_segments(np.array([[50.0, 50.0, 52.0, 50.0], [52.0, 50.0, 52.0, 52.0]]))
    dash.set_map(far, "test")
    assert st.map is far and st.frame.result.n_matches == 0
    node = dash.view._handles["/map/0/vectors"]
    assert node.points.shape[0] == 2
    dash.set_map(old, "back")
    assert st.frame.result.n_matches > 0


def test_errors_become_notifications_and_the_server_keeps_running(dash, monkeypatch):
    seen = []
    monkeypatch.setattr(dash, "notify", lambda title, body, level="info": seen.append((title, body, level)))
    guarded = dash._guard("Open log")(lambda: dash.open_replay(load_replay("/nope.clf")))
    guarded()
    assert seen and seen[-1][2] == "error" and "does not exist" in seen[-1][1]
    guarded = dash._guard("Parameter")(lambda: dash.state.set_param("matching", "max_angle_rad", 9.0))
    guarded()
    assert "outside" in seen[-1][1]
    assert dash._thread.is_alive()


def test_export_the_run_on_screen(dash, tmp_path):
    out = dash.export_current("from-dashboard")
    deadline = time.monotonic() + 60
    while not (out.is_file() and out.with_suffix(".json").is_file()):
        assert time.monotonic() < deadline, "the export did not finish"
        time.sleep(0.2)
    assert out.with_suffix(".viser").stat().st_size > 10_000
    assert "from-dashboard.html" in (out.parent / "index.html").read_text()


def test_a_simulated_world_file_loads_its_walls_as_the_map(dash):
    from app.sources import MAPS_DIR

    path = MAPS_DIR / "sim-clean.dxf"
    if not path.is_file():
        pytest.skip("maps/sim-clean.dxf is not in this checkout")
    old = dash.state.map
    dash.load_map_file(path)
    vm = dash.state.map
    assert set(vm.layer_names[i] for i in set(vm.layer_ids.tolist())) == {"WALLS"}
    assert len(vm) == len(old)  # the same 60 walls as the built-in clean world
    dash.set_map(old, "back")


def test_the_live_figures_of_serve_measure(dash):
    # `vecloc serve --measure`'s live part: a paced source at 37.5 Hz for 1 s through the dashboard
    from app import measure, sources

    scans = dash.state.replay.scans[:50]
    src = sources.LiveSource("paced 37.5 Hz", lambda: measure._paced(scans, 37.5, 1.0))
    try:
        fig = measure._live_figures(dash, src, 1.5)
    finally:  # the module's trial again (the live run closed itself)
        dash.open_replay(sources.builtin_trial("clean", max_scans=200), use_map=False)
    assert fig["error"] == ""
    assert 30 <= fig["received"] <= 40  # 37.5 scans in 1 s
    assert fig["processed"] + fig["dropped"] >= fig["received"] - 1
    # never a queue: the one place, plus at the start the held first scan (the initial pose's)
    assert fig["backlog_max"] <= 2
