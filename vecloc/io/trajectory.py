"""Reading trajectories and relations for ``vecloc eval``: arrays in, nothing computed.

- vecloc's localize CSV (``t,x,y,theta,cov_xx,...,status``: see ``vecloc localize``), and any CSV
  with a ``t,x,y,theta`` header (the simulator's truth, ``real/*/keyframes.csv``); columns are
  found by name, so extra columns are ignored and the covariance and status are optional.
- TUM files (``t x y z qx qy qz qw``): the heading is the yaw of the quaternion.
- Relation files of Kuemmerle et al. 2009 (``t1 t2 x y z roll pitch yaw``, the pose at t2 in the
  frame of the pose at t1).
- A log's raw odometry: the odometry pose of each scan that has one.

A line that cannot be read is skipped and counted, and the first few are named in one warning;
a file with nothing usable raises :class:`~vecloc.errors.LogError` with a one-line message.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vecloc.errors import LogError
from vecloc.scan import Scan

__all__ = [
    "COV_COLUMNS",
    "Relations",
    "Trajectory",
    "odometry_trajectory",
    "quaternion_to_yaw",
    "read_odometry",
    "read_relations",
    "read_trajectory",
    "read_trajectory_csv",
    "read_tum",
]

log = logging.getLogger(__name__)

#: the covariance columns of the localize CSV, upper triangle of the 3x3 (x, y, theta) matrix
COV_COLUMNS = ("cov_xx", "cov_xy", "cov_xtheta", "cov_yy", "cov_ytheta", "cov_thetatheta")
_COV_INDEX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_MAX_NAMED = 3


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Poses over time, with the estimate's covariance and status when the source has them."""

    t_s: np.ndarray  # (N,) [s]
    poses: np.ndarray  # (N, 3) x [m], y [m], theta [rad]
    cov: np.ndarray | None = None  # (N, 3, 3)
    status: np.ndarray | None = None  # (N,) str
    source: str = ""

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


@dataclass(frozen=True, eq=False)
class Relations:
    """Relative displacements: ``delta[k]`` (dx [m], dy [m], dtheta [rad]) is the pose at ``t2_s[k]``
    in the frame of the pose at ``t1_s[k]``."""

    t1_s: np.ndarray  # (M,)
    t2_s: np.ndarray  # (M,)
    delta: np.ndarray  # (M, 3)
    source: str = ""

    def __len__(self) -> int:
        return int(self.t1_s.shape[0])


class _Skips:
    """Counts bad lines, names the first few, and logs them in one warning."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.n = 0
        self.first: list[str] = []

    def add(self, lineno: int, why: str) -> None:
        self.n += 1
        if len(self.first) < _MAX_NAMED:
            self.first.append(f"line {lineno}: {why}")

    def report(self) -> None:
        if self.n:
            log.warning("%s: %d bad line(s) skipped (first: %s)", self.path, self.n, "; ".join(self.first))

    def summary(self) -> str:
        return f"{self.n} bad line(s)" + (f" (first: {'; '.join(self.first)})" if self.first else "")


def _lines(path: Path) -> list[str]:
    if not path.exists():
        raise LogError(f"{path} does not exist")
    if path.is_dir():
        raise LogError(f"{path} is a folder; give a file name")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise LogError(f"cannot read {path}: {err.strerror}") from err
    if b"\x00" in data[:4096]:
        raise LogError(f"{path} is not a text file (a trajectory, truth or relation file)")
    return data.decode("utf-8", errors="replace").splitlines()


def _floats(fields: Iterable[str]) -> list[float] | None:
    try:
        return [float(f) for f in fields]
    except ValueError:
        return None


def quaternion_to_yaw(qx, qy, qz, qw):
    """Yaw [rad] (rotation about z) of unit quaternion(s); arrays broadcast."""
    qx, qy, qz, qw = (np.asarray(v, np.float64) for v in (qx, qy, qz, qw))
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def _first_content_line(lines: list[str]) -> str:
    return next((ln.strip() for ln in lines if ln.strip() and not ln.lstrip().startswith("#")), "")


def read_trajectory(path: str | os.PathLike[str]) -> Trajectory:
    """A CSV with a ``t,x,y,theta`` header or a TUM file, told apart by content."""
    p = Path(path)
    first = _first_content_line(_lines(p))
    if "," in first:
        return read_trajectory_csv(p)
    return read_tum(p)


def read_trajectory_csv(path: str | os.PathLike[str]) -> Trajectory:
    """A CSV with a header naming at least ``t, x, y, theta``; ``cov_*`` and ``status`` are read when present."""
    p = Path(path)
    lines = _lines(p)
    body = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not body:
        raise LogError(f"{p} is empty: expected a CSV with a t,x,y,theta header")
    header_no, header_line = body[0]
    header = [h.strip().lower() for h in next(csv.reader([header_line]))]
    missing = [c for c in ("t", "x", "y", "theta") if c not in header]
    if missing:
        raise LogError(
            f"{p}: line {header_no} is not a trajectory header (needs t,x,y,theta; missing {','.join(missing)})"
        )
    col = {name: header.index(name) for name in header}
    cov_cols = [col[c] for c in COV_COLUMNS] if all(c in col for c in COV_COLUMNS) else None
    status_col = col.get("status")
    need = [col["t"], col["x"], col["y"], col["theta"]]
    width = len(header)
    skips = _Skips(p)
    t, poses, covs, status = [], [], [], []
    for lineno, row in zip((n for n, _ in body[1:]), csv.reader(ln for _, ln in body[1:])):
        if len(row) != width:
            skips.add(lineno, f"{len(row)} fields, the header has {width}")
            continue
        vals = _floats(row[i] for i in need)
        if vals is None or not all(math.isfinite(v) for v in vals):
            skips.add(lineno, "t, x, y or theta is not a finite number")
            continue
        c = None
        if cov_cols is not None:
            c = _floats(row[i] for i in cov_cols)
            if c is None:
                skips.add(lineno, "a covariance value is not a number")
                continue
        t.append(vals[0])
        poses.append(vals[1:])
        if c is not None:
            covs.append(c)
        if status_col is not None:
            status.append(row[status_col].strip())
    skips.report()
    if not t:
        raise LogError(f"{p} holds no usable rows ({skips.summary()})")
    cov = None
    if cov_cols is not None:
        up = np.asarray(covs, np.float64)
        cov = np.zeros((len(t), 3, 3))
        for k, (i, j) in enumerate(_COV_INDEX):
            cov[:, i, j] = up[:, k]
            cov[:, j, i] = up[:, k]
    return Trajectory(
        t_s=np.asarray(t, np.float64),
        poses=np.asarray(poses, np.float64),
        cov=cov,
        status=np.asarray(status, dtype=str) if status_col is not None else None,
        source=str(p),
    )


def _number_rows(p: Path, skips, n: int, names: str, *, commas: bool = False):
    """(line number, values) of every line of ``p`` holding ``n`` finite numbers; blank and ``#``
    lines are passed over, any other line is a counted skip."""
    for lineno, ln in enumerate(_lines(p), 1):
        s = ln.strip()
        if not s or s.startswith("#"):
            continue
        fields = (s.replace(",", " ") if commas else s).split()
        vals = _floats(fields) if len(fields) == n else None
        if vals is None or not all(math.isfinite(v) for v in vals):
            skips.add(lineno, f"expected {n} numbers {names}")
            continue
        yield lineno, vals


def read_tum(path: str | os.PathLike[str]) -> Trajectory:
    """A TUM trajectory ``t x y z qx qy qz qw``; theta is the quaternion's yaw, z is ignored."""
    p = Path(path)
    skips = _Skips(p)
    rows = []
    for lineno, vals in _number_rows(p, skips, 8, "t x y z qx qy qz qw", commas=True):
        if abs(math.sqrt(sum(v * v for v in vals[4:])) - 1.0) > 1e-2:
            skips.add(lineno, "the quaternion is not of unit length")
            continue
        rows.append(vals)
    skips.report()
    if not rows:
        raise LogError(f"{p} holds no usable TUM lines 't x y z qx qy qz qw' ({skips.summary()})")
    a = np.asarray(rows, np.float64)
    yaw = quaternion_to_yaw(a[:, 4], a[:, 5], a[:, 6], a[:, 7])
    return Trajectory(t_s=a[:, 0], poses=np.column_stack([a[:, 1], a[:, 2], yaw]), source=str(p))


def read_relations(path: str | os.PathLike[str]) -> Relations:
    """A relation file: ``t1 t2 x y z roll pitch yaw`` per line (z, roll, pitch are ignored)."""
    p = Path(path)
    skips = _Skips(p)
    rows = [vals for _, vals in _number_rows(p, skips, 8, "t1 t2 x y z roll pitch yaw")]
    skips.report()
    if not rows:
        raise LogError(f"{p} holds no usable relations 't1 t2 x y z roll pitch yaw' ({skips.summary()})")
    a = np.asarray(rows, np.float64)
    return Relations(t1_s=a[:, 0], t2_s=a[:, 1], delta=a[:, [2, 3, 7]].copy(), source=str(p))


def odometry_trajectory(scans: Iterable[Scan], *, source: str = "") -> Trajectory:
    """The odometry pose of every scan that has one, at the scan's time (the raw-odometry trajectory)."""
    t, poses = [], []
    for s in scans:
        if s.odom_pose is not None:
            t.append(float(s.t))
            poses.append(tuple(float(v) for v in s.odom_pose))
    if not t:
        raise LogError(f"{source or 'the log'} has no odometry to score")
    return Trajectory(t_s=np.asarray(t), poses=np.asarray(poses), source=source)


def read_odometry(path: str | os.PathLike[str], **log_options: Any) -> Trajectory:
    """The raw-odometry trajectory of a log (any format :func:`vecloc.logs.read_scans` reads)."""
    from vecloc.logs import read_scans

    scans, _ = read_scans(path, **log_options)
    return odometry_trajectory(scans, source=str(path))
