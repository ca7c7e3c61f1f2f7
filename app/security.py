"""What keeps strangers from driving the dashboard (see docs/security.md).

- :class:`Workspace`: every path typed in the browser resolves (``Path.resolve()``, so ``..`` and
  symbolic links are followed) inside one root folder, or inside the built-in maps for reading,
  or is one of the files named on the command line. Anything else is refused with a message
  that says nothing about it: not whether it exists, nothing of its content.
- :class:`AccessPolicy`: every HTTP request and WebSocket handshake is checked before viser sees
  it: a browser's ``Origin`` must be the dashboard's own, a server on the loopback answers only
  to loopback host names (no DNS rebinding), and a server on any other interface asks for a
  random access token (``?token=`` in the printed address, then a cookie), as Jupyter does.
- :func:`serial_port`: a port typed in the browser must be a serial device.

viser (1.1) has no hook for its handshake, so :func:`install` wraps the ``serve`` of
``websockets.asyncio.server`` that viser calls: the wrapper puts :meth:`AccessPolicy.check` in
front of viser's own ``process_request`` for the servers that :func:`expect` / :func:`bind`
registered (by listening port); other servers in the process are left as they are.
"""

from __future__ import annotations

import hmac
import http
import http.cookies
import ipaddress
import os
import re
import secrets
import stat
import threading
import urllib.parse
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from vecloc.errors import VeclocError

__all__ = [
    "AccessPolicy",
    "PathRefused",
    "Workspace",
    "bind",
    "expect",
    "install",
    "is_loopback_host",
    "new_token",
    "release",
    "safe_upload_name",
    "serial_port",
]


class PathRefused(VeclocError):
    """A path typed in the browser that the dashboard may not use."""


# -- paths -----------------------------------------------------------------------------------------
def _inside(p: Path, root: Path) -> bool:
    return p == root or p.is_relative_to(root)


@dataclass(frozen=True)
class Workspace:
    """The folder the browser may read and write (``root``), folders it may only read
    (``read_only``: the built-in maps) and single files named on the command line
    (``extra_reads``, ``extra_writes``). All paths are stored resolved."""

    root: Path
    read_only: tuple[Path, ...] = ()
    extra_reads: frozenset[Path] = field(default_factory=frozenset)
    extra_writes: frozenset[Path] = field(default_factory=frozenset)

    @classmethod
    def at(
        cls,
        root: str | os.PathLike[str],
        *,
        read_only: Iterable[str | os.PathLike[str]] = (),
        extra_reads: Iterable[str | os.PathLike[str] | None] = (),
        extra_writes: Iterable[str | os.PathLike[str] | None] = (),
    ) -> Workspace:
        r = Path(root).expanduser().resolve()
        if not r.is_dir():
            raise PathRefused(f"workspace {root} is not a folder")
        return cls(
            r,
            tuple(Path(p).resolve() for p in read_only),
            frozenset(Path(p).resolve() for p in extra_reads if p),
            frozenset(Path(p).resolve() for p in extra_writes if p),
        )

    def _resolve(self, text: str | os.PathLike[str]) -> Path:
        p = Path(os.fspath(text).strip())
        return (p if p.is_absolute() else self.root / p).resolve()

    def shown(self, path: str | os.PathLike[str]) -> str:
        """``path`` as the browser is shown it: relative to the workspace when inside it, else its name."""
        p = Path(path)
        try:
            return str(p.resolve().relative_to(self.root))
        except ValueError:
            return p.name

    def box_text(self, path: str | os.PathLike[str] | None) -> str:
        """A path from the command line as a path box shows it: relative to the workspace when
        inside it, else whole (empty for None)."""
        if not path:
            return ""
        p = Path(path).resolve()
        return self.shown(p) if p.is_relative_to(self.root) else str(p)

    def _check_suffix(self, p: Path, what: str, suffixes: tuple[str, ...] | None) -> None:
        if suffixes and p.suffix.lower() not in suffixes:
            raise PathRefused(f"{what}: the file name must end in {' or '.join(suffixes)}")

    def read_path(self, text: str | os.PathLike[str], what: str, suffixes: tuple[str, ...] | None = None) -> Path:
        """The file ``text`` names (relative to the workspace, or absolute), if the browser may read it."""
        if not os.fspath(text).strip():
            raise PathRefused(f"{what}: type the path of a file in the workspace, or upload one")
        p = self._resolve(text)
        allowed = p in self.extra_reads or p in self.extra_writes
        allowed = allowed or _inside(p, self.root) or any(_inside(p, r) for r in self.read_only)
        if not allowed:
            raise PathRefused(f"{what}: only files inside the workspace can be opened here; upload other files")
        self._check_suffix(p, what, suffixes)
        if not p.is_file():
            raise PathRefused(f"{what}: there is no file {self.shown(p)} in the workspace")
        return p

    def write_path(self, text: str | os.PathLike[str], what: str, suffixes: tuple[str, ...] | None = None) -> Path:
        """Where ``text`` points, if the browser may write there (the folder must exist)."""
        if not os.fspath(text).strip():
            raise PathRefused(f"{what}: type a file name in the workspace")
        p = self._resolve(text)
        if not (p in self.extra_writes or (_inside(p, self.root) and p != self.root)):
            raise PathRefused(f"{what}: only files inside the workspace can be written here; download instead")
        self._check_suffix(p, what, suffixes)
        if p.is_dir():
            raise PathRefused(f"{what}: {self.shown(p)} is a folder; give a file name")
        if not p.parent.is_dir():
            raise PathRefused(f"{what}: there is no folder {self.shown(p.parent)} in the workspace")
        return p

    def scrub(self, text: str) -> str:
        """``text`` with the workspace's absolute location taken out (messages shown to browsers)."""
        root = str(self.root)
        return text.replace(root + os.sep, "").replace(root, ".")


def safe_upload_name(name: str, default: str = "upload") -> str:
    """An uploaded file's name reduced to a plain file name (no folders, no dots only)."""
    base = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(str(name).replace("\\", "/")).name)[:120].strip(".")
    return base or default


_SERIAL = re.compile(r"^/dev/(tty[A-Z][A-Za-z]*\d+|pts/\d+|serial/.+|rfcomm\d+|cu\..+)$")


def serial_port(text: str, allowed: Iterable[str | None] = ()) -> str:
    """A serial port typed in the browser: a character device named like one (``/dev/ttyUSB0``,
    ``/dev/ttyS0``, ``/dev/ttyACM0``, ``/dev/pts/N``, ``/dev/serial/by-id/...``), or a port given
    on the command line (``allowed``). One message for everything refused."""
    text = text.strip()
    if text and text in {a for a in allowed if a}:
        return text
    refused = PathRefused(
        "LMS200 port: give a serial device such as /dev/ttyUSB0, /dev/ttyS0 or the pty of vecloc emulate-lms200"
    )
    if not _SERIAL.match(text):
        raise refused
    try:
        real = Path(text).resolve()
        ok = _SERIAL.match(str(real)) is not None and stat.S_ISCHR(real.stat().st_mode)
    except OSError:
        ok = False
    if not ok:
        raise refused
    return text


# -- connections -----------------------------------------------------------------------------------
def new_token() -> str:
    """A random access token (48 hex digits, as Jupyter's)."""
    return secrets.token_hex(24)


def is_loopback_host(host: str) -> bool:
    """Whether ``host`` (an address or a name) is this machine only: 127.0.0.0/8, ::1, localhost."""
    h = host.strip().strip("[]").lower()
    if h == "localhost" or h.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def _split_host(hostport: str) -> str:
    """The host of a ``Host`` header value or a URL's netloc (``[::1]:8080`` -> ``::1``)."""
    hp = hostport.strip()
    if hp.startswith("["):
        return hp[1 : hp.find("]")] if "]" in hp else hp
    return hp.rsplit(":", 1)[0] if hp.count(":") == 1 else hp


@dataclass(frozen=True)
class AccessPolicy:
    """Who may talk to one dashboard: same-origin browsers, loopback host names when bound to the
    loopback, and (``token`` not None) only those who hold the token."""

    token: str | None
    loopback: bool

    @staticmethod
    def cookie_name(port: int) -> str:
        """Cookies are shared by every port of a host: one name per port."""
        return f"vecloc-token-{port}"

    def _has_token(self, request, port: int) -> bool:
        assert self.token is not None
        want = self.token.encode()
        query = urllib.parse.parse_qs(urllib.parse.urlsplit(request.path).query)
        given = list(query.get("token", []))
        auth = request.headers.get("Authorization", "")
        if auth.lower().startswith("token "):
            given.append(auth[6:].strip())
        for header in request.headers.get_all("Cookie"):
            jar = http.cookies.SimpleCookie()
            try:
                jar.load(header)
            except http.cookies.CookieError:
                continue
            if self.cookie_name(port) in jar:
                given.append(jar[self.cookie_name(port)].value)
        return any(hmac.compare_digest(g.encode(), want) for g in given)

    def refusal(self, request, port: int) -> tuple[int, str] | None:
        """(HTTP status, reason) when ``request`` (a websockets ``Request`` to ``port``) is refused, else None."""
        host = request.headers.get("Host", "")
        if self.loopback and not is_loopback_host(_split_host(host)):
            return 403, "this dashboard answers only to this machine's own addresses (127.0.0.1, localhost)"
        origin = request.headers.get("Origin")
        if origin is not None:
            o = urllib.parse.urlsplit(origin)
            if o.scheme not in ("http", "https") or o.netloc.lower() != host.lower():
                return 403, "requests from other web sites are refused"
        if self.token is not None and not self._has_token(request, port):
            return 403, (
                "this dashboard needs its access token: open the address that vecloc serve printed "
                "(http://HOST:PORT/?token=...)"
            )
        return None

    def check(self, request, port: int):
        """``process_request`` for websockets (``request`` reached ``port``): a refusal, a redirect
        that stores the token in a cookie (a page opened with ``?token=``), or None to go on."""
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        refused = self.refusal(request, port)
        if refused is not None:
            status, reason = refused
            body = f"{status} {http.HTTPStatus(status).phrase}: {reason}\n".encode()
            headers = Headers([("Content-Type", "text/plain; charset=utf-8"), ("Content-Length", str(len(body)))])
            return Response(status, http.HTTPStatus(status).phrase, headers, body)
        url = urllib.parse.urlsplit(request.path)
        query = urllib.parse.parse_qsl(url.query, keep_blank_values=True)
        is_ws = request.headers.get("Upgrade", "").lower() == "websocket"
        if self.token is not None and not is_ws and any(k == "token" for k, _ in query):
            rest = urllib.parse.urlencode([(k, v) for k, v in query if k != "token"])
            location = (url.path or "/") + (f"?{rest}" if rest else "")
            cookie = f"{self.cookie_name(port)}={self.token}; Path=/; HttpOnly; SameSite=Strict"
            headers = Headers([("Location", location), ("Set-Cookie", cookie), ("Content-Length", "0")])
            return Response(302, "Found", headers, b"")
        return None


# -- the hook into websockets' serve ----------------------------------------------------------------
_lock = threading.Lock()
_bound: dict[int, AccessPolicy] = {}
_pending: list[tuple[int, int, AccessPolicy]] = []  # (first port, last port, policy) while a server starts
_installed = False


def _policy_for(port: int) -> AccessPolicy | None:
    with _lock:
        pol = _bound.get(port)
        if pol is None:
            for lo, hi, p in _pending:
                if lo <= port <= hi:
                    return p
        return pol


def _guarded(inner):
    async def process_request(connection, request):
        try:
            port = int(connection.local_address[1])
        except (AttributeError, IndexError, TypeError, ValueError):
            port = -1
        policy = _policy_for(port)
        if policy is not None:
            response = policy.check(request, port)
            if response is not None:
                return response
        if inner is None:
            return None
        result = inner(connection, request)
        if hasattr(result, "__await__"):
            result = await result
        return result

    return process_request


def install() -> None:
    """Put :meth:`AccessPolicy.check` in front of every websockets server started from now on (idempotent)."""
    global _installed
    with _lock:
        if _installed:
            return
        import websockets.asyncio.server as wss

        base = wss.serve

        class serve(base):  # the name viser calls
            def __init__(self, *args, process_request=None, **kwargs) -> None:
                super().__init__(*args, process_request=_guarded(process_request), **kwargs)

        wss.serve = serve
        _installed = True


def expect(policy: AccessPolicy, first_port: int, n_ports: int = 1000) -> None:
    """Guard the ports a server about to start may take (viser tries ``first_port`` and up)."""
    install()
    with _lock:
        _pending.append((first_port, first_port + n_ports - 1, policy))


def bind(policy: AccessPolicy, port: int) -> None:
    """The server of ``policy`` listens on ``port``: guard exactly that port from now on."""
    with _lock:
        _pending[:] = [e for e in _pending if e[2] is not policy]
        _bound[port] = policy


def release(policy: AccessPolicy) -> None:
    """The server of ``policy`` stopped."""
    with _lock:
        _pending[:] = [e for e in _pending if e[2] is not policy]
        for port in [p for p, pol in _bound.items() if pol is policy]:
            del _bound[port]
