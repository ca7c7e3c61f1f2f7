"""Writing files so that a reader never sees half of one and nothing is overwritten unasked."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import IO

from vecloc.errors import OutputError

__all__ = ["AtomicFile"]


class AtomicFile:
    """A file written under a temporary name beside ``path``, renamed over it by :meth:`commit`.

    ``abort`` (or leaving a ``with`` block by an exception) removes the temporary file, so nothing
    is left under the output name. An existing ``path`` is refused unless ``overwrite``.
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False, binary: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise OutputError(f"{self.path} exists; refusing to overwrite it (use --force)")
        parent = self.path.parent if str(self.path.parent) else Path(".")
        if not parent.is_dir():
            raise OutputError(f"output folder {parent} does not exist")
        fd, self._tmp = tempfile.mkstemp(dir=parent, prefix=f".{self.path.name}.", suffix=".part")
        self.fh: IO = os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"newline": ""}))

    def commit(self) -> None:
        self.fh.close()
        # mkstemp creates the file 0600; give it the mode a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self._tmp, 0o666 & ~umask)
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        self.fh.close()
        Path(self._tmp).unlink(missing_ok=True)

    def __enter__(self) -> AtomicFile:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()
