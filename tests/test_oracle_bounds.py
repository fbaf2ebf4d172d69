"""The GT-labelled decisions of benchmarks/oracle_bounds.py (the upper bounds reported in RESULTS §5)."""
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
