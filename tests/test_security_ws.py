"""Issue 13, item 3: who may talk to the dashboard, tried with a raw WebSocket client (the
``websockets`` package viser uses) and raw HTTP requests against real dashboards.

- on the loopback: a foreign ``Origin`` is refused at the handshake (cross-site WebSocket
  hijacking), the dashboard's own origin and non-browser clients (no ``Origin``) are accepted, and
  a host name that is not this machine's (DNS rebinding) is refused;
- on another interface (0.0.0.0): the access token is needed (missing or wrong: refused; in the
  query, a cookie or an ``Authorization`` header: accepted), a page opened with ``?token=`` gets it
  as a cookie and a clean address, and ``--no-token`` serves without one.
"""

from __future__ import annotations

import base64
import os
import socket
import urllib.error
import urllib.request

import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from app.security import AccessPolicy
from app.server import Dashboard, DashboardConfig

SUBPROTOCOL = f"viser-v{viser.__version__}"


def _dash(tmp_path_factory, **kw) -> Dashboard:
    ws = tmp_path_factory.mktemp("ws")
    return Dashboard(DashboardConfig(port=0, trial="clean", max_scans=30, paused=True, workspace=str(ws), **kw))


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    d = _dash(tmp_path_factory)  # 127.0.0.1; not started: the checks sit in front of viser either way
    yield d
    d.stop()


@pytest.fixture(scope="module")
def remote(tmp_path_factory):
    d = _dash(tmp_path_factory, host="0.0.0.0")
    yield d
    d.stop()


def _ws(port: int, *, origin: str | None = None, path: str = "/", headers=None):
    return connect(
        f"ws://127.0.0.1:{port}{path}",
        origin=origin,
        subprotocols=[SUBPROTOCOL],
        additional_headers=headers,
        open_timeout=10,
    )


def _refused(port: int, **kw) -> int:
    with pytest.raises(InvalidStatus) as err:
        with _ws(port, **kw):
            pass
    return err.value.response.status_code


def _accepted(port: int, **kw) -> None:
    with _ws(port, **kw) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        ws.recv(timeout=10)  # viser starts sending the scene


def _raw(port: int, lines: list[str]) -> tuple[int, str]:
    """A hand-written request (any Host header); the status code and the whole response."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(("\r\n".join([*lines, "", ""])).encode())
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
    text = data.decode(errors="replace")
    return int(text.split()[1]), text


def _upgrade(host: str, path: str = "/") -> list[str]:
    key = base64.b64encode(os.urandom(16)).decode()
    return [
        f"GET {path} HTTP/1.1",
        f"Host: {host}",
        "Upgrade: websocket",
        "Connection: Upgrade",
        f"Sec-WebSocket-Key: {key}",
        "Sec-WebSocket-Version: 13",
        f"Sec-WebSocket-Protocol: {SUBPROTOCOL}",
    ]


def _get(url: str, headers: dict | None = None):
    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *a, **k):
            return None

    opener = urllib.request.build_opener(NoRedirect)
    try:
        with opener.open(urllib.request.Request(url, headers=headers or {}), timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as err:
        return err.code, dict(err.headers), err.read()


# -- loopback --------------------------------------------------------------------------------------
def test_loopback_refuses_a_foreign_origin_and_accepts_its_own(local):
    port = local.server.get_port()
    assert local.token is None  # no token on the loopback
    assert _refused(port, origin="http://evil.example.com") == 403
    assert _refused(port, origin=f"http://evil.example.com:{port}") == 403
    assert _refused(port, origin="null") == 403  # a sandboxed frame or a file:// page
    assert _refused(port, origin=f"http://127.0.0.1:{port + 1}") == 403  # another port is another site
    _accepted(port, origin=f"http://127.0.0.1:{port}")
    _accepted(port)  # not a browser: no Origin


def test_loopback_refuses_other_host_names_dns_rebinding(local):
    port = local.server.get_port()
    status, text = _raw(port, _upgrade(f"evil.example.com:{port}"))
    assert status == 403 and "this machine" in text
    assert _raw(port, _upgrade(f"localhost:{port}"))[0] == 101
    assert _raw(port, _upgrade(f"127.0.0.1:{port}"))[0] == 101
    # the page itself too
    status, text = _raw(port, ["GET / HTTP/1.1", f"Host: evil.example.com:{port}"])
    assert status == 403
    status, _, body = _get(f"http://127.0.0.1:{port}/")
    assert status == 200 and b"<html" in body.lower()
    status, _, _ = _get(f"http://127.0.0.1:{port}/", {"Origin": "http://evil.example.com"})
    assert status == 403


# -- another interface: the token --------------------------------------------------------------------
def test_remote_needs_the_token(remote):
    port = remote.server.get_port()
    token = remote.token
    assert token and len(token) == 48 and f"?token={token}" in remote.url
    same = f"http://127.0.0.1:{port}"
    assert _refused(port, origin=same) == 403  # missing
    assert _refused(port, origin=same, path="/?token=" + "0" * 48) == 403  # wrong
    assert _refused(port, origin=same, headers={"Cookie": f"{AccessPolicy.cookie_name(port)}={'1' * 48}"}) == 403
    assert _refused(port, origin=same, path="/?token=" + token[:-1]) == 403  # almost right is wrong
    _accepted(port, origin=same, path=f"/?token={token}")
    _accepted(port, origin=same, headers={"Cookie": f"{AccessPolicy.cookie_name(port)}={token}"})
    _accepted(port, headers={"Authorization": f"token {token}"})
    # the right token does not let a foreign page in
    assert _refused(port, origin="http://evil.example.com", path=f"/?token={token}") == 403
    # on another interface any host name is fine (the token is the protection)
    assert _raw(port, _upgrade(f"robot-laptop.local:{port}", f"/?token={token}"))[0] == 101


def test_remote_page_moves_the_token_into_a_cookie(remote):
    port = remote.server.get_port()
    token = remote.token
    status, _, body = _get(f"http://127.0.0.1:{port}/")
    assert status == 403 and b"access token" in body and token.encode() not in body
    assert _get(f"http://127.0.0.1:{port}/?token=nope")[0] == 403
    status, headers, _ = _get(f"http://127.0.0.1:{port}/?token={token}&darkMode")
    assert status == 302 and headers["Location"] == "/?darkMode="
    cookie = headers["Set-Cookie"]
    assert cookie.startswith(f"{AccessPolicy.cookie_name(port)}={token};")
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    status, _, body = _get(f"http://127.0.0.1:{port}/", {"Cookie": cookie.split(";")[0]})
    assert status == 200 and b"<html" in body.lower()


def test_no_token_serves_other_interfaces_without_one(tmp_path_factory):
    d = _dash(tmp_path_factory, host="0.0.0.0", require_token=False)
    try:
        port = d.server.get_port()
        assert d.token is None and "token" not in d.url
        _accepted(port, origin=f"http://127.0.0.1:{port}")
        assert _refused(port, origin="http://evil.example.com") == 403  # the Origin check stays
    finally:
        d.stop()


def test_vecloc_serve_prints_the_address_with_its_token(tmp_path):
    """The command line: off the loopback the printed address carries the token, as Jupyter's does."""
    import re
    import subprocess
    import sys
    import time

    from app.measure import free_port

    port = free_port()
    serve = ["serve", "--host", "0.0.0.0", "--port", str(port), "--trial", "clean", "--max-scans", "20", "--paused"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "vecloc.cli", *serve, "--workspace", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        lines: list[str] = []
        deadline = time.monotonic() + 60
        while not any(ln.startswith("workspace:") for ln in lines):
            assert proc.poll() is None and time.monotonic() < deadline, "".join(lines)
            lines.append(proc.stdout.readline())
        text = "".join(lines)
        m = re.search(rf"or http://127\.0\.0\.1:{port}/\?token=([0-9a-f]{{48}})", text)
        assert m, text
        assert f"workspace: {tmp_path.resolve()}" in text
        token = m.group(1)
        assert _get(f"http://127.0.0.1:{port}/")[0] == 403
        assert _get(f"http://127.0.0.1:{port}/?token={token}")[0] == 302
    finally:
        proc.terminate()
        proc.wait(20)
