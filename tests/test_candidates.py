"""Stage 1: per-view clusters, dilation to five points, 0.5 m regrouping, overlap merging, recall."""
from __future__ import annotations

import functools

import numpy as np
import pytest

from rowfactory import tiny_row
from s23dr.colors import GESTALT
from s23dr.geometry import Camera
from s23dr.pointnet.stage1.clusters import (RECOMMENDED, CandidateConfig, Clusters, find_candidates, merge_clusters,
                                       merge_groups, regroup, view_clusters)
from s23dr.sample import Scene, View


@functools.lru_cache(maxsize=None)
def tiny_scene(variant: str = "2025") -> Scene:
    return Scene.from_row(tiny_row(variant, n_views=4, size=(160, 120), n_points=1500))


def _view(points_px: np.ndarray, blob: tuple[int, int], size=(100, 80), radius: int = 0) -> tuple[View, np.ndarray]:
    """A camera at the origin looking down +z, an apex blob at ``blob``, points at the given pixels (z = 10 m)."""
    w, h = size
    K = np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]])
    cam = Camera(K, np.eye(3), np.zeros(3), w, h)
    g = np.zeros((h, w, 3), np.uint8)
    g[:] = GESTALT["unclassified"]
    x, y = blob
    g[y - radius : y + radius + 1, x - radius : x + radius + 1] = GESTALT["apex"]
    px = np.asarray(points_px, dtype=np.float64) + 0.5
    xyz = np.column_stack([(px[:, 0] - w / 2) / 50 * 10, (px[:, 1] - h / 2) / 50 * 10, np.full(len(px), 10.0)])
    view = View("v", g, g.copy(), np.zeros((h, w), np.float32), cam, None, np.arange(len(px)))
    return view, xyz


def test_blob_with_enough_points_is_not_dilated():
    pts = [(50, 40)] * 6 + [(51, 40), (60, 40)]
    view, xyz = _view(np.array(pts), (50, 40), radius=1)
    members, _, cls = view_clusters(view, xyz, CandidateConfig())
    assert len(members) == 1 and cls == [0]
    assert sorted(members[0].tolist()) == list(range(7))  # the point 10 px away is not taken


def test_dilation_reaches_five_points_with_the_fewest_iterations():
    # chessboard distances 0, 2, 3, 3, 4, 6, 9 from a one-pixel blob at (50, 40)
    pts = np.array([(50, 40), (52, 41), (47, 40), (50, 43), (54, 44), (44, 40), (59, 40)])
    view, xyz = _view(pts, (50, 40))
    (members,), _, _ = view_clusters(view, xyz, CandidateConfig())
    assert sorted(members.tolist()) == [0, 1, 2, 3, 4]  # 4 dilations: exactly five points
    capped = CandidateConfig(max_dilation_iters=3)
    (members,), _, _ = view_clusters(view, xyz, capped)
    assert sorted(members.tolist()) == [0, 1, 2, 3]  # the cap stops the growth
    (members,), _, _ = view_clusters(view, xyz, CandidateConfig(min_points=7, max_dilation_iters=20))
    assert len(members) == 7


def test_blob_without_points_is_dropped():
    view, xyz = _view(np.array([(5, 5)]), (50, 40))
    members, _, _ = view_clusters(view, xyz, CandidateConfig(max_dilation_iters=10))
    assert members == []


def test_overlap_merging_toy():
    # A has 10 points; B shares 6 of its 10 (60 %) -> merge; C shares 4 of its 10 (40 %) -> separate
    a = np.arange(10)
    b = np.concatenate([np.arange(6), np.arange(100, 104)])
    c = np.concatenate([np.arange(200, 204), np.arange(300, 306)])
    d = np.concatenate([np.arange(300, 304), np.arange(400, 406)])  # C and D share 4 of 10
    cl = Clusters.from_lists([a, b, c, d], [0, 1, 0, 2], [0, 0, 1, 1])
    groups = merge_groups(cl, 500, 0.5)
    assert groups[0] == groups[1] and groups[2] != groups[3] and groups[0] != groups[2]
    # 60 % overlap merges, 40 % does not, also when measured on the smaller cluster
    small = Clusters.from_lists([np.arange(5), np.concatenate([np.arange(3), [50, 51]])], [0, 1], [0, 0])
    assert len(set(merge_groups(small, 100, 0.5))) == 1
    small = Clusters.from_lists([np.arange(5), np.concatenate([np.arange(2), [50, 51, 52]])], [0, 1], [0, 0])
    assert len(set(merge_groups(small, 100, 0.5))) == 2

    xyz = np.random.default_rng(0).normal(size=(500, 3))
    cands = merge_clusters(xyz, cl, 0.5, 3)
    assert len(cands) == 3
    k = groups[0]
    assert sorted(cands.get(k).tolist()) == sorted(set(a) | set(b))
    np.testing.assert_allclose(cands.centers[k], xyz[sorted(set(a) | set(b))].mean(axis=0))
    assert cands.class_votes[k].tolist() == [2, 0, 0] and cands.n_views[k] == 2


def test_regroup_takes_kept_points_within_radius():
    xyz = np.array([[0, 0, 0], [0.1, 0, 0], [0.3, 0, 0], [2.0, 0, 0], [0.2, 0.1, 0], [5, 5, 5]], dtype=float)
    cl = Clusters.from_lists([np.array([0, 1, 2]), np.array([3])], [0, 0], [0, 0])
    out = regroup(xyz, cl, 0.5)
    # centroid of cluster 0 is (0.133, 0, 0): points 0, 1, 2 are kept and within 0.5 m; 4 is no cluster's
    assert sorted(out.get(0).tolist()) == [0, 1, 2] and out.get(1).tolist() == [3]


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_tiny_scene_candidates_find_every_vertex(variant):
    scene = tiny_scene(variant)
    cands = find_candidates(scene)
    d = np.linalg.norm(cands.centers[:, None] - scene.gt.vertices[None], axis=2)
    assert (d.min(axis=0) <= 1.0).all()
    assert len(cands) <= 3 * len(scene.gt.vertices)
    assert (cands.sizes() >= 1).all() and (cands.n_views >= 1).all()
    assert cands.class_votes.sum() >= len(cands)


def test_all_points_mode_runs():
    scene = tiny_scene("2025")
    cands = find_candidates(scene, CandidateConfig(points="all"))
    d = np.linalg.norm(cands.centers[:, None] - scene.gt.vertices[None], axis=2)
    assert (d.min(axis=0) <= 1.0).mean() >= 0.8


#: pooled recall at 1 m (GT vertices with a candidate within 1 m / all) on synthetic 2025 seeds
#: 0-3 at 512x384. Measured: paper config 0.42, with the depth fallback 0.51 (generator of
#: 2026-12-14 20:15; earlier generator versions gave 0.72 / 0.81, and 0.79 / 0.85 on the 50-scene
#: synthetic val set: see the report). The generator is still changing, so the floors are loose.
SYNTH_FLOOR_1M = {"paper": 0.3, "recommended": 0.38}


def test_synthetic_candidate_recall(synth_row):
    hits = {"paper": 0, "recommended": 0}
    n_gt = 0
    for seed in range(4):
        scene = Scene.from_row(synth_row(seed, "2025", (512, 384)))
        n_gt += len(scene.gt.vertices)
        per = {}
        for name, cfg in (("paper", CandidateConfig()), ("recommended", RECOMMENDED)):
            cands = find_candidates(scene, cfg)
            assert cands.from_depth.any() <= cfg.depth_fallback
            d = np.linalg.norm(cands.centers[:, None] - scene.gt.vertices[None], axis=2).min(axis=0)
            per[name] = int((d <= 1.0).sum())
            hits[name] += per[name]
        assert per["recommended"] >= per["paper"]  # the fallback only adds candidates
    for name, floor in SYNTH_FLOOR_1M.items():
        assert hits[name] / n_gt >= floor, (hits, n_gt)


def test_depth_fallback_candidates_have_no_members():
    scene = tiny_scene("2025")
    cands = find_candidates(scene, RECOMMENDED)
    assert len(cands.from_depth) == len(cands)
    for k in np.flatnonzero(cands.from_depth):
        assert len(cands.get(k)) == 0 and cands.n_views[k] >= RECOMMENDED.lift_min_views
