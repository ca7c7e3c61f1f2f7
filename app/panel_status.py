"""Above the tabs: the health badge (and the banner when lost), the status line, the re-run's
progress bar, and what the dashboard is doing while it loads."""

from __future__ import annotations

from app.status import health_html, status_markdown

__all__ = ["StatusPanel", "build"]


class StatusPanel:
    def __init__(self, dash) -> None:
        self.dash = dash
        gui = dash.server.gui
        self.gui_health = gui.add_html("")
        self.gui_status = gui.add_markdown(dash.loading)
        # not full while nothing runs: a full bar reads as "done"
        self.gui_progress = gui.add_progress_bar(0.0, animated=True)
        self._status_text = ""
        self._health_text = ""

    def refresh(self) -> None:
        dash, st = self.dash, self.dash.state
        if dash.loading:
            self._set_status(f"**{dash.loading}**")
            self.gui_progress.animated = True
            self.gui_progress.value = 100.0
            return
        status = st.status()
        lat = list(dash.latencies_ms)
        self._set_status(status_markdown(status, dash.last_latency_ms, lat))
        health = health_html(status)
        if health != self._health_text:
            self._health_text = health
            self.gui_health.content = health
        prog = 100.0 * st.rerun_progress
        running = prog < 100.0
        if self.gui_progress.animated != running:
            self.gui_progress.animated = running
        shown = prog if running else 0.0
        if abs(self.gui_progress.value - shown) > 0.5:
            self.gui_progress.value = shown

    def _set_status(self, text: str) -> None:
        if text != self._status_text:
            self._status_text = text
            self.gui_status.content = text


def build(dash) -> StatusPanel:
    return StatusPanel(dash)
