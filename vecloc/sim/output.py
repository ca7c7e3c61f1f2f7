"""Writing a simulated run: a CARMEN log (``ODOM`` + ``FLASER``/``ROBOTLASER1``) and ground truth
as CSV (``t,x,y,theta``) and TUM (``t x y z qx qy qz qw``). Every file is written to a temporary
name beside its target and renamed into place, so a failed run leaves nothing half-written."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from vecloc.errors import OutputError
from vecloc.geometry import yaw_to_quaternion
from vecloc.io.carmen import CarmenWriter
from vecloc.scan import OdomRecord
from vecloc.sim.simulate import SimRun

__all__ = ["atomic_path", "write_carmen", "write_truth_csv", "write_truth_tum"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, overwrite: bool = False) -> Iterator[Path]:
    """A temporary path beside ``path``; renamed to ``path`` when the block succeeds, else removed."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise OutputError(f"{p} exists; refusing to overwrite it (use --force)")
    if not p.parent.is_dir():
        raise OutputError(f"cannot write {p}: folder {p.parent} does not exist")
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # the mode of a plainly created file, not mkstemp's 0600
        os.replace(tmp, p)
    finally:
        Path(tmp).unlink(missing_ok=True)


def write_carmen(run: SimRun, path: str | os.PathLike[str], *, overwrite: bool = False) -> None:
    """One ``ODOM`` line and one laser line per scan, in time order."""
    with atomic_path(path, overwrite=overwrite) as tmp, CarmenWriter(tmp, overwrite=True) as w:
        for s in run.scans:
            x, y, th = s.odom_pose
            w.write(OdomRecord(s.t, x, y, th))
            w.write(s)


def write_truth_csv(run: SimRun, path: str | os.PathLike[str], *, overwrite: bool = False) -> None:
    with atomic_path(path, overwrite=overwrite) as tmp:
        data = np.column_stack([run.times_s, run.truth_xyt])
        np.savetxt(tmp, data, delimiter=",", header="t,x,y,theta", comments="", fmt="%.6f")


def write_truth_tum(run: SimRun, path: str | os.PathLike[str], *, overwrite: bool = False) -> None:
    with atomic_path(path, overwrite=overwrite) as tmp, open(tmp, "w") as fh:
        for t, (x, y, th) in zip(run.times_s, run.truth_xyt):
            qx, qy, qz, qw = yaw_to_quaternion(float(th))
            fh.write(f"{t:.6f} {x:.6f} {y:.6f} 0.000000 {qx:.9f} {qy:.9f} {qz:.9f} {qw:.9f}\n")
