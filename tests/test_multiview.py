"""Multi-view refinement: triangulating vertices from Gestalt dots, and candidates from dots alone."""
from __future__ import annotations

import numpy as np
import pytest

from s23dr.colors import GESTALT
from s23dr.geometry import Camera, look_at
from s23dr.pointnet.multiview import MultiViewConfig, dot_candidates, dot_view_counts, scene_dots, triangulate
from s23dr.sample import Points, Scene, View

TRUE = np.array([[1.0, 2.0, 5.0], [-2.0, 1.5, 4.0]])  # two roof vertices, world metres, up = +z
SIZE = (512, 384)


def _scene(dots_per_view: list[np.ndarray], n_views: int = 4, points: np.ndarray | None = None) -> Scene:
    """Cameras on a 20 m circle looking at the origin; view ``i`` has apex dots (r = 3 px) at ``dots_per_view[i]``."""
    w, h = SIZE
    K = np.array([[480.0, 0, w / 2], [0, 480.0, h / 2], [0, 0, 1]])
    views = []
    for i in range(n_views):
        a = 2 * np.pi * i / n_views
        R, t = look_at(np.array([20 * np.cos(a), 20 * np.sin(a), 2.0]), np.array([0.0, 0.0, 3.0]),
                       np.array([0.0, 0.0, 1.0]))
        cam = Camera(K, R, t, w, h)
        g = np.zeros((h, w, 3), np.uint8)
        g[:] = GESTALT["unclassified"]
        for p in dots_per_view[i] if i < len(dots_per_view) else []:
            uv, _ = cam.project(np.asarray(p, dtype=np.float64)[None])
            x, y = np.floor(uv[0]).astype(int)
            g[y - 3 : y + 4, x - 3 : x + 4] = GESTALT["apex"]
        views.append(View(f"v{i}", g, g.copy(), np.zeros((h, w), np.float32), cam, cam, np.zeros(0, np.int64)))
    pts = np.zeros((1, 3)) if points is None else points
    n = len(pts)
    return Scene("toy", views, Points(pts, np.zeros((n, 3), np.uint8), np.arange(n), np.ones(n)),
                 np.array([0.0, 0.0, 1.0]), "2025")


def test_triangulation_recovers_a_vertex_seen_in_several_views():
    scene = _scene([TRUE] * 4)
    x0 = TRUE + np.array([[0.3, -0.25, 0.2], [-0.2, 0.3, -0.3]])
    x, n_used = triangulate(scene, x0)
    assert (n_used == 4).all()
    assert np.linalg.norm(x - TRUE, axis=1).max() < 0.05  # from ~0.4 m off
    assert np.linalg.norm(x0 - TRUE, axis=1).min() > 0.35


def test_a_vertex_seen_once_keeps_its_estimate():
    scene = _scene([TRUE[:1], TRUE[:1], TRUE[1:], []])  # vertex 1 is a dot in view 2 only
    x0 = TRUE + 0.3
    x, n_used = triangulate(scene, x0)
    assert n_used[0] == 2 and n_used[1] == 0
    assert np.allclose(x[1], x0[1])
    assert np.linalg.norm(x[0] - TRUE[0]) < 0.1


def test_a_far_dot_is_not_matched_and_a_wrong_near_one_is_gated():
    wrong = TRUE[0] + np.array([0.0, 0.0, 0.7])  # a dot 0.7 m above the vertex, in view 3 only
    scene = _scene([TRUE[:1], TRUE[:1], TRUE[:1], wrong[None]])
    x, n_used = triangulate(scene, TRUE[:1] + 0.2)
    assert n_used[0] == 3  # view 3's dot lies within match_m of the estimate but not of the rays' point
    assert np.linalg.norm(x[0] - TRUE[0]) < 0.05
    x, n_used = triangulate(scene, TRUE[:1] + 0.2, MultiViewConfig(match_m=0.1))
    assert n_used[0] == 0  # nothing matched within 0.1 m: the estimate is kept


def test_one_wrong_dot_costs_the_vertex_unless_the_worst_goes_first():
    # the vertex's own dot is missing in view 0 (hidden there) and a neighbour's dot 0.86 m away lies within
    # match_m of the estimate: rejecting every match beyond the gate at once loses the two right ones with it
    wrong = TRUE[0] + np.array([0.0, -0.5, -0.7])
    scene = _scene([[wrong], TRUE[:1], TRUE[:1]], n_views=3)
    x0 = TRUE[:1] + np.array([[-0.4, -0.2, -0.2]])
    x, n_used = triangulate(scene, x0, MultiViewConfig(rejection="worst"))
    assert n_used[0] == 2 and np.linalg.norm(x[0] - TRUE[0]) < 0.05
    x, n_used = triangulate(scene, x0)
    assert n_used[0] == 0 and np.allclose(x, x0)  # untriangulated: kept only at the higher probability
    # the neighbour's estimate, kept, owns its dot: the vertex keeps its two right views
    x, n_used = triangulate(scene, np.vstack([x0, wrong[None]]), MultiViewConfig(ownership=0.5))
    assert n_used[0] == 2 and np.linalg.norm(x[0] - TRUE[0]) < 0.05
    x, n_used = triangulate(scene, np.vstack([x0, wrong[None]]), MultiViewConfig(ownership=0.5),
                            owners=np.array([True, False]))
    assert n_used[0] == 0  # an estimate that is not kept owns nothing
    with pytest.raises(ValueError):
        triangulate(scene, x0, MultiViewConfig(rejection="median"))


def test_a_hidden_vertex_does_not_take_its_neighbours_dots():
    # vertex 0 is hidden in views 0 and 2, where only its neighbour's dot (2.4 m away) is drawn; that dot lies
    # within match_m of vertex 0's estimate there, and two such wrong rays agree with each other well enough to
    # pass the gate: without ownership the vertex is placed 0.67 m off (beyond the metric's 0.5 m)
    a, b = TRUE[0], TRUE[0] + np.array([2.14, -0.9, -0.42])
    scene = _scene([[b], [a, b], [b], [a, b]], n_views=4)
    x0 = np.array([a + [0.2, 0.03, 0.0], b + [-0.14, 0.12, 0.06]])
    x, n_used = triangulate(scene, x0, MultiViewConfig(ownership=0.0))
    assert n_used[0] == 3 and np.linalg.norm(x[0] - a) > 0.5
    x, n_used = triangulate(scene, x0, MultiViewConfig(ownership=1.5))
    assert n_used.tolist() == [2, 4] and np.linalg.norm(x - np.array([a, b]), axis=1).max() < 0.05
    # duplicates of one vertex (estimates within the radius) still share its dots
    x, n_used = triangulate(scene, np.array([b + [0.2, 0.0, 0.0], b - [0.2, 0.0, 0.0]]), MultiViewConfig(ownership=1.5))
    assert n_used.tolist() == [4, 4] and np.linalg.norm(x - b, axis=1).max() < 0.05


def test_no_dots_or_no_vertices():
    scene = _scene([[]] * 4)
    x, n_used = triangulate(scene, TRUE)
    assert np.array_equal(x, TRUE) and not n_used.any()
    x, n_used = triangulate(scene, np.zeros((0, 3)))
    assert x.shape == (0, 3) and len(n_used) == 0


def test_dot_candidates_find_vertices_without_points_and_respect_clearance():
    near = TRUE + np.array([1.0, 0.0, 0.0])  # COLMAP points 1 m away from both vertices
    scene = _scene([TRUE] * 4, points=near)
    cands = dot_candidates(scene, np.zeros((0, 3)))
    assert len(cands) == 2 and (cands.n_views == 4).all() and cands.from_depth.all()
    assert (cands.sizes() == 0).all() and cands.class_votes[:, 0].tolist() == [4, 4]  # apex dots
    d = np.linalg.norm(cands.centers[:, None] - TRUE[None], axis=2).min(axis=1)
    assert d.max() < 0.05
    cands = dot_candidates(scene, TRUE[:1] + 0.3)  # a Stage-1 candidate already near vertex 0
    assert len(cands) == 1 and np.linalg.norm(cands.centers[0] - TRUE[1]) < 0.05
    far = _scene([TRUE] * 4, points=TRUE + 10.0)  # no COLMAP point within max_cloud_distance
    assert len(dot_candidates(far, np.zeros((0, 3)))) == 0
    assert len(dot_candidates(scene, np.zeros((0, 3)), MultiViewConfig(min_support=5))) == 0


def test_dots_carry_view_class_and_unknown_depth():
    scene = _scene([TRUE, TRUE[:1]], n_views=2)
    dots = scene_dots(scene)
    assert np.bincount(dots.view).tolist() == [2, 1]
    assert (dots.cls == 0).all() and (dots.depth == 0).all()  # depth maps are all invalid here


def test_triangulation_improves_noisy_vertices_on_synthetic_scenes(synth_row):
    """GT vertices moved 0.3 m (per axis) come back closer on generated scenes, where at least two views see them."""
    rng = np.random.default_rng(0)
    before, after, used = [], [], 0
    for seed in range(3):
        scene = Scene.from_row(synth_row(seed, "2025", (512, 384)))
        gt = scene.gt.vertices
        x0 = gt + rng.normal(0.0, 0.3, gt.shape)
        x, n_used = triangulate(scene, x0)
        ok = n_used > 0
        used += int(ok.sum())
        before += list(np.linalg.norm(x0 - gt, axis=1)[ok])
        after += list(np.linalg.norm(x - gt, axis=1)[ok])
    assert used >= 20
    assert np.median(after) < 0.6 * np.median(before)  # measured 0.45 -> 0.19 m, (np.median(before), np.median(after))


def test_pipeline_and_training_data_triangulate_the_same_vertices(tmp_path):
    """``PipelineConfig.multiview`` triangulates the refined candidates; ``dataset_gen`` pairs up exactly those."""
    from dataclasses import replace

    from rowfactory import tiny_row
    from s23dr.training.config import get_preset
    from s23dr.training.dataset_gen import GenConfig, training_vertices
    from s23dr.pointnet.models import build_model
    from s23dr.pointnet.patches import SceneContext
    from s23dr.pointnet.predict import PipelineConfig, PointNetPipeline
    from s23dr.pointnet.weights import save_model

    scene = Scene.from_row(tiny_row("2025", n_views=4, size=(160, 120), n_points=1500))
    save_model(build_model("vertex", get_preset("tiny").vertex), tmp_path / "v")
    plain = PipelineConfig(vertex_weights=str(tmp_path / "v"), use_edge_classifier=False, device="cpu")
    mv = MultiViewConfig()
    s0 = PointNetPipeline(plain).score(scene)
    s1 = PointNetPipeline(replace(plain, multiview=mv)).score(scene)
    tri = triangulate(scene, s0.xyz, mv)
    np.testing.assert_allclose(s1.xyz, tri[0])
    np.testing.assert_array_equal(s1.views, tri[1])  # what the merge weighs
    assert not s0.views.any()
    np.testing.assert_allclose(s1.prob, s0.prob)
    assert not np.allclose(s1.xyz, s0.xyz)  # the tiny scene's dots move some vertices

    cfg = GenConfig(n_points=64, vertex_weights=str(tmp_path / "v"), vertex_threshold=0.0, multiview=mv)
    from s23dr.pointnet.stage1 import find_candidates

    verts = training_vertices(SceneContext(scene), find_candidates(scene, cfg.stage1), cfg,
                              np.random.default_rng(0))
    pipe = PointNetPipeline(replace(plain, multiview=mv))
    np.testing.assert_allclose(verts, pipe.assemble(pipe.score(scene), 0.0, 0.0).vertices, atol=1e-9)

    s2 = PointNetPipeline(replace(plain, multiview=replace(mv, candidates=True))).score(scene)
    assert len(s2.cands) >= len(s0.cands) and s2.cands.from_depth[len(s0.cands):].all()


def test_triangulated_vertices_win_the_merge_and_untriangulated_ones_need_more_confidence():
    """``merge_view_weight`` weighs a vertex by its triangulation views, ``untriangulated_threshold`` drops weak
    untriangulated ones; both off (the paper's merge by probability) by default, on in the fused entry."""
    from dataclasses import replace

    from s23dr.methods import get_method
    from s23dr.pointnet.predict import PipelineConfig, PointNetPipeline
    from s23dr.pointnet.variants import FUSED_MERGE

    xyz = np.array([[0.0, 0, 0], [0.7, 0, 0], [5.0, 0, 0]])
    prob = np.array([0.9, 0.6, 0.65])
    views = np.array([0, 4, 0])
    paper = PointNetPipeline(PipelineConfig())
    keep = paper.kept(prob, 0.5, views)
    assert keep.all() and len(paper.merged(xyz, prob, None, keep, views)) == 3  # 0.7 m apart: two vertices
    new = PointNetPipeline(PipelineConfig(merge_distance=0.8, merge_view_weight=2.0, untriangulated_threshold=0.7))
    keep = new.kept(prob, 0.5, views)
    assert keep.tolist() == [True, True, False]  # the lone untriangulated 0.65 goes
    merged = new.merged(xyz, prob, None, keep, views)
    w = 0.6 * 5.0**2  # the four-view vertex outweighs the more probable untriangulated one
    np.testing.assert_allclose(merged, [[0.7 * w / (w + 0.9), 0, 0]])
    same, group = new.merge_groups(xyz, prob, None, keep, views)
    assert np.array_equal(same, merged) and group.tolist() == [0, 0]  # both kept candidates in the one vertex
    by_prob = PointNetPipeline(replace(new.cfg, merge_view_weight=0.0)).merged(xyz, prob, None, keep, views)
    np.testing.assert_allclose(by_prob, [[0.7 * 0.6 / 1.5, 0, 0]])
    assert new.kept(prob, 0.5).all()  # no views known (a scored scene made elsewhere): the vertex threshold alone
    cfg = get_method("pointnet-fused-tuned").cfg
    assert {k: getattr(cfg, k) for k in FUSED_MERGE} == FUSED_MERGE


def test_dot_view_counts_counts_the_views_with_a_dot_near_the_projection():
    scene = _scene([TRUE[:1], TRUE[:1], TRUE, []])  # vertex 0 a dot in views 0-2, vertex 1 in view 2 only
    far = TRUE[0] + np.array([0.0, 0.0, 3.0])  # 3 m above vertex 0: ~70 px off in every view
    assert dot_view_counts(scene, np.vstack([TRUE, far]), gate_px=16.0).tolist() == [3, 1, 0]
    # the gate is at 1024 px width: 16 px there are 8 px in these 512-px views
    up = TRUE[0] + np.array([0.0, 0.0, 0.25])  # ~6 px above the dot's centre
    assert dot_view_counts(scene, up[None], gate_px=16.0).tolist() == [3]
    assert dot_view_counts(scene, up[None], gate_px=8.0).tolist() == [0]
