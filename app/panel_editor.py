"""Map editor tab: :class:`app.mapedit_gui.MapEditorPanel` on the dashboard's map. The editor
follows the state's map: a map changed elsewhere (another trial, another file) is the editor's
map at the next refresh, so its summary and Save are never stale."""

from __future__ import annotations

__all__ = ["build"]


class EditorPanel:
    def __init__(self, dash) -> None:
        from app import mapedit_gui

        self.dash = dash
        st = dash.state
        self.editor = mapedit_gui.MapEditorPanel(
            dash.server,
            workspace=dash.workspace,
            get_map=lambda: st.map,
            set_map=lambda vm, reason="": dash.set_map(vm, reason),
            notify=lambda *args: dash.notify(*args),  # late: whatever notify the dashboard has then
            get_scan_result=lambda: st.frame.result if st.frame is not None else None,
        )
        self._seen = st.map
        from app.mapedit_suggest import SuggestionsPanel

        self.suggestions = SuggestionsPanel(self.editor, dash.workspace)

    def refresh(self) -> None:
        vm = self.dash.state.map
        if vm is not self._seen:
            self._seen = vm
            ed = self.editor
            if vm is ed.editor.map:
                return
            if ed.editor.can_undo:
                ed.sync()  # says that the history is gone
            else:  # nothing to lose: follow quietly
                ed.editor.reset(vm)
                ed.preview = None
                ed._guarded(ed._refresh)()


def build(dash) -> EditorPanel:
    return EditorPanel(dash)
