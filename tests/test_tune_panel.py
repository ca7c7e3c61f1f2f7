"""The dashboard's Tune tab: a study on the open replay in the background, its progress on screen,
continued from its file, and a chosen set applied to the running localizer."""

from __future__ import annotations

import socket
import time

import numpy as np
import optuna
import pytest

from app.server import Dashboard, DashboardConfig
from vecloc.errors import VeclocError
from vecloc.tuning import apply_values


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    d = Dashboard(
        DashboardConfig(port=_free_port(), trial="clean", max_scans=150, paused=True, workspace=str(ws))
    ).start()
    d.state.wait_rerun(60.0)
    yield d
    d.stop()


def _wait(panel, timeout_s: float = 90.0) -> None:
    t_end = time.monotonic() + timeout_s
    while panel.run.thread is not None and panel.run.thread.is_alive():
        panel.refresh()
        if time.monotonic() > t_end:
            panel.stop()
            pytest.fail("the study did not finish in time")
        time.sleep(0.1)
    panel.refresh()


def test_tune_tab_runs_a_study_in_the_background_and_applies_its_set(dash):
    panel = dash.panel("tune")
    assert "No study" in panel.gui_status.content
    panel.gui_trials.value = 4
    panel.gui_scans.value = 150
    for name, box in panel.gui_objectives.items():
        box.value = name in ("keyframe", "lost")
    panel.start()
    with pytest.raises(VeclocError, match="running"):
        panel.start()
    _wait(panel)
    assert panel.run.state == "done", panel.run.message
    assert "4 of 4 trials" in panel.gui_status.content and "best keyframe" in panel.gui_status.content
    x, best, v = panel.gui_best_plot.data
    assert list(x) == [0, 1, 2, 3] and np.all(np.diff(best) <= 0) and np.all(best <= v + 1e-15)
    assert panel.gui_pareto_plot.visible and panel.gui_pick.options[0] == "best"
    assert all(o == "best" or o.startswith("trial ") for o in panel.gui_pick.options)
    # Apply: the chosen set reaches the running localizer
    before = dash.state.params
    chosen = panel.run.result["best"]["params"]
    panel.apply("best")
    assert dash.state.params == apply_values(before, chosen)
    # the study is in its file in the workspace: Start with more trials continues it
    panel.gui_trials.value = 6
    panel.start()
    _wait(panel)
    assert panel.run.done_before == 4 and panel.run.state == "done"
    db = dash.workspace.root / "tune.study.db"
    study = optuna.load_study(study_name="dashboard", storage=f"sqlite:///{db}")
    assert len([t for t in study.trials if t.state.name == "COMPLETE"]) == 6


def test_tune_tab_refuses_what_it_cannot_do(dash):
    panel = dash.panel("tune")
    for box in panel.gui_objectives.values():
        box.value = False
    with pytest.raises(VeclocError, match="objective"):
        panel.start()
    panel.gui_objectives["relation"].value = True  # a simulated trial has no relations
    with pytest.raises(VeclocError, match="relations"):
        panel.start()
    panel.gui_objectives["relation"].value = False
    panel.gui_objectives["keyframe"].value = True
    panel.gui_db.value = "../outside.db"
    with pytest.raises(VeclocError, match="workspace"):
        panel.start()
    panel.gui_db.value = "tune.study.db"
    with pytest.raises(VeclocError, match="no study"):
        panel.stop()
