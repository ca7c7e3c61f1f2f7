"""How the next source starts, as the Run tab says: the panels share it through the state
(``AppState.start``), never through each other."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

__all__ = ["StartChoice"]


@dataclass(frozen=True)
class StartChoice:
    """At ``pose`` (x [m], y [m], theta [rad], map frame), or by global localization (``global_``)."""

    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    global_: bool = False

    @classmethod
    def of(cls, init) -> StartChoice:
        """From ``vecloc serve --init``: a pose in radians, ``"global"``, or None (the defaults)."""
        if init == "global":
            return cls(global_=True)
        if init is None:
            return cls()
        x, y, th = (float(v) for v in init)
        return cls((x, y, th))

    def apply(self, replay):
        """A log or trial replay started with global localization when that is chosen (else as it comes)."""
        return dataclasses.replace(replay, init_global=True) if self.global_ else replay

    def live_init(self):
        """The live localizer's start: the pose, or ``"global"``."""
        return "global" if self.global_ else self.pose
