"""What ``vecloc serve`` was asked for (:class:`DashboardConfig`), apart from the dashboard so that
the command line and the tests build one without importing viser."""

from __future__ import annotations

import dataclasses

__all__ = ["DashboardConfig"]


@dataclasses.dataclass(frozen=True)
class DashboardConfig:
    """What ``vecloc serve`` was asked for."""

    host: str = "127.0.0.1"
    port: int = 8080
    map_path: str | None = None
    map_layers: tuple[str, ...] | None = None
    map_exclude_layers: tuple[str, ...] | None = None
    map_units: str | None = None  # DXF drawing units (None: from $INSUNITS)
    log_path: str | None = None
    scan_topic: str | None = None  # ROS bags: the LaserScan topic (None: found by type)
    odom_topic: str | None = None  # ROS bags: the Odometry topic (None: found by type)
    trial: str = "corridor"
    trial_speed_mps: float = 0.3
    max_scans: int | None = None
    params_path: str | None = None
    lms200_port: str | None = None
    baud: int = 500000
    speed: float = 1.0
    paused: bool = False
    record_dir: str = "recordings"  # relative: inside the workspace
    export_dir: str = "static"  # relative: inside the workspace
    # live and log sources start here when given; "global": every source starts with global localization
    init_pose: tuple[float, float, float] | str | None = None
    workspace: str | None = None  # the folder paths typed in the browser resolve in (None: the current one)
    require_token: bool | None = None  # None: when the host is not the loopback
    token: str | None = None  # the access token (None: a random one when required)
