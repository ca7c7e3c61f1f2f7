"""An exported run opens from disk in headless Chromium with the network cut off, and plays."""

from __future__ import annotations

import io
import time
from pathlib import Path

import numpy as np
import pytest

from app.export import export_replay
from app.measure import CHROMIUM
from app.measure import CHROMIUM_ARGS as ARGS
from app.sources import builtin_trial

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
]


def test_exported_page_plays_offline(tmp_path):
    from PIL import Image
    from playwright.sync_api import sync_playwright

    trial = builtin_trial("clean", max_scans=300)
    res = export_replay(trial, trial.map, None, tmp_path / "run.html")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            ctx = browser.new_context(viewport={"width": 1280, "height": 800})
            outside: list[str] = []

            def only_local(route) -> None:
                url = route.request.url
                if url.startswith(("file:", "data:", "blob:")):
                    route.continue_()
                else:
                    outside.append(url)
                    route.abort()

            ctx.route("**/*", only_local)
            page = ctx.new_page()
            page.set_default_timeout(15_000)
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(res.html_path.as_uri())
            page.wait_for_selector("canvas", timeout=30_000)
            timeline = page.locator("[role=slider]").first

            def now_s() -> float:
                return float(timeline.get_attribute("aria-valuenow") or "nan")

            # the timeline runs: the recording plays
            deadline = time.monotonic() + 20
            t0 = now_s()
            while not now_s() > t0 + 0.5:
                assert time.monotonic() < deadline, f"the playback did not advance from {t0} s"
                page.wait_for_timeout(100)
            assert float(timeline.get_attribute("aria-valuemax")) == pytest.approx(res.duration_s, abs=0.05)
            # and draws: the map, the scan and the trajectories on the canvas
            deadline = time.monotonic() + 20
            while True:
                png = page.locator("canvas").first.screenshot()
                px = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float64)
                drawn = (px.mean(axis=2) < 200).mean()
                if px.std() > 5.0 and drawn > 0.002:
                    break
                assert time.monotonic() < deadline, f"blank page: std {px.std():.2f}, drawn {drawn:.4f}"
                page.wait_for_timeout(200)
            assert outside == [] and errors == []
        finally:
            browser.close()
