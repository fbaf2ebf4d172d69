"""The GT-labelled decisions of benchmarks/oracle_bounds.py (the upper bounds reported in docs/RESULTS.md)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from s23dr.metric import hss
from s23dr.sample import Wireframe

_spec = importlib.util.spec_from_file_location(
    "oracle_bounds", Path(__file__).resolve().parents[1] / "benchmarks" / "oracle_bounds.py")
oracle_bounds = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(oracle_bounds)

# a gable roof: 6 vertices, 7 edges
GT = Wireframe(
    np.array([[0, 0, 3], [8, 0, 3], [8, 6, 3], [0, 6, 3], [0, 3, 5], [8, 3, 5]], dtype=float),
    np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [0, 4], [1, 5]]),
)


def test_edge_mask_keeps_exactly_the_gt_edges_between_matched_vertices():
    rng = np.random.default_rng(0)
    xyz = np.vstack([GT.vertices + rng.normal(0, 0.05, GT.vertices.shape), [[20.0, 20.0, 3.0]]])  # + a false vertex
    match = oracle_bounds.gt_matches(xyz, GT, 0.5)
    assert match.tolist() == [0, 1, 2, 3, 4, 5, -1]
    pairs = np.array([[1, 0], [4, 5], [0, 2], [6, 1], [5, 1], [3, 3]])
    assert oracle_bounds.gt_edge_mask(pairs, match, GT).tolist() == [True, True, False, False, True, False]


def test_stage1_bound_picks_the_nearest_candidate_per_gt_vertex():
    rng = np.random.default_rng(1)
    near = GT.vertices + rng.normal(0, 0.03, GT.vertices.shape)
    worse = GT.vertices + np.array([0.3, 0.0, 0.0])  # a second, farther candidate of every vertex
    cands = np.vstack([worse, [[30.0, 0.0, 0.0]], near])
    wf = oracle_bounds.stage1_bound(cands, GT, 0.5)
    assert len(wf.vertices) == len(GT.vertices) and len(wf.edges) == len(GT.edges)
    assert _nearest_distance(wf.vertices, near).max() < 1e-12  # the near candidates, not the worse ones
    r = hss(wf.vertices, wf.edges, GT.vertices, GT.edges)
    assert r.f1 == 1.0 and r.iou > 0.9


def test_stage1_bound_without_matches_is_the_empty_solution():
    wf = oracle_bounds.stage1_bound(np.array([[50.0, 50.0, 50.0]]), GT, 0.5)
    assert wf.is_empty


def _nearest_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each row of ``a`` to the nearest row of ``b``."""
    return np.linalg.norm(a[:, None] - b[None], axis=2).min(axis=1)


def test_snap_to_gt_moves_only_the_vertices_within_the_radius_and_keeps_the_edges():
    xyz = np.vstack([GT.vertices[:3] + np.array([0.7, 0.0, 0.0]), [[8.0, 3.0, 7.0], [30.0, 0.0, 0.0]]])
    wf = oracle_bounds.snap_to_gt(Wireframe(xyz, np.array([[0, 1], [1, 2], [3, 4]])), GT, 1.0)
    assert np.array_equal(wf.vertices[:3], GT.vertices[:3])  # 0.7 m off: moved onto their GT vertices
    assert np.array_equal(wf.vertices[3:], xyz[3:])  # 2 m and 22 m off: left where they were
    assert wf.edges.tolist() == [[0, 1], [1, 2], [3, 4]]


def test_snap_to_gt_with_a_mask_moves_only_the_masked_vertices():
    xyz = GT.vertices[:3] + np.array([0.3, 0.0, 0.0])
    wf = oracle_bounds.snap_to_gt(Wireframe(xyz, np.array([[0, 1], [1, 2]])), GT, 1.0, np.array([True, False, True]))
    assert np.array_equal(wf.vertices[[0, 2]], GT.vertices[[0, 2]])
    assert np.array_equal(wf.vertices[1], xyz[1])  # within the radius, but not in the mask


def test_vertex_views_are_the_most_views_among_each_merged_vertex_candidates():
    views = np.array([0, 3, 2, 0, 1])
    group = np.array([0, 0, 1, 2, 1])  # candidates 0 and 1 merged into vertex 0, 2 and 4 into vertex 1
    assert oracle_bounds.vertex_views(views, group, 3).tolist() == [3, 2, 0]


def test_the_placement_rows_split_the_views_without_overlap():
    for v in range(12):
        assert sum(lo <= v < hi for _, lo, hi in oracle_bounds.VIEW_CLASSES) == 1


def _result(data: str, entry_hss: float) -> dict:
    """A ``measure``-shaped result: two scenes per row, the entry's rows at ``entry_hss``."""
    scores = {k: [[entry_hss, 0.8, 0.5], [entry_hss, 0.8, 0.5]] for k in oracle_bounds.ROWS}
    scores["baseline"] = [[0.3, 0.5, 0.2], [0.1, 0.5, 0.2]]
    return {"data": data, "method": "m", "radius": 0.5, "snap": 1.0, "scores": scores,
            "placement_distances": {c[0]: [0.1, 0.3, 1.5] for c in oracle_bounds.VIEW_CLASSES},
            "distances": [0.1, 0.3, 0.6, 1.5]}


def test_report_reads_the_rows_and_the_placement_distances(tmp_path):
    text = oracle_bounds.report(_result("val", 0.6))
    assert "val: 2 scenes" in text
    assert "entry (no fallback)            HSS 0.6000" in text and "x baseline 3.00" in text  # 0.6 / mean(0.3, 0.1)
    assert "(3 vertices; those within 1 m: median 0.200 m)" in text  # 1.5 m is past the snap radius
    assert "0-0.25 0.250, 0.25-0.5 0.250, 0.5-0.75 0.250" in text


def test_figure_of_two_sources_from_their_json(tmp_path):
    import json

    path = tmp_path / "b.json"
    path.write_text(json.dumps([_result("a", 0.6), _result("b", 0.5)]))
    out = tmp_path / "b.png"
    oracle_bounds.figure(json.loads(path.read_text()), out)
    assert out.stat().st_size > 10_000
