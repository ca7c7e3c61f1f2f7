"""The dashboard's plots (viser's uPlot): step timings, +-3 sigma per axis, matches, error to
truth, and the status of each scan (one coloured row of points per status, ``lost`` and ``global``
included).

:func:`plot_series` turns :meth:`app.state.AppState.plot_data` into the arrays each plot shows,
decimated to at most ``max_points`` (every k-th scan, keeping the peaks of the timings), so a
plot update stays small however long the run is. :class:`Plots` owns the GUI handles.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import viser
from viser import uplot

from app.state import STATUS_COLORS, STATUS_NAMES

__all__ = ["Plots", "decimate", "plot_series", "status_rows"]

MAX_POINTS = 1500


def decimate(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices of at most ``max_points`` evenly spaced rows of ``n`` (always the last one)."""
    if n <= max_points:
        return np.arange(n)
    idx = np.linspace(0, n - 1, max_points).round().astype(np.int64)
    return np.unique(idx)


def _peaks(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The largest value between consecutive kept rows (so no slow scan disappears from a timing plot)."""
    if len(idx) == len(values) or len(idx) < 2:
        return values[idx]
    bounds = np.append(idx, len(values))
    with warnings.catch_warnings():  # a bin of NaN only (no pose yet: global localization) stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.array([np.nanmax(values[a : max(b, a + 1)]) for a, b in itertools.pairwise(bounds)])


def status_rows(status: np.ndarray) -> tuple[np.ndarray, ...]:
    """One series per status (in :data:`app.state.STATUS_NAMES` order): its row number (1, 2, ...)
    where the scan has that status, NaN elsewhere, so each status is a row of points."""
    status = np.asarray(status)
    return tuple(np.where(status == i, float(i + 1), np.nan) for i in range(len(STATUS_NAMES)))


def plot_series(data: dict, max_points: int = MAX_POINTS) -> dict[str, tuple[np.ndarray, ...]]:
    """Arrays per plot: ``timings`` (t, extract, match, estimate, total [ms]), ``sigma_x/y/theta``
    (t, error or NaN, +3 sigma, -3 sigma), ``matches`` (t, vectors, matches), ``error`` (t, |e_xy| [m],
    |e_theta| [deg]) or absent without ground truth."""
    t = np.asarray(data["t_s"], np.float64)
    idx = decimate(len(t), max_points)
    tt = t[idx]
    out: dict[str, tuple[np.ndarray, ...]] = {}
    tim = data["timings_ms"]
    out["timings"] = (tt, *(_peaks(tim[:, i], idx) for i in range(4)))
    s3 = data["sigma3"][idx]
    err = data["error"]
    for i, axis in enumerate(("x", "y", "theta")):
        scale = np.degrees if axis == "theta" else (lambda v: v)
        e = scale(err[idx, i]) if err is not None else np.full(len(idx), np.nan)
        out[f"sigma_{axis}"] = (tt, e, scale(s3[:, i]), -scale(s3[:, i]))
    out["matches"] = (tt, data["n_vectors"][idx], data["n_matches"][idx])
    status = np.asarray(data["status"])
    if len(idx) < len(status):  # decimated: the worst status of each bin (lost and global outrank ok)
        bounds = np.append(idx, len(status))
        status = np.array([status[a : max(b, a + 1)].max() for a, b in itertools.pairwise(bounds)])
    out["status"] = (tt, *status_rows(status))
    if err is not None:
        out["error"] = (tt, _peaks(np.hypot(err[:, 0], err[:, 1]), idx), _peaks(np.degrees(np.abs(err[:, 2])), idx))
    if "explained" in data:
        out["health"] = (tt, 100.0 * np.asarray(data["explained"], np.float64)[idx])
    return out


def timing_range_ms(total_ms: np.ndarray) -> float:
    """The top of the time-per-step axis [ms]: 3 times the 95th percentile of the total, so the
    waits of a loaded machine (100-250 ms, where steps take 0.5 ms) do not squash the steps; the
    clipped spikes are counted in the title."""
    v = np.asarray(total_ms, np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 1.0
    return float(max(3.0 * np.percentile(v, 95), 0.1))


def cursor_series(t: np.ndarray, values: np.ndarray, t_now: float | None) -> np.ndarray:
    """A series that is NaN except at the sample nearest ``t_now``: a marker at the scan on screen."""
    out = np.full(len(t), np.nan)
    if t_now is None or len(t) == 0:
        return out
    i = int(np.argmin(np.abs(np.asarray(t) - t_now)))
    v = np.asarray(values, np.float64)[i]
    out[i] = v if np.isfinite(v) else 0.0
    return out


def _s(label: str, color: str, width: float = 1.5, dash: list[float] | None = None, scale: str = "y") -> uplot.Series:
    s = uplot.Series(label=label, stroke=color, width=width, scale=scale)
    if dash:
        s["dash"] = dash
    return s


def _points(label: str, color: str) -> uplot.Series:
    """A series drawn as points only (no line between them)."""
    return uplot.Series(label=label, stroke=color, width=0, points={"show": True, "size": 4, "fill": color})


_X = uplot.Series(label="t [s]")
_SPECS: dict[str, tuple[str, tuple[uplot.Series, ...]]] = {
    "timings": (
        "Time per step [ms]",
        (_X, _s("extract", "#e6550d"), _s("match", "#3182bd"), _s("estimate", "#31a354"), _s("total", "#333", 1.0)),
    ),
    "sigma_x": ("x: error and +-3 sigma [m]", (_X, _s("error", "#d62728"), _s("+3s", "#1f77b4"), _s("-3s", "#1f77b4"))),
    "sigma_y": ("y: error and +-3 sigma [m]", (_X, _s("error", "#d62728"), _s("+3s", "#1f77b4"), _s("-3s", "#1f77b4"))),
    "sigma_theta": (
        "theta: error and +-3 sigma [deg]",
        (_X, _s("error", "#d62728"), _s("+3s", "#1f77b4"), _s("-3s", "#1f77b4")),
    ),
    "matches": ("Vectors and matches per scan", (_X, _s("vectors", "#ff7f0e"), _s("matches", "#2ca02c"))),
    "error": (
        "Error to ground truth (position [m] left axis, heading [deg] right axis)",
        (_X, _s("|e_xy| [m]", "#d62728", scale="m"), _s("|e_theta| [deg]", "#9467bd", scale="deg")),
    ),
    "health": ("Health: share of the scan the map explains [%]", (_X, _s("explained [%]", "#2ca02c"))),
    "status": (
        "Status per scan (" + ", ".join(f"{i + 1} {n}" for i, n in enumerate(STATUS_NAMES)) + ")",
        (_X, *(_points(n, "#{:02x}{:02x}{:02x}".format(*STATUS_COLORS.get(n, (0, 0, 0)))) for n in STATUS_NAMES)),
    ),
}


_AXES = {
    "error": (
        uplot.Axis(),
        uplot.Axis(scale="m", label="position error [m]"),
        uplot.Axis(scale="deg", side=1, label="heading error [deg]", grid={"show": False}),
    ),
}
_CURSOR = uplot.Series(label="scan on screen", stroke="#000", width=0, points={"show": True, "size": 9, "fill": "#000"})


class Plots:
    """uPlot figures in a GUI folder, updated from :func:`plot_series`; each has a marker at the
    scan on screen (its first curve's value there)."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.handles: dict[str, viser.GuiUplotHandle] = {}
        self.clipped_ms = 0
        empty = np.zeros(1)
        for key, (title, series) in _SPECS.items():
            series = (*series, dict(_CURSOR, scale=series[1].get("scale", "y")))
            data = tuple(empty for _ in series)
            scales = {"x": uplot.Scale(time=False)}
            if key == "error":
                scales.update(m=uplot.Scale(auto=True), deg=uplot.Scale(auto=True))
            self.handles[key] = server.gui.add_uplot(
                data,
                series,
                title=title,
                aspect=1.6,
                legend=uplot.Legend(show=True),
                scales=scales,
                axes=_AXES.get(key),
            )
        self.updates = 0

    def update(self, data: dict, cursor_index: int | None = None) -> None:
        if len(data["t_s"]) == 0:
            return
        series = plot_series(data)
        t_now = None
        if cursor_index is not None:
            hit = np.flatnonzero(np.asarray(data["index"]) == cursor_index)
            if hit.size:
                t_now = float(np.asarray(data["t_s"])[hit[0]])
        for key, h in self.handles.items():
            if key not in series:
                h.visible = False
                continue
            h.visible = True
            arrays = tuple(np.asarray(a, np.float64) for a in series[key])
            h.data = (*arrays, cursor_series(arrays[0], arrays[1], t_now))
            if key == "timings":
                top = timing_range_ms(arrays[4])
                self.clipped_ms = int(np.sum(arrays[4] > top))
                h.scales = {"x": uplot.Scale(time=False), "y": uplot.Scale(auto=False, range=(0.0, top))}
                h.title = f"Time per step [ms] ({self.clipped_ms} waits above {top:.2f} ms clipped)"
        self.updates += 1
