"""Sensor calibration from a log and a map: the laser's mount, its beam angles, the odometry's time offset.

:func:`apply_sensor_params` puts the sensor fields of :class:`~vecloc.params.SegmentationParams`
(``mount_x_m``, ``mount_y_m``, ``mount_yaw_rad``, ``beam_step_rad``, ``beam_first_rad``) on a scan;
every reader of scans that takes a parameter set applies it (``vecloc localize``, ``vecloc map build``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vecloc.geometry import compose
from vecloc.params import SegmentationParams
from vecloc.scan import Scan

__all__ = ["apply_sensor_params", "sensor_params_set"]


def sensor_params_set(sp: SegmentationParams) -> bool:
    """Whether any sensor field differs from "as the log says"."""
    return bool(sp.beam_step_rad > 0 or sp.mount_x_m or sp.mount_y_m or sp.mount_yaw_rad)


def apply_sensor_params(scan: Scan, sp: SegmentationParams) -> Scan:
    """The scan with the beam angles and laser mount of ``sp`` (the same scan when none is set).

    With ``beam_step_rad > 0`` beam i is at ``beam_first_rad + i * beam_step_rad``; the mount
    (x, y, yaw) is composed onto the scan's own sensor offset (the log's, usually zero).
    """
    if not sensor_params_set(sp):
        return scan
    changes: dict = {}
    if sp.beam_step_rad > 0:
        changes["angles_rad"] = sp.beam_first_rad + sp.beam_step_rad * np.arange(scan.n_beams)
    if sp.mount_x_m or sp.mount_y_m or sp.mount_yaw_rad:
        changes["sensor_offset"] = compose(scan.sensor_offset, (sp.mount_x_m, sp.mount_y_m, sp.mount_yaw_rad))
    return dataclasses.replace(scan, **changes)
