"""Figures of :mod:`vecloc.evaluation` results (matplotlib, Agg canvas; no pyplot state, no window).

Each function takes results and returns a :class:`matplotlib.figure.Figure`; :func:`save_figures`
writes a set of them as PNG, refusing to replace existing files unless asked.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from vecloc.atomic import AtomicFile
from vecloc.errors import OutputError
from vecloc.evaluation import AbsoluteErrors, RelationErrors

__all__ = [
    "STATUS_COLORS",
    "error_over_time_figure",
    "relation_error_over_time_figure",
    "relation_histogram_figure",
    "save_figures",
]

#: one colour per status of the localize CSV; anything else is grey
STATUS_COLORS = {
    "ok": "#2ca02c",
    "singular": "#1f77b4",
    "too_few_matches": "#ff7f0e",
    "rejected": "#d62728",
    "lost": "#000000",
    "global": "#9467bd",
}
_OTHER = "#7f7f7f"
_SERIES = ("#444444", "#8c564b", "#17becf", "#e377c2", "#bcbd22")


def _new(nrows: int, height: float, *, sharex: bool = True, ratios=None) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=(10, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=False, gridspec_kw={"height_ratios": ratios})[:, 0]
    return fig, axes


def _t0(*times: np.ndarray | None) -> float:
    firsts = [float(np.min(t)) for t in times if t is not None and np.size(t)]
    return min(firsts) if firsts else 0.0


def _scatter_status(ax, t, v, status) -> None:
    for name in sorted(set(status.tolist())):
        m = status == name
        ax.scatter(t[m], v[m], s=9, color=STATUS_COLORS.get(name, _OTHER), label=name, zorder=3)


def _status_strip(ax, t_s: np.ndarray, status: np.ndarray, t0: float) -> None:
    """Every scan's status as a coloured band over time."""
    order = np.argsort(t_s, kind="stable")
    t = t_s[order] - t0
    st = status[order]
    if t.size == 0:
        return
    # each scan's band lasts until the next scan
    ends = np.append(t[1:], t[-1] + (np.median(np.diff(t)) if t.size > 1 else 0.1))
    for name in sorted(set(st.tolist())):
        m = st == name
        ax.broken_barh(list(zip(t[m], ends[m] - t[m])), (0, 1), color=STATUS_COLORS.get(name, _OTHER), label=name)
    ax.set_yticks([])
    ax.set_ylabel("status")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)


def error_over_time_figure(
    series: Sequence[tuple[str, AbsoluteErrors]],
    *,
    title: str = "",
    status_track: tuple[np.ndarray, np.ndarray] | None = None,
    t0_s: float | None = None,
) -> Figure:
    """Position [m, log scale] and heading [deg] error over time; samples with a status are coloured by it.

    ``status_track`` (t_s, status) of every scan adds a strip with the status over time.
    """
    nrows = 3 if status_track is not None else 2
    fig, axes = _new(nrows, 7.5 if nrows == 3 else 6, ratios=[3, 2, 0.6][:nrows])
    t0 = t0_s if t0_s is not None else _t0(*(a.t_s for _, a in series), status_track[0] if status_track else None)
    lost_m = None
    for k, (name, a) in enumerate(series):
        t = a.t_s - t0
        colour = _SERIES[k % len(_SERIES)]
        pos = np.maximum(a.position_error_m, 1e-4)
        axes[0].plot(t, pos, color=colour, lw=0.8, label=name)
        axes[1].plot(t, a.heading_error_deg, color=colour, lw=0.8, label=name)
        if a.status is not None and a.status.size:
            _scatter_status(axes[0], t, pos, a.status)
        lost_m = a.lost_m
    if lost_m is not None:
        axes[0].axhline(lost_m, color="#d62728", ls="--", lw=0.8, label=f"lost ({lost_m:g} m)")
    axes[0].set_yscale("log")
    axes[0].set_ylabel("position error [m]")
    axes[1].set_ylabel("heading error [deg]")
    # one legend entry per label (the status scatters repeat across series)
    handles, labels = axes[0].get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    axes[0].legend(uniq.values(), uniq.keys(), loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
    for ax in axes[:2]:
        ax.grid(True, alpha=0.3)
    if status_track is not None:
        _status_strip(axes[2], np.asarray(status_track[0], float), np.asarray(status_track[1]).astype(str), t0)
    axes[-1].set_xlabel(f"time [s] since {t0:.3f}")
    if title:
        fig.suptitle(title)
    return fig


def relation_error_over_time_figure(
    series: Sequence[tuple[str, RelationErrors, np.ndarray | None]], *, title: str = "", t0_s: float | None = None
) -> Figure:
    """Relation errors against the relation's end time; ``status`` (the estimate's, per pose) colours the points."""
    fig, axes = _new(2, 6)
    t0 = t0_s if t0_s is not None else _t0(*(r.t2_s for _, r, _ in series))
    for k, (name, r, status) in enumerate(series):
        t = r.t2_s - t0
        colour = _SERIES[k % len(_SERIES)]
        trans = np.maximum(r.trans_error_m, 1e-5)
        axes[0].scatter(t, trans, s=5, color=colour, label=name, alpha=0.6)
        axes[1].scatter(t, r.rot_error_deg, s=5, color=colour, label=name, alpha=0.6)
        if status is not None and r.n_used:
            _scatter_status(axes[0], t, trans, np.asarray(status).astype(str)[r.est_index2])
    axes[0].set_yscale("log")
    axes[0].set_ylabel("relation trans. error [m]")
    axes[1].set_ylabel("relation rot. error [deg]")
    handles, labels = axes[0].get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    axes[0].legend(uniq.values(), uniq.keys(), loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel(f"time of the relation's second pose [s] since {t0:.3f}")
    if title:
        fig.suptitle(title)
    return fig


def relation_histogram_figure(series: Sequence[tuple[str, RelationErrors]], *, title: str = "") -> Figure:
    """Histograms of the relation errors, translational [m] and rotational [deg], log-spaced bins."""
    fig = Figure(figsize=(10, 4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    for ax, attr, unit, floor in (
        (axes[0], "trans_error_m", "m", 1e-4),
        (axes[1], "rot_error_deg", "deg", 1e-3),
    ):
        vals = [np.maximum(getattr(r, attr), floor) for _, r in series]
        hi = max((float(v.max()) for v in vals if v.size), default=1.0)
        bins = np.geomspace(floor, max(hi, floor * 10) * 1.01, 40)
        for k, ((name, _), v) in enumerate(zip(series, vals)):
            ax.hist(v, bins=bins, histtype="step", lw=1.2, color=_SERIES[k % len(_SERIES)], label=name)
        ax.set_xscale("log")
        ax.set_xlabel(f"absolute {'translational' if unit == 'm' else 'rotational'} relation error [{unit}]")
        ax.set_ylabel("relations")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def save_figures(
    figures: Mapping[str, Figure], out_dir: str | os.PathLike[str], *, force: bool = False, dpi: int = 110
) -> list[Path]:
    """Write ``{name}.png`` for each figure into ``out_dir`` (created); refuses existing files unless ``force``.

    Every target is checked before anything is written, so a refusal leaves the folder as it was.
    """
    d = Path(out_dir)
    if d.exists() and not d.is_dir():
        raise OutputError(f"{d} is a file; --plot needs a folder")
    targets = {name: d / f"{name}.png" for name in figures}
    if not force:
        clash = [str(p) for p in targets.values() if p.exists()]
        if clash:
            raise OutputError(f"{clash[0]} exists; refusing to overwrite it (use --force)")
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create {d}: {err.strerror}") from err
    written = []
    for name, fig in figures.items():
        with AtomicFile(targets[name], overwrite=force, binary=True) as out:
            fig.savefig(out.fh, format="png", dpi=dpi)
        written.append(targets[name])
    return written
