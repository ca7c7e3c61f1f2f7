"""Tune tab: an Optuna study (:func:`vecloc.tuning.tune`) on the open replay, in the background.

Start runs the study in a thread of the server (trials in worker processes), so it goes on while
the browser is closed or reloaded: the panel lives in the server and shows the study's state to
every browser that connects. The study is kept in a SQLite file in the workspace, so Start after
a stop, or after the server was restarted, continues it. While it runs the panel shows trials
done, best so far and time left, the best value over the trials and the Pareto front (two
objectives or more); Apply hands the chosen set (or any trial of the front) to the running
localizer, as a parameter file would.

The open replay's truth is its own (a simulated trial's) or a relation / truth file given here;
the localizer starts where the replay starts.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
from viser import uplot

from vecloc.errors import VeclocError
from vecloc.tuning import pareto_front
from vecloc.tuning.objectives import PENALTY

__all__ = ["TunePanel", "build"]

log = logging.getLogger(__name__)

OBJECTIVE_CHOICES = ("relation", "keyframe", "lost", "inside3sigma", "time")


class _Run:
    """What the study thread shares with the panel: trials told so far, the state, the result."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        # (number, values, params, passes the guards: no worse than the defaults) in the order told
        self.trials: list[tuple[int, list[float], dict, bool]] = []
        self.serial = 0
        self.state = "idle"  # idle, loading, running, stopping, done, failed
        self.message = ""
        self.result: dict | None = None
        self.objectives: list = []
        self.n_trials = 0
        self.done_before = 0
        self.t0 = 0.0
        self.stop = threading.Event()
        self.thread: threading.Thread | None = None


class TunePanel:
    def __init__(self, dash) -> None:
        self.dash = dash
        self.run = _Run()
        self._shown = -1
        gui, g = dash.server.gui, dash.guard
        self.gui_info = gui.add_markdown(
            "Tune the thresholds on the open replay (an Optuna study; see docs/tuning.md)."
        )
        with gui.add_folder("Study"):
            self.gui_trials = gui.add_number("Trials", 50, min=1, max=100000, step=1)
            self.gui_workers = gui.add_number(
                "Workers", 1, min=1, max=64, step=1, hint="worker processes (the dashboard itself needs a core)"
            )
            self.gui_scans = gui.add_number("Scans", 2000, min=50, max=10**7, step=50, hint="the first scans only")
            self.gui_objectives = {
                name: gui.add_checkbox(f"Objective: {name}", name == "keyframe") for name in OBJECTIVE_CHOICES
            }
            self.gui_relations = gui.add_text("Relations file", "", hint="relations of the replayed log (optional)")
            self.gui_truth = gui.add_text("Truth file", "", hint="map-frame truth of the log (optional)")
            self.gui_db = gui.add_text("Study file", "tune.study.db", hint="a SQLite file in the workspace")
            self.gui_name = gui.add_text("Study name", "dashboard")
            self.gui_start = gui.add_button("Start / continue")
            self.gui_stop = gui.add_button("Stop", disabled=True)
        self.gui_status = gui.add_markdown("No study running.")
        self.gui_best_plot = gui.add_uplot(
            (np.zeros(1), np.zeros(1), np.zeros(1)),
            (
                uplot.Series(label="trial"),
                uplot.Series(label="best so far", stroke="#1f77b4", width=2),
                uplot.Series(label="trial value", stroke="#999", width=0, points={"show": True, "size": 4}),
            ),
            title="First objective over the trials",
            aspect=1.6,
            scales={"x": uplot.Scale(time=False)},
        )
        self.gui_pareto_plot = gui.add_uplot(
            (np.zeros(1), np.zeros(1), np.zeros(1)),
            (
                uplot.Series(label="objective 1"),
                uplot.Series(label="trials", stroke="#999", width=0, points={"show": True, "size": 4}),
                uplot.Series(label="Pareto front", stroke="#d62728", width=2, points={"show": True, "size": 6}),
            ),
            title="Pareto front (objectives 1 and 2)",
            aspect=1.6,
            scales={"x": uplot.Scale(time=False)},
            visible=False,
        )
        with gui.add_folder("Apply"):
            self.gui_pick = gui.add_dropdown("Set", ("best",), initial_value="best")
            self.gui_apply = gui.add_button("Apply to the localizer")

        @self.gui_start.on_click
        @g("Tune")
        def _(ev) -> None:
            self.start()

        @self.gui_stop.on_click
        @g("Tune")
        def _(ev) -> None:
            self.stop()

        @self.gui_apply.on_click
        @g("Tune")
        def _(ev) -> None:
            self.apply(self.gui_pick.value)

    # -- actions (callbacks only start or stop the thread and apply a set) -------------------------
    def _case(self):
        from vecloc.io.trajectory import read_relations, read_trajectory
        from vecloc.tuning import Case

        st = self.dash.state
        rp = st.replay
        if rp is None or st.live is not None:
            raise VeclocError("open a replay (a log or a simulated trial) to tune on")
        n = int(self.gui_scans.value)
        scans = list(rp.scans[:n])
        truth = None
        if rp.truth_xyt is not None:
            truth = (np.array([s.t for s in scans]), np.asarray(rp.truth_xyt, np.float64)[: len(scans)])
        ws = self.dash.workspace
        if self.gui_truth.value.strip():
            tr = read_trajectory(ws.read_path(self.gui_truth.value, "truth file"))
            truth = (tr.t_s, tr.poses)
        relations = None
        if self.gui_relations.value.strip():
            r = read_relations(ws.read_path(self.gui_relations.value, "relations file"))
            relations = (r.t1_s, r.t2_s, r.delta)
        init = "global" if rp.init_global else rp.start_pose
        return Case(rp.name, scans, st.map, init, relations, truth)

    def start(self) -> None:
        from vecloc.tuning import TuneConfig, check_objectives

        if self.run.thread is not None and self.run.thread.is_alive():
            raise VeclocError("a study is running; stop it first")
        case = self._case()
        names = tuple(n for n, box in self.gui_objectives.items() if box.value)
        if not names:
            raise VeclocError("tick at least one objective")
        objectives = check_objectives(names, [case])
        db = self.dash.workspace.write_path(self.gui_db.value, "study file", (".db",))
        config = TuneConfig(
            cases=(),
            storage=f"sqlite:///{db}",
            n_trials=int(self.gui_trials.value),
            objectives=names,
            study_name=self.gui_name.value.strip() or "dashboard",
            workers=int(self.gui_workers.value),
            base=self.dash.state.params,
        )
        run = _Run()
        run.objectives, run.n_trials, run.t0 = objectives, config.n_trials, time.monotonic()
        run.state = "loading"
        self.run = run
        run.thread = threading.Thread(target=self._work, args=(run, config, case), name="vecloc-tune", daemon=True)
        run.thread.start()
        self.gui_start.disabled, self.gui_stop.disabled = True, False

    def _work(self, run: _Run, config, case) -> None:
        from vecloc.tuning import open_study, tune
        from vecloc.tuning.space import build_space
        from vecloc.tuning.study import done_count

        def on_trial(frozen, stats) -> None:
            with run.lock:
                if frozen.values is not None:
                    run.trials.append((frozen.number, list(frozen.values), dict(frozen.params), _passes(frozen)))
                run.state = "running"
                run.serial += 1

        try:
            space = build_space(config.space, window=config.window, base=config.base)
            study = open_study(config.storage, config.study_name, run.objectives, space, n_trials=config.n_trials)
            from optuna.trial import TrialState

            with run.lock:
                for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
                    run.trials.append((t.number, list(t.values), dict(t.params), _passes(t)))
                run.done_before = done_count(study)[0]
                run.state = "running"
                run.serial += 1
            res = tune(config, cases=[case], on_trial=on_trial, should_stop=run.stop.is_set)
            with run.lock:
                run.result, run.state = res, "done"
                run.serial += 1
        except KeyboardInterrupt:  # Stop: the trials in progress are queued again in the study
            with run.lock:
                run.state, run.message = "idle", "stopped; Start continues the study"
                run.serial += 1
        except Exception as err:
            log.exception("tuning failed")
            with run.lock:
                run.state, run.message = "failed", f"{type(err).__name__}: {err}"
                run.serial += 1

    def stop(self) -> None:
        if self.run.thread is None or not self.run.thread.is_alive():
            raise VeclocError("no study is running")
        self.run.stop.set()
        with self.run.lock:
            self.run.state = "stopping"
            self.run.serial += 1

    def _chosen(self, pick: str):
        """The parameter values of the pick: ``best`` (the chosen set) or ``trial N``."""
        run = self.run
        with run.lock:
            trials = list(run.trials)
        if not trials:
            raise VeclocError("no trial is complete yet")
        if pick.startswith("trial "):
            number = int(pick.split()[1])
            for n, _, params, _ in trials:
                if n == number:
                    return params
            raise VeclocError(f"trial {number} is not in the study")
        if run.result is not None and run.result.get("best"):
            return run.result["best"]["params"]

        class _T:  # the trials told so far, as best_trial reads them
            def __init__(self, n, v, p):
                self.number, self.values, self.params = n, v, p

        pool = [_T(*t[:3]) for t in trials if t[3]] or [_T(*t[:3]) for t in trials]
        sign = [1.0 if o.direction == "minimize" else -1.0 for o in run.objectives]
        front = pareto_front(pool, sign)
        best = min(front, key=lambda t: (*(s * v for s, v in zip(sign, t.values)), t.number))
        return best.params

    def apply(self, pick: str) -> None:
        from vecloc.tuning import apply_values

        values = self._chosen(pick)
        params = apply_values(self.dash.state.params, values)
        self.dash.apply_params(lambda: self.dash.state.set_params(params))
        self.dash.notify("Tune", f"applied {pick} ({len(values)} parameters) to the localizer", "success")

    # -- the loop's refresh: the state on screen ------------------------------------------------------
    def refresh(self) -> None:
        run = self.run
        if run.serial == self._shown:
            return
        with run.lock:
            self._shown = run.serial
            trials = list(run.trials)
            state, message, result = run.state, run.message, run.result
        alive = run.thread is not None and run.thread.is_alive()
        self.gui_start.disabled, self.gui_stop.disabled = alive, not alive
        self.gui_status.content = self._status_md(run, trials, state, message, result)
        if not trials:
            return
        sign = [1.0 if o.direction == "minimize" else -1.0 for o in run.objectives]
        order = sorted(trials, key=lambda t: t[0])
        x = np.array([t[0] for t in order], np.float64)
        v = np.array([t[1][0] for t in order], np.float64)
        best = sign[0] * np.minimum.accumulate(sign[0] * v)
        # a failed run's penalty (10 m) would flatten the axis: such trials are left out of the points
        shown = np.where(v == PENALTY.get(run.objectives[0].name, np.nan), np.nan, v)
        self.gui_best_plot.data = (x, best, shown)
        self.gui_best_plot.title = f"{run.objectives[0].name} [{run.objectives[0].unit}] over the trials"
        picks = ["best"]
        if len(run.objectives) > 1:

            class _T:
                def __init__(self, n, vals):
                    self.number, self.values = n, vals

            front = sorted(pareto_front([_T(t[0], t[1]) for t in order if t[3]], sign), key=lambda t: t.values[0])
            xs = np.array([t[1][0] for t in order])
            ys = np.array([t[1][1] for t in order])
            k = np.argsort(xs, kind="stable")
            fx = {t.values[0]: t.values[1] for t in front}
            front_y = np.array([fx.get(xv, np.nan) for xv in xs[k]])
            self.gui_pareto_plot.data = (xs[k], ys[k], front_y)
            o1, o2 = run.objectives[0], run.objectives[1]
            self.gui_pareto_plot.title = f"Pareto front: {o1.name} [{o1.unit}] against {o2.name} [{o2.unit}]"
            self.gui_pareto_plot.visible = True
            picks += [f"trial {t.number}" for t in sorted(front, key=lambda t: t.number)]
        else:
            self.gui_pareto_plot.visible = False
        if tuple(picks) != tuple(self.gui_pick.options):
            self.gui_pick.options = tuple(picks)

    @staticmethod
    def _status_md(run: _Run, trials, state: str, message: str, result) -> str:
        if state == "idle" and not trials:
            return message or "No study running."
        done = len(trials)
        lines = [f"**{state}**: {done} of {run.n_trials} trials" + (f" ({message})" if message else "")]
        told = done - run.done_before
        if state == "running" and told > 0:
            elapsed = time.monotonic() - run.t0
            left = max(0, run.n_trials - done) * elapsed / told
            lines.append(f"time left about {int(left // 60)} min {int(left % 60)} s")
        if trials:
            sign = 1.0 if run.objectives[0].direction == "minimize" else -1.0
            passing = [t for t in trials if t[3]] or trials
            n, vals, _, _ = min(passing, key=lambda t: sign * t[1][0])
            o = run.objectives[0]
            lines.append(f"best {o.name} (passing the guards): {vals[0]:.4g} {o.unit} (trial {n})")
        if result and result.get("best"):
            b = result["best"]
            lines.append(f"chosen: trial {b['number']}" + (" (the defaults)" if b.get("is_defaults") else ""))
        return "  \n".join(lines)


def _passes(frozen) -> bool:
    """Whether a told trial passed the guards (its constraints, set by the study's driver, all <= 0)."""
    return all(v <= 0 for v in frozen.constraints.values())


def build(dash) -> TunePanel:
    return TunePanel(dash)
