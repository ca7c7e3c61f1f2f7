"""Run tab, second part: where the scans and the map come from (simulated trials, log replays,
the live LMS200, map files with their layers and units) and the export of the run on screen."""

from __future__ import annotations

import time
from pathlib import Path

from app import security, sources
from vecloc.errors import VeclocError

__all__ = ["BAUDS", "FOUND", "MAP_UNITS", "NO_ODOMETRY", "SourcesPanel", "build"]

BAUDS = ("500000", "38400", "19200", "9600")
#: the topic dropdowns' first entries: the topic found by its type, and (odometry) none at all
FOUND = "(found by type)"
NO_ODOMETRY = "(none: laser only)"
MAP_UNITS = ("from file", "mm", "cm", "m", "in", "ft")


def _names(text: str) -> list[str] | None:
    return [s.strip() for s in str(text).split(",") if s.strip()] or None


class SourcesPanel:
    def __init__(self, dash) -> None:
        self.dash = dash
        self._map_seen = None
        gui, cfg, g = dash.server.gui, dash.config, dash.guard
        with gui.add_folder("Simulated trial"):
            self.gui_trial = gui.add_dropdown("World", sources.BUILTIN_TRIALS, initial_value=cfg.trial)
            self.gui_trial_speed = gui.add_slider("Robot speed [m/s]", min=0.1, max=2.0, step=0.05, initial_value=0.3)
            self.gui_trial_go = gui.add_button("Run trial")
        with gui.add_folder("Log replay"):
            self.gui_log_path = gui.add_text(
                "Log file", dash.workspace.box_text(cfg.log_path), hint="a path in the workspace; upload other files"
            )
            self.gui_scan_topic = gui.add_dropdown(
                "Scan topic", (FOUND,), initial_value=FOUND, hint="ROS bags: the LaserScan topic (listed on Open log)"
            )
            self.gui_odom_topic = gui.add_dropdown(
                "Odometry topic",
                (FOUND, NO_ODOMETRY),
                initial_value=FOUND,
                hint="ROS bags: the Odometry topic; any log: none, to track from the laser alone",
            )
            self.gui_log_open = gui.add_button("Open log")
            self.gui_log_upload = gui.add_upload_button("Upload log", icon=None)
        with gui.add_folder("Live LMS200", expand_by_default=False):
            self.gui_port = gui.add_text("Port", cfg.lms200_port or "")
            self.gui_baud = gui.add_dropdown("Baud rate", BAUDS, initial_value=str(cfg.baud))
            self.gui_connect = gui.add_button("Connect")
            self.gui_disconnect = gui.add_button("Disconnect")
            self.gui_record = gui.add_checkbox("Record", False, hint="write every received scan to a CARMEN log")
            self.gui_record_path = gui.add_text(
                "Record to", "", hint="a .clf file in the workspace; empty: recordings/live-<time>.clf"
            )
        with gui.add_folder("Map"):
            options = [p.name for p in sorted(sources.MAPS_DIR.glob("*.dxf"))] + ["(file)"]
            self._map_options = tuple(options)
            self.gui_map_choice = gui.add_dropdown("Built-in map", options, initial_value=options[0])
            self.gui_map_path = gui.add_text(
                "Map file", "", hint="DXF or JSON in the workspace; typed here, it is used instead of the built-in map"
            )
            self.gui_map_layers = gui.add_text("DXF layers", "", hint="comma-separated; empty: every layer")
            self.gui_map_exclude = gui.add_text("Exclude layers", "", hint="DXF layers to leave out, comma-separated")
            self.gui_map_units = gui.add_dropdown(
                "Units", MAP_UNITS, initial_value=cfg.map_units or "from file", hint="DXF drawing units"
            )
            self.gui_map_load = gui.add_button("Load map")
            self.gui_map_upload = gui.add_upload_button("Upload map")
            self.gui_map_info = gui.add_markdown("")
        with gui.add_folder("Export", expand_by_default=False):
            self.gui_export_name = gui.add_text(
                "Page name", "", hint="letters, digits, - and _: static/<name>.html; empty: from the source"
            )
            self.gui_export = gui.add_button("Export this run as a static page")

        @self.gui_trial_go.on_click
        @g("Simulated trial")
        def _(ev) -> None:
            dash.notify("Simulated trial", f"simulating the {self.gui_trial.value} world ...")
            self.gui_record.value = False
            dash.open_trial(
                str(self.gui_trial.value), speed_mps=float(self.gui_trial_speed.value), adjust=dash.state.start.apply
            )

        @self.gui_log_open.on_click
        @g("Open log")
        def _(ev) -> None:
            path = dash.workspace.read_path(self.gui_log_path.value, "log file")
            self.gui_record.value = False
            dash.open_replay(dash.state.start.apply(self.load_log(path)), use_map=False)

        @self.gui_log_upload.on_upload
        @g("Upload log")
        def _(ev) -> None:
            self.gui_record.value = False
            dash.open_replay(dash.state.start.apply(self.load_log(dash.save_upload(ev))), use_map=False)

        @self.gui_connect.on_click
        @g("LMS200")
        def _(ev) -> None:
            port = security.serial_port(self.gui_port.value, allowed=[cfg.lms200_port])
            baud = str(self.gui_baud.value)
            if baud not in BAUDS:
                raise VeclocError(f"baud rate must be one of {', '.join(BAUDS)}")
            self.open_live(port, int(baud))

        @self.gui_disconnect.on_click
        @g("LMS200")
        def _(ev) -> None:
            if dash.state.live is None:
                raise VeclocError("no live source is connected")
            self.gui_record.value = False
            dash.state.close_live()
            dash.notify("LMS200", "disconnected")

        @self.gui_record.on_update
        @g("Record")
        def _(ev) -> None:
            self._set_recording(bool(ev.target.value))

        @self.gui_map_choice.on_update
        def _(ev) -> None:
            if ev.client is not None and str(ev.target.value) != "(file)":
                self.gui_map_path.value = ""  # a built-in map chosen: the typed path gives way

        @self.gui_map_load.on_click
        @g("Load map")
        def _(ev) -> None:
            choice = str(self.gui_map_choice.value)
            if choice not in self._map_options:  # a browser can send any value
                raise VeclocError("choose a built-in map from the list")
            typed = self.gui_map_path.value.strip()
            if typed or choice == "(file)":
                path = dash.workspace.read_path(typed, "map file", (".dxf", ".json"))
            else:
                path = sources.MAPS_DIR / choice
            self._load(path)

        @self.gui_map_upload.on_upload
        @g("Upload map")
        def _(ev) -> None:
            self._load(dash.save_upload(ev))

        @self.gui_export.on_click
        @g("Export")
        def _(ev) -> None:
            dash.export_current(self.gui_export_name.value.strip())

    def load_log(self, path: Path, *, scan_topic: str | None = None, odom_topic: str | None = None) -> sources.Replay:
        """A log as a replay with the topics chosen in the dropdowns (or given here: ``vecloc serve
        --scan-topic / --odom-topic``). A ROS bag's laser scan and odometry topics fill the
        dropdowns first (a choice no longer offered falls back to the topic found by type), so a bag
        with several scan topics is refused with the list to choose from."""
        scan_choice, odom_choice = str(self.gui_scan_topic.value), str(self.gui_odom_topic.value)
        if scan_choice not in self.gui_scan_topic.options or odom_choice not in self.gui_odom_topic.options:
            raise VeclocError("choose the topics from their lists")  # a browser can send any value
        topics = sources.log_topics(path)
        scan_opts, odom_opts = (FOUND,), (FOUND, NO_ODOMETRY)
        if topics is not None:
            scan_opts, odom_opts = (FOUND, *topics[0]), (FOUND, *topics[1], NO_ODOMETRY)
        if scan_topic:
            scan_opts, scan_choice = (*scan_opts, scan_topic) if scan_topic not in scan_opts else scan_opts, scan_topic
        if odom_topic:
            odom_opts, odom_choice = (*odom_opts, odom_topic) if odom_topic not in odom_opts else odom_opts, odom_topic
        self.gui_scan_topic.options = scan_opts
        self.gui_odom_topic.options = odom_opts
        scan_choice = scan_choice if scan_choice in scan_opts else FOUND
        odom_choice = odom_choice if odom_choice in odom_opts else FOUND
        self.gui_scan_topic.value, self.gui_odom_topic.value = scan_choice, odom_choice
        return sources.load_replay(
            path,
            scan_topic=None if scan_choice == FOUND else scan_choice,
            odom_topic=None if odom_choice in (FOUND, NO_ODOMETRY) else odom_choice,
            odometry=odom_choice != NO_ODOMETRY,
        )

    def _load(self, path: Path) -> None:
        units = str(self.gui_map_units.value)
        if units not in MAP_UNITS:
            raise VeclocError(f"units must be one of {', '.join(MAP_UNITS)}")
        self.dash.load_map_file(
            path,
            _names(self.gui_map_layers.value),
            exclude_layers=_names(self.gui_map_exclude.value),
            units=None if units == "from file" else units,
        )

    def open_live(self, port: str, baud: int) -> None:
        """The LMS200 on ``port``, started as the Run tab says (its initial pose, or global localization)."""
        self.dash.open_live_source(sources.lms200_scans(port, baud), self.dash.state.start.live_init())

    def _set_recording(self, on: bool) -> None:
        dash, live = self.dash, self.dash.state.live
        if not on:
            if live is not None and live.recording:
                p = live.stop_recording()
                dash.notify("Record", f"{live.recorded} scans written to {dash.workspace.shown(p)}", "success")
            return
        try:
            text = self.gui_record_path.value.strip()
            # the path first: a refused one is refused whatever the source
            path = dash.workspace.write_path(text, "record to", (".clf",)) if text else None
            if live is None:
                raise VeclocError("recording needs a live source: connect the LMS200 first")
            if path is None:
                path = dash.config_folder(dash.config.record_dir) / time.strftime("live-%Y%m%d-%H%M%S.clf")
        except VeclocError:
            self.gui_record.value = False
            raise
        p = live.start_recording(path)
        dash.notify("Record", f"recording to {dash.workspace.shown(p)}")

    def refresh(self) -> None:
        vm = self.dash.state.map
        if vm is self._map_seen:
            return
        self._map_seen = vm
        x0, y0, x1, y1 = vm.bbox_m
        src = Path(str(vm.meta.get("source", ""))).name
        self.gui_map_info.content = (
            f"{src + ': ' if src else ''}{len(vm)} vectors, layers {', '.join(vm.layer_names)}; "
            f"{x1 - x0:.2f} x {y1 - y0:.2f} m"
        )


def build(dash) -> SourcesPanel:
    return SourcesPanel(dash)
