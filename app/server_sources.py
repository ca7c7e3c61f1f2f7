"""The dashboard's sources and maps: opening a replay, a simulated trial (its first scans at once,
the rest from a thread), a live source or an upload, reading a map file (with a warning for plans
in the wrong units), switching maps, and the source ``vecloc serve`` was started with.

:class:`DashboardSources` is a part of :class:`app.server.Dashboard` (its base class): it uses the
dashboard's state, scene, panels and notifications, and holds no state of its own.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Callable
from pathlib import Path

from app import security, sources
from app.start import StartChoice
from vecloc.errors import VeclocError
from vecloc.vmap import VectorMap, load_map

__all__ = ["FIRST_FRAME_WAIT_S", "FOLLOW_SPAN_M", "TRIAL_FIRST_SCANS", "DashboardSources", "map_units_warning"]

log = logging.getLogger("app.server")

FOLLOW_SPAN_M = 16.0  # the view across the robot when following [m]
TRIAL_FIRST_SCANS = 300  # a simulated trial opens with these, the rest follows (about 8 s at 1x)
FIRST_FRAME_WAIT_S = 4.0  # the rest of a trial waits for a browser to get its first frame, at most this [s]


class DashboardSources:
    """Sources and maps of :class:`app.server.Dashboard` (see the module's text)."""

    # -- sources and maps --------------------------------------------------------------------------
    def open_replay(self, replay: sources.Replay, *, use_map: bool = True, growing: bool = False) -> None:
        frame = self.state.open_replay(replay, use_map=use_map, play=not self.config.paused, growing=growing)
        with self._draw_lock, self.server.atomic():
            if use_map and replay.map is not None:
                self.view.draw_map(self.state.map)
            self.draw_static_trajectories()
            self._draw(frame)
        if self.follow:  # new browsers start over the robot, FOLLOW_SPAN_M across
            self.view.fit_camera(around_xy=frame.result.pose[:2], span_m=FOLLOW_SPAN_M)
            for c in list(self.server.get_clients().values()):
                self.view.fit_camera(c, around_xy=frame.result.pose[:2], span_m=FOLLOW_SPAN_M)
        else:
            self.view.fit_camera()
        self.refresh_panels(force=True)
        self.notify("Source", f"{replay.name}: {replay.summary or f'{len(replay)} scans'}", "success")

    def open_trial(
        self,
        name: str,
        *,
        speed_mps: float = 0.3,
        max_scans: int | None = None,
        use_map: bool = True,
        adjust: Callable[[sources.Replay], sources.Replay] | None = None,
    ) -> sources.Replay:
        """Open a simulated trial: its first :data:`TRIAL_FIRST_SCANS` scans at once (the first frame
        does not wait for the whole simulation), the rest simulated in a thread and appended
        (:meth:`AppState.extend_replay`). ``adjust`` (init pose, global start) applies to both.
        Returns the replay opened first."""
        first = TRIAL_FIRST_SCANS if max_scans is None else min(int(max_scans), TRIAL_FIRST_SCANS)
        rep = sources.builtin_trial(name, speed_mps=speed_mps, max_scans=first)
        if adjust is not None:
            rep = adjust(rep)
        whole = max_scans is not None and max_scans <= first
        if not whole:  # its summary comes with the whole run
            rep = dataclasses.replace(rep, summary=f"simulated {name} world (the rest of the run is being simulated)")
        self.open_replay(rep, use_map=use_map, growing=not whole)
        if whole:
            return rep

        def rest() -> None:
            # the first browser gets its frame before the simulation takes the interpreter
            self._served.wait(FIRST_FRAME_WAIT_S)
            full = sources.builtin_trial(name, speed_mps=speed_mps, max_scans=max_scans)
            full = dataclasses.replace(full, init_pose=rep.init_pose, init_global=rep.init_global, map=rep.map)
            if len(full) > len(rep) and self.state.extend_replay(rep, full):
                with self._draw_lock, self.server.atomic():
                    self.draw_static_trajectories()
                self.refresh_panels(force=True)
                log.info("%s: %s", full.name, full.summary)
            elif len(full) <= len(rep):
                self.state.growing = False

        threading.Thread(target=self._guard("Simulated trial")(rest), name="simulate", daemon=True).start()
        return rep

    def open_live_source(self, src: sources.LiveSource, init_pose) -> None:
        self.state.open_live(src, init_pose=init_pose)
        self._live_error_seen = None
        with self._draw_lock, self.server.atomic():
            for layer in ("odometry", "truth", "estimated"):
                self.view.clear_layer(layer)
        self.refresh_panels(force=True)
        self.notify("Live", f"{src.name}: connecting ...")

    def save_upload(self, ev) -> Path:
        """An uploaded file, kept in the server's upload folder under its own name."""
        f = ev.target.value
        path = self._upload_dir / security.safe_upload_name(f.name)
        path.write_bytes(f.content)
        return path

    def load_map_file(
        self,
        path: str | Path,
        layers: list[str] | None = None,
        *,
        exclude_layers: list[str] | None = None,
        units: str | None = None,
    ) -> VectorMap:
        p = Path(path)
        opts: dict = {}
        if p.suffix.lower() == ".dxf":
            opts = {k: v for k, v in (("layers", layers), ("exclude_layers", exclude_layers), ("units", units)) if v}
        vm = load_map(p, **opts)
        names = [n.upper() for n in vm.layer_names]
        if not layers and "WALLS" in names and ({"OBSTACLES", "PATH"} & set(names)):
            # a simulator world file: the map is its WALLS layer, the rest is what the map lacks
            vm = vm.subset(vm.layer_ids == names.index("WALLS"))
            self.notify("Map", f"{p.name} is a simulated world: using its WALLS layer as the map")
        self.set_map(vm, f"loaded {p.name}")
        warning = map_units_warning(vm, self.state.params.segmentation.max_range_m, p.suffix.lower() == ".dxf")
        if warning:
            self.notify("Map", f"{p.name}: {warning}", "warning")
        return vm

    def set_map(self, vm: VectorMap, reason: str = "") -> None:
        """Use ``vm`` at once: the localizer, the map layer and the scan on screen (map editor contract)."""
        if len(vm) == 0:
            raise VeclocError("the map has no vectors")
        frame = self.state.set_map(vm)
        with self._draw_lock, self.server.atomic():
            self.view.draw_map(vm)
            if frame is not None:
                self._draw(frame)
        self.refresh_panels(force=True)
        if reason:
            log.info("map changed: %s", reason)

    def _open_initial(self) -> None:
        cfg = self.config
        if cfg.params_path:
            self.apply_params(lambda: self.state.load_params_file(cfg.params_path))
        self.state.set_speed(cfg.speed)
        try:
            if cfg.map_path:
                self.load_map_file(
                    cfg.map_path,
                    list(cfg.map_layers) if cfg.map_layers else None,
                    exclude_layers=list(cfg.map_exclude_layers) if cfg.map_exclude_layers else None,
                    units=cfg.map_units,
                )
            self.state.start = StartChoice.of(cfg.init_pose)  # the Run tab shows it
            if cfg.log_path:
                replay = self.panels["sources"].load_log(
                    Path(cfg.log_path), scan_topic=cfg.scan_topic, odom_topic=cfg.odom_topic
                )
                self.open_replay(dataclasses.replace(replay, **_init_fields(cfg.init_pose)), use_map=False)
            elif cfg.lms200_port:
                self.panels["sources"].open_live(cfg.lms200_port, cfg.baud)
            else:
                glob = (lambda r: dataclasses.replace(r, init_global=True)) if cfg.init_pose == "global" else None
                self.open_trial(
                    cfg.trial,
                    speed_mps=cfg.trial_speed_mps,
                    max_scans=cfg.max_scans,
                    use_map=not cfg.map_path,
                    adjust=glob,
                )
        except VeclocError as err:
            self.notify("Start", str(err), "error")
        finally:
            self.loading = ""
            self._opened.set()
            self.refresh_panels(force=True)
            self.server.flush()  # the status of the first frame goes out now, not with the next batch


def _init_fields(init_pose) -> dict:
    """The :class:`sources.Replay` fields for ``vecloc serve --init`` (a pose, ``"global"`` or None)."""
    if init_pose == "global":
        return {"init_global": True}
    return {"init_pose": init_pose}


def map_units_warning(vm: VectorMap, reach_m: float, dxf: bool) -> str:
    """A warning when the map's size against the scanner's reach says its units are wrong (a plan
    in inches read as mm is a few decimetres across), as ``vecloc localize`` diagnoses it; "" else."""
    from vecloc.commands.localize import UNITS_TOO_LARGE, UNITS_TOO_SMALL

    if len(vm) == 0 or not reach_m > 0:
        return ""
    x0, y0, x1, y1 = vm.bbox_m
    extent = max(x1 - x0, y1 - y0)
    ratio = extent / reach_m
    if UNITS_TOO_SMALL <= ratio <= UNITS_TOO_LARGE:
        return ""
    hint = "choose its drawing units (Units)" if dxf else "check the JSON map's 'units'"
    size = "small" if ratio < 1 else "large"
    return (
        f"the map is {x1 - x0:.2f} x {y1 - y0:.2f} m, very {size} for a scanner reaching {reach_m:.0f} m: "
        f"are its units right? {hint}"
    )
