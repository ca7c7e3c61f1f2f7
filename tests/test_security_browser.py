"""Issue 13, items 1-3 in headless Chromium: a hostile page and a hostile user of the dashboard.

- every path box (log file, map file, parameter file save and load, record to, export name,
  LMS200 port, the map editor's path and save-as) refuses ``../`` paths, absolute paths and
  symbolic links out of the workspace, with one message that says nothing about the file; no file
  outside is written, none is read, and a foreign JSON loaded as parameters is not quoted;
- a page of another site cannot open the dashboard's WebSocket, and a host name that rebinds to
  127.0.0.1 gets nothing;
- on 0.0.0.0 the page needs the access token: none or a wrong one shows only a refusal, the right
  one (``?token=``) loads the dashboard, which then talks over its WebSocket with the cookie.
"""

from __future__ import annotations

import contextlib
import functools
import http.server
import json
import os
import re
import threading
import time
from pathlib import Path

import pytest
import viser

from app.measure import CHROMIUM
from app.measure import CHROMIUM_ARGS as ARGS
from app.server import Dashboard, DashboardConfig

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
]

SECRET = {"aws_secret_access_key_stage": {"key": "AKIA-SECRET-VALUE"}}
LEAKS = ("AKIA", "aws_secret", "root:x:0", "outside")
STATUS = re.compile(r"scan (\d+) / (\d+) \|")
REFUSED_READ = "only files inside the workspace can be opened here"
REFUSED_WRITE = "only files inside the workspace can be written here"


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("sec")
    ws, out = root / "ws", root / "outside"
    ws.mkdir()
    out.mkdir()
    (out / "secret.json").write_text(json.dumps(SECRET))
    (out / "run.clf").write_text("ODOM 0 0 0 0 0 0 1.0 robot 1.0\n")
    (out / "map.json").write_text(json.dumps({"format": "vecloc-map", "version": 1, "vectors": [[0, 0, 1, 0]]}))
    (ws / "foreign.json").write_text(json.dumps(SECRET))
    (ws / "link-out.json").symlink_to(out / "secret.json")
    (ws / "linkdir").symlink_to(out, target_is_directory=True)
    return ws, out


def _start(ws: Path, **kw) -> Dashboard:
    d = Dashboard(DashboardConfig(port=0, trial="clean", max_scans=60, paused=True, **kw))
    d.notes = []
    notify = d.notify

    def record(title, body, level="info"):
        d.notes.append((title, body, level))
        notify(title, body, level)

    d.notify = record
    return d.start()


@pytest.fixture(scope="module")
def local(tree):
    ws, _ = tree
    cwd = os.getcwd()
    os.chdir(ws)  # no --workspace: the folder it was started in
    try:
        d = _start(ws)
    finally:
        os.chdir(cwd)
    assert d.workspace.root == ws.resolve()
    yield d
    d.stop()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=CHROMIUM, args=[*ARGS, "--host-resolver-rules=MAP evil.example.com 127.0.0.1"]
        )
        yield b
        b.close()


def _page(browser, url):
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.set_default_timeout(15_000)
    page.goto(url)
    return page


def _status(page, timeout_s: float = 30.0) -> tuple[int, int]:
    deadline = time.monotonic() + timeout_s
    while True:
        m = STATUS.search(page.inner_text("body"))
        if m:
            return int(m.group(1)), int(m.group(2))
        assert time.monotonic() < deadline, "the status line never showed the scans"
        page.wait_for_timeout(100)


def _row(page, label: str):
    return (
        page.get_by_text(label, exact=True)
        .first.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
        .locator("input")
        .first
    )


def _expand(page, folder: str) -> None:
    page.get_by_text(folder, exact=True).first.click()
    page.wait_for_timeout(300)


def _try(dash, page, label: str, value: str, button: str, expect: str, *, inside: bool = False) -> str:
    """Type ``value`` into the box ``label``, press ``button``; the message that comes back (for
    a path outside the workspace: without the path)."""
    n = len(dash.notes)
    box = _row(page, label)
    box.fill(value)
    box.press("Tab")
    page.wait_for_timeout(150)
    page.get_by_role("button", name=button, exact=True).first.click()
    deadline = time.monotonic() + 15
    while not any(expect in body for _, body, _ in dash.notes[n:]):
        assert time.monotonic() < deadline, f"{label}={value!r}: no refusal, got {dash.notes[n:]}"
        page.wait_for_timeout(50)
    body = next(body for _, body, _ in dash.notes[n:] if expect in body)
    assert "secret" not in body.lower()
    assert inside or value not in body
    return body


def test_every_path_box_stays_inside_the_workspace(local, tree, browser):
    ws, out = tree
    before = sorted(p.name for p in out.iterdir())
    page = _page(browser, f"http://127.0.0.1:{local.server.get_port()}/")
    assert _status(page)[1] == 60
    reads = ["../outside/run.clf", str(out / "run.clf"), "linkdir/run.clf", "/etc/passwd", "/etc/no-such-file"]
    msgs = {_try(local, page, "Log file", v, "Open log", REFUSED_READ) for v in reads}
    assert len(msgs) == 1  # the same words whether the file exists or not
    page.get_by_text(REFUSED_READ).first.wait_for()  # and the browser shows them

    # the map: (file) and a path; a browser cannot name a file through the built-in list either
    _row(page, "Built-in map").click()
    page.get_by_role("option", name="(file)").click()
    for v in ["../outside/map.json", str(out / "map.json"), "linkdir/map.json", "link-out.json"]:
        _try(local, page, "Map file", v, "Load map", REFUSED_READ)
    local.gui_map_choice.value = "../../outside/map.json"  # what a crafted message would set
    _try(local, page, "Map file", "x.json", "Load map", "choose a built-in map from the list")
    local.gui_map_choice.value = "(file)"

    # recording and export
    _expand(page, "Live LMS200")
    for v in ["/etc/passwd", "../outside/x", "/dev/null"]:
        _try(local, page, "Port", v, "Connect", "LMS200 port: give a serial device")
    box = _row(page, "Record to")
    for v in ["../outside/rec.clf", str(out / "rec.clf"), "linkdir/rec.clf"]:
        n = len(local.notes)
        box.fill(v)
        box.press("Tab")
        page.wait_for_timeout(150)
        _row(page, "Record").click()  # the server takes the tick back at once
        deadline = time.monotonic() + 15
        while not any(REFUSED_WRITE in b for _, b, _ in local.notes[n:]):
            assert time.monotonic() < deadline, f"Record to {v!r}: {local.notes[n:]}"
            page.wait_for_timeout(50)
        deadline = time.monotonic() + 5
        while local.gui_record.value:  # the tick is taken back
            assert time.monotonic() < deadline
            page.wait_for_timeout(50)
    _expand(page, "Export")
    _try(local, page, "Page name", "../../outside/run", "Export this run as a static page", "page name: use letters")

    # parameter files: save outside, load outside, load a foreign JSON inside
    page.get_by_role("tab", name="Tuning").click()
    for v in ["../outside/p.json", str(out / "p.json"), "linkdir/p.json"]:
        _try(local, page, "File", v, "Save", REFUSED_WRITE)
    for v in ["link-out.json", str(out / "secret.json"), "../outside/secret.json"]:
        _try(local, page, "File", v, "Load", REFUSED_READ)
    body = _try(local, page, "File", "foreign.json", "Load", "is not a vecloc parameter file", inside=True)
    assert "aws" not in body and "AKIA" not in body
    _try(local, page, "File", "saved.json", "Save", "saved to saved.json", inside=True)  # inside: written
    assert json.loads((ws / "saved.json").read_text())["segmentation"]["min_points"] >= 1

    # the map editor's path and save-as boxes
    page.get_by_role("tab", name="Map editor").click()
    _expand(page, "Open map")
    for v in ["../outside/map.json", "link-out.json", str(out / "map.json")]:
        _try(local, page, "Path", v, "Read path", REFUSED_READ)
    for v in ["../outside/m.json", "linkdir/m.json", str(out / "m.dxf")]:
        _try(local, page, "Save as", v, "Save map", REFUSED_WRITE)

    assert sorted(p.name for p in out.iterdir()) == before  # nothing written outside
    text = page.inner_text("body")
    assert not [w for w in LEAKS if w in text], text
    assert _status(page)[1] == 60  # the trial is still the source: nothing outside was opened
    page.close()


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:
        pass


@contextlib.contextmanager
def _evil_site(folder: Path, dash_port: int):
    """A page of another site (evil.example.com in the browser) that tries the dashboard's WebSocket."""
    (folder / "evil.html").write_text(
        "<script>window.result = [];"
        f"const ws = new WebSocket('ws://127.0.0.1:{dash_port}/', ['viser-v{viser.__version__}']);"
        "ws.onopen = () => window.result.push('open'); ws.onerror = () => window.result.push('error');"
        "ws.onclose = () => window.result.push('close');</script>"
    )
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Quiet, directory=str(folder)))
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        yield srv.server_address[1]
    finally:
        srv.shutdown()
        srv.server_close()


def test_another_site_cannot_drive_the_dashboard(local, browser, tmp_path):
    port = local.server.get_port()
    before = set(local.server.get_clients())
    with _evil_site(tmp_path, port) as evil_port:
        page = _page(browser, f"http://evil.example.com:{evil_port}/evil.html")
        page.wait_for_function("window.result.includes('close')", timeout=15_000)
        assert "open" not in page.evaluate("window.result")
        assert not set(local.server.get_clients()) - before  # no client was added
        page.close()
    # DNS rebinding: a name of the attacker's that resolves to 127.0.0.1 gets a refusal, not the page
    page = _page(browser, f"http://evil.example.com:{port}/")
    assert "answers only to this machine" in page.inner_text("body")
    assert page.locator("canvas").count() == 0
    page.close()


def test_off_the_loopback_the_page_needs_its_token(tree, browser, tmp_path):
    ws, _ = tree
    dash = _start(ws, host="0.0.0.0", workspace=str(ws))
    try:
        port = dash.server.get_port()
        token = dash.token
        assert token and dash.url.endswith(f":{port}/?token={token}")
        for url in (f"http://127.0.0.1:{port}/", f"http://127.0.0.1:{port}/?token={'0' * 48}"):
            page = _page(browser, url)
            assert "needs its access token" in page.inner_text("body")
            assert page.locator("canvas").count() == 0 and token not in page.content()
            page.close()
        page = _page(browser, f"http://127.0.0.1:{port}/?token={token}")
        assert page.url == f"http://127.0.0.1:{port}/"  # the token moved into a cookie
        page.wait_for_selector("canvas", timeout=30_000)
        assert _status(page) == (1, 60)  # the WebSocket is up: the scene and the status arrived
        assert len(dash.server.get_clients()) >= 1
        page.close()
    finally:
        dash.stop()
