"""``vecloc emulate-lms200``: a software LMS200 on a pseudo-terminal, until interrupted.

Prints the device path to open (``vecloc record --lms200 PATH``, the dashboard, any LMS200 driver)
and streams a built-in scene or a log at the device's real rate, with optional faults.
``--truth FILE`` writes the path the sensor drove, one ``t,x,y,theta`` row per scan streamed, on
the clock and with the time stamps ``vecloc record`` gives the same scans.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import IO

SCENE_MAPS = {"floor": "maps/emulator-floor.json", "room": "maps/emulator-room.json"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate-lms200", help="run a software SICK LMS200 on a pseudo-terminal")
    p.add_argument("--log", type=Path, default=None, help="replay the scans of this log (CARMEN, bag, capture)")
    p.add_argument(
        "--scene",
        choices=tuple(SCENE_MAPS),
        default=None,
        help="built-in scene: floor (default: a room and a ring of corridors, driven as a loop) or room "
        "(a 10 x 4 m room, driven to and fro)",
    )
    p.add_argument("--link", type=Path, default=None, help="also make this path a link to the device (stable name)")
    p.add_argument("--speed", type=float, default=0.3, help="built-in scene: sensor speed [m/s]")
    p.add_argument(
        "--turn-rate", type=float, default=None, metavar="DEG_S", help="floor: heading rate in the corners [deg/s] (45)"
    )
    p.add_argument(
        "--range-noise", type=float, default=None, metavar="M", help="floor: range noise, standard deviation [m] (0.01)"
    )
    p.add_argument(
        "--dropout-rate",
        type=float,
        default=None,
        metavar="P",
        help="floor: probability of a beam without return (0.002)",
    )
    p.add_argument(
        "--truth",
        type=Path,
        default=None,
        metavar="FILE",
        help="write the path driven as CSV t,x,y,theta, a row a scan",
    )
    p.add_argument("--force", action="store_true", help="replace an existing --truth file")
    p.add_argument("--units", choices=("mm", "cm"), default="mm", help="the device's stored distance unit")
    p.add_argument("--realtime-indices", action="store_true", help="the device adds scan / telegram counters")
    p.add_argument("--bad-crc-rate", type=float, default=0.0, help="probability of a bad CRC per scan telegram")
    p.add_argument("--garbage-rate", type=float, default=0.0, help="probability of junk bytes before a scan telegram")
    p.add_argument("--nak-rate", type=float, default=0.0, help="probability of a NAK per request")
    p.add_argument("--power-cycle-every", type=float, default=None, metavar="S", help="power-cycle every S seconds")
    p.add_argument("--silence-every", type=float, default=None, metavar="S", help="go silent every S seconds")
    p.add_argument("--silence-s", type=float, default=1.0, help="how long each silence lasts [s]")
    p.add_argument("--seed", type=int, default=0, help="seed of the faults and of the floor's range noise")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: never)")
    p.set_defaults(func=_run)


class _TruthCsv:
    """The path driven as CSV ``t,x,y,theta`` (s, m, m, rad), like the simulator's truth file.

    Written as it grows, flushed after every batch of rows, so a run stopped at any moment leaves a
    valid file. Created exclusively: an existing file is replaced only with ``overwrite``.
    """

    def __init__(self, path: Path, *, overwrite: bool) -> None:
        from vecloc.errors import OutputError

        self.path = path
        self.rows = 0
        self.existed = path.exists() or path.is_symlink()
        if self.existed and not path.is_file():
            raise OutputError(f"{path} is not a regular file; choose another --truth path")
        if self.existed and not overwrite:
            raise OutputError(f"{path} exists; pass --force to replace it")
        parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir():
            raise OutputError(f"--truth folder {parent} does not exist")
        try:
            self._fh: IO[str] = open(path, "w" if overwrite else "x", encoding="utf-8", newline="")
        except FileExistsError as err:
            raise OutputError(f"{path} exists; pass --force to replace it") from err
        except OSError as err:
            raise OutputError(f"cannot write {path}: {err.strerror}") from err
        self._fh.write("t,x,y,theta\n")
        self._fh.flush()

    def write(self, rows: list) -> None:
        text = "".join(f"{s.t_wall_s:.6f},{s.pose_xyt[0]:.6f},{s.pose_xyt[1]:.6f},{s.pose_xyt[2]:.6f}\n" for s in rows)
        if text:
            self._fh.write(text)
            self._fh.flush()
            self.rows += len(rows)

    def close(self) -> None:
        self._fh.close()
        if self.rows == 0 and not self.existed:
            self.path.unlink(missing_ok=True)  # no scan streamed: no header-only file left behind


def _check(args: argparse.Namespace) -> None:
    from vecloc.errors import DeviceError, OutputError

    floor_only = {"--turn-rate": args.turn_rate, "--range-noise": args.range_noise, "--dropout-rate": args.dropout_rate}
    given = [name for name, v in floor_only.items() if v is not None]
    if args.log is not None:
        if args.scene is not None:
            raise DeviceError("--scene and --log contradict each other; choose one source")
        if args.truth is not None:
            raise DeviceError("--truth needs a built-in scene: a replayed log has no true poses")
        if given:
            raise DeviceError(f"{given[0]} applies to the built-in floor scene, not to a replayed log")
    elif args.scene == "room" and given:
        raise DeviceError(f"{given[0]} applies to --scene floor; the room scene has no corners and no noise")
    if not (math.isfinite(args.speed) and args.speed >= 0):
        raise DeviceError(f"--speed must be >= 0 m/s, got {args.speed}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise DeviceError(f"--duration must be > 0 s, got {args.duration}")
    if args.truth is not None and args.link is not None and args.truth.absolute() == args.link.absolute():
        raise OutputError("--truth and --link are the same path; choose two")


def _source(args: argparse.Namespace):
    """The scan source and a one-line description of it."""
    from vecloc.lms200.emulator import FloorSource, LogSource, RouteParams, SceneSource

    if args.log is not None:
        return LogSource(args.log), f"replaying {args.log}"
    if args.scene == "room":
        x, y, th = SceneSource.START_POSE
        return (
            SceneSource(speed_mps=args.speed),
            f"scene room ({SCENE_MAPS['room']}): start pose --init {x:g},{y:g},{th:g}, "
            f"driving to and fro along y = 2 m at {args.speed:g} m/s",
        )
    params = RouteParams(
        speed_mps=args.speed,
        turn_rate_deg_s=45.0 if args.turn_rate is None else args.turn_rate,
        range_noise_m=0.01 if args.range_noise is None else args.range_noise,
        dropout_prob=0.002 if args.dropout_rate is None else args.dropout_rate,
        seed=args.seed,
    )
    src = FloorSource(params)
    x, y, th = FloorSource.START_POSE
    return src, (
        f"scene floor ({SCENE_MAPS['floor']}): start pose --init {x:g},{y:g},{th:g}; route {src.route_length_m:.2f} m, "
        f"a loop every {src.loop_s:.1f} s at {params.speed_mps:g} m/s, corners at {params.turn_rate_deg_s:g} deg/s "
        f"(radius {src.corner_radius_m:.2f} m), range noise {params.range_noise_m:g} m"
    )


def _run(args: argparse.Namespace) -> int:
    from vecloc.lms200.emulator import FaultRates, LMS200Emulator, SentScan

    _check(args)
    source, what = _source(args)
    sent: deque[SentScan] = deque()
    emu = LMS200Emulator(
        source,
        faults=FaultRates(bad_crc=args.bad_crc_rate, garbage=args.garbage_rate, nak=args.nak_rate),
        seed=args.seed,
        link=args.link,
        units_mm=args.units == "mm",
        realtime_indices=args.realtime_indices,
        on_scan=sent.append if args.truth is not None else None,
    )
    truth = _TruthCsv(args.truth, overwrite=args.force) if args.truth is not None else None

    def drain() -> None:
        rows = []
        while sent:
            rows.append(sent.popleft())
        if truth is not None:
            truth.write(rows)

    # Ctrl-C and SIGTERM end the run between two steps (the truth file never gets half a row);
    # the pty and the link are cleaned up
    stop = threading.Event()
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError):  # not the main thread (tests): leave it alone
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        with emu:
            print(f"LMS200 emulator on {emu.device_path} (9600 Bd after power-on; Ctrl-C stops)", flush=True)
            print(f"emulator: {what}", file=sys.stderr, flush=True)
            t0 = time.monotonic()
            next_power = args.power_cycle_every
            next_silence = args.silence_every
            while not stop.wait(0.05):
                drain()
                t = time.monotonic() - t0
                if args.duration is not None and t >= args.duration:
                    break
                if next_power is not None and t >= next_power:
                    emu.power_cycle()
                    next_power += args.power_cycle_every
                if next_silence is not None and t >= next_silence:
                    emu.go_silent(args.silence_s)
                    next_silence += args.silence_every
        drain()
        s = emu.stats
        print(
            f"emulator: {s.scans_sent} scans sent, {s.scans_skipped} skipped, {s.requests} requests "
            f"({s.naks} NAKs), {s.bad_crcs_sent} bad CRCs, {s.garbage_sent} junk blocks, {s.power_cycles} power cycles",
            file=sys.stderr,
        )
        if truth is not None:
            print(f"emulator: {truth.rows} truth poses written to {truth.path}", file=sys.stderr)
    finally:
        if truth is not None:
            truth.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
