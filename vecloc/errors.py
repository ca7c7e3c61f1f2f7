"""The exception hierarchy: one root, one subclass per module.

The command line and the dashboard catch :class:`VeclocError` and print its message as
one line; anything else is a bug.
"""

from __future__ import annotations


class VeclocError(Exception):
    """Root of every error vecloc raises on purpose."""


class ParameterError(VeclocError, ValueError):
    """A parameter is out of its documented range or a parameter file is unreadable."""


class MapError(VeclocError):
    """A map file cannot be read, or the map is unusable (no valid vectors, ...)."""


class LogError(VeclocError):
    """A log or capture cannot be read, or holds no usable record."""


class ScanError(VeclocError, ValueError):
    """A scan's arrays have the wrong shape or type."""


class EstimationError(VeclocError):
    """Pose estimation was given unusable input (bad shapes). Degenerate geometry is a status."""


class DeviceError(VeclocError):
    """A sensor does not answer, answers wrongly, or its port cannot be opened."""


class OutputError(VeclocError):
    """An output file cannot be written, or would overwrite something without permission."""
