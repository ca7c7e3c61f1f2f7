"""Layers tab: a toggle per layer of the scene, and the legend of every colour (the overlays, the
statuses of the estimate, the DXF layers of the map on screen)."""

from __future__ import annotations

import html

from app.mapedit_suggest import SUGGEST_COLORS
from app.scene_style import COLORS, LAYERS, LEGEND, layer_color
from app.track import STATUS_COLORS

__all__ = ["LayersPanel", "build", "legend_html"]


def _swatch(rgb) -> str:
    r, g, b = rgb
    return (
        f'<span style="display:inline-block;width:22px;height:6px;margin-right:6px;vertical-align:middle;'
        f'background:rgb({r},{g},{b})"></span>'
    )


def legend_html(layer_names=(), visible: dict | None = None) -> str:
    """The legend: one row per colour, the map's DXF layers named."""
    rows = []
    for i, name in enumerate(layer_names):
        rows.append(("map layer " + name, layer_color(name, i), "map"))
    rows += [(label, COLORS[key], layer) for label, key, layer in LEGEND]
    rows += [(f"estimate when {s}", c, "robot") for s, c in STATUS_COLORS.items() if s not in ("ok",)]
    rows += [
        ("map check: map vector never seen (CHECK_MISSING)", SUGGEST_COLORS["missing"], "suggestions"),
        ("map check: wall the map lacks (CHECK_UNMAPPED)", SUGGEST_COLORS["unmapped"], "suggestions"),
    ]
    out = ['<div data-vecloc="legend" style="font-size:0.85em;line-height:1.6">']
    for label, rgb, layer in rows:
        off = visible is not None and not visible.get(layer, True)
        style = ' style="opacity:0.4"' if off else ""
        out.append(f'<div data-legend="{html.escape(label)}"{style}>{_swatch(rgb)}{html.escape(label)}</div>')
    out.append(
        "<div>free side of a map vector: the tick at its middle; direction: its arrowhead</div>"
        "<div>grid: 1 m cells, 10 m sections; scale bar bottom left</div></div>"
    )
    return "".join(out)


class LayersPanel:
    def __init__(self, dash) -> None:
        self.dash = dash
        gui = dash.server.gui
        self._seen = None
        for key, (label, default) in LAYERS.items():
            cb = gui.add_checkbox(label, default)

            def make(k):
                def _(ev) -> None:
                    with dash._draw_lock:
                        dash.view.set_visible(k, bool(ev.target.value))
                        if k == "endpoint_ellipses" and dash.state.frame is not None:
                            dash._draw(dash.state.frame)
                    self._seen = None

                return _

            cb.on_update(make(key))
        with gui.add_folder("Legend"):
            self.gui_legend = gui.add_html("")

    def refresh(self) -> None:
        vm = self.dash.state.map
        key = (vm, tuple(sorted(self.dash.view.visible.items())))
        if key == self._seen:
            return
        self._seen = key
        self.gui_legend.content = legend_html(vm.layer_names, self.dash.view.visible)


def build(dash) -> LayersPanel:
    return LayersPanel(dash)
