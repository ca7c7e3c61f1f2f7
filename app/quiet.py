"""Keeping viser and websockets quiet where they would say nothing useful: viser's address banner
of a private server (``vecloc export`` has nothing to open) and websockets' 30-line traceback when
something that is not a browser probes the port (a plain TCP connection, a port scanner)."""

from __future__ import annotations

import contextlib
import io
import logging

__all__ = ["HandshakeNoise", "install_log_filters", "silent"]


class HandshakeNoise(logging.Filter):
    """A failed opening handshake (no HTTP request at all) becomes one debug line without a traceback."""

    def filter(self, record: logging.LogRecord) -> bool:
        if "opening handshake failed" in str(record.msg):
            cause = record.exc_info[1] if record.exc_info else None
            while cause is not None and cause.__cause__ is not None:
                cause = cause.__cause__
            record.exc_info = None
            record.exc_text = None
            record.msg = "a connection that is not a browser was closed (%s)"
            record.args = (type(cause).__name__ if cause is not None else "no request",)
            record.levelno, record.levelname = logging.DEBUG, "DEBUG"
            return logging.getLogger(record.name).isEnabledFor(logging.DEBUG)
        return True


def install_log_filters() -> None:
    """The handshake filter on websockets' server logger (idempotent); its INFO lines only at DEBUG."""
    lg = logging.getLogger("websockets.server")
    if not any(isinstance(f, HandshakeNoise) for f in lg.filters):
        lg.addFilter(HandshakeNoise())
    if logging.getLogger("websockets").level == logging.NOTSET:
        logging.getLogger("websockets").setLevel(logging.WARNING)


@contextlib.contextmanager
def silent():
    """Nothing printed to stdout inside (viser's banner and its "Server stopped" go to the rich console)."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield
