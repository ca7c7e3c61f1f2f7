"""Writing files so that a reader never sees half of one and nothing is overwritten unasked.

- :class:`AtomicFile`: one output, written under a temporary name beside it and renamed over it.
- :class:`OutputSet`: several outputs that appear together or not at all (a log and its ground
  truth): each is written to a temporary path, and all are renamed at the end.
- :func:`check_outputs`: the checks every command makes before writing: an output is never an
  input (not even with ``--force``), never another output, never a folder, its folder exists, and
  it does not exist yet unless overwriting was asked for.

A read-only folder, a full disk or a quota give an :class:`~vecloc.errors.OutputError` (one line),
and no temporary file is left behind, even when closing the file fails. A temporary file is
registered as unfinished from the moment it exists (interrupts are held while it is created), and
an interrupted command removes what is still unfinished (:func:`remove_unfinished`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import IO

from vecloc.errors import OutputError

__all__ = ["AtomicFile", "OutputSet", "check_outputs", "remove_unfinished"]

#: temporary files not yet renamed into place nor removed: an interrupt can land between two
#: statements anywhere, so the command's interrupt handler removes what is left here
_UNFINISHED: set[str] = set()
_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def remove_unfinished() -> int:
    """Remove every temporary output still in progress (an interrupted command); returns how many."""
    n = 0
    for tmp in list(_UNFINISHED):
        _UNFINISHED.discard(tmp)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
            n += 1
    return n


def _finished(tmp: str | os.PathLike[str]) -> None:
    _UNFINISHED.discard(os.fspath(tmp))


#: errors of writing that are the output's fault (not a bug, not an input's): one line for the user
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS})


def _same(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return False


def check_outputs(
    outputs: Iterable[str | os.PathLike[str]],
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    *,
    overwrite: bool = False,
) -> list[Path]:
    """Refuse outputs that are an input (even with ``overwrite``), each other or a folder, whose
    folder is missing, or that exist when ``overwrite`` is False. Returns the outputs as paths."""
    outs = [Path(o) for o in outputs]
    ins = [Path(i) for i in inputs if i]
    for k, o in enumerate(outs):
        if any(_same(o, i) for i in ins):
            raise OutputError(f"output {o} is one of the inputs; choose another name (--force does not change that)")
        if any(_same(o, other) for other in outs[:k]):
            raise OutputError(f"two outputs are the same file ({o}); choose different names")
        if o.is_dir():
            raise OutputError(f"output {o} is a folder; give a file name")
        parent = o.parent if str(o.parent) else Path(".")
        if not parent.is_dir():
            raise OutputError(f"output folder {parent} does not exist")
        if o.exists() and not overwrite:
            raise OutputError(f"{o} exists; refusing to overwrite it (use --force)")
    return outs


def _write_error(path: Path, err: OSError) -> OutputError:
    return OutputError(f"cannot write {path}: {err.strerror or err}")


def _file_mode(path: str | os.PathLike[str]) -> None:
    """mkstemp creates files 0600: give the mode a plain open() would."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


def _temp_beside(path: Path, suffix: str) -> tuple[int, str]:
    """A temporary file beside ``path``, registered as unfinished before an interrupt can land."""
    parent = path.parent if str(path.parent) else Path(".")
    blocked = False
    with contextlib.suppress(ValueError, OSError, AttributeError):  # no signal mask on this platform
        signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
        blocked = True
    try:
        fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=suffix)
        _UNFINISHED.add(tmp)
        return fd, tmp
    except OSError as err:
        raise OutputError(f"cannot write in {parent}: {err.strerror or err}") from err
    finally:
        if blocked:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)


class AtomicFile:
    """A file written under a temporary name beside ``path``, renamed over it by :meth:`commit`.

    ``abort`` (or leaving a ``with`` block by an exception) removes the temporary file, so nothing
    is left under the output name; so does a commit that fails (a full disk fails the last
    write when the file is closed). An existing ``path`` is refused unless ``overwrite``.
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False, binary: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise OutputError(f"{self.path} exists; refusing to overwrite it (use --force)")
        parent = self.path.parent if str(self.path.parent) else Path(".")
        if not parent.is_dir():
            raise OutputError(f"output folder {parent} does not exist")
        fd, self._tmp = _temp_beside(self.path, ".part")
        self._done = False
        try:
            self.fh: IO = os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", newline="")
        except BaseException:
            os.close(fd)
            self._drop()
            raise

    def _drop(self) -> None:
        with contextlib.suppress(OSError):
            Path(self._tmp).unlink(missing_ok=True)
        _finished(self._tmp)

    def commit(self) -> None:
        """Close and rename over ``path`` (once; later calls do nothing)."""
        if self._done:
            return
        self._done = True
        try:
            self.fh.close()
            _file_mode(self._tmp)
            os.replace(self._tmp, self.path)
            _finished(self._tmp)
        except OSError as err:
            with contextlib.suppress(OSError):
                self.fh.close()
            self._drop()
            raise _write_error(self.path, err) from err
        except BaseException:
            self._drop()
            raise

    def abort(self) -> None:
        """Remove the temporary file (a committed file stays)."""
        if self._done:
            return
        self._done = True
        try:
            self.fh.close()  # may fail on a full disk: the temporary file goes all the same
        except OSError:
            pass
        finally:
            self._drop()

    def __enter__(self) -> AtomicFile:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
            return
        self.abort()
        if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
            raise _write_error(self.path, exc) from exc


class OutputSet:
    """Outputs that appear together or not at all.

    ``with OutputSet([a, b], inputs=[w], overwrite=force) as out:`` checks them
    (:func:`check_outputs`); write each to ``out.temp(a)``; at the end of the block all are renamed
    into place. An error anywhere (in the block, or renaming) removes every temporary file and
    every output already renamed that did not exist before, so no output is left under its name
    beside a missing one.
    """

    def __init__(
        self,
        paths: Iterable[str | os.PathLike[str]],
        *,
        inputs: Iterable[str | os.PathLike[str] | None] = (),
        overwrite: bool = False,
    ) -> None:
        self.paths = check_outputs(paths, inputs, overwrite=overwrite)
        self._existed = {p: p.exists() for p in self.paths}
        self._tmp: dict[Path, Path] = {}
        try:
            for p in self.paths:
                fd, tmp = _temp_beside(p, ".part")
                os.close(fd)
                self._tmp[p] = Path(tmp)
        except BaseException:
            self.abort()
            raise

    def temp(self, path: str | os.PathLike[str]) -> Path:
        """The temporary path to write ``path``'s content to."""
        return self._tmp[Path(path)]

    def abort(self) -> None:
        for tmp in self._tmp.values():
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
            _finished(tmp)

    def commit(self) -> None:
        done: list[Path] = []
        try:
            for p in self.paths:
                _file_mode(self._tmp[p])
                os.replace(self._tmp[p], p)
                _finished(self._tmp[p])
                done.append(p)
        except OSError as err:
            for p in done:
                if not self._existed[p]:
                    with contextlib.suppress(OSError):
                        p.unlink()
            self.abort()
            raise _write_error(p, err) from err

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
            return
        self.abort()
        if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
            raise OutputError(f"cannot write the outputs: {exc.strerror or exc}") from exc
