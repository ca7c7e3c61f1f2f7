"""Tuning tab: one control per parameter of the core (generated from
:func:`vecloc.params.field_specs`), the parameter files, and the A/B comparison
(:mod:`app.panel_ab`). A refused value (out of its range) is taken back on screen at once."""

from __future__ import annotations

import json

import numpy as np

from app import security
from vecloc.errors import VeclocError
from vecloc.params import field_specs

__all__ = ["TuningPanel", "build"]

TITLES = {
    "segmentation": "Step 1: segmentation",
    "matching": "Step 2: matching (odometry error bounds)",
    "estimation": "Step 3: estimation",
    "motion": "Motion model (prediction)",
}


class TuningPanel:
    def __init__(self, dash) -> None:
        self.dash = dash
        self._param_inputs: dict[tuple[str, str], object] = {}
        self._syncing = False
        gui, g = dash.server.gui, dash.guard
        self.gui_latency = gui.add_markdown("")
        self._latency_shown: tuple[int, float] | None = None
        self.gui_auto = gui.add_checkbox(
            "Re-run replay on change", True, hint="re-run the whole replay in the background after each change"
        )
        self.gui_rerun = gui.add_button("Re-run whole replay now")
        specs = field_specs()
        values = dash.state.params.to_dict()
        for stage in dict.fromkeys(s.stage for s in specs):
            with gui.add_folder(TITLES.get(stage, stage), expand_by_default=stage in ("segmentation", "matching")):
                for s in (s for s in specs if s.stage == stage):
                    self._param_inputs[(s.stage, s.name)] = self._param_input(s, values[s.stage][s.name])
        with gui.add_folder("Parameter files"):
            self.gui_params_path = gui.add_text(
                "File",
                dash.workspace.box_text(dash.config.params_path) or "params.json",
                hint="a .json or .toml file in the workspace",
            )
            self.gui_params_save = gui.add_button("Save")
            self.gui_params_load = gui.add_button("Load")
            self.gui_params_upload = gui.add_upload_button("Upload parameters")
            self.gui_params_download = gui.add_button("Download parameters")
            self.gui_params_reset = gui.add_button("Reset to defaults")
        try:
            from app.panel_ab import ABPanel
        except ImportError:
            self.ab = None
        else:
            self.ab = ABPanel(dash)

        @self.gui_auto.on_update
        def _(ev) -> None:
            dash.state.auto_rerun = bool(ev.target.value)

        @self.gui_rerun.on_click
        @g("Re-run")
        def _(ev) -> None:
            if dash.state.start_rerun() is None:
                raise VeclocError("only a replay can be re-run")

        @self.gui_params_save.on_click
        @g("Save parameters")
        def _(ev) -> None:
            path = dash.workspace.write_path(self.gui_params_path.value, "parameter file", (".json",))
            p = dash.state.save_params_file(path, overwrite=True)
            dash.notify("Parameters", f"saved to {dash.workspace.shown(p)}", "success")

        @self.gui_params_load.on_click
        @g("Load parameters")
        def _(ev) -> None:
            path = dash.workspace.read_path(self.gui_params_path.value, "parameter file", (".json", ".toml"))
            dash.apply_params(lambda: dash.state.load_params_file(path, quiet=True))

        @self.gui_params_upload.on_upload
        @g("Upload parameters")
        def _(ev) -> None:
            f = ev.target.value
            path = dash._upload_dir / security.safe_upload_name(f.name, "params.json")
            path.write_bytes(f.content)
            dash.apply_params(lambda: dash.state.load_params_file(path, quiet=True))

        @self.gui_params_download.on_click
        @g("Download parameters")
        def _(ev) -> None:
            if ev.client is not None:
                body = json.dumps(dash.state.params.to_dict(), indent=2).encode() + b"\n"
                ev.client.send_file_download("vecloc-params.json", body)

        @self.gui_params_reset.on_click
        @g("Reset parameters")
        def _(ev) -> None:
            dash.apply_params(dash.state.reset_params)

    def _param_input(self, s, value):
        gui = self.dash.server.gui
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

        def apply(ev) -> None:
            if self._syncing or ev.client is None:
                return
            v = ev.target.value
            try:
                v = round(v) if s.kind is int else (bool(v) if s.kind is bool else float(v))
                t_change = ev.target.update_timestamp  # when the server received the change
                self.dash.apply_params(lambda: self.dash.state.set_param(s.stage, s.name, v), t_change)
            except VeclocError as err:
                self.dash.notify(f"Parameter {s.stage}.{s.name}", str(err), "error")
                self.sync_inputs()  # the refused value leaves the box and the slider: the value in force is back
            except (TypeError, ValueError) as err:
                self.dash.notify(f"Parameter {s.stage}.{s.name}", f"not a number: {err}", "error")
                self.sync_inputs()

        # A coroutine runs on viser's event loop at once, where a plain callback would wait for a
        # worker thread: the change -> redraw path (about 2 ms) skips that queue. Nothing in it
        # waits for the event loop (messages are only queued), so it cannot block itself.
        async def on_update(ev) -> None:
            apply(ev)

        h.on_update(on_update)
        return h

    def sync_inputs(self) -> None:
        """Show the current parameter set in the GUI (after load, reset or a refusal) without re-applying it."""
        values = self.dash.state.params.to_dict()
        self._syncing = True
        try:
            for (stage, name), h in self._param_inputs.items():
                v = values[stage][name]
                if h.value != v:
                    h.value = v
        finally:
            self._syncing = False

    def refresh(self) -> None:
        lat = self.dash.latencies_ms
        if lat and (len(lat), lat[-1]) != self._latency_shown:
            self._latency_shown = (len(lat), lat[-1])
            ms = list(lat)
            self.gui_latency.content = (
                f"Change -> scene sent: **{ms[-1]:.1f} ms** (median {np.median(ms):.1f}, max {max(ms):.1f}, "
                f"{len(ms)} changes)"
            )
        if self.ab is not None:
            self.ab.refresh()


def build(dash) -> TuningPanel:
    return TuningPanel(dash)
