"""The map editor panel's files: a plan read from a path in the workspace or an upload into a
preview (with its import options: layers, units, seeds), applied or discarded; the map saved in
the workspace or downloaded. :class:`EditorFiles` is a part of
:class:`app.mapedit_gui.MapEditorPanel` (its base class) and holds no state of its own."""

from __future__ import annotations

from pathlib import Path

from app.mapedit import EditError, ImportOptions, import_map, map_bytes, parse_layers, parse_points
from vecloc.errors import VeclocError

__all__ = ["EditorFiles"]


class EditorFiles:
    """Import, save and download of :class:`app.mapedit_gui.MapEditorPanel`."""

    def _on_upload(self, name: str, content: bytes) -> None:
        self._import_bytes, self._import_name, self._import_path = content, name, None
        self._preview()

    def _read_path(self) -> None:
        text = self.gui_path.value.strip()
        if not text:
            raise EditError("type the path of a .dxf or .json file first")
        path = self.workspace.read_path(text, "map file", (".dxf", ".json"))
        self._import_bytes, self._import_name, self._import_path = None, path.name, str(path)
        self._preview()

    def import_options(self) -> ImportOptions:
        units = self.gui_units.value
        seeds = parse_points(self.gui_seeds.value)
        return ImportOptions(
            layers=parse_layers(self.gui_layers.value),
            exclude_layers=parse_layers(self.gui_exclude.value),
            units=None if units == "from file" else units,
            orient_from=tuple(map(tuple, seeds.tolist())),
            both_sides=bool(self.gui_both_sides.value),
            clean=bool(self.gui_clean.value),
        )

    def _preview(self) -> None:
        if self._import_bytes is None and self._import_path is None:
            raise EditError("upload a file or read a path first")
        opts = self.import_options()
        try:
            if self._import_bytes is not None:
                vm = import_map(self._import_bytes, opts, name=self._import_name)
            else:
                vm = import_map(self._import_path, opts)
        except VeclocError:
            self.preview = None
            self._refresh()
            raise
        self.preview = vm
        self._import_outcome = ""
        self.last_message = f"preview of {self._import_name}: {len(vm)} vectors; Apply replaces the current map"
        self._refresh()

    def _apply_preview(self) -> None:
        if self.preview is None:
            raise EditError("nothing to apply: preview a file first")
        vm, self.preview = self.preview, None
        self._import_outcome = f"applied: **{len(vm)} vectors** are the map now (Undo takes it back)"
        try:
            self._edit(lambda: self.editor.replace(vm, f"import {self._import_name}"))
        except Exception:
            self._import_outcome = ""
            raise

    def _discard_preview(self) -> None:
        self.preview = None
        self._import_outcome = "preview discarded"
        self.last_message = "preview discarded"
        self._refresh()

    # -- output ---------------------------------------------------------------------------------
    def _save(self) -> None:
        text = self.gui_save_path.value.strip()
        if not text:
            raise EditError("type a path to save to (.dxf or .json)")
        path = self.workspace.write_path(text, "save as", (".dxf", ".json"))
        self._sync()
        out = self.editor.save(path, confirm=bool(self.gui_confirm.value))
        self.gui_confirm.value = False
        self.last_message = f"saved {len(self.editor.map)} vectors to {self.workspace.shown(out)}"
        self._notify("Map editor", self.last_message, "info")
        self._refresh_status()

    def download_name(self, fmt: str) -> str:
        src = str(self.editor.map.meta.get("source", "") or "map")
        stem = Path(src.removeprefix("upload:")).stem or "map"
        return f"{stem}-edited.{fmt}"

    def _download(self, client, fmt: str) -> None:
        self._sync()
        if client is None:
            raise EditError("no browser to send the download to")
        data = map_bytes(self.editor.map, fmt)
        client.send_file_download(self.download_name(fmt), data)
        self._say(f"sent {self.download_name(fmt)} ({len(data)} bytes)")

    # -- drawing --------------------------------------------------------------------------------
