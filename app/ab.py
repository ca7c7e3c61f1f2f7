"""A/B tuning without a browser: two parameter sets run over the same replay, scored as ``vecloc
eval`` scores a trajectory (:func:`vecloc.evaluation.evaluate`), and a markdown table of what
differs. :class:`ABRun` computes both in one background thread (A then B, so their times per scan
are measured alike) while the dashboard keeps playing; :mod:`app.panel_ab` shows it."""

from __future__ import annotations

import json
import math
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from app.sources import Replay
from app.track import STATUS_NAMES, Track
from vecloc.errors import ParameterError, VeclocError
from vecloc.evaluation import evaluate
from vecloc.localizer import Localizer, Status
from vecloc.params import LocalizerParams

__all__ = ["ABRun", "RunScore", "diff_params", "parse_params_text", "run_track", "score_track", "table_markdown"]

_LOST = STATUS_NAMES.index(Status.LOST.value)


def parse_params_text(text: str, base: LocalizerParams) -> LocalizerParams:
    """Set B from the text box: a JSON (or TOML) mapping stage -> {name: value}, complete or
    partial; what it leaves out is taken from ``base`` (set A). Validated like a parameter file."""
    text = text.strip()
    if not text:
        return base
    try:
        data = json.loads(text)
    except ValueError:
        try:
            data = tomllib.loads(text)
        except ValueError:
            raise ParameterError("set B is neither JSON nor TOML (stage -> {name: value})") from None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ParameterError("set B must map each stage to {name: value}")
    merged = base.to_dict()
    for stage, values in data.items():
        if stage not in merged:
            raise ParameterError(f"set B: unknown parameter stage {stage!r}")
        merged[stage].update(values)
    return LocalizerParams.from_dict(merged)


def diff_params(a: LocalizerParams, b: LocalizerParams) -> list[tuple[str, object, object]]:
    """``(stage.name, value in a, value in b)`` for every parameter that differs."""
    da, db = a.to_dict(), b.to_dict()
    return [(f"{s}.{k}", v, db[s][k]) for s, vals in da.items() for k, v in vals.items() if db[s][k] != v]


def run_track(
    replay: Replay,
    new_localizer: Callable[..., Localizer],
    params: LocalizerParams,
    *,
    resets: dict | None = None,
    cancel: threading.Event | None = None,
    progress: Callable[[float], None] | None = None,
) -> Track | None:
    """The whole replay through one localizer (as ``vecloc localize``, started again at each adopted
    pose of ``resets``); None when cancelled. ``new_localizer(init, cov=None, params=...)``."""
    resets = resets or {}
    loc = new_localizer(replay.localizer_init, params=params)
    tr = Track(len(replay))
    n = len(replay)
    for k, scan in enumerate(replay.scans):
        if cancel is not None and cancel.is_set():
            return None
        if k in resets:
            loc = new_localizer(*resets[k], params=params)
        tr.store(k, loc.step(scan), 0)
        if k % 100 == 0:
            if progress is not None:
                progress(k / n)
            time.sleep(0)  # the playback and the GUI threads get the interpreter
    return tr


@dataclass(frozen=True, eq=False)
class RunScore:
    """One set's run and its figures (NaN when the replay cannot give them)."""

    label: str
    params: LocalizerParams
    track: Track
    mean_error_m: float = math.nan
    mean_heading_deg: float = math.nan
    relation_error_m: float = math.nan
    lost: int = 0
    inside_3sigma: float = math.nan
    ms_per_scan: float = math.nan
    position_error_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) per scan, NaN without

    def xy(self) -> np.ndarray:
        p = self.track.pose[: self.track.n, :2]
        return p[np.isfinite(p).all(axis=1)]


def score_track(label: str, params: LocalizerParams, tr: Track, replay: Replay, relations=None) -> RunScore:
    """The figures of ``vecloc eval`` for a run: mean position / heading error and the share inside
    3 sigma against the replay's truth, the mean relation error for ``relations`` ``(t1, t2, delta)``,
    the scans the tracker called lost, the median computing time per scan [ms]."""
    n = tr.n
    ok = np.isfinite(tr.pose[:n]).all(axis=1)
    idx = np.flatnonzero(ok)
    t = tr.t[idx]
    kw = {}
    pos_err = np.full(n, np.nan)
    if replay.truth_xyt is not None:
        truth = np.asarray(replay.truth_xyt, np.float64)
        kw["truth"] = (replay.times_s, truth)
        pos_err[idx] = np.hypot(*(tr.pose[idx, :2] - truth[idx, :2]).T)
    if relations is not None:
        kw["relations"] = relations
    out: dict = {}
    if kw and idx.size:
        names = np.array(STATUS_NAMES, dtype=object)[tr.status[idx]]
        ev = evaluate(t, tr.pose[idx], est_cov=tr.cov[idx], status=names, max_dt_s=1e-6, **kw)
        if ev.absolute is not None and ev.absolute.n_matched:
            ab = ev.absolute
            out["mean_error_m"] = float(ab.position_error_m.mean())
            out["mean_heading_deg"] = float(ab.heading_error_deg.mean())
            out["inside_3sigma"] = float(ab.inside_3sigma.all(axis=1).mean())
        if ev.relations is not None and ev.relations.n_used:
            out["relation_error_m"] = float(ev.relations.trans_error_m.mean())
    total = tr.timings_s[:n, -1]
    total = total[np.isfinite(total)]
    return RunScore(
        label,
        params,
        tr,
        lost=int(np.sum(tr.status[:n] == _LOST)),
        ms_per_scan=float(np.median(total) * 1e3) if total.size else math.nan,
        position_error_m=pos_err,
        **out,
    )


def _f(v: float, digits: int = 3) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


#: the table's figure rows: (label, attribute, digits, scale)
FIGURES = (
    ("mean position error [mm]", "mean_error_m", 1, 1000.0),
    ("mean heading error [deg]", "mean_heading_deg", 2, 1.0),
    ("mean relation error [mm]", "relation_error_m", 1, 1000.0),
    ("scans lost", "lost", 0, 1.0),
    ("inside 3 sigma [%]", "inside_3sigma", 1, 100.0),
    ("time per scan [ms] (median)", "ms_per_scan", 3, 1.0),
)


def table_markdown(a: RunScore, b: RunScore) -> str:
    """The parameters that differ, then each figure for A, B and B - A."""
    rows = ["| | A (current) | B | B - A |", "|---|---|---|---|"]
    diffs = diff_params(a.params, b.params)
    for name, va, vb in diffs:
        rows.append(
            f"| `{name}` | {va:g} | {vb:g} | |" if not isinstance(va, bool) else f"| `{name}` | {va} | {vb} | |"
        )
    if not diffs:
        rows.append("| (no parameter differs) | | | |")
    for label, attr, digits, scale in FIGURES:
        va, vb = float(getattr(a, attr)) * scale, float(getattr(b, attr)) * scale
        if not (math.isfinite(va) or math.isfinite(vb)):
            continue  # no truth / no relations: the row would say nothing
        rows.append(f"| {label} | {_f(va, digits)} | {_f(vb, digits)} | {_f(vb - va, digits)} |")
    return "\n".join(rows)


class ABRun:
    """Both sets over ``replay`` in a daemon thread; :attr:`a` and :attr:`b` are set when done,
    :attr:`error` when it failed, :attr:`progress` goes 0 to 1. :meth:`cancel` stops it within a scan."""

    def __init__(
        self,
        replay: Replay,
        new_localizer: Callable[..., Localizer],
        a: LocalizerParams,
        b: LocalizerParams,
        *,
        resets: dict | None = None,
        relations=None,
    ) -> None:
        self.replay, self.params_a, self.params_b = replay, a, b
        self._new_localizer, self._resets, self._relations = new_localizer, dict(resets or {}), relations
        self._cancel = threading.Event()
        self.progress = 0.0
        self.a: RunScore | None = None
        self.b: RunScore | None = None
        self.error = ""
        self.seconds = 0.0
        self.thread = threading.Thread(target=self._work, name="ab-run", daemon=True)

    def start(self) -> ABRun:
        self.thread.start()
        return self

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def done(self) -> bool:
        return not self.thread.is_alive() and (self.b is not None or bool(self.error))

    def wait(self, timeout_s: float | None = None) -> bool:
        self.thread.join(timeout_s)
        return self.done

    def _work(self) -> None:
        t0 = time.perf_counter()
        try:
            scores = []
            for i, (label, p) in enumerate((("A", self.params_a), ("B", self.params_b))):

                def prog(f: float, i=i) -> None:
                    self.progress = 0.5 * (i + f)

                tr = run_track(
                    self.replay, self._new_localizer, p, resets=self._resets, cancel=self._cancel, progress=prog
                )
                if tr is None:
                    return
                scores.append(score_track(label, p, tr, self.replay, self._relations))
        except VeclocError as err:
            self.error = str(err)
            return
        except Exception as err:  # shown in the panel, not lost in a thread
            self.error = f"internal error: {type(err).__name__}: {err}"
            return
        self.seconds = time.perf_counter() - t0
        self.progress = 1.0
        self.a, self.b = scores
