"""Run tab, first part: playback, the view, the pose (2D Pose Estimate by drag or typed, the
initial pose) and *Where am I?* (global localization on the scan on screen)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from app import browser
from app.start import StartChoice
from app.state import SPEEDS
from app.status import global_markdown
from vecloc.errors import VeclocError

__all__ = ["RunPanel", "build", "parse_pose_deg", "screen_to_plane_xy"]


def _fmt_speed(x: float) -> str:
    return f"{x:g}x"


def parse_pose_deg(text: str) -> tuple[float, float, float]:
    """``x, y, heading`` [m, m, deg] -> (x, y, theta) [m, m, rad]."""
    parts = [p for p in str(text).replace(",", " ").replace(";", " ").split() if p]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise VeclocError(f"pose: expected 'x, y, heading' in metres, metres, degrees, got {text!r}")
    return vals[0], vals[1], math.radians(vals[2])


def screen_to_plane_xy(cam, u: float, v: float) -> np.ndarray | None:
    """Where the ray through canvas point (u, v) in [0, 1] (OpenCV: +x right, +y down) of viser's
    camera ``cam`` meets the z = 0 plane [m]; None when it does not."""
    w, x, y, z = (float(c) for c in cam.wxyz)
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    f = 0.5 / math.tan(0.5 * float(cam.fov))  # focal length in canvas heights
    d = r @ np.array([(u - 0.5) * float(cam.aspect) / f, (v - 0.5) / f, 1.0])
    o = np.asarray(cam.position, np.float64)
    if abs(d[2]) < 1e-12:
        return None
    s = -o[2] / d[2]
    return None if s < 0 else o[:2] + s * d[:2]


class RunPanel:
    def __init__(self, dash) -> None:
        self.dash = dash
        self.gui = dash.server.gui
        self._hyp_options: tuple[str, ...] = ()
        self._global_drawn = -1
        self._playing_sent: bool | None = None
        self._replay_seen = None
        self._build_playback()
        self._build_pose()
        self._build_global()

    # -- playback ----------------------------------------------------------------------------------
    def _build_playback(self) -> None:
        gui, dash, g = self.gui, self.dash, self.dash.guard
        with gui.add_folder("Playback"):
            self.gui_transport = gui.add_button_group("Transport", ("|<", "<", "Play", "Pause", ">"))
            # 1-based, as the status line counts
            self.gui_timeline = gui.add_slider("Scan", min=1, max=2, step=1, initial_value=1)
            self.gui_speed = gui.add_dropdown(
                "Speed",
                [_fmt_speed(s) for s in SPEEDS],
                initial_value=_fmt_speed(min(SPEEDS, key=lambda s: abs(math.log(s / dash.config.speed)))),
            )
            self.gui_loop = gui.add_checkbox("Loop", True)
            self.gui_follow = gui.add_checkbox("Follow robot", True, hint="keep the camera over the robot")
            self.gui_fit = gui.add_button("Fit view to map")
            self.gui_orbit = gui.add_checkbox(
                "3D orbit view", False, hint="off: a locked top-down, north-up 2D view (drag pans, wheel zooms)"
            )
            self.gui_keys = gui.add_markdown(
                "Keys: space play/pause, left/right arrow one scan; map editor: Delete, Ctrl+Z, Ctrl+Shift+Z"
            )

        @self.gui_transport.on_click
        @g("Playback")
        def _(ev) -> None:
            v, st = ev.target.value, dash.state
            if v == "Play":
                st.play()
            elif v == "Pause":
                st.pause()
            elif v == "<":
                dash.show(st.step(-1))
            elif v == ">":
                dash.show(st.step(+1))
            elif v == "|<":
                st.pause()
                dash.show(st.seek(0))

        @self.gui_timeline.on_update
        @g("Timeline")
        def _(ev) -> None:
            if ev.client is None:  # the loop moved the slider
                return
            dash.show(dash.state.seek(int(ev.target.value) - 1))

        @self.gui_speed.on_update
        @g("Speed")
        def _(ev) -> None:
            dash.state.set_speed(float(str(ev.target.value).rstrip("x")))

        @self.gui_loop.on_update
        def _(ev) -> None:
            dash.state.loop = bool(ev.target.value)

        @self.gui_follow.on_update
        def _(ev) -> None:
            dash.follow = bool(ev.target.value)
            if dash.follow:
                dash.follow_robot()

        @self.gui_fit.on_click
        def _(ev) -> None:
            self.gui_follow.value = False
            dash.follow = False
            if ev.client is not None:
                dash.view.fit_camera(ev.client)

        @self.gui_orbit.on_update
        def _(ev) -> None:
            dash.state.view_3d = bool(ev.target.value)
            for c in list(dash.server.get_clients().values()):
                browser.set_view(c, "3d" if ev.target.value else "2d")
                if not ev.target.value:
                    dash.view.fit_camera(c) if not dash.follow else dash.follow_robot(c)

    # -- pose --------------------------------------------------------------------------------------
    def _build_pose(self) -> None:
        gui, dash, g = self.gui, self.dash, self.dash.guard
        with gui.add_folder("Pose"):
            self.gui_pose_estimate = gui.add_button(
                "2D Pose Estimate",
                hint="then press on the map at the robot's position and drag toward its heading (as in RViz)",
            )
            self.gui_where = gui.add_button(
                "Where am I?", hint="global localization on the scan on screen, with no prior pose"
            )
            self.gui_pose = gui.add_text(
                "Pose (x m, y m, heading deg)", "", hint="type a pose and press Set pose, or drag one on the map"
            )
            self.gui_set_pose = gui.add_button(
                "Set pose", hint="the localizer starts again there, at the scan on screen"
            )
            self.gui_init_pose = gui.add_vector3("Initial pose (x m, y m, heading deg)", (0.0, 0.0, 0.0), step=0.01)
            self.gui_init_global = gui.add_checkbox(
                "Start with global localization",
                False,
                hint="init global: no initial pose, the localizer finds it (restart, trials, logs and the LMS200)",
            )
            self.gui_restart = gui.add_button("Restart from initial pose")
        self._showing = False
        self._start_shown = dash.state.start
        self._show_start(dash.state.start)

        @self.gui_init_pose.on_update
        @self.gui_init_global.on_update
        def _(ev) -> None:
            if not self._showing:  # a browser (or a script) changed them
                dash.state.start = self._start_shown = self._start_from_controls()  # the other panels read it

        @self.gui_pose_estimate.on_click
        def _(ev) -> None:
            if ev.client is not None:
                browser.set_pose_mode(ev.client, True)

        @self.gui_pose.on_update
        @g("2D Pose Estimate")
        def _(ev) -> None:
            text = str(ev.target.value).strip()
            if not text.startswith("drag ") or ev.client is None:
                return
            u0, v0, u1, v1 = (float(p) for p in text.split()[1:5])
            cam = ev.client.camera
            a, b = screen_to_plane_xy(cam, u0, v0), screen_to_plane_xy(cam, u1, v1)
            if a is None or b is None:
                raise VeclocError("the drag did not land on the map plane")
            th = math.atan2(b[1] - a[1], b[0] - a[0]) if np.hypot(*(b - a)) > 1e-9 else 0.0
            self.set_pose((float(a[0]), float(a[1]), th))

        @self.gui_set_pose.on_click
        @g("Set pose")
        def _(ev) -> None:
            self.set_pose(parse_pose_deg(self.gui_pose.value))

        @self.gui_restart.on_click
        @g("Restart")
        def _(ev) -> None:
            start = dash.state.start = self._start_from_controls()
            glob, pose = start.global_, start.pose
            st = dash.state
            if st.live is not None:
                st.reset_live("global" if glob else pose)
                return
            if st.replay is None:
                raise VeclocError("no source to restart")
            dash.open_replay(dataclasses.replace(st.replay, init_pose=pose, init_global=glob), use_map=False)

    def set_pose(self, pose) -> None:
        """The localizer starts again at ``pose`` (x, y, theta) [m, m, rad] at the scan on screen."""
        x, y, th = (float(v) for v in pose)
        self.gui_pose.value = f"{x:.3f}, {y:.3f}, {math.degrees(th):.1f}"
        frame = self.dash.state.set_pose(np.array([x, y, th]))
        if frame is not None:
            self.dash.show(frame)
            self.dash.draw_estimated()
        self.dash.notify(
            "2D Pose Estimate", f"the localizer starts again at {x:.2f} m, {y:.2f} m, {math.degrees(th):.1f} deg"
        )

    def _show_start(self, start: StartChoice) -> None:
        """The initial pose controls as ``start`` says (a change they report sets the same choice)."""
        x, y, th = start.pose
        self._showing = True  # the controls' own update callbacks leave the choice as it is
        try:
            self.gui_init_pose.value = (x, y, math.degrees(th))
            self.gui_init_global.value = start.global_
        finally:
            self._showing = False
        self._start_shown = start

    def _start_from_controls(self) -> StartChoice:
        x, y, deg = (float(v) for v in self.gui_init_pose.value)
        return StartChoice((x, y, math.radians(deg)), bool(self.gui_init_global.value))

    # -- Where am I? -------------------------------------------------------------------------------
    def _build_global(self) -> None:
        gui, dash, g = self.gui, self.dash, self.dash.guard
        with gui.add_folder("Where am I?"):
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
            with dash._draw_lock, dash.server.atomic():
                dash.view.draw_hypotheses(dash.state.global_search, self._selected_hypothesis())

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
            dash.state.clear_global()
            self._draw_global()

    def where_am_i(self):
        gs = self.dash.state.where_am_i()
        self._draw_global()
        self.dash.refresh_panels(force=True)
        return gs

    def adopt_hypothesis(self, i: int) -> None:
        st = self.dash.state
        frame = st.adopt_hypothesis(i)
        if frame is not None:
            self.dash.show(frame)
            self.dash.draw_estimated()
        h = st.global_search.result.hypotheses[i] if st.global_search else None
        if h is not None:
            x, y, th = (float(v) for v in h.pose)
            self.dash.notify(
                "Adopt hypothesis", f"the localizer starts again at {x:.2f} m, {y:.2f} m, {math.degrees(th):.1f} deg"
            )

    def _selected_hypothesis(self) -> int | None:
        """The hypothesis chosen in the dropdown (a value the server did not offer is none)."""
        v = str(self.gui_hypothesis.value)
        return self._hyp_options.index(v) if v in self._hyp_options else None

    def _draw_global(self) -> None:
        """The hypotheses in the scene, the dropdown and the table, after a search or a clear."""
        dash, st = self.dash, self.dash.state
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
        with dash._draw_lock, dash.server.atomic():
            dash.view.draw_hypotheses(gs, 0 if options else None)
        dash.server.flush()

    # -- following the state -----------------------------------------------------------------------
    def refresh(self) -> None:
        st = self.dash.state
        if st.global_serial != self._global_drawn:  # cleared by a new source or map
            self._draw_global()
        live = st.live is not None
        if self.gui_timeline.disabled != live:
            self.gui_timeline.disabled = live
        if st.replay is not None and not live:
            n = max(2, len(st.replay))
            if self.gui_timeline.max != n:
                self.gui_timeline.max = n
            if st.frame is not None and self.gui_timeline.value != st.frame.index + 1:
                self.gui_timeline.value = st.frame.index + 1
        if st.replay is not None and st.replay is not self._replay_seen:
            self._replay_seen = rep = st.replay
            st.start = StartChoice(tuple(float(v) for v in rep.start_pose), bool(rep.init_global))
        if st.start is not self._start_shown:
            self._show_start(st.start)
        if st.playing != self._playing_sent:
            self._playing_sent = st.playing
            for c in list(self.dash.server.get_clients().values()):
                browser.set_playing(c, st.playing)


def build(dash) -> RunPanel:
    return RunPanel(dash)
