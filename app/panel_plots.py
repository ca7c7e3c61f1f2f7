"""Plots tab: the uPlot figures of :mod:`app.plots`, refreshed when the track changes, with a
cursor at the scan on screen. A click on a plot jumps to the scan at that time: the dashboard's
script (``static/dashboard.js``) fills *Jump to t [s]* with the time under the cursor (viser's
uPlot has no click callback); a time typed there does the same."""

from __future__ import annotations

import math

from app.plots import Plots
from vecloc.errors import VeclocError

__all__ = ["PlotsPanel", "build"]


class PlotsPanel:
    def __init__(self, dash) -> None:
        self.dash = dash
        self.gui_jump = dash.server.gui.add_text(
            "Jump to t [s]", "", hint="the scan at this time after the first one (or click a plot)"
        )
        self.plots = Plots(dash.server)
        self._serial = -1
        self._cursor = None

        @self.gui_jump.on_update
        @dash.guard("Jump to time")
        def _(ev) -> None:
            text = str(ev.target.value).strip()
            if text:
                self.jump(_seconds(text))

    def jump(self, t_s: float) -> None:
        """Show the scan nearest ``t_s`` [s] after the first scan (the plots' time axis)."""
        st = self.dash.state
        self.dash.show(st.seek(st.scan_at_time(t_s)))

    def refresh(self) -> None:
        st = self.dash.state
        f = st.frame
        cursor = None if f is None else f.index
        if st.track_serial == self._serial and cursor == self._cursor:
            return
        self._serial, self._cursor = st.track_serial, cursor
        self.plots.update(st.plot_data(), cursor_index=cursor)


def _seconds(text: str) -> float:
    try:
        t = float(text)
    except ValueError:
        t = math.nan
    if not math.isfinite(t):
        raise VeclocError(f"jump to time: expected seconds, got {text!r}")
    return t


def build(dash) -> PlotsPanel:
    return PlotsPanel(dash)
