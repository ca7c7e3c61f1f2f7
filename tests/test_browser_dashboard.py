"""End to end in headless Chromium: ``vecloc serve`` in a subprocess, the page, the scene, a slider."""

from __future__ import annotations

import io
import os
import re
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import open_dashboard

from app.measure import CHROMIUM

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
]

STATUS = re.compile(r"scan (\d+) / (\d+) \| (\d+) vectors \| (\d+) matches")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server():
    """``vecloc serve`` on a free port: the clean simulated world, paused, so only the test changes it."""
    port = _free_port()
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vecloc.cli",
            "serve",
            "--port",
            str(port),
            "--trial",
            "clean",
            "--max-scans",
            "400",
            "--paused",
        ],
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    url = f"http://127.0.0.1:{port}/"
    deadline = time.monotonic() + 60
    while True:
        try:
            with urllib.request.urlopen(url, timeout=1) as r:
                if r.status == 200:
                    break
        except OSError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            out = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
            proc.kill()
            pytest.fail(f"vecloc serve did not come up:\n{out}")
        time.sleep(0.2)
    yield url
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def _open(browser, url):
    return open_dashboard(browser, url)


def _row(page, label: str):
    """The GUI row (label and input) of a viser control."""
    return page.get_by_text(label, exact=True).locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")


def _status(page, timeout_s: float = 30.0) -> tuple[int, int, int, int]:
    deadline = time.monotonic() + timeout_s
    while True:
        m = STATUS.search(page.inner_text("body"))
        if m:
            return tuple(int(v) for v in m.groups())
        if time.monotonic() > deadline:
            pytest.fail("the status line never showed scan / vectors / matches")
        page.wait_for_timeout(100)


def _canvas_pixels(page) -> np.ndarray:
    from PIL import Image

    png = page.locator("canvas").first.screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float64)


def test_page_scene_slider_and_status(server, browser):
    page, errors = _open(browser, server)
    # a simulated trial opens with its first scans and the rest is appended from a thread
    deadline = time.monotonic() + 30
    _index, n_scans, vectors, matches = _status(page)
    while n_scans < 400 and time.monotonic() < deadline:
        page.wait_for_timeout(200)
        _index, n_scans, vectors, matches = _status(page)
    assert n_scans == 400 and vectors > 0 and matches > 0

    # the scene renders: the map, the scan and the robot make a far from uniform canvas
    deadline = time.monotonic() + 20
    while True:
        px = _canvas_pixels(page)
        dark = (px.mean(axis=2) < 200).mean()  # share of pixels that are drawn lines and points
        if px.std() > 5.0 and dark > 0.002:
            break
        assert time.monotonic() < deadline, f"blank scene: std {px.std():.2f}, drawn share {dark:.4f}"
        page.wait_for_timeout(200)

    # min_points to its maximum (100 points): only the longest, nearest walls still give a vector
    page.get_by_role("tab", name="Tuning").click()
    thumb = _row(page, "min_points [points]").get_by_role("slider")
    thumb.focus()
    thumb.press("End")
    deadline = time.monotonic() + 15
    while True:
        _, _, v, m = _status(page)
        if v < vectors:
            break
        assert time.monotonic() < deadline, f"the status still shows {v} vectors after the change"
        page.wait_for_timeout(100)
    assert m <= v
    text = page.inner_text("body")
    lat = re.search(r"param change -> scene sent ([\d.]+) ms", text)
    assert lat is not None and float(lat.group(1)) > 0

    # a second browser sees the same state
    page2, errors2 = _open(browser, server)
    assert _status(page2)[2] == v

    # back to the default: the vectors come back
    thumb.press("Home")
    page.get_by_role("button", name="Reset to defaults").click()
    deadline = time.monotonic() + 15
    while _status(page)[2] != vectors:
        assert time.monotonic() < deadline, "reset to defaults did not bring the vectors back"
        page.wait_for_timeout(100)

    # a bad file is a notification; the server keeps running
    page.get_by_role("tab", name="Run").click()
    _row(page, "Log file").locator("input").fill("nonexistent/run.clf")
    page.get_by_role("button", name="Open log").click()
    page.get_by_text("there is no file nonexistent/run.clf in the workspace").first.wait_for(timeout=15_000)
    assert _status(page)[1] == 400
    assert errors == [] and errors2 == []
    page2.close()
    page.close()
