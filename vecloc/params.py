"""Parameters of every stage: one frozen dataclass per stage, nested in :class:`LocalizerParams`.

Every field carries a unit, a default and a valid range in its metadata. Values are validated on
construction: an out-of-range value raises :class:`~vecloc.errors.ParameterError`, it is never
clamped. The same metadata drives the dashboard's sliders (:func:`field_specs`), so names and
ranges cannot drift between the core, the files and the GUI.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vecloc.atomic import AtomicFile
from vecloc.errors import OutputError, ParameterError

__all__ = [
    "EstimationParams",
    "FieldSpec",
    "LocalizerParams",
    "MatchingParams",
    "MotionParams",
    "SegmentationParams",
    "TrackingParams",
    "field_specs",
    "load_params",
    "save_params",
]


def _p(default: float | int | bool, unit: str, lo: float, hi: float, doc: str, step: float | None = None):
    """A parameter field: default, unit, closed valid range [lo, hi] and a one-line doc."""
    return field(default=default, metadata={"unit": unit, "min": lo, "max": hi, "doc": doc, "step": step})


@dataclass(frozen=True)
class FieldSpec:
    """What a GUI or a file needs to know about one parameter."""

    stage: str
    name: str
    default: float | int | bool
    unit: str
    min: float
    max: float
    doc: str
    step: float | None
    kind: type


class _Validated:
    """Mixin: check every field against its metadata after construction."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            kind = type(f.default)
            if kind is bool:
                if not isinstance(value, bool):
                    raise ParameterError(f"{type(self).__name__}.{f.name} must be true or false, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ParameterError(f"{type(self).__name__}.{f.name} must be a number, got {value!r}")
            if kind is int and not float(value).is_integer():
                raise ParameterError(f"{type(self).__name__}.{f.name} must be an integer, got {value!r}")
            lo, hi = f.metadata["min"], f.metadata["max"]
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ParameterError(
                    f"{type(self).__name__}.{f.name} = {value!r} {f.metadata['unit']} is outside [{lo}, {hi}]"
                )
            if kind is int:
                object.__setattr__(self, f.name, int(value))
            else:
                object.__setattr__(self, f.name, float(value))


@dataclass(frozen=True)
class SegmentationParams(_Validated):
    """Step 1, vector extraction (paper Sec. 2.2 and Appendix A1)."""

    max_gap_m: float = _p(
        0.25, "m", 0.01, 2.0, "delta_d: largest distance between consecutive points of a vector", 0.01
    )
    max_gap_ratio: float = _p(
        0.035,
        "1",
        0.0,
        1.0,
        "the gap may also be this share of the point's range: far beams fan out (0.035: two 1-deg beams)",
        0.001,
    )
    max_seed_sigma_m: float = _p(
        0.02, "m", 0.0005, 0.5, "sqrt(delta_sigma2): largest point std-dev of a 3-point seed", 0.0005
    )
    max_point_line_m: float = _p(0.04, "m", 0.001, 0.5, "largest distance of a new point to the growing line", 0.001)
    min_points: int = _p(6, "points", 3, 100, "fewest scan points in a vector", 1)
    min_length_m: float = _p(0.15, "m", 0.0, 5.0, "shortest vector kept", 0.01)
    min_range_m: float = _p(0.05, "m", 0.0, 5.0, "readings at or below this are no-returns", 0.01)
    max_range_m: float = _p(
        80.0,
        "m",
        0.5,
        1000.0,
        "readings at or above this, or at the scan's own maximum range, are no-returns",
        0.1,
    )
    range_sigma_m: float = _p(
        0.01, "m", 0.0001, 0.5, "sensor range noise (std-dev), floor of the point variance", 0.0005
    )
    split_merge_split_m: float = _p(
        0.04, "m", 0.001, 0.5, "split-and-merge: split while a point is this far from the chord", 0.001
    )
    split_merge_merge_rad: float = _p(
        0.035, "rad", 0.0, 0.5, "split-and-merge: merge neighbours whose directions differ less", 0.001
    )
    mount_x_m: float = _p(
        0.0, "m", -5.0, 5.0, "laser mount: the sensor's x in the robot frame, added to the log's own offset", 0.005
    )
    mount_y_m: float = _p(
        0.0, "m", -5.0, 5.0, "laser mount: the sensor's y in the robot frame (vecloc calibrate)", 0.005
    )
    mount_yaw_rad: float = _p(
        0.0, "rad", -3.1416, 3.1416, "laser mount: the sensor's yaw in the robot frame (vecloc calibrate)", 0.0005
    )
    beam_step_rad: float = _p(
        0.0,
        "rad",
        0.0,
        0.1,
        "beam angle step: beam i is at beam_first_rad + i * step (0: the angles the log gives; vecloc calibrate)",
        0.0001,
    )
    beam_first_rad: float = _p(
        -1.5707963267948966, "rad", -3.1416, 3.1416, "angle of the first beam, used when beam_step_rad > 0", 0.001
    )


@dataclass(frozen=True)
class MatchingParams(_Validated):
    """Step 2, vector matching (paper Sec. 2.3, Table 4)."""

    odom_error_x_m: float = _p(0.3, "m", 0.0, 10.0, "delta_x^psi: odometry error bound along the robot's x", 0.01)
    odom_error_y_m: float = _p(0.3, "m", 0.0, 10.0, "delta_y^psi: odometry error bound along the robot's y", 0.01)
    odom_error_phi_rad: float = _p(0.1, "rad", 0.0, 1.5, "delta_phi^psi: odometry heading error bound", 0.005)
    max_angle_rad: float = _p(0.2, "rad", 0.0, 1.5, "direction gate between a scan vector and a map vector", 0.005)
    max_distance_m: float = _p(0.2, "m", 0.001, 5.0, "gate on sqrt(dist^2(s, m)) of eq. 7 (both end points)", 0.005)
    refine_distance_m: float = _p(
        0.08, "m", 0.0, 5.0, "second pass at the first estimate: tighter distance gate (0: one pass)", 0.005
    )
    gate_sigma: float = _p(
        3.0,
        "sigma",
        0.0,
        10.0,
        "first pass: the distance gate, the direction gate and the candidate region also grow by this many "
        "predicted std-devs of the pose (position and heading); 0: fixed gates only",
        0.1,
    )
    max_distance_cap_m: float = _p(
        1.0, "m", 0.001, 20.0, "largest distance gate however uncertain the predicted pose is", 0.01
    )
    heading_search_range_m: float = _p(
        8.0,
        "m",
        0.5,
        100.0,
        "the heading uncertainty is judged at the scan's far vectors, up to this range: beyond one distance gate "
        "there, the heading is searched (hypotheses) instead of one wide gate",
        0.5,
    )
    max_angle_cap_rad: float = _p(
        0.7, "rad", 0.0, 1.5, "largest direction gate however uncertain the predicted heading is", 0.01
    )
    position_search_cap_m: float = _p(
        3.0,
        "m",
        0.0,
        20.0,
        "beyond two distance gates of position uncertainty (gate_sigma std-devs along its major axis), the position "
        "along that axis is searched (hypotheses) instead of one wide gate, up to this far either way (0: never)",
        0.1,
    )


@dataclass(frozen=True)
class EstimationParams(_Validated):
    """Step 3, pose estimation (paper Sec. 2.4, eq. 9-29)."""

    min_matches: int = _p(2, "pairs", 1, 50, "fewest matched pairs for a correction", 1)
    min_sigma_m: float = _p(0.002, "m", 1e-5, 0.5, "floor of sigma_k in the weight N_k l_k / sigma_k", 0.0005)
    singular_ratio: float = _p(1e-4, "1", 0.0, 0.5, "C is singular when lambda_min / lambda_max is below this", 1e-5)
    map_sigma_m: float = _p(
        0.02,
        "m",
        0.0,
        1.0,
        "std-dev of a map vector's position (P_m of eq. 29): a CAD plan or a map built from data is good to a few cm",
        0.001,
    )
    max_residual_m: float = _p(
        0.1, "m", 0.001, 5.0, "a pair whose RMS end-point residual exceeds this is dropped", 0.005
    )
    view_distance_m: float = _p(
        0.1,
        "m",
        0.0,
        10.0,
        "with odometry, a scan's estimate counts as one independent view of the map once the robot moved this far "
        "since the previous scan; a scan from nearer repeats that one's errors (the map's, the pairing's) and "
        "counts as its share of a view: its position covariance is divided by the share (0: every scan in full)",
        0.01,
    )
    view_angle_rad: float = _p(
        0.1, "rad", 0.001, 10.0, "... or turned this much (distance and turn add up, each in proportion)", 0.01
    )
    view_min_share: float = _p(
        0.25, "1", 0.001, 1.0, "the least share of a view one scan counts for (a robot standing still)", 0.005
    )
    max_correction_m: float = _p(1.0, "m", 0.01, 20.0, "a correction larger than this is rejected", 0.01)
    max_correction_rad: float = _p(0.35, "rad", 0.001, 1.5, "a heading correction larger than this is rejected", 0.005)
    gate_sigma: float = _p(
        6.0, "sigma", 0.0, 100.0, "reject when the innovation exceeds this Mahalanobis distance (0: off)", 0.1
    )
    point_fallback_pairs: int = _p(
        20,
        "pairs",
        0,
        1000,
        "with too few vector pairs, correct from the scan's points paired with map vectors when at least this "
        "many pair up (0: never)",
        1,
    )
    point_fallback_max_vectors: int = _p(
        4,
        "vectors",
        0,
        1000,
        "the point fallback is for scans with hardly any line structure (pillars, far walls): at most this "
        "many vectors (clutter makes many short vectors, and its points pair with walls)",
        1,
    )
    point_fallback_share: float = _p(
        0.6, "1", 0.0, 1.0, "and only when at least this share of the scan's points pair up with the map", 0.01
    )
    along_min_points: int = _p(
        6,
        "points",
        0,
        1000,
        "a singular estimate (parallel walls only) is fixed along the walls by the scan's points on map walls "
        "across them (a far end wall, a door jamb) when at least this many agree (0: never)",
        1,
    )
    along_sigma_m: float = _p(
        0.09,
        "m",
        0.001,
        5.0,
        "std-dev of that fix: where a wall across the corridor is in the map (a map's wall band is 5-15 cm), the "
        "same error in every scan that sees the wall",
        0.005,
    )
    along_min_cos: float = _p(
        0.7, "1", 0.1, 1.0, "... on map walls whose normal is within acos(this) of the direction along the walls", 0.05
    )
    point_fallback_gate_sigma: float = _p(
        0.0,
        "sigma",
        0.0,
        100.0,
        "a correction from points is refused beyond this innovation (points fit a wrong pose more easily than "
        "vectors; 0: the gate_sigma of the vectors)",
        0.1,
    )
    model_sigma_xy_m: float = _p(
        0.02,
        "m",
        0.0,
        1.0,
        "position error of a correction that sensor noise does not explain (map error, wrong pairs, unmapped "
        "objects, correlated from scan to scan): added to every estimate and the floor of the fused covariance",
        0.001,
    )
    model_sigma_theta_rad: float = _p(0.006, "rad", 0.0, 0.5, "heading counterpart of model_sigma_xy_m", 0.0005)
    consensus_scans: int = _p(
        3,
        "scans",
        0,
        20,
        "a correction that fails the checks is accepted when consecutive scans worth this many views (each its "
        "share of one, see view_distance_m) agree on it and the map explains the scan better there than at the "
        "prediction (the prediction was wrong, not the scans); 0: never",
        1,
    )
    consensus_m: float = _p(0.15, "m", 0.0, 5.0, "position agreement of consecutive corrections for consensus", 0.01)
    consensus_rad: float = _p(
        0.05, "rad", 0.0, 1.0, "heading agreement of consecutive corrections for consensus", 0.005
    )


@dataclass(frozen=True)
class MotionParams(_Validated):
    """Prediction from odometry increments: std-devs grow with the distance and turn driven.

    Scans without odometry (a bare LMS200) are predicted at constant velocity from the last two
    estimates, with a noise that grows with the time since the last scan.
    """

    trans_per_trans: float = _p(0.1, "m/m", 0.0, 2.0, "translation std-dev per metre driven", 0.005)
    trans_per_rot: float = _p(0.1, "m/rad", 0.0, 2.0, "translation std-dev per radian turned", 0.005)
    rot_per_trans: float = _p(0.3, "rad/m", 0.0, 5.0, "heading std-dev per metre driven", 0.005)
    rot_per_rot: float = _p(0.25, "rad/rad", 0.0, 2.0, "heading std-dev per radian turned", 0.005)
    lateral_per_trans: float = _p(0.02, "m/m", 0.0, 2.0, "sideways std-dev per metre driven (slip)", 0.005)
    initial_sigma_xy_m: float = _p(0.05, "m", 0.0, 10.0, "initial position std-dev", 0.005)
    initial_sigma_theta_rad: float = _p(0.02, "rad", 0.0, 3.2, "initial heading std-dev", 0.005)
    no_odom_speed_sigma_mps: float = _p(
        0.5,
        "m/s",
        0.0,
        10.0,
        "without odometry: std-dev of the speed change per second (constant-velocity model)",
        0.05,
    )
    no_odom_turn_sigma_radps: float = _p(
        0.5, "rad/s", 0.0, 10.0, "without odometry: std-dev of the turn-rate change per second", 0.05
    )
    no_odom_horizon_s: float = _p(
        1.0, "s", 0.0, 10.0, "without odometry: longest gap the velocity is extrapolated over", 0.1
    )
    no_odom_velocity_window_s: float = _p(
        0.5, "s", 0.0, 10.0, "without odometry: the velocity is the median over the estimates of this long", 0.05
    )
    scan_match_sigma_xy_m: float = _p(
        0.005,
        "m",
        0.0,
        1.0,
        "without odometry: position error of one scan-to-scan motion estimate beyond its sensor noise",
        0.001,
    )
    scan_match_sigma_theta_rad: float = _p(
        0.002, "rad", 0.0, 0.5, "without odometry: heading counterpart of scan_match_sigma_xy_m", 0.0005
    )
    scan_along_min_points: int = _p(
        6,
        "points",
        0,
        1000,
        "without odometry, between parallel walls: the motion along them from points on surfaces across them "
        "that both scans see (door jambs, boxes, an end wall), when at least this many agree (0: never)",
        1,
    )
    scan_match_when_unmatched: bool = _p(
        True,
        "on/off",
        0,
        1,
        "with odometry: while the map corrects no scan (clutter, a stretch the map lacks), the odometry since a "
        "reference scan is refined by matching the scan to it (laser odometry), as without odometry",
    )
    scan_match_after_s: float = _p(
        1.0,
        "s",
        0.0,
        60.0,
        "with odometry: laser odometry starts once the map has corrected no scan for this long "
        "(a short gap is the odometry's to bridge)",
        0.1,
    )
    scan_match_keyframe_m: float = _p(
        0.3, "m", 0.01, 10.0, "laser odometry: a new reference scan once the robot moved this far from the last", 0.05
    )
    scan_match_keyframe_rad: float = _p(
        0.2, "rad", 0.01, 3.2, "laser odometry: a new reference scan once the robot turned this far", 0.05
    )
    odom_time_offset_s: float = _p(
        0.0,
        "s",
        -1.0,
        1.0,
        "the odometry pose used for a scan at time t is the one at t + offset (negative: odometry stamped late)",
        0.01,
    )


@dataclass(frozen=True)
class TrackingParams(_Validated):
    """Knowing when the pose is lost (the per-scan health), and finding it again."""

    explain_distance_m: float = _p(
        0.1, "m", 0.005, 2.0, "a scan point is explained by the map when it is this close to a map vector", 0.005
    )
    explain_tolerance: float = _p(
        0.05,
        "1",
        0.0,
        1.0,
        "a correction is refused when the map explains this much less of the scan at it than at the prediction "
        "(1: never)",
        0.01,
    )
    lost_sigma_xy_m: float = _p(
        0.5, "m", 0.01, 100.0, "lost when the position std-dev (largest axis) grows beyond this", 0.01
    )
    lost_sigma_theta_rad: float = _p(0.3, "rad", 0.001, 3.2, "lost when the heading std-dev grows beyond this", 0.01)
    lost_after_s: float = _p(
        0.6,
        "s",
        0.0,
        60.0,
        "lost when no correction was accepted for this long while the map explains too little of the scans",
        0.1,
    )
    lost_min_health: float = _p(
        0.5,
        "1",
        0.0,
        1.0,
        "health: the share of scan points the map explains, over its recent typical value; lost below this",
        0.01,
    )
    lost_max_explained: float = _p(
        0.6,
        "1",
        0.0,
        1.0,
        "and lost only while the map explains less than this share of the scan (maps made from data have gaps)",
        0.01,
    )
    relocalize: bool = _p(True, "on/off", 0, 1, "when lost, search the whole map (global localization) for the pose")
    relocalize_period_s: float = _p(
        0.25, "s", 0.0, 10.0, "while lost, a global search at most this often (its evidence accumulates)", 0.05
    )
    relocalize_cpu_share: float = _p(
        0.5,
        "1",
        0.01,
        1.0,
        "while lost, global searches take at most about this share of the log's time (a costly one waits longer; "
        "their cost in refinements times relocalize_refinement_s)",
        0.01,
    )
    relocalize_gain: float = _p(
        2.0,
        "1",
        1.0,
        100.0,
        "a global hypothesis replaces a lost pose only if the map explains this many times more of the scan there",
        0.1,
    )
    relocalize_margin: float = _p(
        0.2, "1", 0.0, 1.0, "and at least this much more of the scan (a share of its points)", 0.01
    )
    relocalize_confirm: int = _p(
        2, "searches", 1, 100, "consecutive global searches that must agree on the winner before it is taken", 1
    )
    relocalize_refinement_s: float = _p(
        0.0005,
        "s",
        0.0,
        0.1,
        "the CPU time one refinement of a global search counts as in that share (0.45-0.6 ms measured on the "
        "real logs; a model, not a measurement, so that a replay gives the same poses on any machine)",
        0.0001,
    )
    relocalize_local_m: float = _p(
        1.5,
        "m",
        0.0,
        20.0,
        "a relocalization farther than this from a tracked pose lost in clutter (not too uncertain) must also "
        "beat the best pose within this distance of it (0: never checked)",
        0.1,
    )
    relocalize_local_rad: float = _p(0.5, "rad", 0.0, 3.2, "... or turned more than this from it", 0.05)
    relocalize_past_m: float = _p(
        3.0,
        "m",
        0.0,
        100.0,
        "with odometry, such a relocalization must also explain the scans the tracker was healthy on over this "
        "much of the path before, carried back along the odometry, at least lost_min_health times as well as the "
        "tracker did (a look-alike explains the scan of now, not the way there); 0: not checked",
        0.1,
    )
    relocalize_pause_s: float = _p(
        1.0,
        "s",
        0.0,
        60.0,
        "... unless the scans paused for longer than this since (a robot carried away): the path before says "
        "nothing then",
        0.1,
    )
    relocalize_agree_m: float = _p(
        0.5, "m", 0.01, 10.0, "how close consecutive winners must be (after the motion between them)", 0.01
    )
    relocalize_after_s: float = _p(
        1.5, "s", 0.0, 60.0, "a winner is taken only once no correction was accepted for this long", 0.1
    )
    health_window_scans: int = _p(
        30, "scans", 1, 10000, "scans over which the typical explained share is averaged (accepted scans only)", 1
    )


@dataclass(frozen=True)
class LocalizerParams:
    """Every stage's parameters in one set; loads from and saves to JSON or TOML files."""

    segmentation: SegmentationParams = field(default_factory=SegmentationParams)
    matching: MatchingParams = field(default_factory=MatchingParams)
    estimation: EstimationParams = field(default_factory=EstimationParams)
    motion: MotionParams = field(default_factory=MotionParams)
    tracking: TrackingParams = field(default_factory=TrackingParams)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LocalizerParams:
        """Build from a (possibly partial) nested dict; unknown names are an error, not ignored."""
        if not isinstance(data, dict):
            raise ParameterError("a parameter set must be a mapping of stage -> {name: value}")
        stages = {f.name: f.type for f in dataclasses.fields(cls)}
        unknown = set(data) - set(stages)
        if unknown:
            raise ParameterError(f"unknown parameter stage(s): {', '.join(sorted(unknown))}")
        built = {}
        for stage, stage_cls in _STAGES.items():
            values = data.get(stage, {})
            if not isinstance(values, dict):
                raise ParameterError(f"stage {stage!r} must be a mapping of name -> value")
            names = {f.name for f in dataclasses.fields(stage_cls)}
            bad = set(values) - names
            if bad:
                raise ParameterError(f"unknown parameter(s) in {stage}: {', '.join(sorted(bad))}")
            built[stage] = stage_cls(**values)
        return cls(**built)

    def replace(self, stage: str, **values: Any) -> LocalizerParams:
        """A copy with some fields of one stage changed (validated)."""
        if stage not in _STAGES:
            raise ParameterError(f"unknown parameter stage {stage!r}")
        return dataclasses.replace(self, **{stage: dataclasses.replace(getattr(self, stage), **values)})


_STAGES: dict[str, type] = {
    "segmentation": SegmentationParams,
    "matching": MatchingParams,
    "estimation": EstimationParams,
    "motion": MotionParams,
    "tracking": TrackingParams,
}


def field_specs() -> list[FieldSpec]:
    """Every parameter of every stage, in declaration order, with unit, range and doc."""
    specs = []
    for stage, stage_cls in _STAGES.items():
        for f in dataclasses.fields(stage_cls):
            m = f.metadata
            default = f.default
            assert isinstance(default, int | float | bool)
            specs.append(
                FieldSpec(stage, f.name, default, m["unit"], m["min"], m["max"], m["doc"], m["step"], type(default))
            )
    return specs


def load_params(path: str | os.PathLike[str]) -> LocalizerParams:
    """Read a parameter set from a ``.json`` or ``.toml`` file (missing fields take defaults)."""
    p = Path(path)
    try:
        text = p.read_bytes()
    except OSError as err:
        raise ParameterError(f"cannot read parameter file {p}: {err.strerror}") from err
    try:
        data = tomllib.loads(text.decode()) if p.suffix.lower() == ".toml" else json.loads(text)
    except (ValueError, UnicodeDecodeError) as err:
        raise ParameterError(f"parameter file {p} is not valid {p.suffix.lstrip('.') or 'JSON'}: {err}") from err
    return LocalizerParams.from_dict(data)


def save_params(params: LocalizerParams, path: str | os.PathLike[str], *, overwrite: bool = False) -> None:
    """Write a parameter set as JSON, atomically; an existing file is kept unless ``overwrite``."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise ParameterError(f"{p} exists; pass overwrite=True to replace it")
    try:
        with AtomicFile(p, overwrite=True) as out:
            json.dump(params.to_dict(), out.fh, indent=2)
            out.fh.write("\n")
    except OutputError as err:
        raise ParameterError(str(err)) from err
