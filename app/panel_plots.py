"""Plots tab: the uPlot figures of :mod:`app.plots`, refreshed when the track changes, with a
cursor at the scan on screen."""

from __future__ import annotations

from app.plots import Plots

__all__ = ["PlotsPanel", "build"]


class PlotsPanel:
    def __init__(self, dash) -> None:
        self.dash = dash
        self.plots = Plots(dash.server)
        self._serial = -1
        self._cursor = None

    def refresh(self) -> None:
        st = self.dash.state
        f = st.frame
        cursor = None if f is None else f.index
        if st.track_serial == self._serial and cursor == self._cursor:
            return
        self._serial, self._cursor = st.track_serial, cursor
        self.plots.update(st.plot_data(), cursor_index=cursor)


def build(dash) -> PlotsPanel:
    return PlotsPanel(dash)
