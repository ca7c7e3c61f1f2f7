"""The dashboard's own script in every browser (``static/dashboard.js``), sent over viser's
websocket when a browser connects: the locked top-down view, the scale bar, the keyboard and the
drag of a 2D Pose Estimate. The script loads nothing and reaches the server only through the
dashboard's own controls, so everything it sends is checked as any other input (see
docs/security.md)."""

from __future__ import annotations

import functools
import json
import logging
from pathlib import Path

import viser
from viser import _messages

__all__ = ["install", "run", "set_playing", "set_pose_mode", "set_view"]

log = logging.getLogger(__name__)

SCRIPT = Path(__file__).resolve().parent.parent / "static" / "dashboard.js"


@functools.cache
def _script() -> str:
    return SCRIPT.read_text(encoding="utf-8")


def run(client: viser.ClientHandle, source: str) -> None:
    """Run ``source`` in one browser (a call on the script's ``window.__vecloc``)."""
    try:
        client._websock_connection.queue_message(_messages.RunJavascriptMessage(source=source))
    except Exception:  # a browser that just went away
        log.debug("script to a closing client failed", exc_info=True)


def install(client: viser.ClientHandle, dash=None) -> None:
    """The script, then the state it shows (the view mode, playing or not)."""
    run(client, _script())
    if dash is not None:
        set_view(client, "3d" if dash.state.view_3d else "2d")
        set_playing(client, bool(dash.state.playing))


def set_view(client: viser.ClientHandle, mode: str) -> None:
    """``"2d"``: locked top-down, north-up (drag pans, the wheel zooms to the cursor); ``"3d"``: orbit."""
    run(client, f"window.__vecloc && window.__vecloc.setView({json.dumps(mode)});")


def set_playing(client: viser.ClientHandle, playing: bool) -> None:
    """What the space bar does next (Pause while playing, Play while paused)."""
    run(client, f"if (window.__vecloc) window.__vecloc.playing = {'true' if playing else 'false'};")


def set_pose_mode(client: viser.ClientHandle, on: bool) -> None:
    """The next press and drag on the map is a 2D Pose Estimate."""
    run(client, f"if (window.__vecloc) window.__vecloc.poseMode = {'true' if on else 'false'};")
