"""Damaged DXF files: recover mode repairs what it can and reports it, or a one-line error."""

from __future__ import annotations

from pathlib import Path

import pytest

from vecloc.dxf import read_dxf
from vecloc.errors import MapError

MAPS = Path(__file__).resolve().parents[1] / "maps"
DXF_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "dxf"


def _read_or_error(p: Path):
    """The map, or the error message (one line); never anything else."""
    try:
        return read_dxf(p)
    except MapError as err:
        assert "\n" not in str(err)
        return str(err)


def test_truncated_file_is_closed_and_reported(tmp_path):
    data = (MAPS / "corridor.dxf").read_bytes()
    entities = data.index(b"ENTITIES")
    end = data.index(b"ENDSEC", entities)
    cut = entities + (end - entities) * 2 // 3  # two thirds into the LINE entities, mid-line
    p = tmp_path / "cut.dxf"
    p.write_bytes(data[:cut])
    vm = read_dxf(p)
    rep = vm.meta["dxf"]
    assert any("truncated" in r for r in rep["repairs"])
    full = read_dxf(MAPS / "corridor.dxf")
    assert 0.5 * len(full) < len(vm) < len(full)  # what came before the cut is kept
    assert {tuple(r) for r in vm.segments.tolist()} <= {tuple(r) for r in full.segments.tolist()}


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.6, 0.97])
def test_truncation_anywhere_gives_a_map_or_one_line_error(tmp_path, fraction):
    data = (MAPS / "office.dxf").read_bytes()
    p = tmp_path / "cut.dxf"
    p.write_bytes(data[: int(len(data) * fraction)])
    out = _read_or_error(p)
    if isinstance(out, str):
        assert "no lines" in out or "damaged" in out or "not a DXF" in out
    else:
        assert any("truncated" in r for r in out.meta["dxf"]["repairs"])


def test_corrupt_number_is_one_line_error(tmp_path):
    lines = (MAPS / "corridor.dxf").read_text().splitlines()
    k = next(i for i in range(len(lines) - 1) if lines[i].strip() == "AcDbLine")
    j = next(i for i in range(k, len(lines)) if lines[i].strip() == "10")
    lines[j + 1] = "12.5abc"
    p = tmp_path / "corrupt.dxf"
    p.write_text("\n".join(lines) + "\n")
    out = _read_or_error(p)
    if isinstance(out, str):
        assert "damaged" in out or "invalid" in out.lower()
    else:  # recover mode read the number's digits: the repair is reported
        assert out.meta["dxf"]["errors"] or out.meta["dxf"]["repairs"] or out.meta["dxf"]["warnings"]


def test_garbage_in_the_middle_of_a_section(tmp_path):
    data = (MAPS / "office.dxf").read_bytes()
    mid = data.index(b"ENTITIES")
    p = tmp_path / "garbage.dxf"
    p.write_bytes(data[:mid] + b"\x00\xff garbage \x01\n" * 5 + data[mid:])
    out = _read_or_error(p)
    assert isinstance(out, str) or len(out) > 0


@pytest.mark.skipif(not DXF_DIR.is_dir(), reason="../shared/data/dxf is absent")
def test_real_file_truncated_copy(tmp_path):
    data = (DXF_DIR / "architecture-metres.dxf").read_bytes()
    p = tmp_path / "arch-cut.dxf"
    p.write_bytes(data[: int(len(data) * 0.9)])  # inside the ENTITIES section
    vm = read_dxf(p, layers=["wall*"])
    assert any("truncated" in r for r in vm.meta["dxf"]["repairs"])
    assert len(vm) > 50
