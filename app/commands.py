"""``vecloc serve`` (the dashboard) and ``vecloc export`` (a run as a static page).

vecloc serve                                   # corridor map, simulated trial on a loop
vecloc serve --log run.clf --map maps/corridor.dxf --params tuned.json
vecloc serve --lms200 /dev/pts/5 --baud 500000 --map maps/corridor.dxf
vecloc serve --measure                         # print latency / replay / live figures, no browser
vecloc serve --host 0.0.0.0 --workspace trials  # other machines, with an access token; paths inside trials/
vecloc export --log run.clf --map maps/corridor.dxf --out static/run.html
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import threading
from pathlib import Path

from vecloc.errors import VeclocError

__all__ = ["register"]

log = logging.getLogger(__name__)


UNITS = ("mm", "cm", "m", "in", "ft")


def map_options(args: argparse.Namespace) -> dict:
    """The DXF options of ``--layers``, ``--exclude-layers`` and ``--units`` (as ``vecloc localize``)."""
    out: dict = {}
    if getattr(args, "layers", None):
        out["layers"] = list(_layers(args.layers))
    if getattr(args, "exclude_layers", None):
        out["exclude_layers"] = list(_layers(args.exclude_layers))
    if getattr(args, "units", None):
        out["units"] = args.units
    return out


class ServeError(VeclocError):
    """Bad ``vecloc serve`` / ``vecloc export`` arguments."""


def _pose(text: str) -> tuple[float, float, float] | str:
    """``x,y,theta`` [m, m, rad], or ``global``: no start pose, global localization finds it."""
    if text.strip().lower() == "global":
        return "global"
    try:
        x, y, th = (float(v) for v in text.replace(",", " ").split())
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected 'x,y,theta' [m, m, rad] or 'global', got {text!r}") from err
    return (x, y, th)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve",
        help="the dashboard: replay or live localization with real-time tuning in the browser",
        description="Start the dashboard (a viser server). With no source it opens the corridor map and a "
        "simulated trial replaying on a loop.",
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="interface to bind (default 127.0.0.1: this machine only; any other asks for an access token)",
    )
    p.add_argument("--port", type=int, default=8080, help="TCP port (default 8080)")
    p.add_argument("--map", dest="map_path", help="map file (DXF or JSON)")
    p.add_argument("--layers", nargs="+", help="DXF layers to use (names or glob patterns; spaces or commas)")
    p.add_argument("--exclude-layers", nargs="+", default=None, help="DXF layers to leave out (names or patterns)")
    p.add_argument("--units", choices=UNITS, default=None, help="DXF drawing units (overrides $INSUNITS)")
    p.add_argument(
        "--init",
        dest="init_pose",
        type=_pose,
        help="initial pose 'x,y,theta' [m, m, rad] (live and log sources), or 'global': start with global "
        "localization (any source, trials too)",
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--log", dest="log_path", help="replay this log (CARMEN, ROS bag, LMS200 capture, recording)")
    src.add_argument("--trial", default="corridor", choices=("corridor", "clean", "cluttered"), help="simulated trial")
    src.add_argument("--lms200", dest="lms200_port", metavar="PORT", help="live LMS200 on this serial port / pty")
    p.add_argument("--scan-topic", default=None, help="ROS bags: the sensor_msgs/LaserScan topic (default: found)")
    p.add_argument("--odom-topic", default=None, help="ROS bags: the nav_msgs/Odometry topic (default: found)")
    p.add_argument("--baud", type=int, default=500000, help="LMS200 baud rate (default 500000)")
    p.add_argument("--params", dest="params_path", help="parameter file (JSON or TOML) to start with")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed factor (default 1)")
    p.add_argument("--paused", action="store_true", help="start paused")
    p.add_argument("--max-scans", type=int, help="limit the simulated trial to this many scans")
    p.add_argument(
        "--record-dir",
        default="recordings",
        help="where live recordings go, inside the workspace (default recordings/)",
    )
    p.add_argument(
        "--workspace",
        default=None,
        help="the folder that paths typed in the browser may name (default: the current folder); "
        "other files come in by upload and go out by download",
    )
    p.add_argument(
        "--no-token",
        action="store_true",
        help="serve another interface without an access token (anyone who reaches the port controls the dashboard)",
    )
    p.add_argument("--measure", action="store_true", help="measure latency, replay and live figures; print them")
    p.set_defaults(func=_serve)

    e = sub.add_parser(
        "export",
        help="run the localizer over a log and write the run as a self-contained offline page",
        description="Record the scene over time (map, scans, vectors, matches, ellipses, trajectories) "
        "into NAME.html (plays offline) and NAME.viser (viser's playback client).",
    )
    g = e.add_mutually_exclusive_group(required=True)
    g.add_argument("--log", dest="log_path", help="log to replay (CARMEN, ROS bag, LMS200 capture)")
    g.add_argument("--trial", choices=("corridor", "clean", "cluttered"), help="a simulated trial instead of a log")
    e.add_argument("--map", dest="map_path", help="map file (DXF or JSON); a trial brings its own")
    e.add_argument("--layers", nargs="+", help="DXF layers to use (names or glob patterns; spaces or commas)")
    e.add_argument("--exclude-layers", nargs="+", default=None, help="DXF layers to leave out (names or patterns)")
    e.add_argument("--units", choices=UNITS, default=None, help="DXF drawing units (overrides $INSUNITS)")
    e.add_argument("--params", dest="params_path", help="parameter file (JSON or TOML)")
    e.add_argument("--out", required=True, help="output page, e.g. static/run.html (NAME.viser is written beside it)")
    e.add_argument(
        "--init",
        "--init-pose",
        dest="init_pose",
        type=_pose,
        help="initial pose 'x,y,theta' [m, m, rad] (default: first odometry pose), or 'global': global localization",
    )
    e.add_argument(
        "--every", type=int, default=None, help="record every n-th scan (default: 1, or enough for at most 3000 frames)"
    )
    e.add_argument("--max-scans", type=int, help="use at most this many scans")
    e.add_argument("--force", action="store_true", help="overwrite existing outputs")
    e.set_defaults(func=_export)


def _layers(values: list[str] | None) -> tuple[str, ...] | None:
    """``--layers A B`` or ``--layers A,B`` (as ``vecloc localize`` and ``vecloc map`` take them)."""
    if not values:
        return None
    return tuple(name.strip() for item in values for name in item.split(",") if name.strip())


def _check_host(host: str) -> None:
    import socket

    # an address this machine cannot listen on is an error now, not a server without a socket later
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except socket.gaierror as err:
        raise ServeError(f"--host {host}: {err.strerror}") from err
    family, _, _, _, addr = infos[0]
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind((addr[0], 0))
    except OSError as err:
        raise ServeError(f"--host {host}: cannot listen there ({err.strerror})") from err


def _serve(args: argparse.Namespace) -> int:
    from app.config import DashboardConfig

    if not (args.speed > 0 and math.isfinite(args.speed)):
        raise ServeError(f"--speed must be a positive factor, got {args.speed}")
    if not 0 <= args.port < 65536:
        raise ServeError(f"--port must be 0-65535 (0: any free port), got {args.port}")
    _check_host(args.host)
    from app.security import is_loopback_host

    loopback = is_loopback_host(args.host)
    if not loopback and args.no_token:
        log.warning(
            "binding %s with --no-token: anyone who can reach this interface can control the dashboard "
            "and read and write files in its workspace",
            args.host,
        )
    workspace = Path(args.workspace or ".").expanduser()
    if not workspace.is_dir():
        raise ServeError(f"--workspace {args.workspace} is not a folder")
    for what, path in (("map", args.map_path), ("log", args.log_path), ("parameter file", args.params_path)):
        if path and not Path(path).is_file():
            raise ServeError(f"{what} {path} does not exist")
    if args.params_path:
        from vecloc.params import load_params

        load_params(args.params_path)  # a bad file stops here, with its one-line reason
    layers = _layers(args.layers)
    if args.map_path:
        from vecloc.vmap import load_map

        opts = map_options(args) if args.map_path.lower().endswith(".dxf") else {}
        load_map(args.map_path, **opts)  # so does a map that is not one
    cfg = DashboardConfig(
        host=args.host,
        port=args.port,
        map_path=args.map_path,
        map_layers=layers,
        map_exclude_layers=_layers(args.exclude_layers),
        map_units=args.units,
        log_path=args.log_path,
        scan_topic=args.scan_topic,
        odom_topic=args.odom_topic,
        trial=args.trial,
        max_scans=args.max_scans,
        params_path=args.params_path,
        lms200_port=args.lms200_port,
        baud=args.baud,
        speed=args.speed,
        paused=args.paused,
        record_dir=args.record_dir,
        init_pose=args.init_pose,
        workspace=str(workspace.resolve()),
        require_token=not loopback and not args.no_token,
    )
    if args.measure:
        from app.measure import measure

        return measure(cfg)
    from app.server_open import open_server

    try:  # first: the browser loads the page while the rest is imported and built
        opened = open_server(cfg)
    except OSError as err:
        raise ServeError(f"cannot listen on {args.host}:{args.port}: {err.strerror or err}") from err
    try:
        from app.server import Dashboard

        dash = Dashboard(cfg, opened)
    except BaseException:
        from app import security

        opened.server.stop()
        security.release(opened.policy)
        raise
    dash.start(wait=False)  # the page is up now and says what it is loading
    if args.port and dash.server.get_port() != args.port:
        log.warning("port %d is in use; the dashboard took the next free one, %d", args.port, dash.server.get_port())
    print(f"vecloc dashboard on {dash.url}  (Ctrl-C to stop)", flush=True)
    if args.host in ("0.0.0.0", "::"):
        token = f"?token={dash.token}" if dash.token else ""
        print(f"    or http://127.0.0.1:{dash.server.get_port()}/{token}", flush=True)
    print(f"workspace: {dash.workspace.root}", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        done.wait()
    except KeyboardInterrupt:
        pass
    finally:
        dash.stop()
    return 0


def _export(args: argparse.Namespace) -> int:
    from app.export import export_from_args

    return export_from_args(args)
