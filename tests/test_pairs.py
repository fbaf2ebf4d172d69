"""Pair proposals (Gestalt/point support, collinear suppression, degree cap), pair labels, balanced
sampling, proposal recall, training-shard generation and the inference pipeline end to end."""
from __future__ import annotations

import functools
from dataclasses import replace

import cv2
import numpy as np
import pytest

from rowfactory import tiny_row
from s23dr.colors import GESTALT
from s23dr.geometry import Camera
from s23dr.pointnet.pairs import (PairConfig, collinear_redundant, _degree_cap, balanced_indices, gestalt_support,
                                  match_vertices, pair_labels, proposal_recall, propose_pairs)
from s23dr.pointnet.stage1.clusters import find_candidates
from s23dr.pointnet.patches import SceneContext
from s23dr.sample import Points, Scene, View, Wireframe


@functools.lru_cache(maxsize=None)
def tiny_scene(variant: str = "2025") -> Scene:
    return Scene.from_row(tiny_row(variant, n_views=4, size=(160, 120), n_points=1500))


def _line_scene() -> tuple[Scene, np.ndarray]:
    """One 200x160 view looking down +z at three vertices; only 0-1 is painted as a ridge."""
    w, h = 200, 160
    K = np.array([[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]])
    cam = Camera(K, np.eye(3), np.zeros(3), w, h)
    verts = np.array([[-3.0, 0, 10], [3.0, 0, 10], [0.0, 3, 10]])
    uv, _ = cam.project(verts)
    g = np.zeros((h, w, 3), np.uint8)
    g[:] = GESTALT["roof"]
    p = np.round(uv).astype(int)
    cv2.line(g, tuple(p[0]), tuple(p[1]), GESTALT["ridge"], 2)
    pts = Points(np.array([[0.0, 0, 10]]), np.zeros((1, 3), np.uint8), np.array([1]), np.array([2]))
    view = View("v", g, g.copy(), np.zeros((h, w), np.float32), cam, None, np.array([0]))
    scene = Scene("toy", [view], pts, np.array([0.0, -1, 0]), "2025", None)
    return scene, verts


def test_gestalt_support_toy():
    scene, verts = _line_scene()
    ctx = SceneContext(scene)
    pairs = np.array([[0, 1], [0, 2], [1, 2]])
    frac, cover, hits = gestalt_support(ctx, verts, pairs, PairConfig())
    assert frac[0, 0] == 1.0 and frac[1, 0] < 0.2 and frac[2, 0] < 0.2
    assert hits[0].argmax() == PairConfig().edge_classes.index("ridge")
    props = propose_pairs(ctx, verts, PairConfig(min_views=1))
    assert props.pairs.tolist() == [[0, 1]] and props.n_all == 3
    assert props.edge_class.tolist() == [6]  # HoHo id of "ridge"
    # a pair off the painted line by more than the tolerance gets no support
    shifted = verts + [0, 0.6, 0]  # 6 px off; the 2 px stroke dilated by 1 px (5 px at 1024) misses
    frac, _, _ = gestalt_support(ctx, shifted, pairs[:1], PairConfig())
    assert frac[0, 0] < 0.5


def test_collinear_and_degree_cap():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]])
    pairs = np.array([[0, 1], [1, 2], [0, 2], [0, 3]])
    red = collinear_redundant(v, pairs, 0.3)
    assert red.tolist() == [False, False, True, False]
    keep = _degree_cap(pairs, np.array([0.9, 0.8, 0.7, 0.6]), 4, max_degree=1)
    assert keep.tolist() == [0]  # (0,1) uses up both ends' single slot; (1,2), (0,2), (0,3) are refused


def test_labels_and_matching():
    gt = Wireframe(np.array([[0.0, 0, 0], [4, 0, 0], [4, 4, 0]]), [[0, 1], [1, 2]])
    pred = np.array([[0.1, 0, 0], [3.8, 0.1, 0], [4, 4.3, 0], [4.1, 0.1, 0], [9, 9, 9]])
    assert match_vertices(pred, gt.vertices, 0.5).tolist() == [0, 1, 2, 1, -1]
    h = match_vertices(pred, gt.vertices, 0.5, "hungarian")
    assert h[0] == 0 and h[2] == 2 and sorted(h[[1, 3]].tolist()) == [-1, 1] and h[4] == -1
    pairs = np.array([[0, 1], [1, 2], [0, 2], [0, 3], [1, 3], [2, 4]])
    lab, which = pair_labels(pred, pairs, gt)
    assert lab.tolist() == [True, True, False, True, False, False]
    assert which.tolist() == [0, 1, -1, 0, -1, -1]


def test_balanced_indices():
    labels = np.array([1, 0, 0, 0, 0, 1, 0, 0], bool)
    idx = balanced_indices(labels, np.random.default_rng(0))
    assert labels[idx].sum() == 2 and (~labels[idx]).sum() == 2
    assert len(balanced_indices(labels, np.random.default_rng(0), neg_per_pos=10)) == 8


def test_tiny_scene_proposals_keep_every_gt_edge():
    scene = tiny_scene()
    ctx = SceneContext(scene)
    props = propose_pairs(ctx, scene.gt.vertices)
    rec = proposal_recall(scene.gt.vertices, props, scene.gt)
    assert rec.n_matchable == len(scene.gt.edges) and rec.recall == 1.0
    assert len(props) < props.n_all


#: measured 1.0 on seeds 0-2 (generator of 2026-12-14 20:15) and 0.95 on the 50-scene synthetic
#: val sets (see the report); a regression guard
SYNTH_PROPOSAL_FLOOR = 0.8


def test_synthetic_proposal_recall(synth_row):
    pytest.importorskip("s23dr.synth.houses")
    from s23dr.pointnet.stage1.clusters import RECOMMENDED, find_candidates
    from s23dr.training.dataset_gen import GenConfig, training_vertices

    covered = matchable = n_props = n_all = 0
    for seed in range(3):
        scene = Scene.from_row(synth_row(seed, "2025", (512, 384)))
        ctx = SceneContext(scene)
        verts = training_vertices(ctx, find_candidates(scene, RECOMMENDED), GenConfig(edge_vertices="snapped", keep_false=0.3),
                                  np.random.default_rng(seed))
        props = propose_pairs(ctx, verts)
        rec = proposal_recall(verts, props, scene.gt)
        covered, matchable = covered + rec.n_covered, matchable + rec.n_matchable
        n_props, n_all = n_props + len(props), n_all + props.n_all
    assert covered / matchable >= SYNTH_PROPOSAL_FLOOR
    assert n_props < 0.5 * n_all


# --------------------------------------------------------------------------- dataset_gen and predict

def test_dataset_gen_writes_loadable_shards(tmp_path):
    from s23dr.data import write_shards
    from s23dr.training.dataset_gen import GenConfig, generate
    from s23dr.training.data import load_shards

    rows = [tiny_row("2025", n_views=4, size=(160, 120), n_points=800, seed=s, order_id=f"t{s}") for s in range(2)]
    write_shards(rows, tmp_path / "src", shard_size=1)
    cfg = GenConfig(n_points=64)
    stats = generate(str(tmp_path / "src"), tmp_path / "out", ("vertex", "edge"), cfg, progress=False)
    assert len(stats) == 2 and not any(s["skipped"] for s in stats)
    v = load_shards(tmp_path / "out" / "vertex", "vertex")
    e = load_shards(tmp_path / "out" / "edge", "edge")
    assert v["points"].shape[1:] == (64, 11) and v["offset"].shape[1] == 3 and v["is_vertex"].sum() > 0
    assert e["points"].shape[1:] == (64, 6) and e["label"].sum() > 0 and (e["label"] == 0).sum() > 0
    again = generate(str(tmp_path / "src"), tmp_path / "out", ("vertex", "edge"), cfg, progress=False)
    assert all(s["skipped"] for s in again)  # resumable: finished shards are not redone


def test_dataset_gen_pipeline_vertices_and_gestalt_edges(tmp_path):
    """``--edge-vertices pipeline`` pairs up the VertexNet's merged vertices; gestalt edge patches feed a 10-channel EdgeNet."""
    from dataclasses import replace

    from s23dr.training.config import get_preset
    from s23dr.training.dataset_gen import GenConfig, scene_patches, training_vertices
    from s23dr.pointnet.models import build_model
    from s23dr.pointnet.patches import EdgePatchConfig
    from s23dr.pointnet.predict import PipelineConfig, PointNetPipeline
    from s23dr.pointnet.weights import save_model

    scene = tiny_scene()
    preset = get_preset("tiny")
    save_model(build_model("vertex", preset.vertex), tmp_path / "v")
    cfg = GenConfig(n_points=64, edge_vertices="pipeline", vertex_weights=str(tmp_path / "v"), vertex_threshold=0.0,
                    edge_patch=EdgePatchConfig(features="xyz_rgb_gestalt"))
    ctx = SceneContext(scene)
    cands = find_candidates(scene, cfg.stage1.clusters)
    verts = training_vertices(ctx, cands, cfg, np.random.default_rng(0))
    pipe = PointNetPipeline(PipelineConfig(vertex_weights=str(tmp_path / "v"), use_edge_classifier=False, device="cpu"))
    expected = pipe.assemble(pipe.score(scene), 0.0, 0.0).vertices  # what inference pairs up at threshold 0
    np.testing.assert_allclose(verts, expected, atol=1e-9)

    arrays, stats = scene_patches(scene, ("edge",), cfg, np.random.default_rng(0))
    assert arrays["edge"]["points"].shape[1:] == (64, 10) and stats["n_edge_patches"] > 0
    edge_conf = replace(preset.edge, features="xyz_rgb_gestalt", in_channels=10)
    save_model(build_model("edge", edge_conf), tmp_path / "e")
    full = PointNetPipeline(PipelineConfig(vertex_weights=str(tmp_path / "v"), edge_weights=str(tmp_path / "e"),
                                           vertex_threshold=0.0, edge_threshold=0.0, device="cpu"))
    wf = full.predict(scene)  # the pipeline cuts 10-channel patches for this net
    assert len(wf.vertices) >= 2 and np.isfinite(wf.vertices).all()
    with pytest.raises(ValueError, match="in_channels"):
        replace(preset.edge, features="xyz_rgb_gestalt")


def test_pipeline_end_to_end(tmp_path):
    from s23dr.methods import get_method
    from s23dr.training.config import get_preset
    from s23dr.pointnet.models import build_model
    from s23dr.pointnet.predict import PipelineConfig, PointNetPipeline
    from s23dr.pointnet.weights import save_model

    scene = tiny_scene()
    noclass = get_method("pointnet-noclass")
    wf = noclass.predict(scene)
    assert len(wf.edges) > 0 and len(wf.classes) == len(wf.edges)

    preset = get_preset("tiny")
    save_model(build_model("vertex", preset.vertex), tmp_path / "v")
    save_model(build_model("edge", preset.edge), tmp_path / "e")
    cfg = PipelineConfig(vertex_weights=str(tmp_path / "v"), edge_weights=str(tmp_path / "e"),
                         vertex_threshold=0.0, edge_threshold=0.0, device="cpu")
    pipe = PointNetPipeline(cfg)
    wf = pipe.predict(scene)
    assert np.isfinite(wf.vertices).all() and len(wf.vertices) >= 2
    assert {"t_candidates", "t_vertices", "t_pairs", "t_edges", "n_proposals"} <= set(pipe.last_metrics)
    # the sweep protocol: assemble(score(scene), v, e) == predict with (v, e) configured
    from dataclasses import replace

    scored = pipe.score(scene)
    for v, e in ((0.0, 0.0), (0.5, 0.5), (0.0, 0.9)):
        a = pipe.assemble(scored, v, e)
        b = PointNetPipeline(replace(cfg, vertex_threshold=v, edge_threshold=e)).predict(scene)
        np.testing.assert_allclose(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.edges, b.edges)


def test_sparse_scene_fallback(tmp_path):
    """Fewer than ``fallback_min_edges`` kept edges: the fallback method's wireframe, once per scored scene."""
    from s23dr.methods import get_method
    from s23dr.training.config import get_preset
    from s23dr.pointnet.models import build_model
    from s23dr.pointnet.predict import PipelineConfig, PointNetPipeline
    from s23dr.pointnet.weights import save_model

    scene = tiny_scene()
    preset = get_preset("tiny")
    save_model(build_model("vertex", preset.vertex), tmp_path / "v")
    save_model(build_model("edge", preset.edge), tmp_path / "e")
    cfg = PipelineConfig(vertex_weights=str(tmp_path / "v"), edge_weights=str(tmp_path / "e"), device="cpu",
                         fallback="baseline")
    pipe = PointNetPipeline(cfg)
    scored = pipe.score(scene)
    own = pipe.assemble(scored, 0.0, 0.0)  # every candidate and proposal kept: the pipeline's own edges
    assert len(own.edges) >= cfg.fallback_min_edges and "fallback" not in pipe.last_metrics
    none = pipe.assemble(scored, 1.1, 0.0)  # no vertex survives: the baseline's wireframe instead
    expected = get_method("baseline").predict(scene)
    assert pipe.last_metrics["fallback"] == 1.0 and len(expected.edges) > 0
    np.testing.assert_allclose(none.vertices, expected.vertices)
    np.testing.assert_array_equal(none.edges, expected.edges)
    assert pipe.assemble(scored, 1.1, 0.0) is none  # computed once per scored scene
    off = PointNetPipeline(replace(cfg, fallback=None)).assemble(scored, 1.1, 0.0)
    assert len(off.edges) <= 1  # without the fallback: the empty wireframe


def test_missing_weights_message(tmp_path):
    from s23dr.pointnet.predict import PipelineConfig, PointNetPipeline

    pipe = PointNetPipeline(PipelineConfig(vertex_weights=str(tmp_path / "nothing")))
    with pytest.raises(FileNotFoundError, match="nothing.json is missing"):
        pipe.predict(tiny_scene())


def test_merge_vertices_greedy():
    from s23dr.pointnet.merge import merge_vertices

    # a chain 0.4 m apart: greedy merging keeps two vertices where connected components would keep one
    xyz = np.array([[0.0, 0, 0], [0.4, 0, 0], [0.8, 0, 0], [5, 0, 0]])
    merged, group = merge_vertices(xyz, np.array([1.0, 3.0, 1.0, 1.0]), 0.5)
    assert len(merged) == 2 and group.tolist() == [0, 0, 0, 1]
    np.testing.assert_allclose(merged[0], [0.4, 0, 0])  # weighted mean around the most confident
    merged, group = merge_vertices(xyz, np.array([3.0, 1.0, 1.0, 1.0]), 0.5)
    assert len(merged) == 3 and group.tolist() == [0, 0, 1, 2]


def test_test_time_rotations_make_vertexnet_equivariant(tmp_path):
    """Averaged over 4 turns about +z, the offsets turn with the patch and the logits stay put."""
    from s23dr.training.config import get_preset
    from s23dr.pointnet.models import build_model
    from s23dr.pointnet.patches import Patches
    from s23dr.pointnet.predict import PipelineConfig, PointNetPipeline
    from s23dr.pointnet.weights import save_model

    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    save_model(build_model("vertex", get_preset("tiny").vertex), tmp_path / "v")
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(5, 64, 11)).astype(np.float32)
    patches = Patches(pts, np.full(5, 64))
    quarter = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=np.float32)
    turned = pts.copy()
    turned[..., :3] = pts[..., :3] @ quarter.T
    for n, equivariant in ((1, False), (4, True)):
        pipe = PointNetPipeline(PipelineConfig(vertex_weights=str(tmp_path / "v"), tta_rotations=n, device="cpu"))
        off, logit = pipe.vertex_outputs(pipe.vertex_net, patches)
        off_t, logit_t = pipe.vertex_outputs(pipe.vertex_net, Patches(turned, patches.n_valid))
        assert np.allclose(off_t, off @ quarter.T, atol=1e-5) == equivariant
        if equivariant:
            np.testing.assert_allclose(logit_t, logit, atol=1e-5)
