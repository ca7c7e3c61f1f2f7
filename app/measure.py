"""``vecloc serve --measure``: the dashboard's figures, measured on a running server, printed.

- parameter change -> new scene sent [ms] (server side: from the moment the change is applied to
  the flush of the redrawn scan; the GUI shows the same figure for every real change);
- replay speed: scans processed per second and the measured speed factor at 10x and 100x;
- live: a source at the LMS200's 37.5 scans/s (a paced generator, and the LMS200 emulator on a
  pty through the driver when it is installed): received, processed, dropped stale, backlog.

A headless browser is connected when ``/usr/bin/chromium`` and Playwright are there, so the scene
really goes out on a websocket. Figures are printed, never asserted (speed is not a test).
"""

from __future__ import annotations

import contextlib
import dataclasses
import socket
import time
from pathlib import Path

import numpy as np

from app import sources
from app.server import Dashboard, DashboardConfig

__all__ = ["free_port", "measure"]

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def _browser(url: str):
    """A headless page on ``url`` (or nothing when Chromium or Playwright is missing)."""
    if not Path(CHROMIUM).exists():
        yield None
        return
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        yield None
        return
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = b.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            page.wait_for_selector("canvas", timeout=30_000)
            yield page
        finally:
            b.close()


def _paced(scans, rate_hz: float, duration_s: float):
    """Scans at ``rate_hz`` with fresh time stamps, for ``duration_s``."""
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    k = 0
    while (now := time.monotonic()) - t0 < duration_s:
        due = t0 + k * period
        if due > now:
            time.sleep(due - now)
        s = scans[k % len(scans)]
        yield dataclasses.replace(s, t=time.time())
        k += 1


def _live_figures(dash: Dashboard, src: sources.LiveSource, duration_s: float) -> dict:
    backlog_max = 0
    dash.open_live_source(src, init_pose=(0.0, 0.0, 0.0))
    t_end = time.monotonic() + duration_s
    while time.monotonic() < t_end and (src.running or not src.started):
        backlog_max = max(backlog_max, src.slot.backlog)
        time.sleep(0.002)
    time.sleep(0.2)
    st = dash.state.status()
    out = {
        "received": src.received,
        "processed": dash.state.live_processed,
        "dropped": src.slot.dropped,
        "rate_hz": src.rate_hz,
        "backlog_max": backlog_max,
        "error": str(src.error) if src.error else "",
        "status": st.get("status", "-"),
    }
    dash.state.close_live()
    return out


def measure(cfg: DashboardConfig, *, n_changes: int = 200, live_s: float = 10.0) -> int:
    port = free_port()
    cfg = dataclasses.replace(cfg, host="127.0.0.1", port=port, paused=True)
    dash = Dashboard(cfg)
    dash.start()
    try:
        with _browser(f"http://127.0.0.1:{port}/") as page:
            print(f"browser connected: {'yes' if page is not None else 'no (figures without a websocket client)'}")
            st = dash.state
            deadline = time.monotonic() + 120.0
            while st.growing and time.monotonic() < deadline:  # a trial's rest is still being simulated
                time.sleep(0.05)
            n = st.n_scans
            print(f"source: {st.source_name}, {n} scans")
            st.wait_rerun(120.0)
            print(
                f"background re-run of the whole replay: {st.rerun_seconds:.2f} s ({n / max(st.rerun_seconds, 1e-9):.0f} scans/s)"
            )
            # 1. parameter change -> scene sent
            dash.show(st.seek(n // 3))
            rng = np.random.default_rng(0)
            changes = [
                ("segmentation", "max_gap_m", lambda: float(rng.uniform(0.1, 0.5))),
                ("segmentation", "min_points", lambda: int(rng.integers(4, 12))),
                ("matching", "max_distance_m", lambda: float(rng.uniform(0.1, 0.5))),
                ("matching", "odom_error_x_m", lambda: float(rng.uniform(0.1, 0.6))),
            ]
            dash.latencies_ms.clear()
            for i in range(n_changes):
                stage, name, draw = changes[i % len(changes)]
                v = draw()
                dash.apply_params(lambda stage=stage, name=name, v=v: st.set_param(stage, name, v))
                time.sleep(0.01)
            lat = np.array(dash.latencies_ms)
            print(
                f"param change -> scene sent: median {np.median(lat):.2f} ms, p95 {np.percentile(lat, 95):.2f} ms, "
                f"max {lat.max():.2f} ms over {len(lat)} changes (auto re-run on)"
            )
            dash.apply_params(st.reset_params)
            if page is not None:  # the same through the browser: key presses on a slider
                page.get_by_role("tab", name="Tuning").click()
                label = page.get_by_text("max_gap_m [m]", exact=True)
                row = label.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
                thumb = row.get_by_role("slider")
                thumb.focus()
                dash.latencies_ms.clear()
                for i in range(60):
                    thumb.press("ArrowRight" if i < 30 else "ArrowLeft")
                    page.wait_for_timeout(30)
                page.wait_for_timeout(300)
                lat = np.array(dash.latencies_ms)
                if lat.size:
                    print(
                        f"  through the browser (slider key presses, from the server receiving the change): "
                        f"median {np.median(lat):.2f} ms, p95 {np.percentile(lat, 95):.2f} ms, max {lat.max():.2f} ms "
                        f"over {len(lat)} changes"
                    )
                dash.apply_params(st.reset_params)
            # 2. replay speed: first pass (the background run computes ahead of the playback), then
            # on a computed run
            rep = st.replay

            def run_for(speed: float, seconds: float = 4.0) -> None:
                st.set_speed(speed)
                k0 = st.index
                st.play()
                t0 = time.monotonic()
                time.sleep(seconds)
                dt = time.monotonic() - t0
                k1 = st.index
                st.pause()
                span = float(rep.scans[k1].t - rep.scans[k0].t)
                print(
                    f"  at {speed:g}x: {k1 - k0} scans in {dt:.2f} s = {(k1 - k0) / dt:.0f} scans/s, "
                    f"speed factor {span / dt:.1f}x (shown: {st.replay_factor:.1f}x)"
                )

            st.auto_rerun = True
            st.open_replay(rep, use_map=False, play=False)
            print("replay, first pass (nothing computed yet; the background run starts with it):")
            run_for(10.0)
            st.wait_rerun(120.0)
            st.auto_rerun = False
            dash.show(st.seek(0))
            print("replay of the computed run:")
            for speed in (10.0, 100.0):
                run_for(speed)
            # 3. live at the LMS200's rate
            scans = rep.scans[:2000]
            src = sources.LiveSource("paced 37.5 Hz", lambda: _paced(scans, 37.5, live_s))
            f = _live_figures(dash, src, live_s + 1.0)
            print(
                f"live, paced source at 37.5 scans/s for {live_s:g} s: received {f['received']} "
                f"({f['rate_hz']:.1f}/s), processed {f['processed']}, stale dropped {f['dropped']}, "
                f"max backlog {f['backlog_max']}"
            )
            try:
                from vecloc.lms200.emulator import LMS200Emulator
            except ImportError:
                print("live, LMS200 emulator: not installed")
            else:
                emu = LMS200Emulator(baud=9600)
                path = emu.start()
                try:
                    src = sources.lms200_scans(path, 500000)
                    f = _live_figures(dash, src, live_s)
                    print(
                        f"live, LMS200 emulator through the driver at 500 kBd for {live_s:g} s: received {f['received']} "
                        f"({f['rate_hz']:.1f}/s), processed {f['processed']}, stale dropped {f['dropped']}, "
                        f"max backlog {f['backlog_max']}" + (f", error: {f['error']}" if f["error"] else "")
                    )
                finally:
                    emu.stop()
            if page is not None:
                page.wait_for_timeout(200)
    finally:
        dash.stop()
    return 0


def first_frame(args: tuple[str, ...] = ("--paused",), *, warm_browser: bool = False) -> float:
    """Seconds from starting ``vecloc serve`` to its first meaningful frame (a status line with a
    scan) in headless Chromium, printed with the time the server first answered HTTP, and when the
    page had its canvas and its controls. The browser is up before the server starts, and opens the
    page once, as soon as the server answers (a reload on a timeout would count the page twice).

    ``warm_browser``: the browser has opened the dashboard before, as a trial user's has (one
    profile and one port for a first, unmeasured round and the measured one: the browser's HTTP
    and script caches are warm); else a fresh profile (every script parsed and compiled anew)."""
    import shutil
    import tempfile

    from playwright.sync_api import sync_playwright

    port = free_port()
    with sync_playwright() as p:
        if not warm_browser:
            b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                return _first_frame_round(b.new_page(), port, args, quiet=False)
            finally:
                b.close()
        profile = tempfile.mkdtemp(prefix="vecloc-chromium-")
        try:
            ctx = p.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                _first_frame_round(ctx.new_page(), port, args, quiet=True)  # the browser meets the page
                return _first_frame_round(ctx.new_page(), port, args, quiet=False)
            finally:
                ctx.close()
        finally:
            shutil.rmtree(profile, ignore_errors=True)


def _first_frame_round(page, port: int, args: tuple[str, ...], *, quiet: bool) -> float:
    import re
    import subprocess
    import sys
    import urllib.request

    url = f"http://127.0.0.1:{port}/"
    t0 = time.monotonic()
    cmd = [sys.executable, "-m", "vecloc.cli", "serve", "--port", str(port), *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"`vecloc serve` ended with {proc.returncode}")
            try:
                with urllib.request.urlopen(url, timeout=5) as r:
                    r.read(1)
                break
            except OSError:
                time.sleep(0.02)
        t_http = time.monotonic() - t0
        page.goto(url, wait_until="commit", timeout=60_000)
        seen: dict[str, float] = {}
        while "frame" not in seen:
            body = page.evaluate("document.body ? document.body.innerText : ''")
            now = time.monotonic() - t0
            if "canvas" not in seen and page.evaluate("!!document.querySelector('canvas')"):
                seen["canvas"] = now
            if "controls" not in seen and "Transport" in body:
                seen["controls"] = now
            if re.search(r"scan \d+ / \d+", body):
                seen["frame"] = now
            page.wait_for_timeout(20)
        t = seen["frame"]
        if not quiet:
            print(
                f"server answers {t_http:.2f} s, canvas {seen.get('canvas', t):.2f} s, controls "
                f"{seen.get('controls', t):.2f} s, first meaningful frame {t:.2f} s after `vecloc serve {' '.join(args)}`"
            )
    finally:
        page.close()
        proc.terminate()
        proc.wait(10)
    return t
