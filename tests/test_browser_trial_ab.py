"""A/B tuning in headless Chromium (issue 15): set B is copied from the set in force, one value is
changed in its text box, both sets run over the open replay in a background thread, and the page
shows both trajectories in the scene, both error curves, and a table of the differences; *Keep B*
applies B to the localizer. A refused set B is refused with a notification and runs nothing.

One dashboard for the module: the corridor trial (300 scans, ground truth), paused, its re-run done.
Screenshot docs/img/ab-comparison.png when VECLOC_SCREENSHOTS=1."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import open_dashboard
from test_browser_trial_bugs import _box, _client, _status, _wait
from test_browser_trial_tools import _shot

from app.measure import CHROMIUM
from app.server import Dashboard, DashboardConfig
from app.track import STATUS_NAMES

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
    pytest.mark.timeout(120),
]

N = 300


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    d = Dashboard(DashboardConfig(port=0, trial="corridor", max_scans=N, paused=True, workspace=str(ws)))
    d.start()
    d.state.wait_rerun(60)
    yield d
    d.stop()


@pytest.fixture(scope="module")
def page(dash, browser):
    p, errors = open_dashboard(browser, f"http://127.0.0.1:{dash.server.get_port()}/", height=1000)
    _status(p)
    p.get_by_role("tab", name="Tuning").click()
    p.get_by_text("A/B comparison", exact=True).first.click()  # its folder opens
    yield p
    assert errors == [], errors
    p.close()


def _row(page, label: str) -> list[str]:
    """The cells after ``label`` in the A/B table on the page."""
    cell = page.locator("td", has_text=label).first
    cells = cell.locator("xpath=ancestor::tr[1]/td")
    return [c.strip() for c in cells.all_inner_texts()[1:]]


def test_ab_runs_both_sets_and_keeps_b(dash, page):
    st, ab = dash.state, dash.panels["tuning"].ab
    box = page.locator("textarea").first
    page.get_by_role("button", name="Copy current to B").click()
    _wait("set A copied to B", lambda: '"min_matches": 2' in box.input_value(), 10, page)
    b = json.loads(box.input_value())
    assert b == st.params.to_dict()
    b["estimation"]["min_matches"] = 50  # no scan has 50 pairs: B never corrects, it drifts with odometry
    box.fill(json.dumps(b))
    box.blur()
    _wait("the edited B at the server", lambda: '"min_matches": 50' in ab.gui_ab_text.value, 10, page)
    page.get_by_role("button", name="Run A/B").click()
    _wait("the A/B table", lambda: page.locator("td", has_text="estimation.min_matches").count() > 0, 30, page)
    r = ab.shown
    assert r is not None and r.done and r.error == ""

    # A is the set in force: its run is the dashboard's own re-run, row for row
    np.testing.assert_array_equal(r.a.track.pose[:N], st.track.pose[:N])
    assert r.b.params.estimation.min_matches == 50 and r.a.params == st.params
    truth = st.replay.truth_xyt
    err_b = np.hypot(*(r.b.track.pose[:N, :2] - truth[:, :2]).T)
    err_a = np.hypot(*(r.a.track.pose[:N, :2] - truth[:, :2]).T)
    assert err_b.mean() > 3 * err_a.mean()  # B never corrects: odometry drift, A stays on the walls

    # the table: the one parameter that differs, then the figures of each run as computed here
    assert _row(page, "estimation.min_matches")[:2] == ["2", "50"]
    assert page.locator("td", has_text=re.compile(r"^segmentation\.")).count() == 0
    pos = _row(page, "mean position error [mm]")
    assert [float(v) for v in pos] == pytest.approx(
        [1e3 * err_a.mean(), 1e3 * err_b.mean(), 1e3 * (err_b.mean() - err_a.mean())], abs=0.06
    )
    lost = _row(page, "scans lost")
    assert int(lost[0]) == int(np.sum(r.a.track.status[:N] == STATUS_NAMES.index("lost"))) and int(lost[1]) >= 0
    ms = [float(v) for v in _row(page, "time per scan [ms] (median)")[:2]]
    assert all(0 < v < 50 for v in ms)
    inside = [float(v) for v in _row(page, "inside 3 sigma [%]")[:2]]
    assert all(0 <= v <= 100 for v in inside)

    # the scene: both trajectories, in their own colours, one segment per step of each run
    ha, hb = dash.view._handles["/ab/ab_a"], dash.view._handles["/ab/ab_b"]
    assert ha.visible and hb.visible and ha.points.shape[0] == N - 1 == hb.points.shape[0]
    assert not np.array_equal(ha.colors[0, 0], hb.colors[0, 0])
    np.testing.assert_allclose(hb.points[:, 0, :2], r.b.track.pose[: N - 1, :2], atol=1e-5)
    # both error curves, on the page too
    t, ea, eb = ab.gui_ab_plot.data
    assert ab.gui_ab_plot.visible and len(t) == N
    np.testing.assert_allclose(eb, err_b)
    np.testing.assert_allclose(ea, err_a)
    _wait("the A/B plot on the page", lambda: page.get_by_text("A/B: position error to ground truth [m]").count(), 10)
    if os.environ.get("VECLOC_SCREENSHOTS") == "1":  # the whole run on the whole map, the table beside it
        dash.follow = False
        dash.show(st.seek(N - 1))
        xy = np.vstack([r.a.xy(), r.b.xy()])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        dash.view.fit_camera(_client(dash), around_xy=0.5 * (lo + hi), span_m=float(max(hi - lo)) + 3.0)
        page.locator("td", has_text="scans lost").first.evaluate("e => e.scrollIntoView({block: 'center'})")
        _shot(page, "ab-comparison")
        dash.follow = True

    page.get_by_role("button", name="Keep B").click()
    _wait("B in force", lambda: st.params.estimation.min_matches == 50, 10, page)
    _wait("the slider showing B", lambda: _box(page, "min_matches [pairs]").input_value() == "50", 10, page)
    _wait("B kept, said on the page", lambda: page.get_by_text("B kept").count() > 0, 10, page)
    assert st.params == r.b.params


def test_a_refused_set_b_runs_nothing(dash, page):
    ab = dash.panels["tuning"].ab
    before = ab.run
    box = page.locator("textarea").first
    box.fill('{"segmentation": {"max_gap_m": 3}}')  # range 0.01-2.0 m
    box.blur()
    _wait("the edited B at the server", lambda: "max_gap_m" in ab.gui_ab_text.value, 10, page)
    page.get_by_role("button", name="Run A/B").click()
    note = page.locator(".mantine-Notification-root", has_text="max_gap_m")
    _wait("the refusal notification", lambda: note.count() > 0, 10, page)
    assert ab.run is before  # nothing started


# -- a log opened in the browser, scored as `vecloc eval` scores it (Eval tab) -------------------
NLOG = 240
REL_STEP = 10  # scans between the two ends of a relation


@pytest.fixture(scope="module")
def logged_run(dash):
    """A simulated corridor run (another seed than the trial on screen) written into the workspace
    as a CARMEN log, its truth as a t,x,y,theta CSV and relations built from that truth."""
    from app.sources import _corridor_world
    from vecloc.sim.output import write_carmen, write_truth_csv
    from vecloc.sim.simulate import SimConfig, simulate_run

    ws = dash.workspace.root
    run = simulate_run(_corridor_world(0.3)[0], SimConfig(speed_mps=0.3, seed=3), max_scans=NLOG)
    write_carmen(run, ws / "run.clf")
    write_truth_csv(run, ws / "truth.csv")
    t, xyt = np.asarray(run.times_s), np.asarray(run.truth_xyt)
    k1 = np.arange(0, NLOG - REL_STEP, 3)
    k2 = k1 + REL_STEP
    d_true = _delta(xyt[k1], xyt[k2])
    lines = [f"{t[a]:.6f} {t[b]:.6f} {d[0]:.6f} {d[1]:.6f} 0 0 0 {d[2]:.6f}" for a, b, d in zip(k1, k2, d_true)]
    (ws / "run.relations").write_text("\n".join(lines) + "\n")
    return t, xyt, k1, k2, d_true


def _delta(a, b):
    """Poses b in the frames of poses a (x, y, theta rows)."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, b[:, 2] - a[:, 2]])


def _table_value(text: str, label: str) -> str:
    line = next(ln for ln in text.splitlines() if ln.startswith(label))
    return line[len(label) :].strip()


def test_a_log_opened_in_the_browser_shows_its_eval_figures(dash, page, logged_run):
    t, xyt, k1, k2, d_true = logged_run
    st = dash.state
    dash.apply_params(st.reset_params)  # the default set (an A/B test above may have kept another)
    page.get_by_role("tab", name="Run").click()
    _box(page, "Log file").fill("run.clf")
    _wait("the typed log path", lambda: dash.panels["sources"].gui_log_path.value == "run.clf", 10, page)
    page.get_by_role("button", name="Open log").click()
    _wait("the log open", lambda: st.replay is not None and st.replay.name == "run.clf", 20, page)
    assert st.n_scans == NLOG
    _wait("the whole log computed", lambda: st.wait_rerun(0.05) and st.track.n_computed() == NLOG, 60, page)

    page.get_by_role("tab", name="Eval").click()
    for label, text in (("Relations file", "run.relations"), ("Truth file", "truth.csv")):
        _box(page, label).fill(text)
    ev_panel = dash.panels["eval"]
    typed = lambda: (ev_panel.gui_eval_relations.value, ev_panel.gui_eval_truth.value)  # noqa: E731
    _wait("the typed files", lambda: typed() == ("run.relations", "truth.csv"), 10, page)
    page.get_by_role("button", name="Evaluate").click()
    table = page.locator("pre").filter(has_text="relations used / skipped")
    _wait("the eval table", lambda: table.count() > 0, 20, page)
    text = table.first.inner_text()

    pose = st.track.pose[:NLOG]
    assert _table_value(text, "poses") == str(NLOG)
    assert _table_value(text, "relations used / skipped") == f"{len(k1)} / 0"
    # relation error |t_true - t_est| of each relation, from the poses the dashboard computed
    rel = np.hypot(*(d_true[:, :2] - _delta(pose[k1], pose[k2])[:, :2]).T)
    mean, std = _table_value(text, "relation trans. error [m] mean (std)").replace("(", " ").replace(")", " ").split()
    assert float(mean) == pytest.approx(rel.mean(), abs=6e-5) and float(std) == pytest.approx(rel.std(), abs=6e-5)
    pos = np.hypot(*(pose[:, :2] - xyt[:, :2]).T)
    assert _table_value(text, "truth samples matched / unmatched") == f"{NLOG} / 0"
    m, med = _table_value(text, "position error mean / median [m]").split(" / ")
    assert float(m) == pytest.approx(pos.mean(), abs=6e-5) and float(med) == pytest.approx(np.median(pos), abs=6e-5)
    assert pos.mean() < 0.02  # localized on the map: about a centimetre from the truth
    assert "against truth.csv" in page.get_by_text("scans scored").first.inner_text()
    # the plots: one point per relation (at its end time), one per truth sample
    tr_, er = ev_panel.gui_eval_rel_plot.data
    assert ev_panel.gui_eval_rel_plot.visible and len(tr_) == len(k1)
    np.testing.assert_allclose(np.sort(er), np.sort(rel), atol=1e-9)
    ta, ea = ev_panel.gui_eval_abs_plot.data
    np.testing.assert_allclose(ta, t - t[0], atol=1e-9)
    np.testing.assert_allclose(ea, pos, atol=1e-9)
    _wait("the plots on the page", lambda: page.get_by_text("Relation error at each relation's end [m]").count(), 10)

    # a path outside the workspace is refused (a notification), the figures stay
    before = ev_panel.result
    _box(page, "Relations file").fill("../../etc/passwd")
    _wait("the typed path", lambda: ev_panel.gui_eval_relations.value == "../../etc/passwd", 10, page)
    page.get_by_role("button", name="Evaluate").click()
    note = page.locator(".mantine-Notification-root", has_text="relations file")
    _wait("the refusal", lambda: note.count() > 0, 10, page)
    assert "only files inside the workspace" in note.first.inner_text()
    assert ev_panel.result is before


# -- a slice of a real log (MIT CSAIL, ../shared/data) on its map, started at a typed pose --------
NREAL = 400


@pytest.mark.realdata
def test_a_real_log_slice_on_its_map_shows_its_eval_figures(dash, page, shared_data):
    """The first 400 scans of mit-csail.clf on real/mit-csail/map.dxf, started at init.txt typed
    into the 2D Pose Estimate box; scored against mit-csail.relations and the keyframes."""
    ws, real = dash.workspace.root, shared_data / "real" / "mit-csail"
    keep, n = [], 0
    for ln in (shared_data / "carmen" / "mit-csail.clf").read_text().splitlines(keepends=True):
        n += ln.startswith("FLASER")
        if n > NREAL:
            break
        keep.append(ln)
    (ws / "csail-slice.clf").write_text("".join(keep))  # a slice in the test's own workspace
    for src, name in ((real / "map.dxf", "csail-map.dxf"), (real / "keyframes.csv", "csail-keyframes.csv")):
        (ws / name).write_bytes(src.read_bytes())
    (ws / "csail.relations").write_bytes((shared_data / "carmen" / "mit-csail.relations").read_bytes())
    x, y, th = (float(v) for v in (real / "init.txt").read_text().split(","))
    st, src = dash.state, dash.panels["sources"]
    dash.apply_params(st.reset_params)

    page.get_by_role("tab", name="Run").click()
    for label, text, handle in (
        ("Map file", "csail-map.dxf", src.gui_map_path),
        ("Log file", "csail-slice.clf", src.gui_log_path),
    ):
        _box(page, label).fill(text)
        _wait(f"the typed {label}", lambda h=handle, t=text: h.value == t, 10, page)
    page.get_by_role("button", name="Load map", exact=True).click()
    _wait("the real map", lambda: len(st.map) == 299, 20, page)
    page.get_by_role("button", name="Open log").click()
    _wait("the slice open", lambda: st.replay is not None and st.replay.name == "csail-slice.clf", 20, page)
    ev_panel = dash.panels["eval"]
    _wait("the last log's figures gone", lambda: ev_panel.result is None, 10, page)  # its files are not this log's
    run = dash.panels["run"]
    _box(page, "Pose (x m, y m, heading deg)").fill(f"{x}, {y}, {np.degrees(th)}")
    _wait("the typed pose", lambda: run.gui_pose.value.startswith(str(x)), 10, page)
    page.get_by_role("button", name="Set pose", exact=True).click()
    _wait("the start pose", lambda: abs(st.track.pose[0, 0] - x) < 0.2 and st.index == 0, 10, page)
    _wait("the slice computed", lambda: st.wait_rerun(0.05) and st.track.n_computed() == NREAL, 60, page)

    page.get_by_role("tab", name="Eval").click()
    for label, text in (("Relations file", "csail.relations"), ("Truth file", "csail-keyframes.csv")):
        _box(page, label).fill(text)
    typed = lambda: (ev_panel.gui_eval_relations.value, ev_panel.gui_eval_truth.value)  # noqa: E731
    _wait("the typed files", lambda: typed() == ("csail.relations", "csail-keyframes.csv"), 10, page)
    page.get_by_role("button", name="Evaluate").click()
    _wait("the eval", lambda: page.get_by_text("against csail-keyframes.csv").count() > 0, 20, page)
    table = page.locator("pre").filter(has_text="csail-slice.clf")
    _wait("the eval table on the page", lambda: table.count() > 0, 20, page)
    text = table.first.inner_text()

    # the relations and keyframes whose times are scans of the slice (within 5 us, README) are used
    t = st.replay.times_s
    rel = np.loadtxt(ws / "csail.relations")
    kf = np.loadtxt(ws / "csail-keyframes.csv", delimiter=",", skiprows=1)
    inside = lambda ts: np.abs(ts[:, None] - t[None, :]).min(axis=1) < 1e-3  # noqa: E731
    n_rel = int((inside(rel[:, 0]) & inside(rel[:, 1])).sum())
    n_kf = int(inside(kf[:, 0]).sum())
    assert n_rel > 100 and n_kf > 30
    assert _table_value(text, "relations used / skipped") == f"{n_rel} / {len(rel) - n_rel}"
    assert _table_value(text, "truth samples matched / unmatched") == f"{n_kf} / {len(kf) - n_kf}"
    r_mean = float(_table_value(text, "relation trans. error [m] mean (std)").split()[0])
    p_median = float(_table_value(text, "position error mean / median [m]").split(" / ")[1])
    ev = ev_panel.result.evaluation
    assert r_mean == pytest.approx(ev.relations.trans_error_m.mean(), abs=6e-5)
    assert p_median == pytest.approx(np.median(ev.absolute.position_error_m), abs=6e-5)
    assert r_mean < 0.1 and p_median < 0.1  # localized in the real building: centimetres
