"""``vecloc record``: record live LMS200 scans (and optional odometry) as a CARMEN log.

One line is written and flushed per record, so a recording killed at any moment (even with
``kill -9``) is a valid log up to its last scan. The driver recovers from faults on its own.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path


def _variant(text: str) -> tuple[int, float]:
    try:
        fov, res = text.split("/")
        return int(fov), float(res)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"variant is FOV/RESOLUTION in degrees, e.g. 180/0.5, not {text!r}") from err


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record live LMS200 scans as a CARMEN log")
    p.add_argument("--lms200", required=True, metavar="PORT", help="serial port of the LMS200 (or the emulator's pty)")
    p.add_argument("--baud", type=int, default=500000, help="rate to switch to: 9600, 19200, 38400, 500000 (RS-422)")
    p.add_argument(
        "--variant",
        type=_variant,
        default=(180, 0.5),
        help="FOV/RESOLUTION [deg]: 180/0.5 (default), 180/1, 100/1, ...",
    )
    p.add_argument("--scans", type=int, default=None, help="stop after N scans (default: until interrupted)")
    p.add_argument("--out", type=Path, required=True, help="CARMEN log to write (.clf)")
    p.add_argument(
        "--force", "--overwrite", dest="overwrite", action="store_true", help="replace an existing output file"
    )
    p.add_argument("--append", action="store_true", help="append to an existing output file")
    p.add_argument("--fsync", action="store_true", help="fsync after every line (survives power loss, slower)")
    p.add_argument(
        "--odom-udp", type=int, default=None, metavar="PORT", help="also record ODOM lines from UDP 127.0.0.1:PORT"
    )
    p.add_argument("--odom-serial", default=None, metavar="DEV", help="also record ODOM lines from a serial port")
    p.add_argument("--odom-baud", type=int, default=115200)
    p.set_defaults(func=_record)


def _record(args: argparse.Namespace) -> int:
    import dataclasses

    from vecloc.errors import DeviceError
    from vecloc.io.carmen import CarmenWriter
    from vecloc.lms200.driver import LMS200, DriverParams
    from vecloc.odom_stream import SerialOdometry, UdpOdometry

    if args.scans is not None and args.scans < 1:
        raise DeviceError(f"--scans must be at least 1, got {args.scans}")
    if args.odom_udp is not None and not 0 < args.odom_udp < 65536:
        raise DeviceError(f"--odom-udp must be a port 1-65535, got {args.odom_udp}")
    if args.append and args.overwrite:
        raise DeviceError("--append and --force contradict each other; choose one")
    if args.out.exists() and not (args.overwrite or args.append):
        raise DeviceError(f"{args.out} exists; pass --force to replace it or --append to add to it")
    existed = args.out.exists()
    fov, res = args.variant
    params = DriverParams(baud=args.baud, fov_deg=fov, resolution_deg=res)
    odom: UdpOdometry | SerialOdometry | None = None
    if args.odom_udp is not None:
        odom = UdpOdometry(args.odom_udp)
    elif args.odom_serial is not None:
        odom = SerialOdometry(args.odom_serial, baud=args.odom_baud)
    # SIGTERM ends the recording like Ctrl-C: the summary is printed and the file closed
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    lms = LMS200(args.lms200, params)
    n = 0
    opened = False
    try:
        if odom is not None:
            odom.start()
        lms.connect()  # a port that does not open fails here, before any file is made
        with CarmenWriter(args.out, overwrite=args.overwrite, append=args.append, fsync=args.fsync) as out:
            opened = True
            print(
                f"recording {lms.type_string} on {args.lms200} at {lms.baud} Bd -> {args.out}",
                file=sys.stderr,
                flush=True,
            )
            for scan in lms.scans(max_scans=args.scans):
                if odom is not None:
                    for rec in odom.buffer.drain():
                        out.write(rec)
                    pose = odom.buffer.pose_at(scan.t)
                    if pose is not None:
                        scan = dataclasses.replace(scan, odom_pose=pose)
                out.write(scan)
                n += 1
    except KeyboardInterrupt:
        pass
    finally:
        lms.close()
        if odom is not None:
            odom.stop()
        if opened and n == 0 and not existed:
            args.out.unlink(missing_ok=True)  # nothing recorded: no header-only file left behind
        if opened:
            print(f"recorded {n} scans to {args.out}; driver: {lms.stats.summary()}", file=sys.stderr)
    return 0
