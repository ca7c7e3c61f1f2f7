"""Orientation (outlines, seeds, twins) and clean-up of map vectors; candidate pairs and the grid index."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vecloc import mapclean
from vecloc.errors import MapError, ParameterError
from vecloc.spatial import build_grid_index


def _loop(pts) -> np.ndarray:
    p = np.asarray(pts, float)
    return np.hstack([p, np.roll(p, -1, axis=0)])


def _rect(x0, y0, w, h, *, ccw=True) -> np.ndarray:
    pts = [(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h)]
    return _loop(pts if ccw else pts[::-1])


def _areas(res: mapclean.OrientResult) -> np.ndarray:
    n = int(res.loop_ids.max()) + 1
    return mapclean.loop_signed_areas(res.segments_m, res.loop_ids, n)


def _left_side_free(seg: np.ndarray, inside) -> np.ndarray:
    """For each vector: is the point just left of its middle inside the free region?"""
    mid = 0.5 * (seg[:, 0:2] + seg[:, 2:4])
    d = seg[:, 2:4] - seg[:, 0:2]
    left = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.hypot(d[:, 0], d[:, 1])[:, None]
    return np.array([inside(p) for p in mid + 0.05 * left])


# -- outlines: nesting and winding ---------------------------------------------------------------
def test_room_outline_faces_inward_and_pillar_outward():
    room = _rect(0, 0, 10, 8, ccw=False)  # drawn clockwise: free space on the wrong side
    pillar = _rect(4, 4, 1, 1, ccw=True)  # drawn counter-clockwise: wrong too
    seg = np.vstack([room, pillar])
    res = mapclean.orient_outlines(seg, np.r_[[0] * 4, [1] * 4])
    area = _areas(res)
    assert area[0] == pytest.approx(80.0)  # room: counter-clockwise
    assert area[1] == pytest.approx(-1.0)  # pillar: clockwise
    assert res.report["rooms"] == 1 and res.report["obstacles"] == 1
    assert res.report["flipped_outlines"] == 2 and res.report["flipped_vectors"] == 8


def test_correct_outlines_are_left_alone():
    seg = np.vstack([_rect(0, 0, 10, 8), _rect(4, 4, 1, 1, ccw=False)])
    res = mapclean.orient_outlines(seg, np.r_[[0] * 4, [1] * 4])
    np.testing.assert_array_equal(res.segments_m, seg)
    assert res.report["flipped_vectors"] == 0


def test_furniture_in_a_room_of_lines_faces_outward():
    walls = _rect(0, 0, 10, 8)  # open lines, not an outline
    desk = _rect(3, 3, 1.6, 0.8, ccw=True)
    seg = np.vstack([walls, desk])
    res = mapclean.orient_outlines(seg, np.r_[[-1] * 4, [0] * 4])
    assert _areas(res)[0] < 0
    np.testing.assert_array_equal(res.segments_m[:4], walls)  # lines stay as drawn


def test_rooms_side_by_side_each_with_furniture():
    parts, loops = [], []
    for k, (i, j) in enumerate((i, j) for i in range(3) for j in range(3)):  # a 3 x 3 block of offices
        parts += [_rect(11 * i, 9 * j, 10, 8, ccw=False), _rect(11 * i + 2, 9 * j + 2, 1.6, 0.8, ccw=True)]
        loops += [2 * k] * 4 + [2 * k + 1] * 4
    res = mapclean.orient_outlines(np.vstack(parts), np.array(loops))
    area = _areas(res)
    assert (area[0::2] > 0).all() and (area[1::2] < 0).all()  # every room inward, every desk outward
    assert res.report["rooms"] == 9 and res.report["obstacles"] == 9


def test_two_empty_rooms_next_to_each_other_are_rooms():
    seg = np.vstack([_rect(0, 0, 5, 4, ccw=False), _rect(5.2, 0, 5, 4, ccw=False)])
    res = mapclean.orient_outlines(seg, np.repeat([0, 1], 4))
    assert (_areas(res) > 0).all()


def test_lone_outline_is_a_room():
    res = mapclean.orient_outlines(_rect(0, 0, 3, 2, ccw=False), np.zeros(4, int))
    assert _areas(res)[0] > 0


def test_nesting_alternates_room_obstacle_room():
    # a room, a solid block in it, a hole (courtyard) in the block, a column in the courtyard
    seg = np.vstack([_rect(0, 0, 20, 20), _rect(4, 4, 12, 12), _rect(7, 7, 6, 6), _rect(9, 9, 2, 2)])
    res = mapclean.orient_outlines(seg, np.repeat(np.arange(4), 4))
    assert np.sign(_areas(res)).tolist() == [1, -1, 1, -1]


def test_outline_winding_with_many_vertices_and_loop_ids_not_contiguous():
    t = np.linspace(0, 2 * np.pi, 13)[:-1]
    circle = np.stack([5 + np.cos(t), 5 + np.sin(t)], axis=1)
    seg = np.vstack([_rect(0, 0, 10, 10, ccw=False), _loop(circle)])
    res = mapclean.orient_outlines(seg, np.r_[[7] * 4, [3] * 12])
    area = _areas(res)  # compact ids: 3 -> 0 (circle), 7 -> 1 (room)
    assert area[1] > 0 and area[0] < 0


# -- seeds ---------------------------------------------------------------------------------------
def test_seed_turns_every_wall_of_its_room_to_face_it():
    walls = mapclean.reverse_segments(_rect(0, 0, 10, 8))  # all facing out
    other = _rect(20, 0, 4, 4)[:, [2, 3, 0, 1]]  # another room, no seed in it: untouched
    res = mapclean.orient_from_seeds(np.vstack([walls, other]), [[5, 2]])
    np.testing.assert_array_equal(res.segments_m[:4], _rect(0, 0, 10, 8))
    np.testing.assert_array_equal(res.segments_m[4:], other)
    assert res.report["flipped_vectors"] == 4 and res.report["unreached"] == 4


def test_seed_outside_a_pillar_turns_the_pillar_outward_as_a_whole():
    walls = _rect(0, 0, 10, 8)
    pillar = _rect(4, 4, 1, 1, ccw=True)
    pillar[0] = pillar[0, [2, 3, 0, 1]]  # one edge drawn the other way: the outline still turns as one
    seg = np.vstack([walls, pillar])
    loops = np.r_[[-1] * 4, [0] * 4]
    res = mapclean.orient_from_seeds(seg, [[2, 2]], loop_ids=loops)
    inside = lambda p: (0 < p[0] < 10 and 0 < p[1] < 8) and not (4 <= p[0] <= 5 and 4 <= p[1] <= 5)  # noqa: E731
    assert _left_side_free(res.segments_m, inside)[:4].all()
    assert res.report["flipped_outlines"] == 1


def test_thin_wall_seen_from_both_sides_gets_a_twin():
    walls = _rect(0, 0, 10, 8)
    thin = np.array([[3.0, 1.0, 3.0, 6.0]])
    seg = np.vstack([walls, thin])
    res = mapclean.orient_from_seeds(seg, [[5, 4]], both_sides=True)
    assert res.report["two_sided"] == 1 and res.report["twins_added"] == 1
    assert res.segments_m.shape == (6, 4)
    np.testing.assert_array_equal(res.segments_m[5], res.segments_m[4, [2, 3, 0, 1]])
    without = mapclean.orient_from_seeds(seg, [[5, 4]])
    assert without.segments_m.shape == (5, 4) and without.report["two_sided"] == 1


def test_seed_on_a_wall_is_moved_to_free_space_or_refused():
    walls = _rect(0, 0, 10, 8)[:, [2, 3, 0, 1]]
    res = mapclean.orient_from_seeds(walls, [[0.01, 4.0]])  # 1 cm from the west wall, inside its cell
    assert res.report["flipped_vectors"] == 4
    res = mapclean.orient_from_seeds(walls, [[-0.01, 4.0]])  # 1 cm outside: the walls face outward
    np.testing.assert_array_equal(res.segments_m, walls)
    with pytest.raises(MapError, match="lies on a wall"):
        mapclean.orient_from_seeds(walls, [[0.0, 4.0]])
    with pytest.raises(MapError, match="must be finite"):
        mapclean.orient_from_seeds(walls, [[np.nan, 1.0]])


# -- clean-up ------------------------------------------------------------------------------------
def test_clean_drops_zero_length_and_duplicates_and_merges_a_chain():
    seg = np.array(
        [
            [0, 0, 1, 0],
            [1, 0, 2, 0],  # chain 0 -> 2 on one line
            [3, 3, 3, 3],  # zero length
            [0, 0, 1, 0],  # duplicate of the first
            [5, 5, 6, 5],
            [5.5, 5, 7, 5],  # overlaps the previous one
        ],
        float,
    )
    res = mapclean.clean_segments(seg)
    rows = {tuple(np.round(r, 9)) for r in res.segments_m.tolist()}
    assert rows == {(0, 0, 2, 0), (5, 5, 7, 5)}
    r = res.report
    assert (r.zero_length, r.duplicates, r.merged_removed, r.output_vectors) == (1, 1, 2, 2)


def test_merge_keeps_junctions_opposite_directions_and_layers_apart():
    seg = np.array(
        [
            [0, 0, 1, 0],
            [1, 0, 2, 0],
            [1, 0, 1, 1],  # a T-junction at (1, 0): no merge there
            [0, 2, 1, 2],
            [2, 2, 1, 2],  # the opposite direction: another face
            [0, 4, 1, 4],
            [1, 4, 2, 4],  # the same line on another layer
        ],
        float,
    )
    ids = np.array([0, 0, 0, 0, 0, 0, 1])
    res = mapclean.clean_segments(seg, ids)
    assert res.report.merged_removed == 0 and res.report.output_vectors == 7


def test_merge_leaves_a_gently_curving_chain_alone():
    t = np.linspace(0, 0.2, 21)  # chords of a 100 m radius arc, 0.57 deg apart
    pts = np.stack([100 * np.sin(t), 100 - 100 * np.cos(t)], axis=1)
    seg = np.hstack([pts[:-1], pts[1:]])
    res = mapclean.clean_segments(seg)
    dev = 100 * (1 - np.cos(0.1))  # sagitta of one chord over the whole arc: 0.5 m
    assert dev > 0.1
    assert res.report.output_vectors == 20  # angle tolerance 0.5 deg: nothing merged


def test_split_at_intersections_and_clean_is_idempotent():
    seg = np.array([[0, 0, 4, 0], [2, -1, 2, 1], [3, 0, 3, 2]], float)  # a cross and a T
    res = mapclean.clean_segments(seg, params=mapclean.CleanParams(split_intersections=True))
    assert res.report.split_added == 3
    lengths = np.hypot(*(res.segments_m[:, 2:] - res.segments_m[:, :2]).T)
    assert lengths.sum() == pytest.approx(4 + 2 + 2)
    again = mapclean.clean_segments(res.segments_m, res.layer_ids)  # merge must not undo the splits
    assert again.report.output_vectors == res.report.output_vectors
    assert again.report.merged_removed == 0


def test_clean_refuses_non_finite_and_bad_parameters():
    with pytest.raises(MapError, match="non-finite"):
        mapclean.clean_segments(np.array([[0, 0, np.inf, 1.0]]))
    with pytest.raises(ParameterError):
        mapclean.CleanParams(dist_tol_m=0.0)
    with pytest.raises(MapError, match="shape"):
        mapclean.clean_segments(np.zeros((3, 3)))


@settings(max_examples=40, deadline=None)
@given(
    st.floats(0.0, 2 * math.pi),
    st.lists(st.floats(0.05, 3.0), min_size=2, max_size=8),
    st.floats(-50, 50),
    st.floats(-50, 50),
)
def test_collinear_pieces_merge_into_one_vector_of_the_same_span(angle, pieces, x0, y0):
    u = np.array([math.cos(angle), math.sin(angle)])
    s = np.concatenate([[0.0], np.cumsum(pieces)])
    pts = np.array([x0, y0]) + s[:, None] * u
    seg = np.hstack([pts[:-1], pts[1:]])
    res = mapclean.clean_segments(seg)
    assert res.segments_m.shape == (1, 4)
    np.testing.assert_allclose(res.segments_m[0], [*pts[0], *pts[-1]], atol=1e-9)


# -- candidate pairs and the grid index (brute force as the reference) ---------------------------
def _random_segments(rng, m, extent=100.0, max_len=8.0) -> np.ndarray:
    p = rng.uniform(0, extent, (m, 2))
    a = rng.uniform(0, 2 * np.pi, m)
    length = rng.uniform(0.05, max_len, m) ** 1.0
    return np.hstack([p, p + length[:, None] * np.stack([np.cos(a), np.sin(a)], axis=1)])


def _segment_distances(seg: np.ndarray) -> np.ndarray:
    """(M, M) distance between every two segments, brute force: 0 when they cross, else the
    smallest end-point-to-segment distance."""

    def point_seg(p, a, b):  # p (M, 1, 2) against segments a-b (1, M, 2)
        d = b - a
        t = np.clip(np.sum((p - a) * d, axis=-1) / np.maximum(np.sum(d * d, axis=-1), 1e-300), 0, 1)
        return np.linalg.norm(a + t[..., None] * d - p, axis=-1)

    a, b = seg[None, :, 0:2], seg[None, :, 2:4]
    d = np.minimum.reduce(
        [point_seg(seg[:, None, 0:2], a, b), point_seg(seg[:, None, 2:4], a, b)]
    )  # end points of row i to segment j
    d = np.minimum(d, d.T)
    r = seg[:, None, 2:4] - seg[:, None, 0:2]
    s = seg[None, :, 2:4] - seg[None, :, 0:2]
    q = seg[None, :, 0:2] - seg[:, None, 0:2]
    den = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (q[..., 0] * s[..., 1] - q[..., 1] * s[..., 0]) / den
        w = (q[..., 0] * r[..., 1] - q[..., 1] * r[..., 0]) / den
    cross = (den != 0) & (t >= 0) & (t <= 1) & (w >= 0) & (w <= 1)
    return np.where(cross, 0.0, d)


@pytest.mark.parametrize("tol", [0.05, 1.0])
def test_candidate_pairs_equal_brute_force(tol):
    rng = np.random.default_rng(3)
    seg = _random_segments(rng, 600, extent=60.0)
    seg = np.vstack([seg, [[0, 0, 60, 60], [0, 60, 60, 0], [0, 30, 60, 30.5]]])  # long lines across everything
    got = mapclean.candidate_pairs(seg, tol)
    assert np.array_equal(got, np.unique(got, axis=0))  # sorted, each pair once
    i, j = np.nonzero(np.triu(_segment_distances(seg) <= tol, 1))
    assert {tuple(p) for p in got.tolist()} == set(zip(i.tolist(), j.tolist()))


def test_candidate_pairs_of_long_lines_over_many_short_ones_stay_few():
    """Issue 13, item 6: 300 long diagonals over short lines made k(k-1)/2 pairs in every grid cell
    (313 million at this size): only the pairs that really touch are made now."""
    rng = np.random.default_rng(5)
    short = _random_segments(rng, 20_000, extent=300.0, max_len=0.8)
    diag = np.column_stack([np.zeros(300), rng.uniform(0, 300, 300), np.full(300, 300.0), rng.uniform(0, 300, 300)])
    seg = np.vstack([short, diag])
    pairs = mapclean.candidate_pairs(seg, 0.02)
    # pairs are the true near pairs: every one within the tolerance, a few per long line
    sub = pairs[(pairs[:, 1] >= 20_000) & (pairs[:, 0] < 20_000)]
    assert 0 < sub.shape[0] < 300 * 300
    for i, j in sub[:: max(1, sub.shape[0] // 200)].tolist():
        assert _segment_distances(seg[[i, j]])[0, 1] <= 0.02
    assert pairs.shape[0] < 20 * seg.shape[0]
    with pytest.raises(MapError, match="pairs of crossing or touching vectors"):
        mapclean.candidate_pairs(seg, 0.02, max_pairs=100)


def test_grid_index_queries_equal_brute_force():
    rng = np.random.default_rng(7)
    seg = _random_segments(rng, 5000, extent=300.0)
    index = build_grid_index(seg[:, :2], seg[:, 2:])
    lo = np.minimum(seg[:, :2], seg[:, 2:])
    hi = np.maximum(seg[:, :2], seg[:, 2:])
    for _ in range(50):
        c = rng.uniform(-20, 320, 2)
        half = rng.uniform(0.1, 15.0, 2)
        box = np.r_[c - half, c + half]
        want = np.flatnonzero((hi[:, 0] >= box[0]) & (lo[:, 0] <= box[2]) & (hi[:, 1] >= box[1]) & (lo[:, 1] <= box[3]))
        np.testing.assert_array_equal(index.query_box(box), want)


def test_pieces_merged_on_two_layers_into_the_same_vector_are_deduplicated():
    seg = np.array([[0, 0, 1, 0], [1, 0, 2, 0], [0, 0, 0.5, 0], [0.5, 0, 2, 0]], float)
    res = mapclean.clean_segments(seg, np.array([0, 0, 1, 1]))
    assert res.segments_m.shape == (1, 4) and res.report.duplicates == 1
