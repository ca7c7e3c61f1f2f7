"""The command line's plugin table: a command line that names a command imports that command's
module only (each start of ``vecloc serve`` or ``vecloc localize`` would otherwise import every
other command: ezdxf, scipy, the map tools: a second or more); ``vecloc --help`` lists them all."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib.metadata import entry_points

PROBE = """
import contextlib, io, json, sys
from vecloc.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
    main(sys.argv[1:])
mods = [m for m in sys.modules if m.startswith(("vecloc.commands.", "app.commands"))]
print(json.dumps({"mods": sorted(mods), "out": out.getvalue()}))
"""


def _probe(*argv: str) -> dict:
    done = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=120, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_named_command_imports_only_its_own_module():
    for word, module in (("eval", "vecloc.commands.eval"), ("serve", "app.commands"), ("export", "app.commands")):
        got = _probe("-v", word, "--help") if word == "eval" else _probe(word, "--help")
        assert got["mods"] == [module], (word, got["mods"])
        assert f"usage: vecloc {word}" in got["out"]


def test_help_and_unknown_commands_list_every_command():
    names = {ep.name for ep in entry_points(group="vecloc.commands")}
    assert {"localize", "serve", "export", "map", "tune"} <= names
    got = _probe("--help")
    listed = {line.split()[0] for line in got["out"].splitlines() if line.startswith("    ") and line.split()}
    assert names <= listed
    assert {ep.value for ep in entry_points(group="vecloc.commands")} <= set(got["mods"])
    done = subprocess.run([sys.executable, "-m", "vecloc.cli", "localise"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "invalid choice: 'localise'" in done.stderr and len(done.stderr.splitlines()) == 1


def test_the_package_loads_its_public_names_when_used():
    # `import vecloc.errors` (the first import of every command and of the dashboard) does not load
    # numba and the kernel modules; each public name still comes from its module, once
    code = """
import json, sys
import vecloc.errors, vecloc
light = "numba" not in sys.modules
names = {n: getattr(vecloc, n).__module__ for n in vecloc.__all__ if hasattr(getattr(vecloc, n), "__module__")}
from vecloc import VectorMap, global_localize
import vecloc.vmap, vecloc.globalloc
same = VectorMap is vecloc.vmap.VectorMap and global_localize is vecloc.globalloc.global_localize
try:
    vecloc.no_such_name
    missing = ""
except AttributeError as err:
    missing = str(err)
print(json.dumps({"light": light, "names": names, "same": same, "missing": missing, "dir": sorted(set(vecloc.__all__) - set(dir(vecloc)))}))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["light"] and got["same"] and got["dir"] == []
    assert "no_such_name" in got["missing"]
    import vecloc

    assert len(got["names"]) == len(vecloc.__all__)  # every public name resolves
    assert got["names"]["VeclocError"] == "vecloc.errors" and got["names"]["load_map"] == "vecloc.vmap"
