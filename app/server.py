"""The dashboard: a viser server over one :class:`app.state.AppState`, and its panels.

The panels (:mod:`app.panels`: status, run, sources, tuning, layers, plots, map editor, and any
module added to the registry) only change the state; the scene (:class:`app.scene.SceneView`) is
redrawn from the state. One loop thread advances the source, redraws the scene when the frame on
screen changed (whoever changed it: the clock, a step, the timeline, a parameter, a new map), keeps
the camera over the robot, and lets every panel refresh what it shows from the state. Every
browser that connects sees the same scene and GUI. Known errors (a bad file, a port that does not
open) become notifications; the server keeps running.

The initial source opens in the loop thread, after the page is up: the first scan compiles (or
loads from numba's cache) the numeric kernels, and meanwhile the status says so.

Paths typed in the browser are resolved inside the workspace (:class:`app.security.Workspace`);
connections are checked before viser sees them (:class:`app.security.AccessPolicy`): see
docs/security.md. The small script of :mod:`app.browser` (top-down view, scale bar, keyboard,
pose drag) only presses the dashboard's own buttons and fills its own boxes.
"""

from __future__ import annotations

import collections
import functools
import logging
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from app import browser, panels, security, sources
from app.config import DashboardConfig
from app.scene import SceneView
from app.server_open import OpenServer, free_port, open_server
from app.server_sources import FIRST_FRAME_WAIT_S, FOLLOW_SPAN_M, TRIAL_FIRST_SCANS, DashboardSources
from app.state import AppState, Frame
from app.status import global_line, global_markdown, status_markdown  # noqa: F401  (re-exported)
from vecloc.errors import VeclocError
from vecloc.params import LocalizerParams
from vecloc.vmap import VectorMap

__all__ = ["FOLLOW_SPAN_M", "TRIAL_FIRST_SCANS", "Dashboard", "DashboardConfig"]

log = logging.getLogger(__name__)

_FRAME_S = 1.0 / 30.0  # scene refresh of replays [s]
_PLOT_S = 0.5  # plots and trajectories at most this often [s]
_REFRESH_S = 0.1  # panels refresh from the state at most this often [s]


def _looks_down(cam) -> bool:
    """The camera looks (about) straight down, as the top-down view places it a hair south of its target."""
    d = np.asarray(cam.look_at, float) - np.asarray(cam.position, float)
    return bool(d[2] < 0 and np.hypot(d[0], d[1]) <= 0.05 * abs(d[2]))


class Dashboard(DashboardSources):
    """The running dashboard; :meth:`start` opens the default source, :meth:`stop` ends everything."""

    def __init__(self, config: DashboardConfig | None = None, opened: OpenServer | None = None) -> None:
        """``opened``: the server of ``config`` already started (:func:`app.server_open.open_server`)."""
        self.config = cfg = config or DashboardConfig()
        self.workspace = security.Workspace.at(
            cfg.workspace or Path.cwd(),
            read_only=[sources.MAPS_DIR],
            extra_reads=[cfg.map_path, cfg.log_path, cfg.params_path],
            extra_writes=[cfg.params_path],
        )
        if opened is None:
            opened = open_server(cfg)
        self.server, self.token, self.policy = opened.server, opened.token, opened.policy
        # a re-run starts once a slider has rested, so it never competes with a drag for the interpreter
        placeholder = VectorMap.from_segments(np.array([[0.0, 0.0, 1.0, 0.0]]))
        self.state = AppState(placeholder, LocalizerParams(), rerun_delay_s=0.4)
        self.view = SceneView(self.server)
        self._draw_lock = self.view.lock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._opened = threading.Event()  # the initial source is open (or failed to)
        self._served = threading.Event()  # a browser has been sent a frame
        self._upload_dir = Path(tempfile.mkdtemp(prefix="vecloc-serve-"))
        self.latencies_ms: collections.deque[float] = collections.deque(maxlen=500)
        self.last_latency_ms = float("nan")
        self.loading = "Loading: opening the source and compiling the numeric kernels (numba; first run only) ..."
        self.follow = True
        self._drawn_serial = -1
        self._last_plot = 0.0
        self._last_refresh = 0.0
        self._last_initial = 0.0
        self._live_error_seen: BaseException | None = None
        self.panels: dict[str, object] = {}
        panels.build_all(self)  # fills self.panels in order
        self._connected: set[int] = set()
        self._connect_lock = threading.Lock()
        self.server.on_client_connect(self._on_connect)
        for client in list(self.server.get_clients().values()):  # came while the panels were built
            self._on_connect(client)

    # -- the panels by name (tests and scripts reach their controls through these) -----------------
    def panel(self, name: str):
        """The panel ``name`` (``run``, ``sources``, ``tuning``, ``layers``, ``plots``, ``editor``, ...)."""
        return self.panels[name]

    def __getattr__(self, name: str):
        # gui_* handles and helpers of the panels, as one object used to have them
        if name.startswith("gui_") or name in ("_param_inputs", "_hyp_options", "_selected_hypothesis"):
            for p in self.__dict__.get("panels", {}).values():
                if hasattr(p, name):
                    return getattr(p, name)
        raise AttributeError(name)

    @property
    def map_editor(self):
        ed = self.panels.get("editor")
        return None if ed is None else ed.editor

    # -- notifications and error handling ----------------------------------------------------------
    def notify(self, title: str, body: str, level: str = "info") -> None:
        """A notification in every connected browser (``level``: info, warning, error, success)."""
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

    guard = _guard

    # -- drawing -----------------------------------------------------------------------------------
    def show(self, frame: Frame | None) -> None:
        """Draw ``frame`` now (a change the user waits for) and refresh the status."""
        if frame is not None:
            self._draw(frame)
            self.refresh_panels(force=True)

    _show = show

    def _draw(self, frame: Frame) -> None:
        with self._draw_lock, self.server.atomic():
            self.view.draw_frame(frame, self.state.map)
            self._drawn_serial = frame.serial
        self.server.flush()
        if self.follow:
            self.follow_robot()

    def follow_robot(self, client: viser.ClientHandle | None = None) -> None:
        """Keep the camera(s) over the robot of the frame on screen (playing, paused, stepped or scrubbed)."""
        f = self.state.frame
        if f is None:
            return
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            self.view.follow(c, f.result.pose)
        now = time.monotonic()
        if now - self._last_initial > 0.5:  # new browsers start over the robot too
            self._last_initial = now
            self.view.fit_camera(around_xy=f.result.pose[:2], span_m=FOLLOW_SPAN_M)

    def redraw_map(self) -> None:
        with self._draw_lock, self.server.atomic():
            self.view.draw_map(self.state.map)
            if self.state.frame is not None:
                self.view.draw_frame(self.state.frame, self.state.map)

    def draw_static_trajectories(self) -> None:
        trajs = self.state.trajectories()
        for layer in ("odometry", "truth"):
            if layer in trajs:
                self.view.draw_trajectory(layer, trajs[layer], key=(id(self.state.replay),))
            else:
                self.view.clear_layer(layer)

    def draw_estimated(self) -> None:
        st = self.state
        with st._lock:
            tr, k = st.track, st.index
            xy = tr.pose[: k + 1, :2]
            xy = xy[np.isfinite(xy).all(axis=1)]
        with self._draw_lock, self.server.atomic():
            self.view.draw_trajectory("estimated", xy, key=(id(tr),))

    def refresh_panels(self, force: bool = False) -> None:
        """Every panel shows the state again (at most every ``_REFRESH_S`` unless ``force``)."""
        now = time.monotonic()
        if not force and now - self._last_refresh < _REFRESH_S:
            return
        self._last_refresh = now
        for name, p in self.panels.items():
            fn = getattr(p, "refresh", None)
            if fn is None:
                continue
            try:
                fn()
            except Exception:
                log.exception("panel %s failed to refresh", name)

    # -- parameters (the tuning panel and the loaders) ---------------------------------------------
    def apply_params(self, change: Callable[[], Frame | None], t_change: float | None = None) -> None:
        """Apply a parameter change, redraw the scan on screen, and time it (change -> scene sent)."""
        t0 = time.time() if t_change is None else t_change
        frame = change()
        if frame is not None:
            self._draw(frame)
        dt_ms = 1e3 * (time.time() - t0)
        self.last_latency_ms = dt_ms
        self.latencies_ms.append(dt_ms)
        tuning = self.panels.get("tuning")
        if tuning is not None:
            tuning.sync_inputs()
        self.refresh_panels(force=True)

    _apply_params = apply_params

    # -- the loop ----------------------------------------------------------------------------------
    def start(self, *, wait: bool = True) -> Dashboard:
        """Start the loop; it opens the configured (or default) source first. ``wait``: return once
        that source is open (``vecloc serve`` does not wait: the page explains the wait)."""
        self._thread = threading.Thread(target=self._run, name="dashboard", daemon=True)
        if wait:
            self.state.rerun_gate.set()
        else:  # re-runs wait for the first browser's first frame, at most FIRST_FRAME_WAIT_S
            self.state.rerun_gate.clear()
            gate = threading.Timer(FIRST_FRAME_WAIT_S, self.state.rerun_gate.set)
            gate.daemon = True
            gate.start()
        self._thread.start()
        if wait:
            self._opened.wait()
        return self

    def _run(self) -> None:
        self._open_initial()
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
        st.tick(wait_s=0.05) if live is not None else st.tick()
        f = st.frame
        if f is not None and f.serial != self._drawn_serial:  # the clock, a step, a seek, a change
            self._draw(f)
        now = time.monotonic()
        if now - self._last_plot > _PLOT_S:
            self._last_plot = now
            self.draw_estimated()
        self.refresh_panels()
        while st.errors:
            self.notify("Error", st.errors.popleft(), "error")
        if live is not None and live.error is not None and live.error is not self._live_error_seen:
            self._live_error_seen = live.error
            self.notify("Live source stopped", str(live.error), "error")

    def _on_connect(self, client: viser.ClientHandle) -> None:
        with self._connect_lock:  # once per client, whether it came before or after the panels
            if client.client_id in self._connected:
                return
            self._connected.add(client.client_id)
        browser.install(client, self)
        self.view.watch_camera(client)

        def place() -> None:
            f = self.state.frame
            if self.follow and f is not None:
                self.view.fit_camera(client, around_xy=f.result.pose[:2], span_m=FOLLOW_SPAN_M)
            else:
                self.view.fit_camera(client)

        place()

        def again() -> None:
            self._guard("Camera")(place)()
            if self.state.frame is not None:
                self._served.set()
                self.state.rerun_gate.set()

        # the browser applies its initial camera when it has the scene: place it again after that,
        # and whenever it reports a tilted camera in the top-down view, where the browser's controls
        # cannot tilt it: a loaded machine applied the browser's own initial camera after the timer,
        # and the rotation the 2D view locks would have kept that view tilted
        last = {"t": -1.0}

        @client.camera.on_update
        def _keep_top_down(cam) -> None:
            if self.state.view_3d or _looks_down(cam):
                return
            now = time.monotonic()
            if now - last["t"] < 0.5:
                return
            last["t"] = now
            threading.Thread(target=self._guard("Camera")(place), daemon=True).start()

        threading.Timer(0.8, again).start()

    def config_folder(self, text: str, *, create: bool = True) -> Path:
        """A folder named in the configuration (the command line: trusted), relative to the workspace."""
        p = self.workspace.root / text
        if create:
            try:
                p.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise VeclocError(f"cannot create the folder {self.workspace.shown(p)}: {err.strerror}") from err
        return p

    _config_folder = config_folder

    def export_current(self, name: str = "") -> Path:
        """Export the run on screen as a static page (issue 8)."""
        from app.export import export_replay

        rep = self.state.replay
        if rep is None:
            raise VeclocError("only a replay can be exported (record the live run, then replay it)")
        if name and safe_name(name) != name:
            raise VeclocError("page name: use letters, digits, '-' and '_' only")
        name = name or safe_name(rep.name)
        out = self.config_folder(self.config.export_dir) / f"{name}.html"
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
        from app.quiet import silent

        with silent():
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


_free_port = free_port


def safe_name(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in text).strip("-") or "run"
