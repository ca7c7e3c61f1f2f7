"""Global localization on the vector map: where the robot is, from no prior pose.

:func:`global_localize` ranks pose hypotheses for one scan; :class:`GlobalTracker` accumulates
evidence over successive scans (with odometry between them, or without) until one hypothesis
clearly wins, and says ``ambiguous`` while the place is (a symmetric corridor). Both use a
:class:`PairIndex` of map vector pairs, built once per map by :func:`build_pair_index` (or read
from beside the map by :func:`cached_pair_index`). See docs/global-localization.md.
"""

from vecloc.globalloc.index import PairIndex, build_pair_index, cached_pair_index, load_pair_index, save_pair_index
from vecloc.globalloc.params import GlobalParams
from vecloc.globalloc.search import GlobalResult, GlobalStatus, Hypothesis, PoseScore, global_localize, score_pose
from vecloc.globalloc.tracker import GlobalTracker

__all__ = [
    "GlobalParams",
    "GlobalResult",
    "GlobalStatus",
    "GlobalTracker",
    "Hypothesis",
    "PairIndex",
    "PoseScore",
    "build_pair_index",
    "cached_pair_index",
    "global_localize",
    "load_pair_index",
    "save_pair_index",
    "score_pose",
]
