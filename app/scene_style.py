"""The scene's look: its layers (label, default visibility, drawing order), one colour per thing
drawn, the legend, and the symbol sizes in screen pixels. No viser here: the Layers tab's legend
and the scene read the same table."""

from __future__ import annotations

__all__ = ["ARROW_PX", "COLORS", "LAYERS", "LEGEND", "POINT_PX", "ROBOT_PX", "TICK_PX", "Z_ORDER", "layer_color"]

#: layer key -> (label, visible by default)
LAYERS: dict[str, tuple[str, bool]] = {
    "map": ("Map (with direction arrows)", True),
    "points": ("Scan points", True),
    "vectors": ("Scan vectors", True),
    "matches": ("Match lines", True),
    "candidate": ("Candidate region", True),
    "robot": ("Robot pose (estimate, prediction, truth)", True),
    "ellipse": ("3-sigma pose ellipse", True),
    "endpoint_ellipses": ("End-point 3-sigma ellipses", False),
    "estimated": ("Estimated trajectory", True),
    "odometry": ("Odometry trajectory", True),
    "truth": ("Ground-truth trajectory", True),
    "hypotheses": ("Global hypotheses (Where am I?)", True),
    "ab": ("A/B trajectories", True),
    "grid": ("Metric grid (1 m cells, 10 m sections)", True),
}

#: drawing order (z [m] above the floor plane) per layer
Z_ORDER = {
    "map": 0.0,
    "candidate": 0.005,
    "odometry": 0.01,
    "truth": 0.012,
    "estimated": 0.015,
    "matches": 0.02,
    "points": 0.03,
    "vectors": 0.04,
    "endpoint_ellipses": 0.045,
    "ellipse": 0.05,
    "robot": 0.06,
    "hypotheses": 0.07,
    "ab": 0.016,
    "grid": -0.01,
}
#: DXF layer colours (other layers take the palette in turn); all distinct from the overlays' colours
_LAYER_COLORS = {
    "WALLS": (70, 70, 70),
    "GLASS": (0, 120, 255),
    "DOORS": (150, 90, 40),
    "FURNITURE": (110, 110, 0),
}
_PALETTE = [(100, 60, 150), (0, 110, 80), (170, 100, 0), (110, 110, 110)]
#: one colour per thing drawn, all distinct (the legend of the Layers tab lists them)
COLORS = {
    "points": (230, 40, 40),
    "vector_matched": (30, 160, 50),
    "vector_unmatched": (250, 150, 0),
    "matches": (210, 0, 210),
    "matched_map": (0, 190, 200),
    "candidate": (120, 170, 255),
    "robot": (20, 70, 230),
    "predicted": (150, 150, 150),
    "truth_pose": (200, 160, 0),
    "ellipse": (20, 70, 230),
    "endpoint_ellipses": (120, 90, 200),
    "estimated": (20, 70, 230),
    "odometry": (185, 185, 185),
    "truth": (200, 160, 0),
    "hypothesis_best": (255, 110, 0),
    "hypothesis": (150, 50, 200),
    "ab_a": (20, 70, 230),
    "ab_b": (230, 60, 120),
}
#: the legend: (label, colour key or RGB, layer)
LEGEND: tuple[tuple[str, str, str], ...] = (
    ("scan points", "points", "points"),
    ("scan vector, matched", "vector_matched", "vectors"),
    ("scan vector, unmatched", "vector_unmatched", "vectors"),
    ("map vector matched by the scan", "matched_map", "matches"),
    ("match line", "matches", "matches"),
    ("candidate region psi_G", "candidate", "candidate"),
    ("prediction (odometry)", "predicted", "robot"),
    ("estimate, its 3-sigma ellipse and trajectory", "robot", "robot"),
    ("ground truth (pose and path)", "truth", "truth"),
    ("odometry trajectory", "odometry", "odometry"),
    ("end-point 3-sigma ellipses", "endpoint_ellipses", "endpoint_ellipses"),
    ("best global hypothesis", "hypothesis_best", "hypotheses"),
    ("other global hypotheses", "hypothesis", "hypotheses"),
    ("A/B: run A", "ab_a", "ab"),
    ("A/B: run B", "ab_b", "ab"),
)
#: symbols sized in screen pixels (at the zoom of the last browser that moved its camera)
POINT_PX = 4.0
ARROW_PX = 10.0
TICK_PX = 6.0
ROBOT_PX = 22.0


def layer_color(name: str, layer_id: int) -> tuple[int, int, int]:
    """The colour of a DXF layer in the scene and the legend."""
    return _LAYER_COLORS.get(name.upper(), _PALETTE[layer_id % len(_PALETTE)])
