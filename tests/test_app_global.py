"""The dashboard's global localization, without a browser: *Where am I?* on the scan on screen,
adopting a hypothesis (replay and live), replays started with ``init global``, and the statuses
``lost`` / ``global`` (NaN poses) in the scene, the plots, the status line and exports."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import socket
import threading

import numpy as np
import pytest
import viser

from app.commands import _pose
from app.export import _label, export_replay
from app.plots import plot_series
from app.scene import SceneView
from app.scene_geometry import hypothesis_segments
from app.server import global_line, global_markdown, status_markdown
from app.sources import LiveSource, Replay, builtin_trial
from app.state import STATUS_COLORS, STATUS_NAMES, AppState, Frame
from vecloc.errors import VeclocError
from vecloc.globalloc import global_localize
from vecloc.lms200.emulator import FloorSource, RouteParams
from vecloc.localizer import Localizer, Status, run_localizer
from vecloc.scan import Scan

ANGLES = np.linspace(-math.pi / 2, math.pi / 2, 361)
N_BLIND = 4  # scans with no return at the start of the floor replay: no pose can be found from them


@pytest.fixture(scope="module")
def corridor() -> Replay:
    return builtin_trial("corridor", max_scans=200)


@pytest.fixture(scope="module")
def clean() -> Replay:
    return builtin_trial("clean", max_scans=160)


@pytest.fixture(scope="module")
def floor() -> Replay:
    """The emulator's floor scene (no odometry: a bare LMS200), started with global localization;
    the first scans see nothing (no return on any beam)."""
    src = FloorSource(RouteParams())
    scans, truth = [], []
    for k in range(120):
        t = k * 0.02664
        r = src.ranges(k, t, ANGLES) if k >= N_BLIND else np.full(ANGLES.shape, np.inf)
        scans.append(Scan(t, ANGLES, np.where(np.isfinite(r), r, np.nan), max_range_m=8.0))
        truth.append(src.pose(t))
    return Replay("floor", scans, np.array(truth), None, FloorSource.vector_map(), "floor", init_global=True)


def _state(replay: Replay, **kw) -> AppState:
    st = AppState(replay.map, auto_rerun=kw.pop("auto_rerun", False), **kw)
    st.open_replay(replay, play=False)
    return st


def test_where_am_i_finds_the_scan_on_screen_without_a_prior_pose(corridor):
    st = _state(corridor)
    for k in (0, 150):
        st.seek(k)
        gs = st.where_am_i()
        res = gs.result
        assert gs.scan_index == k and gs.t_s == corridor.scans[k].t
        assert res.status.value in ("found", "ambiguous") and res.hypotheses
        scores = [h.score for h in res.hypotheses]
        assert scores == sorted(scores, reverse=True) and 0 < sum(scores) <= 1 + 1e-9
        # the best is the truth (a corridor trial: the pose is fixed by its doors)
        err = gs.errors_m()
        assert err is not None and err[0] < 0.3, err[:3]
        assert abs(math.remainder(res.best.pose[2] - corridor.truth_xyt[k, 2], 2 * math.pi)) < math.radians(5)
        # the same search as the core's, on the same scan with the dashboard's parameters
        ref = global_localize(corridor.map, corridor.scans[k], segmentation=st.params.segmentation)
        np.testing.assert_allclose(res.best.pose, ref.best.pose, atol=1e-9)
        summary = gs.summary()
        assert summary["status"] == res.status.value and summary["n_hypotheses"] == len(res.hypotheses)
        assert summary["search_ms"] > 0 and summary["best_error_m"] == pytest.approx(err[0])
    assert gs.index_s == 0.0  # the pair index is built once per map
    assert st.status()["global"]["scan"] == 150
    # a new map drops the hypotheses (they were of the old one) and the index is built again for it
    serial = st.global_serial
    st.set_map(corridor.map.subset(np.ones(len(corridor.map), bool)))
    assert st.global_search is None and st.global_serial == serial + 1
    assert st.where_am_i().index_s > 0


def test_adopting_a_hypothesis_restarts_the_replay_there_and_the_rerun_agrees(clean):
    """The clean world is symmetric: the search at scan 60 offers a wrong twin; adopting it moves
    the run there from scan 60 on (the scans before keep theirs), adopting the truth brings it back."""
    st = _state(clean, auto_rerun=True)
    assert st.wait_rerun(60)
    k, n = 60, len(clean)
    before = st.track.pose[:k].copy()
    st.seek(k)
    gs = st.where_am_i()
    err = gs.errors_m()
    wrong = int(np.argmax(err))
    assert err[wrong] > 1.0
    frame = st.adopt_hypothesis(wrong)
    hyp = gs.result.hypotheses[wrong]
    assert frame.index == k and np.hypot(*(frame.result.pose[:2] - hyp.pose[:2])) < 0.05
    # what the core does: the localizer up to scan k-1, a new one at the hypothesis from k on
    loc = Localizer(clean.map, st.params, init_pose=clean.start_pose)
    ref = [loc.step(s).pose for s in clean.scans[:k]]
    loc = Localizer(clean.map, st.params, init_pose=hyp.pose, init_cov=hyp.cov)
    ref = np.array(ref + [loc.step(s).pose for s in clean.scans[k:]])
    st.seek(n - 1)
    np.testing.assert_allclose(st.track.pose[k:n], ref[k:], atol=1e-12)
    np.testing.assert_allclose(st.track.pose[:k], before, atol=1e-12)
    assert st.wait_rerun(60)  # the re-run restarts at the adopted pose too
    assert (st.track.version == st.version).all()
    np.testing.assert_allclose(st.track.pose, ref, atol=1e-12)
    assert np.hypot(*(st.track.pose[n - 1, :2] - clean.truth_xyt[n - 1, :2])) > 1.0  # it follows the twin
    # adopting the hypothesis nearest the truth brings the run back onto it
    best = int(np.argmin(err))
    st.adopt_hypothesis(best)
    st.seek(n - 1)
    e = np.hypot(*(st.track.pose[k:n, :2] - clean.truth_xyt[k:n, :2]).T)
    assert e.max() < 0.05
    st.close()


def test_adopt_and_clear_refuse_what_is_not_there(clean):
    st = _state(clean)
    with pytest.raises(VeclocError, match="Where am I"):
        st.adopt_hypothesis(0)
    gs = st.where_am_i()
    with pytest.raises(VeclocError, match="no hypothesis"):
        st.adopt_hypothesis(len(gs.result.hypotheses))
    st.clear_global()
    assert st.global_search is None and "global" not in st.status()
    with pytest.raises(VeclocError):
        st.adopt_hypothesis(0)


def test_a_replay_started_with_global_localization_is_the_cores_run(floor):
    st = _state(floor)
    first = st.frame.result
    assert first.status is Status.GLOBAL and not np.isfinite(first.pose).any()
    assert st.status()["pose_known"] is False
    assert "pose unknown" in status_markdown(st.status(), math.nan, [])
    frame = st.seek(len(floor) - 1)
    ref = run_localizer(floor.map, floor.scans, st.params, init_pose="global")
    np.testing.assert_allclose(st.track.pose[: len(floor)], np.array([r.pose for r in ref]), atol=1e-12)
    statuses = [STATUS_NAMES[c] for c in st.track.status[: len(floor)]]
    assert statuses[:N_BLIND] == ["global"] * N_BLIND and "global" not in statuses[N_BLIND:]
    e = np.hypot(*(st.track.pose[N_BLIND:, :2] - floor.truth_xyt[N_BLIND:, :2]).T)
    assert e.max() < 0.02  # found at the first scan that sees the room, then tracked without odometry
    assert np.isfinite(frame.result.pose).all()
    # scrubbing back onto a row with no pose shows it as it was (nothing to re-process it from)
    back = st.seek(1)
    assert back.result.status is Status.GLOBAL and not np.isfinite(back.result.pose).any()
    assert st.trajectories()["estimated"].shape == (len(floor) - N_BLIND, 2)
    # a parameter change on that row re-extracts the scan and keeps the status
    assert st.set_param("segmentation", "min_points", 8).result.status is Status.GLOBAL
    # plots: NaN bounds while there is no pose, the status rows count each status
    series = plot_series(st.plot_data())
    rows = series["status"]
    assert len(rows) == 1 + len(STATUS_NAMES)
    g = STATUS_NAMES.index("global")
    assert np.count_nonzero(np.isfinite(rows[1 + g])) == N_BLIND
    assert np.isnan(series["sigma_x"][2][:N_BLIND]).all() and np.isfinite(series["sigma_x"][2][N_BLIND:]).all()


def test_the_rerun_of_a_global_start_matches_the_core(floor):
    st = _state(floor, auto_rerun=True)
    assert st.wait_rerun(60)
    ref = run_localizer(floor.map, floor.scans, st.params, init_pose="global")
    np.testing.assert_allclose(st.track.pose, np.array([r.pose for r in ref]), atol=1e-12)


def test_live_with_global_localization_then_where_am_i_and_adopt(floor):
    taken = threading.Semaphore(0)

    def paced():
        for s in floor.scans:
            yield s
            taken.acquire(timeout=5.0)

    st = AppState(floor.map, auto_rerun=False)
    st.open_live(LiveSource("floor", paced), init_pose="global")
    poses, statuses = [], []
    for _ in range(40):
        assert st.tick(wait_s=5.0)
        taken.release()
        poses.append(st.frame.result.pose)
        statuses.append(str(st.frame.result.status))
    assert statuses[:N_BLIND] == ["global"] * N_BLIND and statuses[N_BLIND] == "ok"
    e = np.hypot(*(np.array(poses[N_BLIND:])[:, :2] - floor.truth_xyt[N_BLIND:40, :2]).T)
    assert e.max() < 0.02
    # Where am I? on the live scan, then adopt its best: the live localizer starts there
    gs = st.where_am_i()
    assert gs.live and gs.scan_index == 39 and gs.result.best is not None
    st.adopt_hypothesis(0)
    assert st.tick(wait_s=5.0)
    taken.release()
    assert np.hypot(*(st.frame.result.pose[:2] - floor.truth_xyt[40, :2])) < 0.02
    # restart from nothing: the next scan is global localization again (found at once here)
    st.reset_live("global")
    assert st.tick(wait_s=5.0)
    taken.release()
    assert "global localization" in st.frame.result.reason
    st.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def view():
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    yield SceneView(server)
    server.stop()


def test_the_scene_draws_no_pose_and_lost_without_crashing(view, floor, clean):
    st = _state(floor)
    view.draw_map(floor.map)
    view.draw_frame(st.frame, floor.map)  # status global, NaN pose
    assert not view._handles["/scan/points"].visible
    assert not view._handles["/pose/ellipse"].visible and not view._handles["/scan/candidate"].visible
    robot = view._handles["/robot"]
    assert robot.visible and np.isfinite(robot.points).all()  # only the truth's outline
    view.follow(type("C", (), {"camera": None})(), st.frame.result.pose)  # no pose: the camera stays
    # a lost scan: drawn at its pose in the lost colour
    st2 = _state(clean)
    f = st2.frame
    lost = dataclasses.replace(f.result, status=Status.LOST)
    view.draw_frame(Frame(f.index, f.n_scans, f.scan, lost, f.truth_xyt, f.serial + 1), clean.map)
    colors = view._handles["/robot"].colors.reshape(-1, 3)
    assert (colors == STATUS_COLORS["lost"]).all(axis=1).any()
    assert view._handles["/scan/points"].visible


def test_the_scene_draws_each_hypothesis_with_its_label_and_clears_them(view, clean):
    st = _state(clean)
    gs = st.where_am_i()
    n = len(gs.result.hypotheses)
    view.draw_hypotheses(gs, selected=1)
    assert view.hypotheses_drawn == n and len(view._labels) == n
    assert view._labels[0].text.startswith(f"#1 {gs.result.hypotheses[0].score:.2f}")
    segs = hypothesis_segments(gs.result.hypotheses)
    assert all(len(s) > 4 for s in segs)  # an outline and an ellipse each
    best = view._handles["/global/best"]
    assert best.points.shape[0] == len(segs[0]) + len(segs[1])  # the best and the selected, thick
    assert view._handles["/global/others"].points.shape[0] == sum(len(s) for s in segs[2:]) or n <= 2
    # each ellipse is the 3-sigma one: the hypothesis' position lies inside, at its centre
    h = gs.result.hypotheses[0]
    ell = segs[0][4:, 0]
    np.testing.assert_allclose(ell.mean(axis=0), h.pose[:2], atol=0.02)
    view.set_visible("hypotheses", False)
    assert not any(lab.visible for lab in view._labels)
    view.set_visible("hypotheses", True)
    view.draw_hypotheses(None)
    assert view.hypotheses_drawn == 0 and view._labels == []
    assert not view._handles["/global/best"].visible


def test_status_line_and_table_say_what_the_search_found(clean):
    st = _state(clean)
    gs = st.where_am_i()
    line = global_line(gs.summary())
    assert f"ambiguous** with {len(gs.result.hypotheses)} hypotheses" in line or "**found**" in line
    assert re.search(r"search \d+ ms", line)
    assert "from the truth" in line
    table = global_markdown(gs)
    assert table.count("\n| ") == min(len(gs.result.hypotheses), 10) + 1
    assert "press *Where am I?*" in global_markdown(None)
    text = status_markdown(st.status(), 1.0, [1.0])
    assert "**Where am I?** (scan 1)" in text
    found = dict(gs.summary(), status="found", n_hypotheses=1)
    assert "**found** (1 hypothesis)" in global_line(found)
    none = dict(status="none", n_hypotheses=0, scan=3, reason="no vectors in the scan", search_ms=4.0)
    assert global_line(none) == "**Where am I?** (scan 4): **none** (no vectors in the scan); search 4 ms"


def test_export_of_a_global_start_labels_the_search_and_records_it(floor, tmp_path):
    res = export_replay(floor, floor.map, None, tmp_path / "glob.html", every=10)
    meta = json.loads(res.meta_path.read_text())
    assert meta["init"] == "global" and meta["scans"] == len(floor) and res.n_frames == 13  # every 10th and the last
    st = _state(floor)
    text = _label(st.frame, "floor", 0.0)
    assert "global" in text and "no pose yet" in text and "error" not in text
    found = _label(st.seek(N_BLIND), "floor", 0.0)
    assert "no pose yet" not in found and re.search(r"error 0\.0\d\d m", found)


def test_init_global_on_the_command_line():
    assert _pose("global") == "global" and _pose("GLOBAL") == "global"
    assert _pose("1,2,-0.5") == (1.0, 2.0, -0.5)
    with pytest.raises(Exception, match="or 'global'"):
        _pose("somewhere")


def test_the_first_scan_after_connecting_is_held_for_the_initial_pose():
    """The initial pose is the sensor's at the first scan after connecting: a busy consumer still
    gets that one first, then the newest (the ones between are dropped as stale)."""
    from app.sources import LatestSlot

    slot = LatestSlot()
    slot.put("before")  # arrived before the connection: replaced as usual
    slot.hold_next()
    for item in ("first", "a", "b", "newest"):
        slot.put(item)
    assert slot.backlog == 2
    assert [slot.take(), slot.take(), slot.take()] == ["first", "newest", None]
    assert (slot.put_count, slot.taken, slot.dropped) == (5, 2, 3)
