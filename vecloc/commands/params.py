"""``vecloc params``: list every parameter with unit, default and range; write a parameter file."""

from __future__ import annotations

import argparse
from pathlib import Path

from vecloc.params import LocalizerParams, field_specs, load_params, save_params


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("params", help="show the localizer's parameters, or write them to a file")
    psub = p.add_subparsers(dest="params_cmd", required=True, metavar="ACTION")
    show = psub.add_parser("show", help="every parameter: stage, name, value, unit, valid range, meaning")
    show.add_argument("--params", type=Path, default=None, help="show the values of this file instead of the defaults")
    show.set_defaults(func=_show)
    save = psub.add_parser("save", help="write the defaults (or --params merged with them) as JSON")
    save.add_argument("out", type=Path)
    save.add_argument("--params", type=Path, default=None)
    save.add_argument("--force", action="store_true", help="overwrite an existing file")
    save.set_defaults(func=_save)


def _show(args: argparse.Namespace) -> int:
    params = load_params(args.params) if args.params else LocalizerParams()
    for s in field_specs():
        value = getattr(getattr(params, s.stage), s.name)
        print(f"{s.stage + '.' + s.name:40s} {value!s:>10} {s.unit:8s} [{s.min}, {s.max}]  {s.doc}")
    return 0


def _save(args: argparse.Namespace) -> int:
    params = load_params(args.params) if args.params else LocalizerParams()
    save_params(params, args.out, overwrite=args.force)
    print(f"wrote {args.out}")
    return 0
