"""vecloc map check: a map with 10 walls the building lacks and without 10 it has, against a simulated run."""

import numpy as np
import pytest

from vecloc.mapbuild import PoseLookup
from vecloc.mapcheck import LAYER_MISSING, LAYER_UNMAPPED, MapCheckParams, check_map
from vecloc.sim.simulate import SimConfig, simulate_run
from vecloc.sim.worlds import World
from vecloc.vmap import VectorMap, load_map, save_map


def _ring(vertices) -> np.ndarray:
    v = np.asarray(vertices, float)
    return np.hstack([v, np.roll(v, -1, axis=0)])


def _panels():
    """20 panels 0.8 m long along both sides of a 30 x 4 m corridor, facing it; even ones are real."""
    out = []
    for k in range(20):
        x = 1.0 + 1.4 * k
        if k % 2 == 0:
            out.append([x, 0.6, x + 0.8, 0.6])  # bottom side, free space above (+y) on the left
        else:
            out.append([x + 0.8, 3.4, x, 3.4])  # top side, free space below
    p = np.asarray(out)
    real = p[[k for k in range(20) if k % 4 in (0, 1)]]
    fake = p[[k for k in range(20) if k % 4 in (2, 3)]]
    return real, fake


@pytest.fixture(scope="module")
def scene():
    corridor = _ring([(0, 0), (30, 0), (30, 4), (0, 4)])
    # a room behind the corridor's top wall that no beam reaches: in the building and on the map
    hidden = _ring([(2, 6), (12, 6), (12, 9), (2, 9)])
    real, fake = _panels()
    building = VectorMap.from_segments(np.vstack([corridor, hidden, real]))
    plan = VectorMap.from_segments(np.vstack([corridor, hidden, fake]), layer_names=("A-WALL",))
    path = np.array([[0.8, 2.0], [29.2, 2.0]])
    run = simulate_run(World(building, np.zeros((0, 4)), path, "panels"), SimConfig(seed=4, odom_noise_frac=0.0))
    return plan, run, real, fake, len(corridor), len(hidden)


def _same(a, b, tol=0.1) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return np.abs(a - b).max() <= tol or np.abs(a - b[[2, 3, 0, 1]]).max() <= tol


def test_every_removed_and_added_wall_is_found_and_nothing_else(scene):
    plan, run, real, fake, n_corr, n_hidden = scene
    res = check_map(plan, run.scans[::2], PoseLookup(run.times_s, run.truth_xyt))
    # the 10 walls on the plan that the building does not have: missing, and only those
    missing = [m["segment_m"] for m in res.missing]
    assert len(missing) == 10
    assert all(any(_same(m, f) for m in missing) for f in fake)
    # the hidden room (out of sight) is never judged, so never reported
    hidden_ids = set(range(n_corr, n_corr + n_hidden))
    assert not hidden_ids & {m["index"] for m in res.missing}
    assert res.stats["map_vectors_out_of_sight"] >= n_hidden
    # the 10 walls the building has that the plan lacks: unmapped, with their views, and only those
    unmapped = res.unmapped
    assert all(any(_same(u["segment_m"], r, tol=0.08) for u in unmapped) for r in real)
    assert len(unmapped) == 10
    assert min(u["views"] for u in unmapped) >= 3


def test_the_suggestion_dxf_has_the_two_layers_in_map_coordinates(scene, tmp_path):
    plan, run, _, fake, *_ = scene
    res = check_map(plan, run.scans[::4], PoseLookup(run.times_s, run.truth_xyt))
    vm = res.to_vector_map()
    save_map(vm, tmp_path / "check.dxf")
    back = load_map(tmp_path / "check.dxf", layers=[LAYER_MISSING, LAYER_UNMAPPED])
    assert set(back.layer_names) == {LAYER_MISSING, LAYER_UNMAPPED}
    names = np.asarray(back.layer_names)[back.layer_ids]
    assert (names == LAYER_MISSING).sum() == len(res.missing)
    assert (names == LAYER_UNMAPPED).sum() == len(res.unmapped)
    for f in fake:
        assert any(_same(s, f) for s, n in zip(back.segments, names) if n == LAYER_MISSING)


def test_a_map_that_matches_the_building_has_no_findings(scene):
    _, run, *_ = scene
    res = check_map(run.map, run.scans[::4], PoseLookup(run.times_s, run.truth_xyt))
    assert res.missing == [] and res.unmapped == []
    strict = check_map(run.map, run.scans[::4], PoseLookup(run.times_s, run.truth_xyt), MapCheckParams(hit_tol_m=0.005))
    assert strict.stats["map_vectors_judged"] == res.stats["map_vectors_judged"]
