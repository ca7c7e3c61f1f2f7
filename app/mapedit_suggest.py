"""Map-check suggestions in the map editor: the DXF that ``vecloc map check ... --out-dxf FILE``
writes, read as suggestions to accept or reject one by one.

The file holds LINE entities [m] on two layers: ``CHECK_MISSING`` (map vectors the scans never
saw where they should have been visible) and ``CHECK_UNMAPPED`` (walls seen repeatedly that the
map lacks). They are drawn over the map in their own colours, the one chosen thick; *Accept*
on a missing one deletes its map vector, on an unmapped one adds the wall; *Reject* drops the
suggestion. Accepted suggestions are ordinary edits of :class:`app.mapedit.MapEditor` (undo and
redo, applied to the running localizer at once).
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from app.mapedit import EditError
from vecloc.vmap import VectorMap

__all__ = ["KINDS", "SUGGEST_COLORS", "Suggestion", "SuggestionsPanel", "find_vector", "read_suggestions"]

#: DXF layer -> kind
KINDS = {"CHECK_MISSING": "missing", "CHECK_UNMAPPED": "unmapped"}
#: the colour of each kind in the scene and the legend (distinct from the map's and the overlays')
SUGGEST_COLORS = {"missing": (170, 0, 80), "unmapped": (40, 210, 150)}
_WHAT = {"missing": "map vector never seen", "unmapped": "wall the map lacks"}


@dataclasses.dataclass(frozen=True)
class Suggestion:
    """One LINE of a map-check DXF: ``kind`` ``missing`` or ``unmapped``, ``segment`` (x1, y1, x2, y2) [m]."""

    kind: str
    segment: tuple[float, float, float, float]

    @property
    def length_m(self) -> float:
        x1, y1, x2, y2 = self.segment
        return float(np.hypot(x2 - x1, y2 - y1))

    def label(self, i: int) -> str:
        x1, y1, x2, y2 = self.segment
        return f"#{i + 1} {self.kind} {self.length_m:.2f} m at {0.5 * (x1 + x2):.2f}, {0.5 * (y1 + y2):.2f}"


def read_suggestions(path: str | Path | None = None, content: bytes | None = None) -> list[Suggestion]:
    """The LINEs on ``CHECK_MISSING`` and ``CHECK_UNMAPPED`` of a DXF file (or its bytes), in
    metres (``$INSUNITS``; unitless: metres), in file order. Other layers and entities are ignored."""
    import ezdxf

    if content is not None:
        with tempfile.TemporaryDirectory(prefix="vecloc-suggest-") as tmp:
            p = Path(tmp) / "check.dxf"
            p.write_bytes(content)
            return read_suggestions(p)
    p = Path(path)
    try:
        doc = ezdxf.readfile(p)
    except (OSError, ezdxf.DXFError) as err:
        raise EditError(f"{p.name}: not a readable DXF file ({err})") from err
    code = int(doc.header.get("$INSUNITS", 0) or 0)
    factor = ezdxf.units.METER_FACTOR[code] if 0 < code < len(ezdxf.units.METER_FACTOR) else None
    to_m = 1.0 / factor if factor else 1.0
    out = []
    for e in doc.modelspace().query("LINE"):
        kind = KINDS.get(str(e.dxf.layer).upper())
        if kind is None:
            continue
        a, b = e.dxf.start, e.dxf.end
        seg = tuple(to_m * float(v) for v in (a[0], a[1], b[0], b[1]))
        if np.isfinite(seg).all():
            out.append(Suggestion(kind, seg))
    if not out:
        raise EditError(
            f"{p.name}: no LINE on layers CHECK_MISSING or CHECK_UNMAPPED (made by vecloc map check --out-dxf?)"
        )
    return out


def find_vector(vm: VectorMap, segment, tol_m: float = 0.01) -> int | None:
    """The map vector with both ends within ``tol_m`` of ``segment``'s (either direction), or None."""
    s = np.asarray(segment, np.float64).reshape(4)
    seg = vm.segments
    fwd = np.maximum(np.hypot(*(seg[:, 0:2] - s[0:2]).T), np.hypot(*(seg[:, 2:4] - s[2:4]).T))
    rev = np.maximum(np.hypot(*(seg[:, 0:2] - s[2:4]).T), np.hypot(*(seg[:, 2:4] - s[0:2]).T))
    d = np.minimum(fwd, rev)
    if d.size == 0 or d.min() > tol_m:
        return None
    return int(np.argmin(d))


class SuggestionsPanel:
    """A *Map check suggestions* folder in the map editor (``ed``: :class:`app.mapedit_gui.MapEditorPanel`)."""

    def __init__(self, ed, workspace) -> None:
        self.ed = ed
        self.workspace = workspace
        self.items: list[Suggestion] = []
        self.pending: list[int] = []  # indices into items, not yet accepted or rejected
        self.accepted: list[int] = []
        self.rejected: list[int] = []
        gui = ed.server.gui
        with ed.gui_folder, gui.add_folder("Map check suggestions", expand_by_default=False):
            self.gui_path = gui.add_text(
                "Suggestions file", "", hint="the DXF of vecloc map check --out-dxf, in the workspace"
            )
            self.gui_load = gui.add_button("Load suggestions")
            self.gui_upload = gui.add_upload_button("Upload suggestions", mime_type=".dxf")
            self.gui_info = gui.add_markdown("")
            self.gui_choice = gui.add_dropdown("Suggestion", ("(none)",), initial_value="(none)")
            self.gui_layer = gui.add_text("Layer of accepted walls", "", hint="empty: the map's first layer")
            self.gui_accept = gui.add_button(
                "Accept", disabled=True, hint="missing: delete the vector; unmapped: add it"
            )
            self.gui_reject = gui.add_button("Reject", disabled=True)
            self.gui_clear = gui.add_button("Clear suggestions", disabled=True)
        g = ed._guarded
        self.gui_load.on_click(lambda _ev: g(self._load_path)())
        self.gui_upload.on_upload(lambda ev: g(self.load)(None, ev.target.value.content, ev.target.value.name))
        self.gui_accept.on_click(lambda _ev: g(self.accept)())
        self.gui_reject.on_click(lambda _ev: g(self.reject)())
        self.gui_clear.on_click(lambda _ev: g(self.clear)())
        self.gui_choice.on_update(lambda _ev: g(self._draw)())

    # -- loading ----------------------------------------------------------------------------------
    def _load_path(self) -> None:
        text = self.gui_path.value.strip()
        if not text:
            raise EditError("type the path of the map check's .dxf first")
        path = self.workspace.read_path(text, "suggestions file", (".dxf",))
        self.load(path)

    def load(self, path=None, content: bytes | None = None, name: str = "") -> None:
        """Read the suggestions (a path, or uploaded bytes), replacing any loaded before."""
        items = read_suggestions(path, content)
        self.items, self.pending, self.accepted, self.rejected = items, list(range(len(items))), [], []
        n_miss = sum(s.kind == "missing" for s in items)
        src = name or Path(path).name
        self.ed._say(f"{src}: {len(items)} suggestions ({n_miss} missing, {len(items) - n_miss} unmapped)")
        self._show()

    # -- deciding ---------------------------------------------------------------------------------
    @property
    def chosen(self) -> int | None:
        """The suggestion the dropdown names (an index into :attr:`items`), if it is still pending."""
        v = str(self.gui_choice.value)
        for i in self.pending:
            if self.items[i].label(i) == v:
                return i
        return self.pending[0] if self.pending else None

    def accept(self, i: int | None = None) -> None:
        """Accept suggestion ``i`` (default: the chosen one): a missing vector is deleted from the map,
        an unmapped wall added to it; then the next pending one is chosen."""
        i = self.chosen if i is None else i
        if i is None or i not in self.pending:
            raise EditError("no pending suggestion to accept")
        s = self.items[i]
        ed = self.ed
        if s.kind == "missing":
            k = find_vector(ed.editor.map, s.segment)
            if k is None:
                raise EditError(f"{s.label(i)}: the map has no such vector any more")
            ed._edit(lambda: ed.editor.delete(k))
        else:
            layer = self.gui_layer.value.strip() or ed.editor.map.layer_names[0]
            a, b = np.array(s.segment[0:2]), np.array(s.segment[2:4])
            ed._edit(lambda: ed.editor.add_vector(a, b, layer=layer, snap=False))
        self.pending.remove(i)
        self.accepted.append(i)
        self._show()

    def reject(self, i: int | None = None) -> None:
        """Drop suggestion ``i`` (default: the chosen one); the map is left as it is."""
        i = self.chosen if i is None else i
        if i is None or i not in self.pending:
            raise EditError("no pending suggestion to reject")
        self.pending.remove(i)
        self.rejected.append(i)
        self._show()

    def clear(self) -> None:
        self.items, self.pending, self.accepted, self.rejected = [], [], [], []
        self._show()

    # -- showing ----------------------------------------------------------------------------------
    def _show(self) -> None:
        options = tuple(self.items[i].label(i) for i in self.pending) or ("(none)",)
        self.gui_choice.options = options
        self.gui_choice.value = options[0]
        has = bool(self.pending)
        self.gui_accept.disabled = self.gui_reject.disabled = not has
        self.gui_clear.disabled = not self.items
        if self.items:
            n = {k: sum(self.items[i].kind == k for i in self.pending) for k in _WHAT}
            self.gui_info.content = (
                f"**{len(self.items)} suggestions**: {len(self.pending)} pending "
                f"({n['missing']} missing: {_WHAT['missing']}s; {n['unmapped']} unmapped: {_WHAT['unmapped']}s), "
                f"{len(self.accepted)} accepted, {len(self.rejected)} rejected"
            )
        else:
            self.gui_info.content = ""
        self._draw()

    def _draw(self) -> None:
        ed = self.ed
        chosen = self.chosen
        for kind in _WHAT:
            idx = [i for i in self.pending if self.items[i].kind == kind and i != chosen]
            seg = np.array([self.items[i].segment for i in idx], np.float64).reshape(-1, 4)
            ed._lines(f"/edit/suggest/{kind}", seg, SUGGEST_COLORS[kind], 4.0)
        seg = np.array([self.items[chosen].segment] if chosen is not None else [], np.float64).reshape(-1, 4)
        color = SUGGEST_COLORS[self.items[chosen].kind] if chosen is not None else (0, 0, 0)
        ed._lines("/edit/suggest/chosen", seg, color, 10.0)  # the one Accept / Reject act on: thick
        if chosen is not None:
            what = _WHAT[self.items[chosen].kind]
            ed.last_message = f"suggestion {self.items[chosen].label(chosen)}: {what}"
