"""``vecloc lms200``: tools for SICK LMS200 data (``decode`` a raw byte capture into a CARMEN log)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("lms200", help="SICK LMS200 tools (decode raw captures)")
    lsub = p.add_subparsers(dest="lms200", required=True, metavar="TOOL")
    d = lsub.add_parser("decode", help="decode a raw LMS200 byte capture into a CARMEN log")
    d.add_argument("capture", type=Path, help="bytes received from the device (telegrams back to back)")
    d.add_argument("--out", type=Path, required=True, help="CARMEN log to write (.clf)")
    d.add_argument(
        "--force", "--overwrite", dest="overwrite", action="store_true", help="replace an existing output file"
    )
    d.add_argument(
        "--measuring-mode",
        type=lambda s: int(s, 0),
        default=None,
        help="LMS measuring mode (0x00 8 m, 0x04 16 m, ...); default: from the capture's configuration replies",
    )
    d.add_argument("--period-ms", type=float, default=None, help="scan period for time stamps (default: nominal)")
    d.add_argument("--list", action="store_true", help="print one line per telegram kind")
    d.set_defaults(func=_decode)


def _decode(args: argparse.Namespace) -> int:
    from vecloc.atomic import OutputSet
    from vecloc.errors import LogError
    from vecloc.io.carmen import CarmenWriter
    from vecloc.io.lms200_capture import Lms200CaptureReader

    reader = Lms200CaptureReader(
        args.capture,
        measuring_mode=args.measuring_mode,
        scan_period_s=None if args.period_ms is None else args.period_ms / 1000.0,
    )
    # the capture is never the output, not even with --force; written under a temporary name
    # and renamed at the end: an interrupted or failed decode leaves nothing under the output name
    n = 0
    with OutputSet([args.out], inputs=[args.capture], overwrite=args.overwrite) as outs:
        with reader, CarmenWriter(outs.temp(args.out), overwrite=True) as out:
            for scan in reader.records():
                out.write(scan)
                n += 1
        if n == 0:
            raise LogError(f"{args.capture} holds no measurement telegram ({reader.telegrams} telegrams read)")
    damaged = reader.stats.skipped
    print(
        f"{args.capture}: {reader.telegrams} telegrams ({n} scans, {reader.stats.other} replies), "
        f"{damaged} damaged region(s), {reader.damaged_bytes} bytes skipped -> {args.out}"
    )
    if args.list:
        for cmd, count in sorted(reader.telegram_counts.items()):
            print(f"  {cmd:#04x}: {count}")
    if reader.stats.first_problems:
        print("  first problems: " + "; ".join(reader.stats.first_problems))
    return 0
