"""The dashboard's state logic, without a browser: replay clock, re-processing, re-runs, live slot."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from app.plots import decimate, plot_series
from app.server import status_markdown
from app.sources import LatestSlot, LiveSource, Replay, builtin_trial, odometry_in_map
from app.state import AppState
from vecloc.errors import ParameterError
from vecloc.localizer import run_localizer
from vecloc.logs import read_scans
from vecloc.params import LocalizerParams
from vecloc.vmap import VectorMap


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def trial() -> Replay:
    return builtin_trial("clean", max_scans=400)


@pytest.fixture(scope="module")
def reference(trial):
    return run_localizer(trial.map, trial.scans, init_pose=trial.start_pose)


def make_state(trial, **kw) -> tuple[AppState, FakeClock]:
    clock = FakeClock()
    st = AppState(trial.map, clock=clock, auto_rerun=kw.pop("auto_rerun", False), **kw)
    st.open_replay(trial)
    return st, clock


def test_replay_follows_the_clock_at_ten_times_real_time(trial, reference):
    st, clock = make_state(trial)
    st.tick_budget_s = float("inf")  # the computation never holds the clock back (a fake clock, a slow machine)
    st.set_speed(10.0)
    st.tick()  # starts the clock
    for _ in range(30):  # one second of wall time at 30 frames/s
        clock.t += 1 / 30
        assert st.tick()
    times = trial.times_s
    expected = int(np.searchsorted(times, times[0] + 10.0, side="right")) - 1
    assert abs(st.index - expected) <= 1
    assert st.replay_factor == pytest.approx(10.0, rel=0.05)
    # every scan on the way was processed, exactly as the core's localizer does it
    k = st.index
    poses = np.array([r.pose for r in reference[: k + 1]])
    np.testing.assert_allclose(st.track.pose[: k + 1], poses, atol=1e-12)
    assert st.frame.result.n_scan_vectors == reference[k].n_scan_vectors


def test_the_clock_waits_when_the_computation_cannot_keep_up(trial):
    st, clock = make_state(trial)
    st.tick_budget_s = 0.0  # one scan per tick at most
    st.set_speed(100.0)
    st.tick()
    clock.t += 1.0
    st.tick()
    assert st.index == 1  # one scan computed, not 100 s of log skipped
    assert st._t_log == pytest.approx(trial.times_s[1])


def test_a_parameter_change_reprocesses_the_scan_on_screen(trial, reference):
    st, _ = make_state(trial)
    st.seek(120)
    before = st.frame.result
    assert before.n_scan_vectors >= 4 and before.n_matches >= 3
    version = st.version
    frame = st.set_param("segmentation", "min_points", 60)
    assert frame.index == 120
    assert st.version == version + 1
    assert frame.result.n_scan_vectors < before.n_scan_vectors
    # the same prediction was used: only the parameters differ
    np.testing.assert_array_equal(frame.result.predicted_pose, before.predicted_pose)
    frame = st.set_param("segmentation", "min_points", 6)
    assert frame.result.n_scan_vectors == before.n_scan_vectors
    st.set_param("matching", "gate_sigma", 0.0)  # fixed gates, not widened by the uncertainty
    frame = st.set_param("matching", "max_distance_m", 0.001)
    assert frame.result.n_matches < before.n_matches
    st.reset_params()
    assert st.params == LocalizerParams()
    assert st.frame.result.n_matches == before.n_matches


def test_an_out_of_range_value_is_refused_and_nothing_changes(trial):
    st, _ = make_state(trial)
    params, version = st.params, st.version
    with pytest.raises(ParameterError, match="outside"):
        st.set_param("segmentation", "max_gap_m", 99.0)
    assert st.params is params and st.version == version


def test_background_rerun_matches_the_core_with_the_new_parameters(trial):
    st, _ = make_state(trial, auto_rerun=True)
    st.seek(50)
    st.set_param("matching", "max_angle_rad", 0.1)
    assert st.wait_rerun(30.0)
    new = st.params
    ref = run_localizer(trial.map, trial.scans, new, init_pose=trial.start_pose)
    assert (st.track.version == st.version).all()
    np.testing.assert_allclose(st.track.pose, np.array([r.pose for r in ref]), atol=1e-12)
    assert st.rerun_progress == 1.0
    # the scan on screen was redrawn from the new run
    assert st.frame.index == 50
    np.testing.assert_allclose(st.frame.result.pose, ref[50].pose, atol=1e-12)


def test_a_rerun_waits_for_its_gate_and_a_cancelled_one_never_runs(trial):
    # `vecloc serve` holds re-runs until the first browser has its first frame
    st, _ = make_state(trial, auto_rerun=True)
    assert st.wait_rerun(30.0)
    st.rerun_gate.clear()
    st.set_param("matching", "max_angle_rad", 0.1)
    assert not st.wait_rerun(0.5) and st.rerunning
    assert not (st.track.version == st.version).all()  # the old run is still on screen
    first = st._bg_thread
    st.set_param("matching", "max_angle_rad", 0.12)  # cancels the held one
    first.join(2.0)
    assert not first.is_alive()
    st.rerun_gate.set()
    assert st.wait_rerun(30.0)
    assert (st.track.version == st.version).all() and st.rerun_progress == 1.0


def test_a_new_change_restarts_the_rerun_instead_of_queueing_it(trial):
    st, _ = make_state(trial, auto_rerun=True)
    first = st._bg_thread
    st.set_param("segmentation", "min_points", 8)
    second = st._bg_thread
    assert second is not first
    assert st.wait_rerun(30.0)
    assert st.params.segmentation.min_points == 8
    assert (st.track.version == st.version).all()


def test_seek_shows_the_same_result_as_the_run(trial, reference):
    st, _ = make_state(trial, auto_rerun=True)
    assert st.wait_rerun(30.0)
    for k in (399, 7, 250):
        frame = st.seek(k)
        assert frame.index == k
        np.testing.assert_allclose(frame.result.pose, reference[k].pose, atol=1e-12)
        assert frame.result.n_matches == reference[k].n_matches
    assert st.seek(10_000).index == len(trial) - 1
    assert st.step(-1).index == len(trial) - 2 and not st.playing


def test_seek_beyond_what_was_computed_runs_the_chain(trial, reference):
    st, _ = make_state(trial)
    frame = st.seek(300)
    np.testing.assert_allclose(frame.result.pose, reference[300].pose, atol=1e-12)
    assert st.track.n_computed() == 301


def test_replay_loops_or_stops_at_the_end(trial):
    st, clock = make_state(trial)
    st.seek(len(trial) - 1)
    st.play()
    st.tick()
    clock.t += 0.1
    assert st.tick() and st.index == 0
    st.loop = False
    st.seek(len(trial) - 1)
    st.play()
    st.tick()
    clock.t += 0.1
    assert not st.tick() and not st.playing


def test_switching_the_map_reprocesses_at_once(trial):
    st, _ = make_state(trial)
    st.seek(100)
    assert st.frame.result.n_matches > 0
    far = VectorMap.from_segments(np.array([[100.0, 100.0, 101.0, 100.0]]))
    frame = st.set_map(far)
    assert frame.result.n_matches == 0 and frame.result.reason


def test_parameter_files_round_trip(trial, tmp_path):
    st, _ = make_state(trial)
    st.set_param("estimation", "min_matches", 4)
    path = st.save_params_file(tmp_path / "p.json")
    st.reset_params()
    assert st.params.estimation.min_matches == 2
    st.load_params_file(path)
    assert st.params.estimation.min_matches == 4
    with pytest.raises(ParameterError, match="exists"):
        st.save_params_file(path)


def test_plots_have_ground_truth_errors_and_bounds(trial):
    st, _ = make_state(trial, auto_rerun=True)
    assert st.wait_rerun(30.0)
    data = st.plot_data()
    assert len(data["t_s"]) == len(trial)
    err = data["error"]
    assert np.abs(err[:, :2]).max() < 0.1  # the clean world is tracked to centimetres
    # the 3-sigma bounds contain the error for almost every scan (paper Fig. 14)
    inside = np.abs(err) <= data["sigma3"]
    assert inside.mean() > 0.9
    series = plot_series(data, max_points=100)
    assert len(series["timings"][0]) <= 100
    # decimation keeps the slowest scan of each bin
    assert series["timings"][4].max() == pytest.approx(np.nanmax(data["timings_ms"][:, 3]))
    assert len(decimate(10, 100)) == 10


def test_status_line_shows_counts_and_latency(trial):
    st, _ = make_state(trial)
    st.seek(30)
    text = status_markdown(st.status(), 3.5, [3.5, 7.0])
    r = st.frame.result
    assert f"{r.n_scan_vectors} vectors" in text and f"{r.n_matches} matches" in text
    assert "scan 31 / 400" in text and "3.5 ms" in text and "error" in text


def test_the_health_line_says_what_share_of_a_view_the_scan_counted_for(trial, reference):
    from app.status import health_html

    st, _ = make_state(trial)
    st.seek(30)
    share = reference[30].view_share
    assert 0 < share < 1  # 8 mm a scan: a quarter of a view
    assert st.frame.result.view_share == share and st.status()["view_share"] == share
    assert f"counted as {share:.2f} of a view" in health_html(st.status())
    whole = dict(st.status(), view_share=1.0)
    assert "of a view" not in health_html(whole)


def test_odometry_is_moved_to_the_start_pose(trial):
    odom = odometry_in_map(trial.scans, (1.0, 2.0, np.pi / 2))
    np.testing.assert_allclose(odom[0], (1.0, 2.0, np.pi / 2), atol=1e-12)
    # the robot drives east in the odometry frame, so north from a start pose facing north
    assert odom[-1, 1] > odom[0, 1] + 1.0 and abs(odom[-1, 0] - 1.0) < 0.5


# -- live ------------------------------------------------------------------------------------------
def test_latest_slot_keeps_only_the_newest():
    slot = LatestSlot()
    for i in range(10):
        slot.put(i)
    assert slot.backlog == 1
    assert slot.take() == 9
    assert slot.take() is None
    assert (slot.put_count, slot.taken, slot.dropped) == (10, 1, 9)


def test_live_drops_stale_frames_instead_of_queueing(trial):
    """A source much faster than the consumer: the localizer always gets the newest scan."""
    n = len(trial)
    gate = threading.Event()

    def fast():
        yield from trial.scans
        gate.set()

    st = AppState(trial.map, auto_rerun=False)
    src = LiveSource("fake", fast)
    src.start()
    gate.wait(10.0)  # the whole burst arrived before the consumer took anything
    st.open_live(src, init_pose=trial.start_pose)
    assert st.tick(wait_s=1.0)
    assert st.frame.scan is trial.scans[-1]  # the newest, not the oldest queued
    assert st.live_processed == 1
    assert src.slot.dropped == n - 1 and src.slot.backlog == 0
    assert not st.tick(wait_s=0.01)  # nothing queued behind it
    status = st.status()
    assert status["live_received"] == n and status["live_dropped"] == n - 1
    st.close()


def test_live_consumer_that_keeps_up_drops_nothing(trial):
    """A producer that waits for each scan to be taken: every scan is processed in order."""
    taken = threading.Semaphore(0)
    scans = trial.scans[:60]

    def paced():
        for s in scans:
            yield s
            taken.acquire(timeout=5.0)

    st = AppState(trial.map, auto_rerun=False)
    src = LiveSource("paced", paced)
    st.open_live(src, init_pose=trial.start_pose)
    for _ in scans:
        assert st.tick(wait_s=5.0)
        taken.release()
    assert st.live_processed == len(scans) and src.slot.dropped == 0
    ref = run_localizer(trial.map, scans, init_pose=trial.start_pose)
    np.testing.assert_allclose(st.track.pose[: len(scans)], np.array([r.pose for r in ref]), atol=1e-12)
    # a parameter change re-processes the live scan on screen too
    before = st.frame.result.n_scan_vectors
    assert st.set_param("segmentation", "min_points", 80).result.n_scan_vectors < before
    st.close()


def test_recording_writes_every_received_scan(trial, tmp_path):
    done = threading.Event()
    scans = trial.scans[:25]

    def source():
        yield from scans
        done.set()

    src = LiveSource("rec", source)
    out = src.start_recording(tmp_path / "rec.clf")
    src.start()
    assert done.wait(10.0)
    src.stop()
    assert src.recorded == len(scans) and not src.recording
    back, _ = read_scans(out)
    assert len(back) == len(scans)
    ok = np.isfinite(scans[7].ranges_m)
    assert ok.sum() > 300
    np.testing.assert_allclose(back[7].ranges_m[ok], scans[7].ranges_m[ok], atol=1e-3)


def test_a_failing_live_source_reports_its_error():
    from vecloc.errors import DeviceError

    def broken():
        raise DeviceError("no LMS200 answers on /dev/null")
        yield

    src = LiveSource("broken", broken).start()
    src._thread.join(5.0)
    assert isinstance(src.error, DeviceError) and not src.running
