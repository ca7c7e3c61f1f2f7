"""The ``vecloc`` command line: parses, calls, and turns known errors into one line and exit code 1.

Sub-commands are found through the ``vecloc.commands`` entry-point group: each entry names a
module with ``register(subparsers)``, which adds its parser and sets ``func`` to a callable
taking the parsed arguments and returning an exit code.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import re
import signal
import sys
from importlib.metadata import entry_points

from vecloc.errors import VeclocError

__all__ = ["main"]


def _command_word(argv: list[str]) -> str | None:
    """The sub-command a command line names: its first word that is not an option of ``vecloc`` itself."""
    for word in argv:
        if word in ("-v", "--verbose"):
            continue
        return None if word.startswith("-") else word
    return None


def _register_all(sub: argparse._SubParsersAction, argv: list[str] | None = None) -> None:
    """Each command's module registers its parser. A command line that names a command imports
    only that command's module (the others import ezdxf, scipy and the whole core: a second or
    more at every start); ``vecloc --help`` and unknown commands import them all."""
    eps = sorted(entry_points(group="vecloc.commands"), key=lambda e: e.name)
    word = _command_word(sys.argv[1:] if argv is None else argv)
    named = [ep for ep in eps if ep.name == word]
    seen = set()
    for ep in named or eps:
        if ep.value in seen:
            continue
        seen.add(ep.value)
        try:
            module = importlib.import_module(ep.value)
        except ModuleNotFoundError as err:
            if err.name and ep.value.startswith(err.name):
                continue  # a command whose module is not part of this installation
            raise
        module.register(sub)


class _Parser(argparse.ArgumentParser):
    """Usage errors are one line and exit code 1, like every other error of vecloc.

    Values that start with a minus sign and a digit (``--init -1,2,0``, ``--orient-from -3.5,2``)
    are values, not options, as users type them.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str):  # type: ignore[override]
        self.exit(1, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


_terminated = False  # a SIGTERM arrived during the command in progress
_reporting = False  # the command ended (or failed) and _run reports it


def _quiet_unraisable(unraisable) -> None:
    pass


def _in_command(frame) -> bool:
    """Whether ``frame`` runs inside the command, not in the wrapper around it (before the command
    starts, after it returned, while its end is reported or the handler is put back)."""
    wrapper = (main.__code__, _run.__code__, _command.__code__)
    if _reporting or frame is None or frame.f_code in wrapper:
        return False  # between the wrapper's own statements: it checks the flag before the command
    while frame is not None:
        if frame.f_code in wrapper:
            return frame.f_code is not main.__code__  # main itself calls only the signal functions
        frame = frame.f_back
    return True


def _terminate(signum, frame) -> None:
    global _terminated
    _terminated = True
    if not _in_command(frame):
        # the wrapper: before the command, _run sees the flag and does not start it; after it, the
        # outputs are complete and stay
        return
    # objects the interrupt left half-built (numba / llvmlite compiling) complain when collected:
    # the process is ending, their complaints are noise
    sys.unraisablehook = _quiet_unraisable
    raise KeyboardInterrupt


def termination_requested() -> bool:
    """Whether SIGTERM arrived during the running command; long loops check it once a step, so a
    signal that compiled code swallowed (or wrapped) still ends the command."""
    return _terminated


def _interrupted(err: BaseException) -> bool:
    """A KeyboardInterrupt, or an error raised because of one (code that called back into Python from
    C, as numba's dispatcher does, turns it into a ``SystemError`` whose cause is the interrupt)."""
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _forget_unhandled_interrupt() -> None:
    """CPython marks a KeyboardInterrupt that left code run through ``PyRun_String`` (as some C
    extensions run Python while imported) and, under ``python -m``, ends the process by SIGINT at
    exit whatever the program did with it; running an empty string the same way clears the mark."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.pythonapi.PyRun_SimpleString(b"")


def main(argv: list[str] | None = None) -> int:
    # SIGTERM ends a command like Ctrl-C: outputs in progress are removed, finished ones stay. The
    # handler comes first, so that a SIGTERM while the commands are imported is one line too.
    global _terminated, _reporting
    _terminated = _reporting = False
    previous = None
    with contextlib.suppress(ValueError):  # not in the main thread (tests): leave it alone
        previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return _run(argv)
    finally:
        if previous is not None:
            with contextlib.suppress(ValueError):
                signal.signal(signal.SIGTERM, previous)


def _command(argv: list[str] | None) -> int:
    parser = _Parser(
        prog="vecloc",
        description="Map-based localization of mobile robots with 2D laser range finders by vector matching.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _register_all(sub, argv)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="vecloc: %(levelname)s: %(message)s"
    )
    if _terminated:
        raise KeyboardInterrupt
    return int(args.func(args) or 0)


def _run(argv: list[str] | None) -> int:
    global _reporting
    try:
        if _terminated:  # a SIGTERM before the command started
            raise KeyboardInterrupt
        return _command(argv)
    except BaseException as err:
        _reporting = True
        # first: whatever an interrupt caused (a SystemError from compiled code, a wrapped error) is one
        if _terminated or _interrupted(err):
            _forget_unhandled_interrupt()
            from vecloc.atomic import remove_unfinished

            remove_unfinished()  # an output whose cleanup the interrupt itself cut short
            print("vecloc: interrupted", file=sys.stderr)
            return 130
        if isinstance(err, VeclocError):
            print(f"vecloc: error: {err}", file=sys.stderr)
            return 1
        if isinstance(err, BrokenPipeError):
            # the reader of our output went away (| head): not an error of ours
            with contextlib.suppress(OSError):
                sys.stdout = open(os.devnull, "w")
            return 0
        if isinstance(err, IsADirectoryError):
            print(f"vecloc: error: {err.filename} is a folder; give a file name", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":
    # ``python -m vecloc.cli``: run the imported module, the one the commands see (one signal state)
    from vecloc.cli import main as _main

    sys.exit(_main())
