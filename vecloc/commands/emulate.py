"""``vecloc emulate-lms200``: a software LMS200 on a pseudo-terminal, until interrupted.

Prints the device path to open (``vecloc record --lms200 PATH``, the dashboard, any LMS200 driver)
and streams a built-in scene or a log at the device's real rate, with optional faults.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate-lms200", help="run a software SICK LMS200 on a pseudo-terminal")
    p.add_argument("--log", type=Path, default=None, help="replay the scans of this log (CARMEN, bag, capture)")
    p.add_argument("--link", type=Path, default=None, help="also make this path a link to the device (stable name)")
    p.add_argument("--speed", type=float, default=0.3, help="built-in scene: sensor speed [m/s]")
    p.add_argument("--units", choices=("mm", "cm"), default="mm", help="the device's stored distance unit")
    p.add_argument("--realtime-indices", action="store_true", help="the device adds scan / telegram counters")
    p.add_argument("--bad-crc-rate", type=float, default=0.0, help="probability of a bad CRC per scan telegram")
    p.add_argument("--garbage-rate", type=float, default=0.0, help="probability of junk bytes before a scan telegram")
    p.add_argument("--nak-rate", type=float, default=0.0, help="probability of a NAK per request")
    p.add_argument("--power-cycle-every", type=float, default=None, metavar="S", help="power-cycle every S seconds")
    p.add_argument("--silence-every", type=float, default=None, metavar="S", help="go silent every S seconds")
    p.add_argument("--silence-s", type=float, default=1.0, help="how long each silence lasts [s]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: never)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from vecloc.lms200.emulator import FaultRates, LMS200Emulator, LogSource, SceneSource

    source = LogSource(args.log) if args.log is not None else SceneSource(speed_mps=args.speed)
    emu = LMS200Emulator(
        source,
        faults=FaultRates(bad_crc=args.bad_crc_rate, garbage=args.garbage_rate, nak=args.nak_rate),
        seed=args.seed,
        link=args.link,
        units_mm=args.units == "mm",
        realtime_indices=args.realtime_indices,
    )
    # SIGTERM ends the run like Ctrl-C, so the pty and the link are cleaned up
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    with emu:
        print(f"LMS200 emulator on {emu.device_path} (9600 Bd after power-on; Ctrl-C stops)", flush=True)
        t0 = time.monotonic()
        next_power = args.power_cycle_every
        next_silence = args.silence_every
        try:
            while args.duration is None or time.monotonic() - t0 < args.duration:
                time.sleep(0.05)
                t = time.monotonic() - t0
                if next_power is not None and t >= next_power:
                    emu.power_cycle()
                    next_power += args.power_cycle_every
                if next_silence is not None and t >= next_silence:
                    emu.go_silent(args.silence_s)
                    next_silence += args.silence_every
        except KeyboardInterrupt:
            pass
        s = emu.stats
        print(
            f"emulator: {s.scans_sent} scans sent, {s.scans_skipped} skipped, {s.requests} requests "
            f"({s.naks} NAKs), {s.bad_crcs_sent} bad CRCs, {s.garbage_sent} junk blocks, {s.power_cycles} power cycles",
            file=sys.stderr,
        )
    return 0
