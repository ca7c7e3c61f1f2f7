"""What the status area above the tabs says: the status line, the health badge, the lost banner,
and the account of the last *Where am I?*; pure functions of :meth:`app.state.AppState.status`
(tested without a browser)."""

from __future__ import annotations

import html

import numpy as np

from app.track import STATUS_COLORS, GlobalSearch

__all__ = ["global_line", "global_markdown", "health_html", "status_markdown"]

#: the badge's words per status
BADGE_TEXT = {
    "ok": "OK",
    "singular": "SINGULAR",
    "too_few_matches": "TOO FEW MATCHES",
    "rejected": "REJECTED",
    "lost": "LOST",
    "global": "GLOBAL",
}


def health_html(st: dict) -> str:
    """The health at a glance: a badge in the status' colour, the health score (share of the scan
    the map explains), the scans since the last full correction (status ``ok``), the share of a
    view the scan counted for when less than one, and a banner when the tracker is ``lost``.
    Empty before the first scan."""
    status = st.get("status")
    if st.get("index", -1) < 0 or status is None:
        return ""
    r, g, b = STATUS_COLORS.get(status, (90, 90, 90))
    badge = (
        f'<span data-vecloc="badge" data-status="{html.escape(status)}" style="background:rgb({r},{g},{b});'
        'color:#fff;padding:2px 10px;border-radius:10px;font-weight:700;font-size:0.9em">'
        f"{BADGE_TEXT.get(status, status.upper())}</span>"
    )
    health = st.get("explained", float("nan"))
    score = f"{100 * health:.0f} %" if np.isfinite(health) else "-"
    since = st.get("since_correction")
    since_txt = (
        "never corrected"
        if since is None
        else f"{since} scan{'s' if since != 1 else ''} since the last full correction"
    )
    share = st.get("view_share", 1.0)
    view_txt = (
        f'<span data-vecloc="view" title="scans close together repeat the same errors: this one counted as '
        f'{share:.2f} of an independent view of the map (estimation.view_distance_m)">'
        f"counted as {share:.2f} of a view</span>"
        if np.isfinite(share) and share < 1.0
        else ""
    )
    out = (
        f'<div style="display:flex;gap:10px;align-items:center;flex-wrap:wrap">{badge}'
        f'<span data-vecloc="health">health <b>{score}</b> of the scan explained</span>'
        f'<span data-vecloc="since">{since_txt}</span>{view_txt}</div>'
    )
    if status == "lost":
        out += (
            '<div data-vecloc="banner" style="margin-top:6px;padding:8px 10px;background:#c81414;color:#fff;'
            'border-radius:6px;font-weight:700">Robot LOST: the tracker does not know where it is; global '
            "localization is searching the whole map (drag a 2D Pose Estimate or press Where am I? to help).</div>"
        )
    return out


def status_markdown(st: dict, last_ms: float, lat: list[float]) -> str:
    """The status line: scan, vectors, matches, status, timings; replay speed or live rates."""
    if st.get("index", -1) < 0:
        return f"**{st['source']}**: waiting for the first scan"
    tm = st.get("timings_ms", {})
    state = "playing" if st["playing"] else "paused"
    line1 = (
        f"**scan {st['index'] + 1} / {st['n_scans']}** | **{st['n_vectors']} vectors** | "
        f"**{st['n_matches']} matches** | status **{st['status']}**"
        + (f" ({st['reason']})" if st.get("reason") else "")
    )
    line2 = (
        f"extract {tm.get('extract', 0):.2f} ms, match {tm.get('match', 0):.2f} ms, "
        f"estimate {tm.get('estimate', 0):.2f} ms, total {tm.get('total', 0):.2f} ms"
    )
    x, y, th = st["pose"]
    sx, sy, sth = st["sigma3"]
    if not st.get("pose_known", True):
        line3 = "pose unknown: global localization is gathering evidence"
    else:
        line3 = (
            f"pose {x:.2f} m, {y:.2f} m, {np.degrees(th):.1f} deg; "
            f"3-sigma {sx:.3f} m, {sy:.3f} m, {np.degrees(sth):.2f} deg"
        )
        if st.get("status") == "global":
            line3 = "best global hypothesis so far: " + line3
        elif st.get("status") == "lost":
            line3 = "lost (global localization is searching): " + line3
    if "error_m" in st:
        line3 += f"; error {st['error_m']:.3f} m, {np.degrees(st['error_rad']):.2f} deg"
    if "live_received" in st:
        line4 = (
            f"live {st['live_rate_hz']:.1f} scans/s: {st['live_received']} received, {st['live_processed']} processed, "
            f"{st['live_dropped']} stale dropped"
            + (f"; recording ({st['recorded']} written)" if st["recording"] else "")
        )
    else:
        line4 = f"{st['source']}: {state} at {st['speed']:g}x (measured {st['replay_factor']:.1f}x)"
        if st.get("growing"):
            line4 += "; simulating the rest of the run"
    lat_txt = f"param change -> scene sent {last_ms:.1f} ms (max {max(lat):.1f})" if lat else "param change -> scene: -"
    rerun = "" if st["rerun_progress"] >= 1 else f"; re-run {100 * st['rerun_progress']:.0f} %"
    lines = [line1, line2, line3, f"{line4}; params v{st['version']}; {lat_txt}{rerun}"]
    if "global" in st:
        lines.append(global_line(st["global"]))
    return "  \n".join(lines)


def global_line(g: dict) -> str:
    """The status line's account of the last *Where am I?* (:meth:`app.state.GlobalSearch.summary`)."""
    n = g["n_hypotheses"]
    head = f"**Where am I?** (scan {g['scan'] + 1}): "
    if g["status"] == "found":
        head += f"**found** ({n} hypothes{'is' if n == 1 else 'es'})"
    elif g["status"] == "ambiguous":
        head += f"**ambiguous** with {n} hypotheses"
    else:
        head += "**none**" + (f" ({g['reason']})" if g.get("reason") else "")
    if "best_pose" in g:
        x, y, th = g["best_pose"]
        head += (
            f"; best {g['best_score']:.2f} at {x:.2f} m, {y:.2f} m, {np.degrees(th):.1f} deg, "
            f"explains {100 * g['best_explained']:.0f} %"
        )
        if "best_error_m" in g:
            head += f", {g['best_error_m']:.3f} m from the truth"
    head += f"; search {g['search_ms']:.0f} ms"
    if g.get("index_ms", 0) > 0:
        head += f" (+ pair index {g['index_ms']:.0f} ms, once per map)"
    return head


def global_markdown(gs: GlobalSearch | None) -> str:
    """The table of hypotheses under the *Where am I?* button."""
    if gs is None:
        return "No hypotheses: press *Where am I?* to search the whole map for the scan on screen."
    hyps = gs.result.hypotheses
    text = global_line(gs.summary())
    if not hyps:
        return text
    err = gs.errors_m()
    rows = ["| # | score | x [m] | y [m] | theta [deg] | explained |" + (" truth [m] |" if err is not None else "")]
    rows.append("|---|---|---|---|---|---|" + ("---|" if err is not None else ""))
    for i, h in enumerate(hyps[:10]):
        row = (
            f"| {i + 1} | {h.score:.2f} | {h.pose[0]:.2f} | {h.pose[1]:.2f} | {np.degrees(h.pose[2]):.1f} | "
            f"{100 * h.explained_fraction:.0f} % |"
        )
        rows.append(row + (f" {err[i]:.3f} |" if err is not None else ""))
    more = f"  \n({len(hyps) - 10} more)" if len(hyps) > 10 else ""
    return text + "\n\n" + "\n".join(rows) + more
