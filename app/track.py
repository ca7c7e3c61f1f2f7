"""What the dashboard keeps of a run: per-scan arrays (:class:`Track`), the frame on screen
(:class:`Frame`), one *Where am I?* (:class:`GlobalSearch`), the status names and colours, and a
parameter file reader that never quotes a stranger's file (:func:`load_params_quietly`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vecloc.errors import ParameterError
from vecloc.globalloc import GlobalResult
from vecloc.localizer import Localizer, Status, StepResult
from vecloc.params import LocalizerParams, field_specs
from vecloc.scan import Scan

__all__ = [
    "SPEEDS",
    "STATUS_COLORS",
    "STATUS_NAMES",
    "TIMING_KEYS",
    "Frame",
    "GlobalSearch",
    "Track",
    "load_params_quietly",
    "pose_known",
]

#: replay speed factors offered by the GUI
SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
STATUS_NAMES = tuple(s.value for s in Status)
_STATUS_CODE = {s: i for i, s in enumerate(Status)}
#: colour of each status (RGB) in the scene, the plots and exports: tracking blue / green, a kept
#: prediction orange, lost red, no pose yet (global localization) purple
STATUS_COLORS: dict[str, tuple[int, int, int]] = {
    "ok": (20, 70, 230),
    "singular": (0, 150, 150),
    "too_few_matches": (240, 140, 0),
    "rejected": (200, 110, 40),
    "lost": (220, 20, 20),
    "global": (150, 50, 200),
}
TIMING_KEYS = ("extract", "match", "estimate", "total")
_GLOBAL = _STATUS_CODE[Status.GLOBAL]


def pose_known(pose) -> bool:
    """Whether a pose is a pose (global localization reports NaN while it has no hypothesis)."""
    return bool(np.isfinite(np.asarray(pose, np.float64)).all())


@dataclass(frozen=True, eq=False)
class GlobalSearch:
    """One *Where am I?*: the result of :func:`vecloc.globalloc.global_localize` on scan
    ``scan_index`` (``t_s`` its time), the wall time of the search and of building the pair index
    (0 when it was built before), and the truth at that scan when the run has it."""

    result: GlobalResult
    scan_index: int
    t_s: float
    search_s: float
    index_s: float
    truth_xyt: np.ndarray | None = None
    live: bool = False

    def errors_m(self) -> np.ndarray | None:
        """Distance of each hypothesis from the truth [m] (None without truth)."""
        if self.truth_xyt is None or not self.result.hypotheses:
            return None
        xy = np.array([h.pose[:2] for h in self.result.hypotheses])
        return np.hypot(xy[:, 0] - self.truth_xyt[0], xy[:, 1] - self.truth_xyt[1])

    def summary(self) -> dict:
        r = self.result
        out = {
            "scan": self.scan_index,
            "status": r.status.value,
            "n_hypotheses": len(r.hypotheses),
            "search_ms": 1e3 * self.search_s,
            "index_ms": 1e3 * self.index_s,
            "reason": r.reason,
        }
        best = r.best
        if best is not None:
            out.update(
                best_pose=tuple(float(v) for v in best.pose),
                best_score=float(best.score),
                best_explained=float(best.explained_fraction),
            )
            err = self.errors_m()
            if err is not None:
                out["best_error_m"] = float(err[0])
        return out


@dataclass
class _Chain:
    """The localizer that computes a replay's rows forward: ``k`` the last row it stepped."""

    loc: Localizer
    k: int


def load_params_quietly(path: str | Path) -> LocalizerParams:
    """A parameter file read so that no error quotes it: a file that is not a parameter set
    (other sections, other names, values that are not numbers) gets one message naming nothing
    in it, so the dashboard never shows a stranger what a file holds. Range errors (numbers of a
    real parameter file) are reported as usual."""
    import json
    import tomllib

    p = Path(path)
    name = p.name
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise ParameterError(f"cannot read parameter file {name}") from err
    try:
        text = raw.decode()
        data = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
    except (ValueError, UnicodeDecodeError):
        raise ParameterError(
            f"{name} is not a readable {'TOML' if p.suffix.lower() == '.toml' else 'JSON'} file"
        ) from None
    known: dict[str, set[str]] = {}
    for s in field_specs():
        known.setdefault(s.stage, set()).add(s.name)
    ok = isinstance(data, dict) and all(
        stage in known
        and isinstance(values, dict)
        and all(k in known[stage] and isinstance(v, bool | int | float) for k, v in values.items())
        for stage, values in data.items()
    )
    if not ok:
        raise ParameterError(
            f"{name} is not a vecloc parameter file (sections {', '.join(known)} with the names of "
            "'vecloc params show', numbers or true/false)"
        )
    return LocalizerParams.from_dict(data)


class Track:
    """Per-scan results of one run. ``version[k]`` is the parameter version scan k was computed
    with (-1: never); rows of other versions are stale but still plotted until a re-run."""

    def __init__(self, capacity: int = 0) -> None:
        self.n = 0
        self._alloc(max(int(capacity), 16))
        self.n = int(capacity)

    def _alloc(self, cap: int) -> None:
        old = self.__dict__.copy()
        self.t = np.full(cap, np.nan)
        self.pose = np.full((cap, 3), np.nan)
        self.cov = np.full((cap, 3, 3), np.nan)
        self.pred_pose = np.full((cap, 3), np.nan)
        self.pred_cov = np.full((cap, 3, 3), np.nan)
        self.n_vectors = np.zeros(cap, np.int32)
        self.n_matches = np.zeros(cap, np.int32)
        self.status = np.full(cap, -1, np.int8)
        self.timings_s = np.full((cap, len(TIMING_KEYS)), np.nan)
        self.version = np.full(cap, -1, np.int64)
        self.reason = np.full(cap, "", object)
        self.explained = np.full(cap, np.nan)  # the health: share of the scan the map explains
        self.view_share = np.ones(cap)  # the share of one independent view the estimate counted for
        if "t" in old:
            m = old["t"].shape[0]
            for name in ("t", "pose", "cov", "pred_pose", "pred_cov", "n_vectors", "n_matches", "status", "reason"):
                getattr(self, name)[:m] = old[name]
            self.timings_s[:m] = old["timings_s"]
            self.version[:m] = old["version"]
            self.explained[:m] = old["explained"]
            self.view_share[:m] = old["view_share"]

    @property
    def capacity(self) -> int:
        return int(self.t.shape[0])

    def store(self, k: int, res: StepResult, version: int) -> None:
        if k >= self.capacity:
            self._alloc(max(2 * self.capacity, k + 1))
        self.n = max(self.n, k + 1)
        self.t[k] = res.t
        self.pose[k] = res.pose
        self.cov[k] = res.cov
        self.pred_pose[k] = res.predicted_pose
        self.pred_cov[k] = res.predicted_cov
        self.n_vectors[k] = res.n_scan_vectors
        self.n_matches[k] = res.n_matches
        self.status[k] = _STATUS_CODE[res.status]
        self.reason[k] = res.reason
        self.explained[k] = res.explained
        self.view_share[k] = res.view_share
        self.timings_s[k] = [res.timings_s.get(key, np.nan) for key in TIMING_KEYS]
        self.version[k] = version

    def copy_row(self, src: Track, k: int) -> None:
        """Row k of ``src`` into this track."""
        self.n = max(self.n, k + 1)
        for name in (
            "t",
            "pose",
            "cov",
            "pred_pose",
            "pred_cov",
            "n_vectors",
            "n_matches",
            "status",
            "reason",
            "timings_s",
            "explained",
            "view_share",
        ):
            getattr(self, name)[k] = getattr(src, name)[k]
        self.version[k] = src.version[k]

    def since_correction(self, k: int) -> int | None:
        """Scans since the last full correction (status ``ok``) up to row k (0: row k is one; None: none yet)."""
        ok = np.flatnonzero(self.status[: k + 1] == _STATUS_CODE[Status.OK])
        return None if ok.size == 0 else int(k - ok[-1])

    def computed(self) -> np.ndarray:
        """Mask (n,) of rows computed at least once."""
        return self.version[: self.n] >= 0

    def n_computed(self) -> int:
        return int(self.computed().sum())


@dataclass(frozen=True, eq=False)
class Frame:
    """What the scene shows: scan ``index`` of ``n_scans`` and its result."""

    index: int
    n_scans: int
    scan: Scan
    result: StepResult
    truth_xyt: np.ndarray | None
    serial: int
