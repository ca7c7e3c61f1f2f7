"""Live sources of the dashboard: a scan stream read in a thread into a one-place mailbox (a newer
scan replaces one not yet taken: frames are dropped, never queued), and the LMS200 through the
project's driver (or ``vecloc emulate-lms200``'s pty). Re-exported by :mod:`app.sources`."""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from vecloc.errors import DeviceError, VeclocError
from vecloc.scan import Scan

__all__ = ["LatestSlot", "LiveSource", "lms200_scans"]

log = logging.getLogger("app.sources")


class LatestSlot:
    """A one-place mailbox: :meth:`put` replaces an untaken item (a dropped frame), :meth:`take` waits.

    :meth:`hold_next` keeps the next item put until it is taken, whatever arrives after it (which
    then goes to the one place as usual): the first scan of a connection is the one the initial
    pose belongs to, so it is never dropped for a newer one.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item = None
        self._has = False
        self._held = None
        self._has_held = False
        self._hold_armed = False
        self.put_count = 0
        self.taken = 0
        self.dropped = 0

    def hold_next(self) -> None:
        """Keep the next item put until it is taken (a newer one does not replace it)."""
        with self._cond:
            self._hold_armed = True

    def put(self, item) -> None:
        with self._cond:
            self.put_count += 1
            if self._hold_armed:
                self._held, self._has_held, self._hold_armed = item, True, False
            else:
                if self._has:
                    self.dropped += 1
                self._item, self._has = item, True
            self._cond.notify()

    def take(self, timeout_s: float | None = 0.0):
        """The held item if there is one, else the newest, or None if none arrives within
        ``timeout_s`` (0: do not wait)."""
        with self._cond:
            if not (self._has or self._has_held) and timeout_s:
                self._cond.wait(timeout_s)
            if self._has_held:
                item, self._held, self._has_held = self._held, None, False
            elif self._has:
                item, self._item, self._has = self._item, None, False
            else:
                return None
            self.taken += 1
            return item

    @property
    def backlog(self) -> int:
        return int(self._has) + int(self._has_held)


class LiveSource:
    """Reads scans from ``open_scans()`` in a thread; the consumer takes the newest (:attr:`slot`).

    ``open_scans`` returns an iterator of scans (and may raise :class:`VeclocError`); ``close``
    is called when the source stops. Each received scan is written to the recording when one is
    on (:meth:`start_recording`), whether or not the consumer keeps up. Errors of the reader end
    the thread and are kept in :attr:`error` for the dashboard to show.
    """

    def __init__(self, name: str, open_scans: Callable[[], Iterator[Scan]], close: Callable[[], None] | None = None):
        self.name = name
        self._open = open_scans
        self._close = close
        self.slot = LatestSlot()
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rec_lock = threading.Lock()
        self._writer = None
        self.recorded = 0
        self.received = 0
        self.rate_hz = 0.0  # arrivals over the last 2 s

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def started(self) -> bool:
        return self._thread is not None

    def start(self) -> LiveSource:
        if self._thread is not None:
            return self
        self._thread = threading.Thread(target=self._run, name=f"live:{self.name}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        arrivals: collections.deque[float] = collections.deque()
        try:
            for scan in self._open():
                if self._stop.is_set():
                    break
                now = time.monotonic()
                arrivals.append(now)
                while now - arrivals[0] > 2.0:
                    arrivals.popleft()
                if len(arrivals) > 1 and now > arrivals[0]:
                    self.rate_hz = (len(arrivals) - 1) / (now - arrivals[0])
                self.received += 1
                with self._rec_lock:
                    if self._writer is not None:
                        self._writer.write(scan)
                        self.recorded += 1
                self.slot.put(scan)
        except (VeclocError, OSError) as err:
            if not self._stop.is_set():
                self.error = err
        except Exception as err:  # a reader bug must not kill the dashboard either
            if not self._stop.is_set():  # (closing the port under a blocked read is not one)
                log.exception("live source %s failed", self.name)
                self.error = err
        finally:
            if self._close is not None:
                with contextlib.suppress(Exception):
                    self._close()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self.stop_recording()
        if self._close is not None:
            with contextlib.suppress(Exception):
                self._close()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def start_recording(self, path: str | Path, *, overwrite: bool = False) -> Path:
        """Write every received scan to a CARMEN log at ``path`` from now on."""
        from vecloc.io.carmen import CarmenWriter

        with self._rec_lock:
            if self._writer is not None:
                self._writer.close()
            self._writer = CarmenWriter(path, overwrite=overwrite)
            self.recorded = 0
            return self._writer.path

    def stop_recording(self) -> Path | None:
        with self._rec_lock:
            w, self._writer = self._writer, None
        if w is None:
            return None
        w.close()
        return w.path

    @property
    def recording(self) -> bool:
        return self._writer is not None


def lms200_scans(port: str, baud: int) -> LiveSource:
    """A live source on an LMS200 (or ``vecloc emulate-lms200``'s pty) through the project's driver."""
    from app.sources import SourceError  # app.sources re-exports this module: imported where used

    try:
        from vecloc.lms200.driver import LMS200, DriverParams
    except ImportError as err:  # the driver module is not in this installation
        raise SourceError(f"the LMS200 driver is not available: {err}") from err
    if not port:
        raise SourceError("give the serial port of the LMS200 (e.g. /dev/ttyUSB0, or the pty of vecloc emulate-lms200)")
    try:
        lms = LMS200(port, DriverParams(baud=int(baud), give_up_s=5.0))
    except DeviceError as err:
        raise SourceError(str(err)) from err

    def scans() -> Iterator[Scan]:
        yield from lms.scans()

    return LiveSource(f"LMS200 {port} @ {baud} Bd", scans, lms.close)
