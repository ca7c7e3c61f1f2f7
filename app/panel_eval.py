"""Eval tab: the run on screen scored as ``vecloc eval`` scores a trajectory file, so a real log
opened in the browser (*Run > Log replay*, started from a typed or dragged pose or by *Where am
I?*) shows its figures without leaving the dashboard.

*Relations file* (Kuemmerle et al. 2009, ``t1 t2 x y z roll pitch yaw``) gives the relation error,
*Truth file* (``t,x,y,theta`` CSV or TUM, map frame) the keyframe / truth error; without a truth
file a replay's own ground truth (simulated trials) is used. Both paths are checked by the
workspace (:mod:`app.security`). The table is ``vecloc eval``'s (:func:`vecloc.commands.eval.format_table`);
two plots give the relation error at each relation's end time and the position error at each
truth time. The figures are computed again after each finished re-run (a parameter change)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from viser import uplot

from app.track import STATUS_NAMES
from vecloc.commands.eval import format_table
from vecloc.errors import VeclocError
from vecloc.evaluation import ALIGNMENTS, Evaluation, evaluate
from vecloc.io.trajectory import read_relations, read_trajectory

__all__ = ["EvalPanel", "EvalResult", "build", "evaluate_run"]

_TRUTH_SUFFIXES = (".csv", ".tum", ".txt")


@dataclass(frozen=True, eq=False)
class EvalResult:
    """One scoring of the run on screen: the evaluation, the rows it used (computed rows with a
    pose) of the replay's ``n_scans``, and the time of its first scan (the plots' zero)."""

    evaluation: Evaluation
    n_used: int
    n_scans: int
    t0_s: float
    truth_name: str


def evaluate_run(state, relations=None, truth=None, *, align: str = "none", truth_name: str = "") -> EvalResult:
    """Score the replay's track: ``relations`` ``(t1, t2, delta)`` and/or ``truth`` ``(t, poses)``;
    without a truth, the replay's own ground truth when it has one."""
    with state._lock:
        if state.replay is None or state.live is not None:
            raise VeclocError("eval: open a replay (a log or a simulated trial) first")
        tr, replay = state.track, state.replay
        n = tr.n
        ok = (tr.version[:n] >= 0) & np.isfinite(tr.pose[:n]).all(axis=1)
        idx = np.flatnonzero(ok)
        t, poses, cov = tr.t[idx].copy(), tr.pose[idx].copy(), tr.cov[idx].copy()
        status = np.array(STATUS_NAMES, dtype=object)[tr.status[idx]]
        times = replay.times_s
        if truth is None and replay.truth_xyt is not None:
            truth, truth_name = (times, np.asarray(replay.truth_xyt, np.float64)), "the run's ground truth"
    if relations is None and truth is None:
        raise VeclocError("eval: give a relations file or a truth file (this run has no ground truth of its own)")
    if idx.size == 0:
        raise VeclocError("eval: no scan of this run has a pose yet")
    ev = evaluate(t, poses, est_cov=cov, status=status, relations=relations, truth=truth, align=align)
    return EvalResult(ev, int(idx.size), int(n), float(times[0]), truth_name)


class EvalPanel:
    def __init__(self, dash) -> None:
        self.dash = dash
        self.result: EvalResult | None = None
        self._relations = self._truth = None
        self._truth_name = ""
        self._serial = -1
        self._last = 0.0
        self._scans = None  # the scans of the replay scored (another log: its files are not this one's)
        gui, g = dash.server.gui, dash.guard
        gui.add_markdown(
            "Score the run on screen as `vecloc eval` does: open a log in *Run > Log replay*, start it "
            "(*Initial pose*, *2D Pose Estimate* or *Where am I?*), then give its relations and/or truth."
        )
        self.gui_eval_relations = gui.add_text(
            "Relations file", "", hint="t1 t2 x y z roll pitch yaw per line (the Freiburg .relations files)"
        )
        self.gui_eval_truth = gui.add_text(
            "Truth file", "", hint="map-frame truth: t,x,y,theta CSV or TUM; empty: the run's own ground truth"
        )
        self.gui_eval_align = gui.add_dropdown("Alignment", ALIGNMENTS, initial_value="none")
        self.gui_eval_auto = gui.add_checkbox("Again after each re-run", True)
        self.gui_eval_go = gui.add_button("Evaluate")
        self.gui_eval_info = gui.add_markdown("")
        self.gui_eval_table = gui.add_markdown("")
        x = uplot.Series(label="t [s]")
        self.gui_eval_rel_plot = gui.add_uplot(
            (np.zeros(1), np.zeros(1)),
            (x, uplot.Series(label="|e_xy| [m]", stroke="#d62728", width=0, points={"show": True, "size": 4})),
            title="Relation error at each relation's end [m]",
            aspect=1.6,
            scales={"x": uplot.Scale(time=False)},
            visible=False,
        )
        self.gui_eval_abs_plot = gui.add_uplot(
            (np.zeros(1), np.zeros(1)),
            (x, uplot.Series(label="|e_xy| [m]", stroke="#1f77b4", width=1.5)),
            title="Position error to the truth [m]",
            aspect=1.6,
            scales={"x": uplot.Scale(time=False)},
            visible=False,
        )

        @self.gui_eval_go.on_click
        @g("Evaluate")
        def _(ev) -> None:
            self.load_files()
            self.run()

    def load_files(self) -> None:
        """Read the files the boxes name (inside the workspace); an empty box: none."""
        ws = self.dash.workspace
        rel_text, truth_text = self.gui_eval_relations.value.strip(), self.gui_eval_truth.value.strip()
        rel = truth = None
        name = ""
        if rel_text:
            r = read_relations(ws.read_path(rel_text, "relations file"))
            rel = (r.t1_s, r.t2_s, r.delta)
        if truth_text:
            p = ws.read_path(truth_text, "truth file", _TRUTH_SUFFIXES)
            tr = read_trajectory(p)
            truth, name = (tr.t_s, tr.poses), ws.shown(p)
        self._relations, self._truth, self._truth_name = rel, truth, name

    def run(self) -> EvalResult:
        align = str(self.gui_eval_align.value)
        if align not in ALIGNMENTS:
            raise VeclocError(f"alignment must be one of {', '.join(ALIGNMENTS)}")
        st = self.dash.state
        res = evaluate_run(st, self._relations, self._truth, align=align, truth_name=self._truth_name)
        self.result = res
        self._serial, self._last = st.track_serial, time.monotonic()
        self._scans = st.replay.scans if st.replay is not None else None
        self._show(res)
        return res

    def _show(self, res: EvalResult) -> None:
        ev = res.evaluation
        st = self.dash.state
        name = st.replay.name if st.replay is not None else "run"
        self.gui_eval_table.content = "```\n" + format_table([(name, ev.summary())]) + "\n```"
        parts = [f"{res.n_used} of {res.n_scans} scans scored"]
        if ev.absolute is not None and res.truth_name:
            parts.append(f"against {res.truth_name}")
        if st.rerunning:
            parts.append("a re-run is in progress: the figures follow when it ends")
        self.gui_eval_info.content = "; ".join(parts) + "."
        rel, ab = ev.relations, ev.absolute
        self.gui_eval_rel_plot.visible = rel is not None and rel.n_used > 0
        if self.gui_eval_rel_plot.visible:
            order = np.argsort(rel.t2_s)
            self.gui_eval_rel_plot.data = (rel.t2_s[order] - res.t0_s, rel.trans_error_m[order])
        self.gui_eval_abs_plot.visible = ab is not None and ab.n_matched > 0
        if self.gui_eval_abs_plot.visible:
            self.gui_eval_abs_plot.data = (ab.t_s - res.t0_s, ab.position_error_m)

    def refresh(self) -> None:
        st = self.dash.state
        if self.result is None:
            return
        if st.replay is None or st.replay.scans is not self._scans:  # another source: other files
            self.result = None
            self.gui_eval_table.content = ""
            self.gui_eval_rel_plot.visible = self.gui_eval_abs_plot.visible = False
            self.gui_eval_info.content = "Another run is on screen: give its files and press *Evaluate*."
            return
        if not self.gui_eval_auto.value or st.rerunning:
            return
        if st.track_serial == self._serial or time.monotonic() - self._last < 1.0:
            return
        try:
            self.run()
        except VeclocError as err:  # e.g. a restart with global localization: no pose yet
            self._serial = st.track_serial
            self.gui_eval_info.content = f"not scored again: {err}"


def build(dash) -> EvalPanel:
    return EvalPanel(dash)
