"""The dashboard: a viser server over one :class:`app.state.AppState`.

GUI callbacks only change the state (and redraw at once when a parameter or the map changed);
one loop thread advances the source, redraws the scene, and refreshes plots and the status line.
Every browser that connects sees the same scene and GUI. Known errors (a bad file, a port that
does not open) become notifications; the server keeps running.

*Where am I?* runs global localization on the scan on screen (:meth:`app.state.AppState.where_am_i`)
and draws its hypotheses; one of them can be adopted as the localizer's pose.

Paths typed in the browser are resolved inside the workspace (:class:`app.security.Workspace`);
connections are checked before viser sees them (:class:`app.security.AccessPolicy`): see
docs/security.md.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import logging
import math
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from app import security, sources
from app.plots import Plots
from app.scene import LAYERS, SceneView
from app.state import SPEEDS, AppState, Frame, GlobalSearch
from vecloc.errors import VeclocError
from vecloc.params import LocalizerParams, field_specs
from vecloc.vmap import VectorMap, load_map

__all__ = ["Dashboard", "DashboardConfig"]

log = logging.getLogger(__name__)

_FRAME_S = 1.0 / 30.0  # scene refresh of replays [s]
_PLOT_S = 0.5  # plots and trajectories at most this often [s]
_STATUS_S = 0.1
_BAUDS = ("500000", "38400", "19200", "9600")


@dataclasses.dataclass(frozen=True)
class DashboardConfig:
    """What ``vecloc serve`` was asked for."""

    host: str = "127.0.0.1"
    port: int = 8080
    map_path: str | None = None
    map_layers: tuple[str, ...] | None = None
    log_path: str | None = None
    trial: str = "corridor"
    trial_speed_mps: float = 0.3
    max_scans: int | None = None
    params_path: str | None = None
    lms200_port: str | None = None
    baud: int = 500000
    speed: float = 1.0
    paused: bool = False
    record_dir: str = "recordings"  # relative: inside the workspace
    export_dir: str = "static"  # relative: inside the workspace
    # live and log sources start here when given; "global": every source starts with global localization
    init_pose: tuple[float, float, float] | str | None = None
    workspace: str | None = None  # the folder paths typed in the browser resolve in (None: the current one)
    require_token: bool | None = None  # None: when the host is not the loopback
    token: str | None = None  # the access token (None: a random one when required)


def _fmt_speed(x: float) -> str:
    return f"{x:g}x"


class Dashboard:
    """The running dashboard; :meth:`start` opens the default source, :meth:`stop` ends everything."""

    def __init__(self, config: DashboardConfig | None = None) -> None:
        self.config = cfg = config or DashboardConfig()
        self.workspace = security.Workspace.at(
            cfg.workspace or Path.cwd(),
            read_only=[sources.MAPS_DIR],
            extra_reads=[cfg.map_path, cfg.log_path, cfg.params_path],
            extra_writes=[cfg.params_path],
        )
        loopback = security.is_loopback_host(cfg.host)
        need_token = (not loopback) if cfg.require_token is None else cfg.require_token
        self.token = (cfg.token or security.new_token()) if need_token else None
        self.policy = security.AccessPolicy(self.token, loopback)
        port = cfg.port or _free_port(cfg.host)
        security.expect(self.policy, port)
        try:
            self.server = viser.ViserServer(host=cfg.host, port=port, label="vecloc", verbose=False)
        except BaseException:
            security.release(self.policy)
            raise
        security.bind(self.policy, self.server.get_port())
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self.server.gui.main_panel.dock_right()
        self.server.gui.set_panel_label("vecloc")
        params = LocalizerParams()
        # a re-run starts once a slider has rested, so it never competes with a drag for the interpreter
        self.state = AppState(VectorMap.from_segments(np.array([[0.0, 0.0, 1.0, 0.0]])), params, rerun_delay_s=0.4)
        self.view = SceneView(self.server)
        self._draw_lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._upload_dir = Path(tempfile.mkdtemp(prefix="vecloc-serve-"))
        self.latencies_ms: collections.deque[float] = collections.deque(maxlen=500)
        self.last_latency_ms = float("nan")
        self._param_inputs: dict[tuple[str, str], object] = {}
        self._syncing = False
        self._last_plot = 0.0
        self._last_status = 0.0
        self._plot_serial = -1
        self._traj_key: tuple = ()
        self._status_text = ""
        self._follow = True
        self._live_error_seen: BaseException | None = None
        self._global_drawn = -1  # the state's global_serial last drawn
        self._hyp_options: tuple[str, ...] = ()
        self.map_editor = None
        self._build_gui()
        self.server.on_client_connect(self._on_connect)

    # -- notifications and error handling ----------------------------------------------------------
    def notify(self, title: str, body: str, level: str = "info") -> None:
        """A notification in every connected browser (``level``: info, warning, error)."""
        color = {"error": "red", "warning": "yellow", "info": "blue", "success": "green"}.get(level, "blue")
        body = self.workspace.scrub(body)
        (log.error if level == "error" else log.info)("%s: %s", title, body)
        for client in list(self.server.get_clients().values()):
            try:
                client.add_notification(
                    title,
                    body,
                    color=color,
                    auto_close_seconds=None if level == "error" else 6.0,
                    with_close_button=True,
                )
            except Exception:  # a client that just went away
                log.debug("notification to a closing client failed", exc_info=True)

    def _guard(self, what: str) -> Callable:
        """Decorator for callbacks: a known error becomes a notification; anything else is logged too."""

        def deco(fn: Callable) -> Callable:
            @functools.wraps(fn)
            def wrapper(*args, **kwargs):
                try:
                    return fn(*args, **kwargs)
                except VeclocError as err:
                    self.notify(what, str(err), "error")
                except Exception as err:
                    log.exception("%s failed", what)
                    self.notify(what, f"internal error: {type(err).__name__}: {err}", "error")
                return None

            return wrapper

        return deco

    # -- GUI ---------------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        self.gui_status = gui.add_markdown("starting ...")
        self.gui_progress = gui.add_progress_bar(100.0, animated=False)
        self._tabs = tabs = gui.add_tab_group()
        with tabs.add_tab("Run"):
            self._build_playback()
            self._build_global()
            self._build_sources()
        with tabs.add_tab("Tuning"):
            self._build_params()
        with tabs.add_tab("Layers"):
            self._build_layers()
        with tabs.add_tab("Plots"):
            self.plots = Plots(self.server)

    def _build_playback(self) -> None:
        gui = self.server.gui
        g = self._guard
        with gui.add_folder("Playback"):
            self.gui_transport = gui.add_button_group("Transport", ("|<", "<", "Play", "Pause", ">"))
            self.gui_timeline = gui.add_slider("Scan", min=0, max=1, step=1, initial_value=0)
            self.gui_speed = gui.add_dropdown(
                "Speed",
                [_fmt_speed(s) for s in SPEEDS],
                initial_value=_fmt_speed(min(SPEEDS, key=lambda s: abs(math.log(s / self.config.speed)))),
            )
            self.gui_loop = gui.add_checkbox("Loop", True)
            self.gui_follow = gui.add_checkbox("Follow robot", True, hint="keep the camera over the robot")
            self.gui_fit = gui.add_button("Fit view to map")
            self.gui_init_pose = gui.add_vector3("Initial pose (x m, y m, theta rad)", (0.0, 0.0, 0.0), step=0.01)
            self.gui_init_global = gui.add_checkbox(
                "Start with global localization",
                False,
                hint="init global: no initial pose, the localizer finds it (restart, trials, logs and the LMS200)",
            )
            self.gui_restart = gui.add_button("Restart from initial pose")

        @self.gui_transport.on_click
        @g("Playback")
        def _(ev) -> None:
            v = ev.target.value
            st = self.state
            if v == "Play":
                st.play()
            elif v == "Pause":
                st.pause()
            elif v == "<":
                self._show(st.step(-1))
            elif v == ">":
                self._show(st.step(+1))
            elif v == "|<":
                st.pause()
                self._show(st.seek(0))

        @self.gui_timeline.on_update
        @g("Timeline")
        def _(ev) -> None:
            if ev.client is None:  # the loop moved the slider
                return
            self._show(self.state.seek(int(ev.target.value)))

        @self.gui_speed.on_update
        @g("Speed")
        def _(ev) -> None:
            self.state.set_speed(float(str(ev.target.value).rstrip("x")))

        @self.gui_loop.on_update
        def _(ev) -> None:
            self.state.loop = bool(ev.target.value)

        @self.gui_follow.on_update
        def _(ev) -> None:
            self._follow = bool(ev.target.value)

        @self.gui_fit.on_click
        def _(ev) -> None:
            self.gui_follow.value = False
            self._follow = False
            if ev.client is not None:
                self.view.fit_camera(ev.client)

        @self.gui_restart.on_click
        @g("Restart")
        def _(ev) -> None:
            glob = bool(self.gui_init_global.value)
            pose = tuple(float(v) for v in self.gui_init_pose.value)
            if self.state.live is not None:
                self.state.reset_live("global" if glob else pose)
                return
            rep = self.state.replay
            if rep is None:
                raise VeclocError("no source to restart")
            self.open_replay(dataclasses.replace(rep, init_pose=pose, init_global=glob), use_map=False)

    def _build_global(self) -> None:
        gui = self.server.gui
        g = self._guard
        with gui.add_folder("Where am I?"):
            self.gui_where = gui.add_button(
                "Where am I?", hint="global localization on the scan on screen, with no prior pose"
            )
            self.gui_hypothesis = gui.add_dropdown("Hypothesis", ("(none)",), initial_value="(none)")
            self.gui_adopt = gui.add_button(
                "Adopt hypothesis", hint="start the localizer again there (a replay: from the scan searched on)"
            )
            self.gui_clear_hyp = gui.add_button("Clear hypotheses")
            self.gui_global_info = gui.add_markdown("")

        @self.gui_where.on_click
        @g("Where am I?")
        def _(ev) -> None:
            self.where_am_i()

        @self.gui_hypothesis.on_update
        def _(ev) -> None:
            with self._draw_lock, self.server.atomic():
                self.view.draw_hypotheses(self.state.global_search, self._selected_hypothesis())

        @self.gui_adopt.on_click
        @g("Adopt hypothesis")
        def _(ev) -> None:
            i = self._selected_hypothesis()
            if i is None:
                raise VeclocError("choose a hypothesis first ('Where am I?' finds them)")
            self.adopt_hypothesis(i)

        @self.gui_clear_hyp.on_click
        @g("Clear hypotheses")
        def _(ev) -> None:
            self.state.clear_global()
            self._draw_global()

    def _build_sources(self) -> None:
        gui = self.server.gui
        g = self._guard
        with gui.add_folder("Simulated trial"):
            self.gui_trial = gui.add_dropdown("World", sources.BUILTIN_TRIALS, initial_value=self.config.trial)
            self.gui_trial_speed = gui.add_slider("Robot speed [m/s]", min=0.1, max=2.0, step=0.05, initial_value=0.3)
            self.gui_trial_go = gui.add_button("Run trial")
        with gui.add_folder("Log replay"):
            self.gui_log_path = gui.add_text(
                "Log file", self._box_path(self.config.log_path), hint="a path in the workspace; upload other files"
            )
            self.gui_log_open = gui.add_button("Open log")
            self.gui_log_upload = gui.add_upload_button("Upload log", icon=None)
        with gui.add_folder("Live LMS200", expand_by_default=False):
            self.gui_port = gui.add_text("Port", self.config.lms200_port or "")
            self.gui_baud = gui.add_dropdown("Baud rate", _BAUDS, initial_value=str(self.config.baud))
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
                "Map file", "", hint="DXF or JSON in the workspace; used when 'Built-in map' is (file)"
            )
            self.gui_map_layers = gui.add_text("DXF layers", "", hint="comma-separated; empty: every layer")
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
            self.notify("Simulated trial", f"simulating the {self.gui_trial.value} world ...")
            rep = sources.builtin_trial(str(self.gui_trial.value), speed_mps=float(self.gui_trial_speed.value))
            self.open_replay(self._with_init(rep))

        @self.gui_log_open.on_click
        @g("Open log")
        def _(ev) -> None:
            path = self.workspace.read_path(self.gui_log_path.value, "log file")
            self.open_replay(self._with_init(sources.load_replay(path)), use_map=False)

        @self.gui_log_upload.on_upload
        @g("Upload log")
        def _(ev) -> None:
            self.open_replay(self._with_init(sources.load_replay(self._save_upload(ev))), use_map=False)

        @self.gui_connect.on_click
        @g("LMS200")
        def _(ev) -> None:
            port = security.serial_port(self.gui_port.value, allowed=[self.config.lms200_port])
            baud = str(self.gui_baud.value)
            if baud not in _BAUDS:
                raise VeclocError(f"baud rate must be one of {', '.join(_BAUDS)}")
            self.open_live(port, int(baud))

        @self.gui_disconnect.on_click
        @g("LMS200")
        def _(ev) -> None:
            if self.state.live is None:
                raise VeclocError("no live source is connected")
            self.gui_record.value = False
            self.state.close_live()
            self.notify("LMS200", "disconnected")

        @self.gui_record.on_update
        @g("Record")
        def _(ev) -> None:
            self._set_recording(bool(ev.target.value))

        @self.gui_map_load.on_click
        @g("Load map")
        def _(ev) -> None:
            choice = str(self.gui_map_choice.value)
            if choice not in self._map_options:  # a browser can send any value
                raise VeclocError("choose a built-in map from the list")
            if choice == "(file)":
                path = self.workspace.read_path(self.gui_map_path.value, "map file", (".dxf", ".json"))
            else:
                path = sources.MAPS_DIR / choice
            self.load_map_file(path, self._layers_option())

        @self.gui_map_upload.on_upload
        @g("Upload map")
        def _(ev) -> None:
            self.load_map_file(self._save_upload(ev), self._layers_option())

        @self.gui_export.on_click
        @g("Export")
        def _(ev) -> None:
            self.export_current(self.gui_export_name.value.strip())

    def _with_init(self, replay: sources.Replay) -> sources.Replay:
        """The replay started as the GUI says: with global localization when it is ticked."""
        return dataclasses.replace(replay, init_global=True) if self.gui_init_global.value else replay

    # -- Where am I? -------------------------------------------------------------------------------
    def where_am_i(self) -> GlobalSearch:
        """Global localization on the scan on screen; the hypotheses drawn, listed and summed up."""
        gs = self.state.where_am_i()
        self._draw_global()
        self._update_status(force=True)
        return gs

    def adopt_hypothesis(self, i: int) -> None:
        """Start the localizer at hypothesis ``i`` of the last search and show the result."""
        frame = self.state.adopt_hypothesis(i)
        if frame is not None:
            self._show(frame)
            self._draw_estimated()
        h = self.state.global_search.result.hypotheses[i] if self.state.global_search else None
        if h is not None:
            x, y, th = (float(v) for v in h.pose)
            self.notify(
                "Adopt hypothesis", f"the localizer starts again at {x:.2f} m, {y:.2f} m, {math.degrees(th):.1f} deg"
            )

    def _selected_hypothesis(self) -> int | None:
        """The hypothesis chosen in the dropdown (a value the server did not offer is none)."""
        v = str(self.gui_hypothesis.value)
        return self._hyp_options.index(v) if v in self._hyp_options else None

    def _draw_global(self) -> None:
        """The hypotheses in the scene, the dropdown and the table, after a search or a clear."""
        st = self.state
        gs = st.global_search
        self._global_drawn = st.global_serial
        hyps = gs.result.hypotheses if gs is not None else ()
        options = tuple(
            f"#{i + 1}: {h.score:.2f} at {h.pose[0]:.2f}, {h.pose[1]:.2f} m, {math.degrees(h.pose[2]):.1f} deg"
            for i, h in enumerate(hyps)
        )
        self._hyp_options = options
        self.gui_hypothesis.options = options or ("(none)",)
        self.gui_hypothesis.value = options[0] if options else "(none)"
        self.gui_global_info.content = global_markdown(gs)
        with self._draw_lock, self.server.atomic():
            self.view.draw_hypotheses(gs, 0 if options else None)
        self.server.flush()

    def _box_path(self, path: str | None) -> str:
        """A path from the command line as a path box shows it: relative to the workspace when inside it."""
        if not path:
            return ""
        p = Path(path).resolve()
        return self.workspace.shown(p) if p.is_relative_to(self.workspace.root) else str(p)

    def _layers_option(self) -> list[str] | None:
        text = self.gui_map_layers.value.strip()
        return [s.strip() for s in text.split(",") if s.strip()] or None

    def _build_params(self) -> None:
        gui = self.server.gui
        g = self._guard
        self.gui_latency = gui.add_markdown("")
        self.gui_auto = gui.add_checkbox(
            "Re-run replay on change", True, hint="re-run the whole replay in the background after each change"
        )
        self.gui_rerun = gui.add_button("Re-run whole replay now")
        specs = field_specs()
        titles = {
            "segmentation": "Step 1: segmentation",
            "matching": "Step 2: matching (odometry error bounds)",
            "estimation": "Step 3: estimation",
            "motion": "Motion model (prediction)",
        }
        values = self.state.params.to_dict()
        for stage in dict.fromkeys(s.stage for s in specs):
            with gui.add_folder(titles.get(stage, stage), expand_by_default=stage in ("segmentation", "matching")):
                for s in (s for s in specs if s.stage == stage):
                    self._param_inputs[(s.stage, s.name)] = self._param_input(s, values[s.stage][s.name])
        with gui.add_folder("Parameter files"):
            self.gui_params_path = gui.add_text(
                "File",
                self._box_path(self.config.params_path) or "params.json",
                hint="a .json or .toml file in the workspace",
            )
            self.gui_params_save = gui.add_button("Save")
            self.gui_params_load = gui.add_button("Load")
            self.gui_params_upload = gui.add_upload_button("Upload parameters")
            self.gui_params_download = gui.add_button("Download parameters")
            self.gui_params_reset = gui.add_button("Reset to defaults")

        @self.gui_auto.on_update
        def _(ev) -> None:
            self.state.auto_rerun = bool(ev.target.value)

        @self.gui_rerun.on_click
        @g("Re-run")
        def _(ev) -> None:
            if self.state.start_rerun() is None:
                raise VeclocError("only a replay can be re-run")

        @self.gui_params_save.on_click
        @g("Save parameters")
        def _(ev) -> None:
            path = self.workspace.write_path(self.gui_params_path.value, "parameter file", (".json",))
            p = self.state.save_params_file(path, overwrite=True)
            self.notify("Parameters", f"saved to {self.workspace.shown(p)}", "success")

        @self.gui_params_load.on_click
        @g("Load parameters")
        def _(ev) -> None:
            path = self.workspace.read_path(self.gui_params_path.value, "parameter file", (".json", ".toml"))
            self._apply_params(lambda: self.state.load_params_file(path, quiet=True))

        @self.gui_params_upload.on_upload
        @g("Upload parameters")
        def _(ev) -> None:
            f = ev.target.value
            path = self._upload_dir / security.safe_upload_name(f.name, "params.json")
            path.write_bytes(f.content)
            self._apply_params(lambda: self.state.load_params_file(path, quiet=True))

        @self.gui_params_download.on_click
        @g("Download parameters")
        def _(ev) -> None:
            import json

            if ev.client is not None:
                body = json.dumps(self.state.params.to_dict(), indent=2).encode() + b"\n"
                ev.client.send_file_download("vecloc-params.json", body)

        @self.gui_params_reset.on_click
        @g("Reset parameters")
        def _(ev) -> None:
            self._apply_params(self.state.reset_params)

    def _param_input(self, s, value):
        gui = self.server.gui
        label = f"{s.name} [{s.unit}]"
        hint = f"{s.doc} (range {s.min:g} to {s.max:g} {s.unit}; default {s.default:g})"
        if s.kind is bool:
            h = gui.add_checkbox(s.name, bool(value), hint=s.doc)
        else:
            step = s.step or (1 if s.kind is int else (s.max - s.min) / 1000)
            n_steps = (s.max - s.min) / step if step else 0
            if n_steps <= 20000:
                h = gui.add_slider(label, min=s.min, max=s.max, step=step, initial_value=value, hint=hint)
            else:
                h = gui.add_number(label, value, min=s.min, max=s.max, step=step, hint=hint)

        @self._guard(f"Parameter {s.stage}.{s.name}")
        def apply(ev) -> None:
            if self._syncing or ev.client is None:
                return
            v = ev.target.value
            v = round(v) if s.kind is int else (bool(v) if s.kind is bool else float(v))
            t_change = ev.target.update_timestamp  # when the server received the change
            self._apply_params(lambda: self.state.set_param(s.stage, s.name, v), t_change)

        # A coroutine runs on viser's event loop at once, where a plain callback would wait for a
        # worker thread: the change -> redraw path (about 2 ms) skips that queue. Nothing in it
        # waits for the event loop (messages are only queued), so it cannot block itself.
        async def on_update(ev) -> None:
            apply(ev)

        h.on_update(on_update)
        return h

    def _apply_params(self, change: Callable[[], Frame | None], t_change: float | None = None) -> None:
        """Apply a parameter change, redraw the scan on screen, and time it (change -> scene sent)."""
        t0 = time.time() if t_change is None else t_change
        frame = change()
        if frame is not None:
            self._draw(frame)
        dt_ms = 1e3 * (time.time() - t0)
        self.last_latency_ms = dt_ms
        self.latencies_ms.append(dt_ms)
        self._sync_param_inputs()
        self._update_status(force=True)

    def _sync_param_inputs(self) -> None:
        """Show the current parameter set in the GUI (after load or reset) without re-applying it."""
        values = self.state.params.to_dict()
        self._syncing = True
        try:
            for (stage, name), h in self._param_inputs.items():
                v = values[stage][name]
                if h.value != v:
                    h.value = v
        finally:
            self._syncing = False

    def _build_layers(self) -> None:
        gui = self.server.gui
        for key, (label, default) in LAYERS.items():
            cb = gui.add_checkbox(label, default)

            def make(k):
                def _(ev) -> None:
                    with self._draw_lock:
                        self.view.set_visible(k, bool(ev.target.value))
                        if k == "endpoint_ellipses" and self.state.frame is not None:
                            self._draw(self.state.frame)

                return _

            cb.on_update(make(key))

    # -- sources and maps --------------------------------------------------------------------------
    def open_replay(self, replay: sources.Replay, *, use_map: bool = True) -> None:
        self.gui_record.value = False
        frame = self.state.open_replay(replay, use_map=use_map, play=not self.config.paused)
        with self._draw_lock, self.server.atomic():
            if use_map and replay.map is not None:
                self.view.draw_map(self.state.map)
                self._map_info()
            self._draw_static_trajectories()
            self._draw(frame)
        if self._follow:  # new browsers start over the robot, 16 m across
            self.view.fit_camera(around_xy=frame.result.pose[:2], span_m=16.0)
        else:
            self.view.fit_camera()
        self.gui_timeline.max = max(1, len(replay) - 1)
        self.gui_timeline.disabled = False
        self.gui_init_pose.value = tuple(float(v) for v in replay.start_pose)
        self.gui_init_global.value = bool(replay.init_global)
        self._plot_serial = -1
        self._draw_global()
        self.notify("Source", f"{replay.name}: {replay.summary or f'{len(replay)} scans'}", "success")

    def _save_upload(self, ev) -> Path:
        """An uploaded file, kept in the server's upload folder under its own name."""
        f = ev.target.value
        path = self._upload_dir / security.safe_upload_name(f.name)
        path.write_bytes(f.content)
        return path

    def open_live(self, port: str, baud: int) -> None:
        src = sources.lms200_scans(port, baud)
        self._open_live_source(src)

    def _open_live_source(self, src: sources.LiveSource, init_pose=None) -> None:
        if isinstance(init_pose, str) or (init_pose is None and self.gui_init_global.value):
            pose = "global"  # no initial pose: global localization finds it
        else:
            pose = tuple(float(v) for v in (init_pose if init_pose is not None else self.gui_init_pose.value))
        self.state.open_live(src, init_pose=pose)
        self._draw_global()
        self.gui_timeline.disabled = True  # live: no timeline to scrub
        self._live_error_seen = None
        with self._draw_lock, self.server.atomic():
            for layer in ("odometry", "truth", "estimated"):
                self.view.clear_layer(layer)
        self.notify("Live", f"{src.name}: connecting ...")

    def _set_recording(self, on: bool) -> None:
        live = self.state.live
        if not on:
            if live is not None and live.recording:
                p = live.stop_recording()
                self.notify("Record", f"{live.recorded} scans written to {self.workspace.shown(p)}", "success")
            return
        try:
            text = self.gui_record_path.value.strip()
            # the path first: a refused one is refused whatever the source
            path = self.workspace.write_path(text, "record to", (".clf",)) if text else None
            if live is None:
                raise VeclocError("recording needs a live source: connect the LMS200 first")
            if path is None:
                path = self._config_folder(self.config.record_dir) / time.strftime("live-%Y%m%d-%H%M%S.clf")
        except VeclocError:
            self.gui_record.value = False
            raise
        p = live.start_recording(path)
        self.notify("Record", f"recording to {self.workspace.shown(p)}")

    def load_map_file(self, path: str | Path, layers: list[str] | None = None) -> None:
        p = Path(path)
        opts = {"layers": layers} if layers and p.suffix.lower() == ".dxf" else {}
        vm = load_map(p, **opts)
        names = [n.upper() for n in vm.layer_names]
        if not layers and "WALLS" in names and ({"OBSTACLES", "PATH"} & set(names)):
            # a simulator world file: the map is its WALLS layer, the rest is what the map lacks
            vm = vm.subset(vm.layer_ids == names.index("WALLS"))
            self.notify("Map", f"{p.name} is a simulated world: using its WALLS layer as the map")
        self.set_map(vm, f"loaded {p.name}")

    def set_map(self, vm: VectorMap, reason: str = "") -> None:
        """Use ``vm`` at once: the localizer, the map layer and the scan on screen (map editor contract)."""
        if len(vm) == 0:
            raise VeclocError("the map has no vectors")
        frame = self.state.set_map(vm)
        with self._draw_lock, self.server.atomic():
            self.view.draw_map(vm)
            if frame is not None:
                self._draw(frame)
        self._map_info()
        if reason:
            log.info("map changed: %s", reason)

    def _map_info(self) -> None:
        vm = self.state.map
        x0, y0, x1, y1 = vm.bbox_m
        src = Path(str(vm.meta.get("source", ""))).name
        self.gui_map_info.content = (
            f"{src + ': ' if src else ''}{len(vm)} vectors, layers {', '.join(vm.layer_names)}; "
            f"{x1 - x0:.1f} x {y1 - y0:.1f} m"
        )

    # -- drawing -----------------------------------------------------------------------------------
    def _show(self, frame: Frame | None) -> None:
        if frame is not None:
            self._draw(frame)
            self._update_status(force=True)

    def _draw(self, frame: Frame) -> None:
        with self._draw_lock, self.server.atomic():
            self.view.draw_frame(frame, self.state.map)
        self.server.flush()

    def _draw_static_trajectories(self) -> None:
        trajs = self.state.trajectories()
        for layer in ("odometry", "truth"):
            if layer in trajs:
                self.view.draw_trajectory(layer, trajs[layer], key=(id(self.state.replay),))
            else:
                self.view.clear_layer(layer)

    def _draw_estimated(self) -> None:
        st = self.state
        with st._lock:
            tr, k = st.track, st.index
            xy = tr.pose[: k + 1, :2]
            xy = xy[np.isfinite(xy).all(axis=1)]
        with self._draw_lock, self.server.atomic():
            self.view.draw_trajectory("estimated", xy, key=(id(tr),))

    def _update_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_status < _STATUS_S:
            return
        self._last_status = now
        text = status_markdown(self.state.status(), self.last_latency_ms, list(self.latencies_ms))
        if text != self._status_text:
            self._status_text = text
            self.gui_status.content = text
        lat = list(self.latencies_ms)
        if lat:
            self.gui_latency.content = (
                f"Change -> scene sent: **{lat[-1]:.1f} ms** (median {np.median(lat):.1f}, max {max(lat):.1f}, "
                f"{len(lat)} changes)"
            )
        prog = 100.0 * self.state.rerun_progress
        if abs(self.gui_progress.value - prog) > 0.5 or (prog >= 100 and self.gui_progress.value < 100):
            self.gui_progress.value = prog
        if self.state.frame is not None and self.state.live is None:
            k = self.state.frame.index
            if self.gui_timeline.value != k:
                self.gui_timeline.value = k

    def _update_plots(self) -> None:
        st = self.state
        if st.track_serial == self._plot_serial:
            return
        self._plot_serial = st.track_serial
        self.plots.update(st.plot_data())

    # -- the loop ----------------------------------------------------------------------------------
    def start(self) -> Dashboard:
        """Open the configured (or default) source and start the loop."""
        cfg = self.config
        if cfg.params_path:
            self._apply_params(lambda: self.state.load_params_file(cfg.params_path))
        self.state.set_speed(cfg.speed)
        try:
            if cfg.map_path:
                self.load_map_file(cfg.map_path, list(cfg.map_layers) if cfg.map_layers else None)
            if cfg.init_pose == "global":
                self.gui_init_global.value = True
            elif cfg.init_pose is not None:
                self.gui_init_pose.value = tuple(float(v) for v in cfg.init_pose)
            if cfg.log_path:
                self.open_replay(sources.load_replay(cfg.log_path, init_pose=cfg.init_pose), use_map=False)
            elif cfg.lms200_port:
                self.open_live(cfg.lms200_port, cfg.baud)
            else:
                rep = sources.builtin_trial(cfg.trial, speed_mps=cfg.trial_speed_mps, max_scans=cfg.max_scans)
                self.open_replay(self._with_init(rep), use_map=not cfg.map_path)
        except VeclocError as err:
            self.notify("Start", str(err), "error")
        self._attach_map_editor()
        self._thread = threading.Thread(target=self._loop, name="dashboard", daemon=True)
        self._thread.start()
        return self

    def _attach_map_editor(self) -> None:
        try:
            from app import mapedit_gui
        except ImportError:
            return
        try:
            with self._tabs.add_tab("Map editor"):
                self.map_editor = mapedit_gui.MapEditorPanel(
                    self.server,
                    workspace=self.workspace,
                    get_map=lambda: self.state.map,
                    set_map=self.set_map,
                    notify=self.notify,
                    get_scan_result=lambda: self.state.frame.result if self.state.frame is not None else None,
                )
        except Exception as err:  # the editor is optional; the dashboard runs without it
            log.exception("map editor failed to start")
            self.notify("Map editor", f"not available: {err}", "warning")

    def _loop(self) -> None:
        next_frame = time.monotonic()
        while not self._stop.is_set():
            try:
                self._loop_once()
            except VeclocError as err:
                self.notify("Error", str(err), "error")
            except Exception as err:
                log.exception("dashboard loop")
                self.notify("Internal error", f"{type(err).__name__}: {err}", "error")
                time.sleep(0.5)
            if self.state.live is None:
                next_frame += _FRAME_S
                delay = next_frame - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
                else:
                    next_frame = time.monotonic()

    def _loop_once(self) -> None:
        st = self.state
        live = st.live
        changed = st.tick(wait_s=0.05) if live is not None else st.tick()
        if changed and st.frame is not None:
            self._draw(st.frame)
            if self._follow:
                for client in list(self.server.get_clients().values()):
                    self.view.follow(client, st.frame.result.pose)
        now = time.monotonic()
        if now - self._last_plot > _PLOT_S:
            self._last_plot = now
            self._draw_estimated()
            self._update_plots()
        if st.global_serial != self._global_drawn:  # cleared by a new source or map
            self._draw_global()
        self._update_status()
        while st.errors:
            self.notify("Error", st.errors.popleft(), "error")
        if live is not None and live.error is not None and live.error is not self._live_error_seen:
            self._live_error_seen = live.error
            self.notify("Live source stopped", str(live.error), "error")

    def _on_connect(self, client: viser.ClientHandle) -> None:
        f = self.state.frame
        if self._follow and f is not None:
            self.view.fit_camera(client, around_xy=f.result.pose[:2], span_m=16.0)
        else:
            self.view.fit_camera(client)

    def _config_folder(self, text: str) -> Path:
        """A folder named in the configuration (the command line: trusted), relative to the workspace."""
        p = self.workspace.root / text
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise VeclocError(f"cannot create the folder {self.workspace.shown(p)}: {err.strerror}") from err
        return p

    def export_current(self, name: str = "") -> Path:
        """Export the run on screen as a static page (issue 8)."""
        from app.export import export_replay

        rep = self.state.replay
        if rep is None:
            raise VeclocError("only a replay can be exported (record the live run, then replay it)")
        if name and _safe_name(name) != name:
            raise VeclocError("page name: use letters, digits, '-' and '_' only")
        name = name or _safe_name(rep.name)
        out = self._config_folder(self.config.export_dir) / f"{name}.html"
        shown = self.workspace.shown(out)
        self.notify("Export", f"exporting {rep.name} to {shown} ...")

        def work() -> None:
            try:
                export_replay(rep, self.state.map, self.state.params, out, overwrite=True)
                self.notify("Export", f"wrote {shown}", "success")
            except VeclocError as err:
                self.notify("Export", str(err), "error")

        threading.Thread(target=work, name="export", daemon=True).start()
        return out

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.state.close()
        self.server.stop()
        security.release(self.policy)

    @property
    def url(self) -> str:
        """The address to open (with the token when one is needed)."""
        host = self.config.host
        if host in ("0.0.0.0", "::", ""):
            import socket

            host = socket.gethostname()
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.server.get_port()}/" + (f"?token={self.token}" if self.token else "")


def _free_port(host: str) -> int:
    """A port free on ``host`` now (port 0 asked: the access policy is registered for it before viser binds)."""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((host if host not in ("", "localhost") else "127.0.0.1", 0))
        return int(s.getsockname()[1])


def _safe_name(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in text).strip("-") or "run"


def status_markdown(st: dict, last_ms: float, lat: list[float]) -> str:
    """The status line: scan, vectors, matches, status, timings; replay speed or live rates."""
    if st.get("index", -1) < 0:
        return f"**{st['source']}**: waiting for the first scan"
    tm = st.get("timings_ms", {})
    state = "playing" if st["playing"] else "paused"
    line1 = (
        f"**scan {st['index'] + 1} / {st['n_scans']}** | **{st['n_vectors']} vectors** | "
        f"**{st['n_matches']} matches** | status **{st['status']}**"
        + (f" ({st['reason']})" if st.get("reason") else "")
    )
    line2 = (
        f"extract {tm.get('extract', 0):.2f} ms, match {tm.get('match', 0):.2f} ms, "
        f"estimate {tm.get('estimate', 0):.2f} ms, total {tm.get('total', 0):.2f} ms"
    )
    x, y, th = st["pose"]
    sx, sy, sth = st["sigma3"]
    if not st.get("pose_known", True):
        line3 = "pose unknown: global localization is gathering evidence"
    else:
        line3 = (
            f"pose {x:.2f} m, {y:.2f} m, {np.degrees(th):.1f} deg; "
            f"3-sigma {sx:.3f} m, {sy:.3f} m, {np.degrees(sth):.2f} deg"
        )
        if st.get("status") == "global":
            line3 = "best global hypothesis so far: " + line3
        elif st.get("status") == "lost":
            line3 = "lost (global localization is searching): " + line3
    if "error_m" in st:
        line3 += f"; error {st['error_m']:.3f} m, {np.degrees(st['error_rad']):.2f} deg"
    if "live_received" in st:
        line4 = (
            f"live {st['live_rate_hz']:.1f} scans/s: {st['live_received']} received, {st['live_processed']} processed, "
            f"{st['live_dropped']} stale dropped"
            + (f"; recording ({st['recorded']} written)" if st["recording"] else "")
        )
    else:
        line4 = f"{st['source']}: {state} at {st['speed']:g}x (measured {st['replay_factor']:.1f}x)"
    lat_txt = f"param change -> scene sent {last_ms:.1f} ms (max {max(lat):.1f})" if lat else "param change -> scene: -"
    rerun = "" if st["rerun_progress"] >= 1 else f"; re-run {100 * st['rerun_progress']:.0f} %"
    lines = [line1, line2, line3, f"{line4}; params v{st['version']}; {lat_txt}{rerun}"]
    if "global" in st:
        lines.append(global_line(st["global"]))
    return "  \n".join(lines)


def global_line(g: dict) -> str:
    """The status line's account of the last *Where am I?* (:meth:`app.state.GlobalSearch.summary`)."""
    n = g["n_hypotheses"]
    head = f"**Where am I?** (scan {g['scan'] + 1}): "
    if g["status"] == "found":
        head += f"**found** ({n} hypothes{'is' if n == 1 else 'es'})"
    elif g["status"] == "ambiguous":
        head += f"**ambiguous** with {n} hypotheses"
    else:
        head += "**none**" + (f" ({g['reason']})" if g.get("reason") else "")
    if "best_pose" in g:
        x, y, th = g["best_pose"]
        head += (
            f"; best {g['best_score']:.2f} at {x:.2f} m, {y:.2f} m, {np.degrees(th):.1f} deg, "
            f"explains {100 * g['best_explained']:.0f} %"
        )
        if "best_error_m" in g:
            head += f", {g['best_error_m']:.3f} m from the truth"
    head += f"; search {g['search_ms']:.0f} ms"
    if g.get("index_ms", 0) > 0:
        head += f" (+ pair index {g['index_ms']:.0f} ms, once per map)"
    return head


def global_markdown(gs: GlobalSearch | None) -> str:
    """The table of hypotheses under the *Where am I?* button."""
    if gs is None:
        return "No hypotheses: press *Where am I?* to search the whole map for the scan on screen."
    hyps = gs.result.hypotheses
    text = global_line(gs.summary())
    if not hyps:
        return text
    err = gs.errors_m()
    rows = ["| # | score | x [m] | y [m] | theta [deg] | explained |" + (" truth [m] |" if err is not None else "")]
    rows.append("|---|---|---|---|---|---|" + ("---|" if err is not None else ""))
    for i, h in enumerate(hyps[:10]):
        row = (
            f"| {i + 1} | {h.score:.2f} | {h.pose[0]:.2f} | {h.pose[1]:.2f} | {np.degrees(h.pose[2]):.1f} | "
            f"{100 * h.explained_fraction:.0f} % |"
        )
        rows.append(row + (f" {err[i]:.3f} |" if err is not None else ""))
    more = f"  \n({len(hyps) - 10} more)" if len(hyps) > 10 else ""
    return text + "\n\n" + "\n".join(rows) + more
