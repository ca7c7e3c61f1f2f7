"""The search space: the localizer's parameter specs (:func:`vecloc.params.field_specs`), as Optuna
distributions.

Every dimension is one parameter of :class:`~vecloc.params.LocalizerParams`, named
``stage.name`` as in ``vecloc params show`` and in parameter files, with its unit, and its bounds
inside the spec's valid range (never outside it). By default a parameter is searched within a
window around its default (``default / window`` to ``default * window``, on a log scale, cut to
the valid range), because the valid ranges are what the code accepts, not where a good value is
likely to be (``estimation.max_correction_m`` accepts 20 m); a default of 0 is searched up to a tenth
of the valid range (on both sides for a signed offset); ``window=None`` searches the whole valid
range. Integers stay integers, switches are categorical.

The space is conditional: a parameter that a switch turns off is not sampled while it is off
(:data:`CONDITIONS`), e.g. ``estimation.consensus_m`` only when ``estimation.consensus_scans`` > 0.
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from vecloc.errors import ParameterError
from vecloc.params import FieldSpec, LocalizerParams, field_specs

__all__ = [
    "CONDITIONS",
    "DEFAULT_SPACE",
    "DEFAULT_WINDOW",
    "Dimension",
    "SearchSpace",
    "apply_values",
    "build_space",
]

#: the thresholds searched when no ``--space`` is given: the ones that decide accuracy and
#: tracking on a log with odometry (the sensor's own properties, the split-and-merge comparison
#: method and the odometry-free motion model are left out, and so is the time offset between
#: odometry and laser: a property of one robot's clocks, which ``vecloc calibrate`` measures, not a
#: threshold; a search finds the log's own offset and the set then fails on another robot)
DEFAULT_SPACE = (
    "segmentation.max_gap_m",
    "segmentation.max_point_line_m",
    "segmentation.min_points",
    "segmentation.min_length_m",
    "matching.max_angle_rad",
    "matching.max_distance_m",
    "matching.refine_distance_m",
    "matching.gate_sigma",
    "estimation.min_matches",
    "estimation.map_sigma_m",
    "estimation.max_residual_m",
    "estimation.gate_sigma",
    "estimation.model_sigma_xy_m",
    "estimation.model_sigma_theta_rad",
    "estimation.consensus_scans",
    "estimation.consensus_m",
    "estimation.consensus_rad",
    "motion.trans_per_trans",
    "motion.trans_per_rot",
    "motion.rot_per_trans",
    "motion.rot_per_rot",
    "motion.lateral_per_trans",
    "tracking.explain_distance_m",
    "tracking.explain_tolerance",
)

#: default search window: default / 3 .. default * 3 (log scale), inside the valid range
DEFAULT_WINDOW = 3.0

#: parameter -> (switch, test on the switch's value): sampled only while the test holds
CONDITIONS: dict[str, tuple[str, Callable[[Any], bool]]] = {
    "estimation.consensus_m": ("estimation.consensus_scans", lambda v: v > 0),
    "estimation.consensus_rad": ("estimation.consensus_scans", lambda v: v > 0),
    "estimation.point_fallback_max_vectors": ("estimation.point_fallback_pairs", lambda v: v > 0),
    "estimation.point_fallback_share": ("estimation.point_fallback_pairs", lambda v: v > 0),
    **{
        f"tracking.{n}": ("tracking.relocalize", bool)
        for n in (
            "relocalize_period_s",
            "relocalize_cpu_share",
            "relocalize_gain",
            "relocalize_margin",
            "relocalize_confirm",
            "relocalize_agree_m",
            "relocalize_after_s",
            "relocalize_refinement_s",
            "relocalize_local_m",
            "relocalize_local_rad",
            "relocalize_past_m",
            "relocalize_pause_s",
        )
    },
}


@dataclass(frozen=True)
class Dimension:
    """One searched parameter: ``key`` = ``stage.name``, bounds [low, high] in ``unit``, ``log`` scale,
    ``kind`` (float, int or bool), its default and the spec it comes from."""

    key: str
    low: float
    high: float
    log: bool
    kind: type
    default: float | int | bool
    unit: str
    doc: str

    @property
    def stage(self) -> str:
        return self.key.split(".", 1)[0]

    @property
    def name(self) -> str:
        return self.key.split(".", 1)[1]

    def distribution(self):
        """The Optuna distribution of this dimension."""
        from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

        if self.kind is bool:
            return CategoricalDistribution((False, True))
        if self.kind is int:
            return IntDistribution(int(self.low), int(self.high), log=self.log)
        return FloatDistribution(self.low, self.high, log=self.log)

    def describe(self) -> dict:
        return {
            "low": self.low,
            "high": self.high,
            "log": self.log,
            "kind": self.kind.__name__,
            "default": self.default,
            "unit": self.unit,
        }


def _bounds(s: FieldSpec, window: float | None) -> tuple[float, float, bool]:
    lo, hi = float(s.min), float(s.max)
    d = float(s.default)
    if window is not None and d > 0:
        lo, hi = max(lo, d / window), min(hi, d * window)
    elif window is not None and d == 0 and lo < 0 < hi:
        # a signed offset around zero (odom_time_offset_s): a tenth of the valid range on each side
        span = 0.1 * (hi - lo)
        lo, hi = max(lo, -span), min(hi, span)
    elif window is not None and d == 0:
        # a default of 0 is a switch turned off, or "none": search up to a small value of the range
        hi = min(hi, lo + (hi - lo) * 0.1)
    if s.kind is int:
        lo, hi = math.ceil(lo), math.floor(hi)
        if d > 0 and window is not None:
            lo = min(lo, int(d))
            hi = max(hi, int(d))
    log = lo > 0 and hi / lo >= 4.0
    return lo, hi, log


@dataclass(frozen=True)
class SearchSpace:
    """The searched dimensions, in spec order, and the fixed values of the others (the base set)."""

    dimensions: tuple[Dimension, ...]
    base: LocalizerParams
    window: float | None

    @property
    def keys(self) -> list[str]:
        return [d.key for d in self.dimensions]

    def __len__(self) -> int:
        return len(self.dimensions)

    def active(self, values: Mapping[str, Any], key: str) -> bool:
        """Whether ``key`` is sampled given the values of the switches sampled before it."""
        cond = CONDITIONS.get(key)
        if cond is None:
            return True
        switch, test = cond
        if switch in values:
            return bool(test(values[switch]))
        return bool(test(_get(self.base, switch)))  # the switch is not searched: its fixed value decides

    def suggest(self, trial) -> dict[str, Any]:
        """Sample one parameter set on an Optuna trial (define-by-run, conditional); returns
        ``{stage.name: value}`` of the sampled dimensions."""
        values: dict[str, Any] = {}
        for d in self.dimensions:
            if not self.active(values, d.key):
                continue
            if d.kind is bool:
                values[d.key] = bool(trial.suggest_categorical(d.key, (False, True)))
            elif d.kind is int:
                values[d.key] = int(trial.suggest_int(d.key, int(d.low), int(d.high), log=d.log))
            else:
                values[d.key] = float(trial.suggest_float(d.key, d.low, d.high, log=d.log))
        return values

    def defaults(self) -> dict[str, Any]:
        """The base set's values of the searched dimensions (the active ones): the first trial."""
        values: dict[str, Any] = {}
        for d in self.dimensions:
            if self.active(values, d.key):
                values[d.key] = _get(self.base, d.key)
        return values

    def params(self, values: Mapping[str, Any]) -> LocalizerParams:
        """The base set with ``values`` (``{stage.name: value}``) applied; validated."""
        return apply_values(self.base, values)

    def describe(self) -> dict:
        return {d.key: d.describe() for d in self.dimensions}


def _get(params: LocalizerParams, key: str):
    stage, name = key.split(".", 1)
    return getattr(getattr(params, stage), name)


def apply_values(base: LocalizerParams, values: Mapping[str, Any]) -> LocalizerParams:
    """``base`` with ``{stage.name: value}`` applied (validated by the parameter classes)."""
    data = base.to_dict()
    for key, value in values.items():
        stage, _, name = key.partition(".")
        if stage not in data or name not in data[stage]:
            raise ParameterError(f"unknown parameter {key!r}")
        data[stage][name] = value
    return LocalizerParams.from_dict(data)


def build_space(
    patterns: Sequence[str] | None = None,
    *,
    window: float | None = DEFAULT_WINDOW,
    base: LocalizerParams | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    exclude: Iterable[str] = (),
) -> SearchSpace:
    """The dimensions named by ``patterns`` (``stage.name`` or glob patterns such as ``matching.*``;
    default :data:`DEFAULT_SPACE`), with bounds from the specs (see the module doc); ``bounds``
    overrides some ``{stage.name: (low, high)}``, each inside the valid range; ``base`` gives the
    defaults and the values of the parameters left out (default: :class:`LocalizerParams`)."""
    if window is not None and not window > 1.0:
        raise ParameterError(f"the search window must be a factor > 1 (or the full range), got {window}")
    base = base or LocalizerParams()
    specs = field_specs()
    by_key = {f"{s.stage}.{s.name}": s for s in specs}
    chosen: list[str] = []
    for pat in patterns or DEFAULT_SPACE:
        hits = [k for k in by_key if fnmatch.fnmatchcase(k, pat)]
        if not hits:
            raise ParameterError(f"no parameter matches {pat!r} (see vecloc params show)")
        chosen += [k for k in hits if k not in chosen]
    excluded = set()
    for pat in exclude:
        excluded |= {k for k in by_key if fnmatch.fnmatchcase(k, pat)}
    bounds = dict(bounds or {})
    unknown = set(bounds) - set(by_key)
    if unknown:
        raise ParameterError(f"unknown parameter(s) in the bounds: {', '.join(sorted(unknown))}")
    dims = []
    for key in by_key:  # spec order: a switch comes before what it switches
        if key not in chosen or key in excluded:
            continue
        s = by_key[key]
        default = _get(base, key)
        if s.kind is bool:
            dims.append(Dimension(key, 0, 1, False, bool, default, s.unit, s.doc))
            continue
        spec = FieldSpec(s.stage, s.name, default, s.unit, s.min, s.max, s.doc, s.step, s.kind)
        lo, hi, log = _bounds(spec, window)
        if key in bounds:
            lo, hi = (float(v) for v in bounds[key])
            if not (s.min <= lo < hi <= s.max):
                raise ParameterError(
                    f"bounds of {key} [{lo}, {hi}] {s.unit} must lie in [{s.min}, {s.max}], low < high"
                )
            log = lo > 0 and hi / lo >= 4.0
        if not lo < hi:
            continue  # nothing to search (an integer window of one value)
        dims.append(Dimension(key, lo, hi, log, s.kind, default, s.unit, s.doc))
    if not dims:
        raise ParameterError("the search space is empty")
    return SearchSpace(tuple(dims), base, window)
