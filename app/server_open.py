"""The dashboard's viser server, opened behind its access policy (origin check, token).

Light on purpose (viser and :mod:`app.security` only): ``vecloc serve`` opens the server first, so
that a browser can load the page while the rest of the dashboard (numba kernels, the first
source) is still being imported and built, then hands it to :class:`app.server.Dashboard`."""

from __future__ import annotations

import socket
from dataclasses import dataclass

import viser

from app import security
from app.config import DashboardConfig
from app.quiet import install_log_filters, silent

__all__ = ["OpenServer", "free_port", "open_server"]


@dataclass(frozen=True)
class OpenServer:
    """A started server, the token a browser must bring (None on a loopback address unless
    asked for) and the policy guarding its port."""

    server: viser.ViserServer
    token: str | None
    policy: security.AccessPolicy


def free_port(host: str = "127.0.0.1") -> int:
    """A port free on ``host`` now (port 0 asked: the access policy is registered for it before viser binds)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((host if host not in ("", "localhost") else "127.0.0.1", 0))
        return int(s.getsockname()[1])


def open_server(cfg: DashboardConfig) -> OpenServer:
    """Start the server of ``cfg`` (host, port, token): the policy guards the port before viser
    listens on it, so no request is ever served unchecked. Raises OSError when it cannot listen."""
    loopback = security.is_loopback_host(cfg.host)
    need_token = (not loopback) if cfg.require_token is None else cfg.require_token
    token = (cfg.token or security.new_token()) if need_token else None
    policy = security.AccessPolicy(token, loopback)
    port = cfg.port or free_port(cfg.host)
    security.expect(policy, port)
    install_log_filters()  # a port probe is one debug line, not a traceback
    try:
        with silent():  # viser's banner: `vecloc serve` prints the address to open (with its token)
            server = viser.ViserServer(host=cfg.host, port=port, label="vecloc", verbose=False)
    except BaseException:
        security.release(policy)
        raise
    security.bind(policy, server.get_port())
    server.gui.configure_theme(control_width="large", show_share_button=False)
    server.gui.main_panel.dock_right()
    server.gui.set_panel_label("vecloc")
    return OpenServer(server, token, policy)
