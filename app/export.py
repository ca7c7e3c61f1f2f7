"""``vecloc export``: a run as a static page that plays offline (issue 8).

The localizer runs over every scan of the log; every ``every``-th scan is drawn with the
dashboard's own scene code (:class:`app.scene.SceneView`: map, scan points, vectors, matches,
candidate region, poses, 3-sigma ellipse, trajectories, a label with the scan's numbers) on a
private viser server on the loopback, and viser's scene serializer records the scene over time,
with the log's time between frames. Outputs, next to each other:

- ``NAME.viser``: the recording, for viser's playback client (``static/viser-client/``, opened as
  ``viser-client/index.html?playbackPath=../NAME.viser`` over HTTP);
- ``NAME.html``: one self-contained file (viser's client with the recording embedded) that plays
  from disk with no network: play, pause, speed and a timeline to scrub;
- ``NAME.json``: what the run is (source, map, parameters, counts), read by the index page;
- ``index.html``: the list of the runs exported into that folder.

Files are written to a temporary name first and renamed, so an interrupted export leaves nothing
half-written; an existing output is kept unless ``overwrite``, and an input (the log, the map, the
parameter file) or a ``NAME.json`` that is not an export's sidecar is never replaced. The outputs
name files by their names only, never by a local path, so a page can be published as it is.
"""

from __future__ import annotations

import base64
import dataclasses
import datetime as _dt
import html
import json
import logging
import math
import os
import socket
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app import sources
from app.state import Frame, pose_known
from vecloc.atomic import AtomicFile
from vecloc.errors import OutputError, VeclocError
from vecloc.localizer import Localizer
from vecloc.params import LocalizerParams, load_params
from vecloc.vmap import VectorMap, load_map

log = logging.getLogger(__name__)

__all__ = ["ExportResult", "client_html", "export_from_args", "export_replay", "write_index"]

#: at most this many frames in one export unless ``every`` says otherwise (file size)
MAX_FRAMES = 3000
STATIC_CLIENT = Path(__file__).resolve().parent.parent / "static" / "viser-client" / "index.html"


@dataclass(frozen=True)
class ExportResult:
    html_path: Path
    viser_path: Path
    meta_path: Path
    index_path: Path
    n_scans: int
    n_frames: int
    duration_s: float
    html_bytes: int


def client_html() -> str:
    """viser's built client: the copy in ``static/viser-client`` (made by ``viser-build-client``), else
    the one installed with viser."""
    for p in (STATIC_CLIENT, _package_client()):
        if p.is_file():
            return p.read_text(encoding="utf-8")
    raise OutputError("viser's built client is missing: run 'viser-build-client --out-dir static/viser-client'")


def _package_client() -> Path:
    import viser

    return Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"


def embed(client: str, recording: bytes, title: str) -> str:
    """The client page with the recording inlined (the client reads ``window.__VISER_EMBED_DATA__``)."""
    data = base64.b64encode(recording).decode("ascii")
    inject = (
        f"<script>window.__VISER_EMBED_DATA__={json.dumps(data)};"
        "window.__VISER_EMBED_CONFIG__={darkMode:false};</script>"
    )
    head_end = client.index("</head>")
    page = client[:head_end] + inject + client[head_end:]
    return page.replace("<title>Viser</title>", f"<title>{html.escape(title)}</title>", 1)


def _atomic_write(path: Path, data: bytes | str) -> None:
    with AtomicFile(path, overwrite=True, binary=True) as out:
        out.fh.write(data.encode("utf-8") if isinstance(data, str) else data)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _label(frame: Frame, name: str, t0: float) -> str:
    r = frame.result
    text = (
        f"{name}  scan {frame.index + 1}/{frame.n_scans}  t {r.t - t0:.1f} s\n"
        f"{r.n_scan_vectors} vectors, {r.n_matches} matches, {r.status}"
    )
    if not pose_known(r.pose):
        text += "\nno pose yet (global localization)"
    elif r.status.value == "global":
        text += "\nbest global hypothesis so far"
    elif r.status.value == "lost":
        text += "\nlost: searching with global localization"
    if frame.truth_xyt is not None and pose_known(r.pose):
        e = r.pose[:2] - frame.truth_xyt[:2]
        text += f"\nerror {math.hypot(e[0], e[1]):.3f} m"
    return text


def export_replay(
    replay: sources.Replay,
    vm: VectorMap,
    params: LocalizerParams | None,
    out_html: str | Path,
    *,
    every: int | None = None,
    max_scans: int | None = None,
    overwrite: bool = False,
    progress: Callable[[float], None] | None = None,
    map_name: str = "",
    inputs: Iterable[str | os.PathLike[str] | None] = (),
) -> ExportResult:
    """Run the localizer over ``replay`` and write ``out_html`` (+ ``.viser``, ``.json``, ``index.html``).

    ``inputs``: files the run was read from; an output that is one of them is refused, even with
    ``overwrite``."""
    import viser

    from app.scene import SceneView

    out_html = Path(out_html)
    if out_html.suffix.lower() != ".html":
        raise OutputError(f"--out must end in .html, got {out_html}")
    out_viser, out_meta = out_html.with_suffix(".viser"), out_html.with_suffix(".json")
    given = [Path(p) for p in inputs if p]
    given += [Path(str(vm.meta[k])) for k in ("source",) if isinstance(vm.meta.get(k), str) and vm.meta[k]]
    for p in (out_html, out_viser, out_meta, out_html.parent / "index.html"):
        if any(_same_file(p, q) for q in given):
            raise OutputError(f"{p} is one of the inputs of the export; choose another page name")
    for p in (out_html, out_viser, out_meta):
        if p.exists() and not overwrite:
            raise OutputError(f"{p} exists; pass --force to replace it")
    if out_meta.exists() and not _is_sidecar(out_meta, out_html.name):
        raise OutputError(f"{out_meta} exists and is not the sidecar of an export; choose another page name")
    if not out_html.parent.is_dir():  # as every other command: the folder is the user's to make
        raise OutputError(f"the folder {out_html.parent} does not exist; create it first")
    try:
        out_html.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create {out_html.parent}: {err.strerror}") from err
    params = params or LocalizerParams()
    scans = replay.scans[:max_scans] if max_scans else replay.scans
    n = len(scans)
    if n == 0:
        raise VeclocError(f"{replay.name}: no scans to export")
    every = every or max(1, math.ceil(n / MAX_FRAMES))
    if every < 1:
        raise OutputError(f"--every must be at least 1, got {every}")
    client = client_html()

    from app.quiet import install_log_filters, silent

    install_log_filters()
    with silent():  # a private server: its address is nothing to open
        server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        view = SceneView(server, chunk=64)
        odom = sources.odometry_in_map(scans, replay.start_pose)
        with server.atomic():
            view.draw_map(vm)
            view.draw_trajectory("odometry", odom[:, :2])
            if replay.truth_xyt is not None:
                view.draw_trajectory("truth", replay.truth_xyt[:n, :2])
        x0, y0, x1, y1 = view.map_bbox
        view.fit_camera()
        serializer = server.get_scene_serializer()
        loc = Localizer(vm, params, init_pose=replay.localizer_init)
        poses = np.empty((n, 2))
        t0 = float(scans[0].t)
        last_t = t0
        n_frames = 0
        label = server.scene.add_label(
            "/status", "", position=(x0, y1 + 0.05 * max(x1 - x0, y1 - y0), 0.1), font_screen_scale=1.0
        )
        for k, scan in enumerate(scans):
            res = loc.step(scan)
            poses[k] = res.pose[:2]
            if k % every and k != n - 1:
                continue
            truth = replay.truth_xyt[k] if replay.truth_xyt is not None else None
            frame = Frame(k, n, scan, res, truth, k)
            if n_frames:
                serializer.insert_sleep(max(0.0, float(scan.t) - last_t))
            last_t = float(scan.t)
            with server.atomic():
                view.draw_frame(frame, vm)
                est = poses[: k + 1]
                view.draw_trajectory("estimated", est[np.isfinite(est).all(axis=1)])  # none before a pose
                label.text = _label(frame, replay.name, t0)
                if pose_known(res.pose[:2]):
                    label.position = (float(res.pose[0]) + 1.0, float(res.pose[1]) + 1.0, 0.1)
            n_frames += 1
            if progress is not None and k % 100 == 0:
                progress((k + 1) / n)
        recording = serializer.serialize()
    finally:
        with silent():
            server.stop()
    page = embed(client, recording, f"vecloc: {replay.name}")
    meta = {
        "name": out_html.stem,
        "source": _no_path(replay.name, given),
        "summary": _no_path(replay.summary, given),
        "map": Path(map_name or str(vm.meta.get("source", ""))).name,
        "map_vectors": len(vm),
        "scans": n,
        "frames": n_frames,
        "every": every,
        "duration_s": round(last_t - t0, 3),
        "ground_truth": replay.truth_xyt is not None,
        "init": "global" if replay.init_global else [round(float(v), 6) for v in replay.start_pose],
        "exported": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "params": params.to_dict(),
        "html": out_html.name,
        "viser": out_viser.name,
        "html_bytes": len(page.encode("utf-8")),
    }
    try:
        _atomic_write(out_viser, recording)
        _atomic_write(out_html, page)
        _atomic_write(out_meta, json.dumps(meta, indent=2) + "\n")
        index = write_index(out_html.parent)
    except OSError as err:
        raise OutputError(f"cannot write the export to {out_html.parent}: {err.strerror}") from err
    if progress is not None:
        progress(1.0)
    return ExportResult(out_html, out_viser, out_meta, index, n, n_frames, meta["duration_s"], meta["html_bytes"])


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return False


def _is_sidecar(path: Path, html_name: str) -> bool:
    """Whether ``path`` is the ``NAME.json`` an export wrote for ``html_name``."""
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(m, dict) and m.get("html") == html_name and "viser" in m and "params" in m


def _no_path(text: str, files: list[Path]) -> str:
    """``text`` with the local paths it may hold taken out: ``files`` by their names, their folders,
    the current folder and the home folder dropped."""
    out = str(text)
    names = {str(f): f.name for f in files} | {str(f.resolve()): f.name for f in files}
    for full in sorted(names, key=len, reverse=True):
        if full not in (".", ""):
            out = out.replace(full, names[full])
    folders = {str(f.resolve().parent) for f in files} | {str(Path.cwd()), str(Path.home())}
    for d in sorted(folders, key=len, reverse=True):
        if len(d) > 1:
            out = out.replace(d + os.sep, "")
    return out


def is_own_index(path: str | Path) -> bool:
    """Whether ``path`` is an index page made by ``vecloc export`` (or absent)."""
    p = Path(path)
    return not p.exists() or "vecloc export" in p.read_text(errors="replace")


def write_index(folder: str | Path) -> Path:
    """``index.html`` in ``folder``: a table of every run exported there (from the ``*.json`` sidecars)."""
    folder = Path(folder)
    rows = []
    for meta_path in sorted(folder.glob("*.json")):
        try:
            m = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if not isinstance(m, dict) or "html" not in m or not (folder / m["html"]).is_file():
            continue
        rows.append(m)
    rows.sort(key=lambda m: m.get("exported", ""), reverse=True)
    has_client = (folder / "viser-client" / "index.html").is_file()
    body = []
    for m in rows:
        e = html.escape
        viser_link = (
            f'<a href="viser-client/index.html?playbackPath=../{e(m["viser"])}">viser client</a>'
            if has_client
            else e(m["viser"])
        )
        body.append(
            "<tr>"
            f'<td><a href="{e(m["html"])}">{e(m["name"])}</a></td>'
            f"<td>{e(str(m.get('source', '')))}</td>"
            f"<td>{e(Path(str(m.get('map', ''))).name)}</td>"
            f"<td>{m.get('scans', '')}</td><td>{m.get('frames', '')}</td>"
            f"<td>{float(m.get('duration_s', 0)):.1f} s</td>"
            f"<td>{'yes' if m.get('ground_truth') else 'no'}</td>"
            f"<td>{e(str(m.get('exported', '')))}</td>"
            f"<td>{float(m.get('html_bytes', 0)) / 1e6:.1f} MB</td>"
            f"<td>{viser_link}</td>"
            "</tr>"
        )
    table = "\n".join(body) or '<tr><td colspan="10">No runs exported yet: see README.md.</td></tr>'
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>vecloc: exported runs</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; }} th, td {{ padding: 0.3em 0.8em; border-bottom: 1px solid #ddd; text-align: left; }}
th {{ background: #f4f4f4; }} code {{ background: #f4f4f4; padding: 0 0.2em; }}
</style></head>
<body>
<h1>vecloc: exported runs</h1>
<p>Each page plays offline on its own (play, pause, speed, timeline): send the <code>.html</code> file.
Made with <code>vecloc export</code> or the dashboard's <em>Export</em> button.</p>
<table>
<tr><th>run</th><th>source</th><th>map</th><th>scans</th><th>frames</th><th>duration</th><th>ground truth</th>
<th>exported</th><th>size</th><th>.viser</th></tr>
{table}
</table>
</body></html>
"""
    path = folder / "index.html"
    if path.exists() and not is_own_index(path):
        log.warning("%s is not an index made by vecloc export; left as it is", path)
        return path
    _atomic_write(path, page)
    return path


def export_from_args(args) -> int:
    """``vecloc export`` (arguments from :mod:`app.commands`)."""
    for name in ("every", "max_scans"):
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise OutputError(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    params = load_params(args.params_path) if args.params_path else LocalizerParams()
    if args.trial and args.map_path:
        log.warning("--trial brings its own map; --map %s is not used", args.map_path)
    if args.trial:
        replay = sources.builtin_trial(args.trial, max_scans=args.max_scans)
        if args.init_pose == "global":
            replay = dataclasses.replace(replay, init_global=True)
        vm = replay.map
    else:
        if not args.map_path:
            raise OutputError("--map is needed with --log")
        replay = sources.load_replay(args.log_path, init_pose=args.init_pose, stream=True)  # never held
    if args.map_path:
        p = Path(args.map_path)
        from app.commands import map_options

        vm = load_map(p, **(map_options(args) if p.suffix.lower() == ".dxf" else {}))
    last = [-1]

    def progress(f: float) -> None:
        pct = int(100 * f)
        if pct // 10 != last[0] // 10:
            print(f"\rexport: {pct:3d} %", end="", flush=True)
            last[0] = pct

    res = export_replay(
        replay,
        vm,
        params,
        args.out,
        every=args.every,
        max_scans=args.max_scans,
        overwrite=args.force,
        progress=progress,
        map_name=Path(str(args.map_path or replay.name)).name,
        inputs=[args.log_path, args.map_path, args.params_path],
    )
    print(
        f"\rexport: {res.n_frames} frames of {res.n_scans} scans ({res.duration_s:.1f} s) -> {res.html_path} "
        f"({res.html_bytes / 1e6:.1f} MB), {res.viser_path.name}"
        + (f", index {res.index_path}" if is_own_index(res.index_path) else f"; {res.index_path} left as it was")
    )
    return 0
