"""vecloc: map-based localization of mobile robots with 2D laser range finders by vector matching.

The core works on numpy arrays and never imports the dashboard (``app``) or viser.
"""

import importlib

# the public names, imported from their modules on first use (PEP 562): `import vecloc.errors`
# (the dashboard's first import) does not load numba and every kernel module with it
_HOME = {
    "vecloc.errors": (
        "DeviceError", "EstimationError", "LogError", "MapError", "OutputError", "ParameterError",
        "ScanError", "VeclocError",
    ),
    "vecloc.globalloc": ("GlobalParams", "GlobalResult", "GlobalStatus", "GlobalTracker", "global_localize"),
    "vecloc.logs": ("LogStats", "open_log", "read_scans", "scans_with_odometry"),
    "vecloc.params": (
        "EstimationParams", "LocalizerParams", "MatchingParams", "MotionParams", "SegmentationParams",
        "field_specs", "load_params", "save_params",
    ),
    "vecloc.scan": ("OdomRecord", "Scan", "scan_points_xy"),
    "vecloc.vmap": ("MapProblem", "VectorMap", "load_map", "save_map"),
}  # fmt: skip
_MODULE_OF = {name: module for module, names in _HOME.items() for name in names}


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'vecloc' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))


__version__ = "0.1.0"

__all__ = sorted(_MODULE_OF)
