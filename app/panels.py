"""The dashboard's panels: one module per panel, hooked in by one line of :data:`PANELS`.

A panel module has ``build(dash) -> panel``: called once inside its tab (``None``: above the tabs),
it adds its controls with ``dash.server.gui`` and returns an object, optionally with ``refresh()``,
which the loop calls about ten times a second to show the state again (cheap: compare a serial of
:class:`app.state.AppState` with the one last shown). Panels change only the state (through
``dash.state`` and the dashboard's few shared operations: ``dash.open_replay``, ``dash.set_map``,
``dash.apply_params``, ``dash.show``); they never call each other. The scene follows the state.

A module listed here that is not installed is skipped, so a panel can be added before its module
lands (the Tune panel of ``app/tune_panel.py``).
"""

from __future__ import annotations

import importlib
import logging

__all__ = ["PANELS", "build_all"]

log = logging.getLogger(__name__)

#: (name, tab or None for the area above the tabs, module)
PANELS: tuple[tuple[str, str | None, str], ...] = (
    ("status", None, "app.panel_status"),
    ("run", "Run", "app.panel_run"),
    ("sources", "Run", "app.panel_sources"),
    ("tuning", "Tuning", "app.panel_tuning"),
    ("tune", "Tune", "app.tune_panel"),
    ("layers", "Layers", "app.panel_layers"),
    ("plots", "Plots", "app.panel_plots"),
    ("eval", "Eval", "app.panel_eval"),
    ("editor", "Map editor", "app.panel_editor"),
)


def build_all(dash) -> dict[str, object]:
    """Every panel of :data:`PANELS` whose module is installed, built in order into ``dash.panels``
    (a panel may use those built before it)."""
    gui = dash.server.gui
    built: dict[str, object] = dash.panels
    tabs = None
    tab_handles: dict[str, object] = {}
    for name, tab, module in PANELS:
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise
            continue
        if tab is None:
            built[name] = mod.build(dash)
            continue
        if tabs is None:
            tabs = gui.add_tab_group()
        if tab not in tab_handles:
            tab_handles[tab] = tabs.add_tab(tab)
        with tab_handles[tab]:
            try:
                built[name] = mod.build(dash)
            except Exception:  # an optional panel that fails leaves the others working
                if name in ("run", "sources", "tuning"):
                    raise
                log.exception("panel %s failed to start", name)
    return built
