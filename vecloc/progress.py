"""A minimal progress bar on stderr, shown only when stderr is a terminal."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

__all__ = ["progress"]


def progress(
    items: Iterable[T], total: int | None = None, *, label: str = "", stream=None, force: bool = False
) -> Iterator[T]:
    """Yield ``items``, drawing ``label [#####     ] k/total  rate/s`` on stderr at most 10 times a second."""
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
            if total:
                n = int(30 * k / total)
                bar = "#" * n + " " * (30 - n)
                out.write(f"\r{label} [{bar}] {k}/{total} {rate:,.0f}/s")
            else:
                out.write(f"\r{label} {k} {rate:,.0f}/s")
            out.flush()
    out.write("\n")
    out.flush()
