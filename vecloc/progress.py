"""A minimal progress bar on stderr, shown only when stderr is a terminal."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

__all__ = ["progress"]


def _rate(r: float) -> str:
    return f"{r:,.0f}" if r >= 10 else f"{r:.2g}"  # slow items (trials of a study): 0.25/s, not 0/s


def progress(
    items: Iterable[T],
    total: int | None = None,
    *,
    label: str = "",
    stream=None,
    force: bool = False,
    status: Callable[[], str] | None = None,
) -> Iterator[T]:
    """Yield ``items``, drawing ``label [#####     ] k/total  rate/s`` on stderr at most 10 times a second;
    ``status()``, when given, is appended to the line each time it is drawn (best so far, time left)."""
    out = stream or sys.stderr
    show = force or (hasattr(out, "isatty") and out.isatty())
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    if not show:
        yield from items
        return
    t0 = last = time.monotonic()
    k = 0
    for k, item in enumerate(items, 1):
        yield item
        now = time.monotonic()
        if now - last >= 0.1 or k == total:
            last = now
            rate = k / max(now - t0, 1e-9)
            extra = f"  {status()}" if status is not None else ""
            if total:
                n = int(30 * k / total)
                bar = "#" * n + " " * (30 - n)
                out.write(f"\r{label} [{bar}] {k}/{total} {_rate(rate)}/s{extra}")
            else:
                out.write(f"\r{label} {k} {_rate(rate)}/s{extra}")
            out.flush()
    out.write("\n")
    out.flush()
