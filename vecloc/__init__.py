"""vecloc: map-based localization of mobile robots with 2D laser range finders by vector matching.

The core works on numpy arrays and never imports the dashboard (``app``) or viser.
"""

from vecloc.errors import (
    DeviceError,
    EstimationError,
    LogError,
    MapError,
    OutputError,
    ParameterError,
    ScanError,
    VeclocError,
)
from vecloc.globalloc import GlobalParams, GlobalResult, GlobalStatus, GlobalTracker, global_localize
from vecloc.logs import LogStats, open_log, read_scans, scans_with_odometry
from vecloc.params import (
    EstimationParams,
    LocalizerParams,
    MatchingParams,
    MotionParams,
    SegmentationParams,
    field_specs,
    load_params,
    save_params,
)
from vecloc.scan import OdomRecord, Scan, scan_points_xy
from vecloc.vmap import MapProblem, VectorMap, load_map, save_map

__version__ = "0.1.0"

__all__ = [
    "DeviceError",
    "EstimationError",
    "EstimationParams",
    "GlobalParams",
    "GlobalResult",
    "GlobalStatus",
    "GlobalTracker",
    "LocalizerParams",
    "LogError",
    "LogStats",
    "MapError",
    "MapProblem",
    "MatchingParams",
    "MotionParams",
    "OdomRecord",
    "OutputError",
    "ParameterError",
    "Scan",
    "ScanError",
    "SegmentationParams",
    "VeclocError",
    "VectorMap",
    "field_specs",
    "global_localize",
    "load_map",
    "load_params",
    "open_log",
    "read_scans",
    "save_map",
    "save_params",
    "scan_points_xy",
    "scans_with_odometry",
]
