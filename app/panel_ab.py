"""A/B comparison in the Tuning tab: set A is the parameter set in force, set B a copy edited as
JSON or TOML (complete or partial: what B leaves out is A's). *Run A/B* runs both over the open
replay in a background thread (:class:`app.ab.ABRun`); when done the scene draws both
trajectories (layer ``ab``: A blue, B pink), a plot shows both position errors when the replay has
ground truth, and a table gives the parameters that differ and the figures of each run. *Keep B*
applies B to the localizer (the sliders follow)."""

from __future__ import annotations

import functools
import json

import numpy as np
from viser import uplot

from app.ab import ABRun, diff_params, parse_params_text, table_markdown
from vecloc.errors import VeclocError

__all__ = ["ABPanel"]

_IDLE = "Set A is the set in force; edit B, then *Run A/B* on the open replay."


class ABPanel:
    def __init__(self, dash) -> None:
        self.dash = dash
        self.run: ABRun | None = None
        self.shown: ABRun | None = None  # the run whose results are on screen
        self.kept = False
        gui, g = dash.server.gui, dash.guard
        with gui.add_folder("A/B comparison", expand_by_default=False):
            self.gui_ab_text = gui.add_text(
                "Set B",
                "",
                multiline=True,
                hint="JSON or TOML, stage -> {name: value}; names left out are taken from set A",
            )
            self.gui_ab_copy = gui.add_button("Copy current to B")
            self.gui_ab_run = gui.add_button("Run A/B")
            self.gui_ab_keep = gui.add_button("Keep B", disabled=True)
            self.gui_ab_clear = gui.add_button("Clear A/B")
            self.gui_ab_status = gui.add_markdown(_IDLE)
            self.gui_ab_table = gui.add_markdown("")
            x = uplot.Series(label="t [s]")
            self.gui_ab_plot = gui.add_uplot(
                (np.zeros(1), np.zeros(1), np.zeros(1)),
                (
                    x,
                    uplot.Series(label="A |e_xy| [m]", stroke="#1446e6", width=1.5),
                    uplot.Series(label="B |e_xy| [m]", stroke="#e63c78", width=1.5),
                ),
                title="A/B: position error to ground truth [m]",
                aspect=1.6,
                legend=uplot.Legend(show=True),
                scales={"x": uplot.Scale(time=False)},
                visible=False,
            )

        @self.gui_ab_copy.on_click
        @g("Copy current to B")
        def _(ev) -> None:
            self.gui_ab_text.value = json.dumps(dash.state.params.to_dict(), indent=1)

        @self.gui_ab_run.on_click
        @g("Run A/B")
        def _(ev) -> None:
            self.start()

        @self.gui_ab_keep.on_click
        @g("Keep B")
        def _(ev) -> None:
            self.keep_b()

        @self.gui_ab_clear.on_click
        @g("Clear A/B")
        def _(ev) -> None:
            self.clear()

    def start(self) -> ABRun:
        """Run A (the set in force) and B (the text box) over the open replay in the background."""
        st = self.dash.state
        with st._lock:
            if st.replay is None or st.live is not None:
                raise VeclocError("A/B runs on a replay (a simulated trial or a log), not on a live source")
            a = st.params
            b = parse_params_text(self.gui_ab_text.value, a)
            replay, resets = st.replay, dict(st._resets)
            new_loc = functools.partial(st._new_localizer, vm=st.map)
        if self.run is not None:
            self.run.cancel()
        self.kept = False
        self.run = ABRun(replay, new_loc, a, b, resets=resets).start()
        self.gui_ab_keep.disabled = True
        n_diff = len(diff_params(a, b))
        self.gui_ab_status.content = f"Running A and B over {replay.name} ({len(replay)} scans, {n_diff} differ) ..."
        return self.run

    def keep_b(self) -> None:
        r = self.shown
        if r is None or r.b is None:
            raise VeclocError("no A/B result to keep: run A/B first")
        self.dash.apply_params(lambda: self.dash.state.set_params(r.b.params))
        self.kept = True
        self.gui_ab_keep.disabled = True
        self.gui_ab_status.content = self._summary(r) + " **B kept**: it is the set in force (A) now."

    def clear(self) -> None:
        if self.run is not None:
            self.run.cancel()
        self.run = self.shown = None
        self.gui_ab_keep.disabled = True
        self.gui_ab_status.content = _IDLE
        self.gui_ab_table.content = ""
        self.gui_ab_plot.visible = False
        self._draw(None, None)

    def _draw(self, a_xy, b_xy) -> None:
        d = self.dash
        with d._draw_lock, d.server.atomic():
            d.view.draw_ab(a_xy, b_xy)

    @staticmethod
    def _summary(r: ABRun) -> str:
        return f"A/B over {r.replay.name}: {len(r.replay)} scans each, {r.seconds:.1f} s."

    def refresh(self) -> None:
        r = self.run
        if r is None or r is self.shown:
            return
        if r.error:
            self.shown = r
            self.gui_ab_status.content = f"A/B failed: {r.error}"
            return
        if not r.done:
            self.gui_ab_status.content = f"Running A and B over {r.replay.name}: {100 * r.progress:.0f}% ..."
            return
        self.shown = r
        self.gui_ab_table.content = table_markdown(r.a, r.b)
        self.gui_ab_status.content = self._summary(r)
        self.gui_ab_keep.disabled = False
        self._draw(r.a.xy(), r.b.xy())
        if r.replay.truth_xyt is not None:
            t = r.replay.times_s - r.replay.times_s[0]
            self.gui_ab_plot.data = (t, r.a.position_error_m, r.b.position_error_m)
            self.gui_ab_plot.visible = True
        else:
            self.gui_ab_plot.visible = False
