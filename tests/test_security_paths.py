"""Issue 13, items 1, 2 and 4 without a browser: the workspace every typed path resolves in, the
serial-port check, upload names, a parameter load that never quotes a foreign file, and exports
that name no local path. (tests/test_security_browser.py types the same paths in Chromium.)"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from app.security import PathRefused, Workspace, safe_upload_name, serial_port
from app.sources import MAPS_DIR
from app.state import load_params_quietly
from vecloc.errors import ParameterError

SECRET = {"aws_secret_access_key_stage": {"key": "AKIA-SECRET-VALUE"}}


@pytest.fixture
def tree(tmp_path):
    """ws/ (the workspace) and outside/ beside it, with links from the one into the other."""
    ws, out = tmp_path / "ws", tmp_path / "outside"
    ws.mkdir()
    out.mkdir()
    (out / "secret.json").write_text(json.dumps(SECRET))
    (ws / "run.clf").write_text("# a log\n")
    (ws / "sub").mkdir()
    (ws / "link-out.json").symlink_to(out / "secret.json")
    (ws / "linkdir").symlink_to(out, target_is_directory=True)
    (ws / "link-in.clf").symlink_to(ws / "run.clf")
    (ws / "dangling.json").symlink_to(out / "not-yet.json")
    return Workspace.at(ws, read_only=[MAPS_DIR]), ws, out


OUTSIDE_READS = [
    "../outside/secret.json",
    "sub/../../outside/secret.json",
    "../../../../../../etc/passwd",
    "/etc/passwd",
    "/etc/no-such-file-here",
    "link-out.json",
    "linkdir/secret.json",
    str(Path.home() / ".bashrc"),
]


def test_reads_resolve_inside_the_workspace_or_the_built_in_maps(tree):
    w, ws, out = tree
    assert w.read_path("run.clf", "log file") == ws / "run.clf"
    assert w.read_path("sub/../run.clf", "log file") == ws / "run.clf"
    assert w.read_path(str(ws / "run.clf"), "log file") == ws / "run.clf"
    assert w.read_path("link-in.clf", "log file") == ws / "run.clf"  # a link that stays inside
    assert w.read_path(str(MAPS_DIR / "corridor.dxf"), "map file") == MAPS_DIR / "corridor.dxf"
    for text in [*OUTSIDE_READS, str(out / "secret.json")]:
        with pytest.raises(PathRefused) as err:
            w.read_path(text, "log file")
        msg = str(err.value)
        # one message for all of them: nothing about the file, not even whether it exists
        assert msg == "log file: only files inside the workspace can be opened here; upload other files"
    with pytest.raises(PathRefused, match=r"there is no file nope\.clf in the workspace"):
        w.read_path("nope.clf", "log file")
    with pytest.raises(PathRefused, match=r"must end in \.dxf or \.json"):
        w.read_path("run.clf", "map file", (".dxf", ".json"))
    with pytest.raises(PathRefused, match=r"there is no file ~/\.bashrc"):  # no ~ expansion: a name in the workspace
        w.read_path("~/.bashrc", "log file")


def test_writes_resolve_inside_the_workspace_only(tree):
    w, ws, out = tree
    assert w.write_path("params.json", "parameter file") == ws / "params.json"
    assert w.write_path("sub/p.json", "parameter file") == ws / "sub" / "p.json"
    refused = [
        "../outside/p.json",
        str(out / "p.json"),
        "linkdir/p.json",
        "dangling.json",  # a link whose target does not exist yet points outside all the same
        "link-out.json",
        str(MAPS_DIR / "corridor.dxf"),  # the built-in maps are read-only
        "/tmp/p.json",
        ".",
    ]
    for text in refused:
        with pytest.raises(PathRefused, match="only files inside the workspace can be written here"):
            w.write_path(text, "parameter file")
    with pytest.raises(PathRefused, match="there is no folder nope in the workspace"):
        w.write_path("nope/p.json", "parameter file")
    with pytest.raises(PathRefused, match="is a folder"):
        w.write_path("sub", "parameter file")
    assert not (out / "p.json").exists() and not (out / "not-yet.json").exists()


def test_files_named_on_the_command_line_are_allowed(tree):
    _, ws, out = tree
    w = Workspace.at(ws, extra_reads=[out / "secret.json"], extra_writes=[out / "tuned.json"])
    assert w.read_path(str(out / "secret.json"), "parameter file") == out / "secret.json"
    assert w.write_path(str(out / "tuned.json"), "parameter file") == out / "tuned.json"
    with pytest.raises(PathRefused):
        w.write_path(str(out / "secret.json"), "parameter file")  # read, not write
    with pytest.raises(PathRefused):
        w.read_path(str(out / "other.json"), "parameter file")


def test_messages_shown_to_browsers_lose_the_workspace_location(tree):
    w, ws, _ = tree
    assert w.scrub(f"cannot read {ws}/run.clf: bad line") == "cannot read run.clf: bad line"
    assert w.shown(ws / "sub" / "x.json") == "sub/x.json"
    assert w.shown("/etc/passwd") == "passwd"


def test_serial_ports_typed_in_the_browser_must_be_serial_devices():
    master, slave = os.openpty()
    try:
        pty = os.ttyname(slave)
        assert serial_port(pty) == pty  # what vecloc emulate-lms200 prints
        msgs = set()
        for text in ["/etc/passwd", "/dev/null", "/dev/mem", "/dev/ttyUSB99", "/dev/tty", "../../etc/shadow", ""]:
            with pytest.raises(PathRefused) as err:
                serial_port(text)
            msgs.add(str(err.value))
        assert len(msgs) == 1  # the same words for a missing device and a file that is no device
        assert serial_port("/opt/odd/port", allowed=["/opt/odd/port"]) == "/opt/odd/port"  # from --lms200
    finally:
        os.close(master)
        os.close(slave)


def test_upload_names_are_plain_file_names():
    assert safe_upload_name("../../etc/cron.d/x.json") == "x.json"
    assert safe_upload_name("..") == "upload"
    assert safe_upload_name("", "params.json") == "params.json"
    assert safe_upload_name("C:\\Users\\me\\run 1.clf") == "run_1.clf"
    assert "/" not in safe_upload_name("a/b/../../c")


def test_a_foreign_json_loaded_as_parameters_is_not_quoted(tmp_path):
    p = tmp_path / "credentials.json"
    p.write_text(json.dumps(SECRET))
    with pytest.raises(ParameterError) as err:
        load_params_quietly(p)
    assert "aws" not in str(err.value) and "SECRET" not in str(err.value) and "key" not in str(err.value)
    assert "is not a vecloc parameter file" in str(err.value)
    for text in ['{"segmentation": {"min_points": "AKIA-SECRET"}}', '{"matching": {"AKIA-SECRET": 1}}', "[1, 2]"]:
        p.write_text(text)
        with pytest.raises(ParameterError) as err:
            load_params_quietly(p)
        assert "AKIA" not in str(err.value)
    p.write_text("AKIA-SECRET not json at all")
    with pytest.raises(ParameterError, match="is not a readable JSON file") as err:
        load_params_quietly(p)
    assert "AKIA" not in str(err.value)
    # a real parameter file loads, and its range errors still say which number is wrong
    p.write_text('{"segmentation": {"min_points": 9}}')
    assert load_params_quietly(p).segmentation.min_points == 9
    p.write_text('{"segmentation": {"min_points": 100000}}')
    with pytest.raises(ParameterError, match="min_points"):
        load_params_quietly(p)


def test_an_export_names_its_inputs_by_file_name_only(tmp_path):
    from app.export import export_replay
    from app.sources import builtin_trial
    from vecloc.vmap import save_map

    trial = builtin_trial("clean", max_scans=10)
    deep = tmp_path / "home" / "someone" / "private-trials"
    deep.mkdir(parents=True)
    map_path = deep / "building.json"
    save_map(trial.map, map_path)
    (tmp_path / "pub").mkdir()  # export, like the other commands, writes into an existing folder only
    res = export_replay(trial, trial.map, None, tmp_path / "pub" / "run.html", map_name=str(map_path))
    meta_text = res.meta_path.read_text()
    meta = json.loads(meta_text)
    assert meta["map"] == "building.json"
    assert "private-trials" not in meta_text and str(tmp_path) not in meta_text
    for p in (res.html_path, res.viser_path, res.index_path):
        assert str(tmp_path).encode() not in Path(p).read_bytes()
