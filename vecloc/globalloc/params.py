"""Parameters of global localization: one frozen, validated stage (units, defaults, ranges)."""

from __future__ import annotations

from dataclasses import dataclass

from vecloc.errors import ParameterError
from vecloc.params import _p, _Validated

__all__ = ["GlobalParams"]


@dataclass(frozen=True)
class GlobalParams(_Validated):
    """Global localization (no prior pose): pair index, hypotheses, refinement, scoring, decision."""

    # -- which scan points and vectors take part ---------------------------------------------------
    max_range_m: float = _p(
        40.0, "m", 1.0, 80.0, "scan points beyond this range are not used (far vectors are poorly fixed)", 0.5
    )
    min_vector_length_m: float = _p(
        0.15, "m", 0.05, 10.0, "shortest scan vector that forms pairs (map vectors: this minus extent_tol_m)", 0.05
    )
    # -- the pair index (built once per map) -------------------------------------------------------
    min_pair_angle_rad: float = _p(
        0.35,
        "rad",
        0.05,
        1.5,
        "smallest angle between the two vectors of a pair (nearly parallel pairs fix no position)",
        0.01,
    )
    max_pair_distance_m: float = _p(
        10.0, "m", 0.5, 100.0, "largest distance between the two segments of a pair (both seen from one place)", 0.5
    )
    max_pairs_per_vector: int = _p(
        64, "pairs", 4, 4096, "each map vector keeps its nearest partners only (bounds the index's memory)", 1
    )
    # -- hypotheses from pairs ----------------------------------------------------------------------
    angle_tol_rad: float = _p(
        0.03, "rad", 0.0, 0.5, "a scan pair matches a map pair whose angle differs less than this (plus below)", 0.005
    )
    angle_tol_sigma: float = _p(
        2.5,
        "sigma",
        0.0,
        10.0,
        "... plus this many std-devs of the two scan vectors' directions (line covariance)",
        0.1,
    )
    max_angle_tol_rad: float = _p(0.2, "rad", 0.001, 1.0, "largest angle tolerance of a scan pair", 0.005)
    extent_tol_m: float = _p(
        1.0,
        "m",
        0.0,
        5.0,
        "a scan vector may overhang its map vector by this much (plus the angle error's share)",
        0.05,
    )
    vote_cell_m: float = _p(0.4, "m", 0.05, 5.0, "position cell of the pose vote", 0.05)
    vote_cell_rad: float = _p(0.07, "rad", 0.005, 0.5, "heading cell of the pose vote", 0.005)
    max_votes: int = _p(2_000_000, "votes", 1000, 100_000_000, "largest number of pose votes from one scan", 1000)
    max_seeds: int = _p(40, "poses", 1, 1000, "best-voted poses refined and scored per scan", 1)
    corridor_seeds: int = _p(
        12, "poses", 0, 1000, "more seeds from the longest scan vectors laid along map vectors (corridors; 0: off)", 1
    )
    corridor_max_scan_pairs: int = _p(
        10, "pairs", 0, 100000, "... only for scans with at most this many non-parallel vector pairs", 1
    )
    corridor_min_length_m: float = _p(1.0, "m", 0.1, 50.0, "shortest scan vector laid along map vectors", 0.1)
    corridor_bin_m: float = _p(0.2, "m", 0.01, 5.0, "bin of the vote on the position along the map vector", 0.01)
    corridor_min_votes: int = _p(4, "points", 1, 1000, "fewest points that must agree on a position along it", 1)
    corridor_max_points: int = _p(120, "points", 5, 10000, "points that vote (a sample when there are more)", 1)
    # -- refinement (the core's matching and closed-form estimate) ----------------------------------
    refine_distance_m: float = _p(
        0.6, "m", 0.01, 5.0, "first matching gate at a voted pose (eq. 7, both end points); halved per pass", 0.01
    )
    final_distance_m: float = _p(0.12, "m", 0.01, 2.0, "matching gate of the last refinement pass", 0.01)
    refine_angle_rad: float = _p(0.3, "rad", 0.005, 1.0, "direction gate of the refinement's matching", 0.005)
    min_matches: int = _p(2, "pairs", 2, 50, "fewest matched vectors for a refined hypothesis", 1)
    # -- scoring: how much of the scan the map explains ---------------------------------------------
    hit_sigma_m: float = _p(
        0.06, "m", 0.005, 1.0, "std-dev of a scan point about its map segment (map bands, range noise)", 0.005
    )
    hit_sigma_per_m: float = _p(
        0.003, "m/m", 0.0, 0.1, "growth of hit_sigma_m and explained_distance_m with the point's range", 0.0005
    )
    explained_distance_m: float = _p(
        0.12, "m", 0.005, 2.0, "a point within this of a map segment facing the sensor is explained", 0.005
    )
    outlier_level: float = _p(
        0.05, "1", 1e-6, 0.5, "likelihood of an unexplained point relative to a perfectly explained one", 0.01
    )
    through_wall_level: float = _p(
        0.2, "1", 1e-6, 1.0, "likelihood factor of a scan point whose beam passes through a map wall (1: off)", 0.01
    )
    free_through_wall_level: float = _p(
        0.7, "1", 1e-6, 1.0, "the same for a beam without return within max_range_m (glass, shallow walls: weak)", 0.01
    )
    through_wall_margin_m: float = _p(
        0.3, "m", 0.0, 5.0, "a beam must pass this far beyond a map wall to count as through it", 0.05
    )
    point_weight: float = _p(
        0.1, "1", 0.001, 1.0, "evidence per scan point (neighbouring points are not independent)", 0.01
    )
    # -- clustering and the decision ----------------------------------------------------------------
    cluster_distance_m: float = _p(
        0.3, "m", 0.01, 5.0, "hypotheses closer than this (and cluster_angle_rad) merge", 0.01
    )
    cluster_angle_rad: float = _p(0.09, "rad", 0.001, 1.0, "heading difference under which hypotheses merge", 0.005)
    min_explained: float = _p(
        0.25, "1", 0.0, 1.0, "share of the scans' points a hypothesis must explain (mean over its scans) to count", 0.01
    )
    reference_explained: float = _p(
        0.25, "1", 0.0, 1.0, "the reference the best must beat: a pose explaining this share of every scan", 0.01
    )
    max_through_fraction: float = _p(
        0.25, "1", 0.0, 1.0, "share of scan points beyond a map wall above which a hypothesis is not reported", 0.01
    )
    found_log_ratio: float = _p(
        30.0,
        "nats",
        0.0,
        1000.0,
        "found when the best beats the runner-up and the reference by this log-likelihood",
        0.1,
    )
    max_hypotheses: int = _p(20, "hypotheses", 1, 1000, "hypotheses kept and reported", 1)
    # -- tracking over scans (GlobalTracker) --------------------------------------------------------
    min_scans: int = _p(1, "scans", 1, 1000, "fewest scans a hypothesis must have been scored on to be found", 1)
    new_log_prior: float = _p(
        3.0, "nats", 0.0, 100.0, "a hypothesis first seen after the start enters this far below the best", 0.1
    )
    max_new_per_scan: int = _p(
        5, "hypotheses", 0, 1000, "new hypotheses a scan may add (the best not already followed)", 1
    )
    prune_log_ratio: float = _p(
        30.0, "nats", 1.0, 1000.0, "hypotheses this far below the best are dropped (at least found_log_ratio)", 0.5
    )
    novelty_distance_m: float = _p(
        0.5, "m", 0.01, 100.0, "a scan adds full evidence once the robot moved this far since the previous one", 0.05
    )
    novelty_angle_rad: float = _p(0.5, "rad", 0.01, 10.0, "... or turned this much (in proportion below)", 0.05)
    track_distance_m: float = _p(
        0.6, "m", 0.01, 5.0, "first matching gate when a hypothesis is carried to the next scan", 0.01
    )
    no_odom_distance_m: float = _p(
        1.0, "m", 0.01, 5.0, "the same gate when there is no odometry (a bare scanner)", 0.01
    )
    # -- covariance of a hypothesis ------------------------------------------------------------------
    sigma_floor_xy_m: float = _p(0.02, "m", 0.0, 1.0, "floor added to a hypothesis' position std-dev", 0.005)
    sigma_floor_theta_rad: float = _p(0.005, "rad", 0.0, 0.5, "floor added to a hypothesis' heading std-dev", 0.001)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.prune_log_ratio < self.found_log_ratio:
            # a runner-up dropped below the margin would let a weaker margin pass as found
            raise ParameterError(
                f"GlobalParams.prune_log_ratio ({self.prune_log_ratio}) must be at least found_log_ratio "
                f"({self.found_log_ratio})"
            )
