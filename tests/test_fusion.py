"""The Stage-1 routes past the COLMAP cloud: depth aligned and fused into the cloud's holes, the
point-source flag in both nets' patches, the routes' recall on synthetic scenes, and the fused
methods reading the route of their weights."""
from __future__ import annotations

import functools

import numpy as np
import pytest

from rowfactory import tiny_row
from s23dr.colors import GESTALT
from s23dr.geometry import Camera
from s23dr.methods import get_method
from s23dr.pointnet.stage1.clusters import find_candidates
from s23dr.pointnet.fusion import DEPTH, FusionConfig, fit_depth, fuse, point_source, unfused
from s23dr.pointnet.patches import (VERTEX_CHANNELS, EdgePatchConfig, SceneContext, VertexPatchConfig, edge_patches,
                                    vertex_patches)
from s23dr.pointnet.stage1 import ROUTES, Route, run_stage1
from s23dr.sample import Points, Scene, View


@functools.lru_cache(maxsize=None)
def tiny_scene(variant: str = "2025") -> Scene:
    return Scene.from_row(tiny_row(variant, n_views=4, size=(160, 120), n_points=1500))


def _surface(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return 10.0 + 0.02 * u + 0.01 * v + 2.0 * np.sin(u / 30.0)


def _plane_view(scale: float, shift: float, n: int = 400, outliers: float = 0.0, seed: int = 0
                ) -> tuple[View, np.ndarray]:
    """A camera at the origin over a wavy surface; the depth map is ``(z - shift) / scale`` of the true depth."""
    rng = np.random.default_rng(seed)
    w, h = 200, 150
    K = np.array([[150.0, 0, w / 2], [0, 150.0, h / 2], [0, 0, 1]])
    cam = Camera(K, np.eye(3), np.zeros(3), w, h)
    v, u = np.mgrid[0:h, 0:w] + 0.5
    z_true = _surface(u, v)
    depth = ((z_true - shift) / scale).astype(np.float32)
    px = np.column_stack([rng.integers(0, w, n), rng.integers(0, h, n)]) + 0.5
    z = z_true[px[:, 1].astype(int), px[:, 0].astype(int)].copy()
    bad = rng.random(n) < outliers
    z[bad] *= rng.uniform(0.5, 1.5, bad.sum())
    xyz = cam.unproject(px, z)
    g = np.zeros((h, w, 3), np.uint8)
    g[:] = GESTALT["roof"]
    return View("v", g, g.copy(), depth, cam, None, np.arange(n)), xyz


@pytest.mark.parametrize("fit", ["scale_shift", "plane"])
def test_fit_recovers_scale_and_shift_despite_outliers(fit):
    view, xyz = _plane_view(scale=1.12, shift=-0.6, outliers=0.2)
    f = fit_depth(view, xyz, FusionConfig(fit=fit))
    assert f is not None
    assert f.scale == pytest.approx(1.12, abs=0.01) and f.shift == pytest.approx(-0.6, abs=0.1)
    assert f.residual < 0.05


def test_scale_only_fit_is_the_median_ratio_and_too_few_points_fit_nothing():
    view, xyz = _plane_view(scale=0.9, shift=0.0)
    assert fit_depth(view, xyz, FusionConfig(fit="scale")).scale == pytest.approx(0.9, abs=1e-3)
    view, xyz = _plane_view(scale=0.9, shift=0.0, n=10)
    assert fit_depth(view, xyz, FusionConfig(min_fit_points=20)) is None
    with pytest.raises(ValueError, match="unknown depth fit"):
        FusionConfig(fit="cubic")


def test_fused_points_lie_on_the_surface_and_only_in_holes():
    view, xyz = _plane_view(scale=1.1, shift=0.3, n=4000)
    keep = xyz[:, 0] < 0  # a hole: no COLMAP point on the right half of the picture
    idx = np.flatnonzero(keep)
    view = View("v", view.gestalt, view.ade, view.depth, view.colmap, None, np.arange(len(idx)))
    n = len(idx)
    pts = Points(xyz[idx], np.zeros((n, 3), np.uint8), np.arange(n), np.full(n, 2))
    scene = Scene("s", [view], pts, np.array([0.0, -1.0, 0.0]), "2025")
    fused = fuse(scene, FusionConfig(hole_radius=0.5))
    src = point_source(fused)
    assert len(src) == len(fused.points) and (src[:n] == 0).all() and (src[n:] == DEPTH).all()
    added = fused.points.xyz[n:]
    assert len(added) > 50
    assert np.percentile(added[:, 0], 5) > -0.6  # on the hole's side (within the hole radius of it)
    z_true = _surface(150 * added[:, 0] / added[:, 2] + 100, 150 * added[:, 1] / added[:, 2] + 75)
    assert np.median(np.abs(added[:, 2] - z_true)) < 0.05  # aligned: on the true surface
    assert set(np.arange(n, len(src))) <= set(fused.views[0].point_idx.tolist())  # the view observes them
    assert unfused(fused) is scene and fuse(fused) is fused
    assert (fused.points.track_len[n:] == 0).all() and (fused.points.ids[n:] == -1).all()


def test_point_source_flag_in_both_patches():
    scene = fuse(tiny_scene("2025"))
    src = point_source(scene)
    assert src.any() and not src.all()
    ctx = SceneContext(scene)
    cands = find_candidates(scene)
    p = vertex_patches(ctx, cands.centers, [cands.get(k) for k in range(len(cands))],
                       VertexPatchConfig(n_points=64, source_flag=True))
    assert p.points.shape[2] == VERTEX_CHANNELS + 1
    flags = p.points[..., VERTEX_CHANNELS][p.mask()]
    assert set(np.unique(flags)) <= {0.0, 1.0} and flags.any()
    plain = vertex_patches(ctx, cands.centers, [cands.get(k) for k in range(len(cands))], VertexPatchConfig(n_points=64))
    assert plain.points.shape[2] == VERTEX_CHANNELS
    np.testing.assert_array_equal(plain.points, p.points[..., :VERTEX_CHANNELS])
    a, b = scene.gt.vertices[scene.gt.edges[:, 0]], scene.gt.vertices[scene.gt.edges[:, 1]]
    e = edge_patches(ctx, a, b, EdgePatchConfig(n_points=64, features="xyz_rgb_gestalt_source"))
    g = edge_patches(ctx, a, b, EdgePatchConfig(n_points=64, features="xyz_rgb_gestalt"))
    assert e.points.shape[2] == 11
    np.testing.assert_array_equal(e.points[..., :10], g.points)


@pytest.mark.parametrize("variant", ["2025", "2026"])
def test_routes_run_and_the_line_end_class_votes(variant):
    scene = tiny_scene(variant)
    for name, cfg in ROUTES.items():
        s, cands = run_stage1(scene, cfg)
        assert cands.class_votes.shape == (len(cands), cfg.n_classes), name
        d = np.linalg.norm(cands.centers[:, None] - scene.gt.vertices[None], axis=2)
        assert (d.min(axis=0) <= 1.0).mean() >= 0.8, name
        assert (cfg.fusion is None) == (s is scene)


def test_dot_candidates_join_line_end_candidates():
    """Multi-view dot candidates (no ``line_end`` column) concatenate with the fused-3d route's."""
    from s23dr.pointnet.stage1.candidates import concat_candidates
    from s23dr.pointnet.multiview import MultiViewConfig, dot_candidates

    s, cands = run_stage1(tiny_scene(), ROUTES["fused-3d"])
    dots = dot_candidates(s, cands.centers[:2], MultiViewConfig(candidates=True))
    both = concat_candidates(cands, dots)
    assert both.class_votes.shape == (len(cands) + len(dots), cands.class_votes.shape[1])
    assert (both.class_votes[len(cands):, -1] == 0).all()
    np.testing.assert_array_equal(both.class_votes[len(cands):, :-1], dots.class_votes)


#: GT vertices with a candidate within 1 m on synthetic seeds 0-3 (2025, 2026 alternately) at 512 x 384
def test_fused_3d_lifts_the_synthetic_recall(synth_row):
    hits = {"colmap": 0, "fused-3d": 0}
    n_gt = 0
    for seed in range(4):
        scene = Scene.from_row(synth_row(seed, ("2025", "2026")[seed % 2], (512, 384)))
        n_gt += len(scene.gt.vertices)
        for name in hits:
            _, cands = run_stage1(scene, ROUTES[name])
            d = np.linalg.norm(cands.centers[:, None] - scene.gt.vertices[None], axis=2).min(axis=0)
            hits[name] += int((d <= 1.0).sum())
    assert hits["fused-3d"] >= hits["colmap"] + 3, (hits, n_gt)


def test_fused_methods_use_the_route_and_fall_back_on_the_unfused_scene():
    from s23dr.pointnet.variants import fused_route

    m = get_method("pointnet-fused-mv")
    route = ROUTES[fused_route()]  # the shipped weights' (entry.json)
    assert m.cfg.stage1 == route and route.fusion is not None
    assert get_method("pointnet-mv").cfg.stage1 == ROUTES["colmap"]


def test_fused_methods_read_the_route_their_weights_were_trained_on(tmp_path):
    """``entry.json``'s ``stage1`` (written by the recipe's package step) picks the fused methods' Stage 1."""
    import json
    import shutil

    from s23dr.entry import DEFAULT_WEIGHTS, EntryError, weights_folder

    folder = tmp_path / "w"
    folder.mkdir()
    for f in DEFAULT_WEIGHTS.iterdir():  # the entry's files, not the other entries' folders
        if f.is_file():
            shutil.copy2(f, folder / f.name)
    entry = json.loads((folder / "entry.json").read_text())
    for route in ("fused-3d", None, "no-such-route"):
        (folder / "entry.json").write_text(json.dumps({**entry, "stage1": route}))
        with weights_folder(folder):
            if route == "no-such-route":
                with pytest.raises(EntryError, match="no-such-route"):
                    get_method("pointnet-fused-tuned")
                continue
            m = get_method("pointnet-fused-tuned")
        assert m.cfg.stage1 == ROUTES[route or "fused-3d"]


@pytest.mark.parametrize("name", ["fused-3d", "fused-3d-vote"])
def test_fused_recipe_makes_patches_over_the_route_with_the_flag(tmp_path, name):
    import json
    import shutil

    from s23dr.entry import DEFAULT_WEIGHTS
    from s23dr.training import retrain
    from s23dr.training.recipe import RECIPES

    recipe = RECIPES[name]
    run = retrain.Run(retrain.Settings(recipe, retrain.Sources("x", "train", "y")), tmp_path)
    for kind in ("vertex", "edge"):
        gen = retrain._gen_config(run, kind)
        assert gen.stage1 == ROUTES[recipe.stage1]
        assert gen.vertex_patch.source_flag and gen.vertex_patch.channels == VERTEX_CHANNELS + 1
    assert retrain._gen_config(run, "edge").edge_patch.features == "xyz_rgb_gestalt_source"
    patches = retrain.STEP_NAMES.index("vertex_patches")
    assert retrain.step_inputs(run.settings, patches)["stage1"] == recipe.stage1
    for kind, net in (("vertex", "vertex_net"), ("edge", "edge_net")):  # the package step records the route
        (run.out / kind).mkdir(parents=True, exist_ok=True)
        for suffix in (".safetensors", ".json"):
            shutil.copyfile((DEFAULT_WEIGHTS / net).with_suffix(suffix), (run.out / kind / kind).with_suffix(suffix))
    retrain.step_package(run)
    entry = json.loads((run.weights / "entry.json").read_text())
    assert entry["stage1"] == recipe.stage1 and entry["method"] == "pointnet-fused-tuned"
    assert (run.weights / "vote" / "vote_net.json").is_file() == name.endswith("-vote")  # the vote net it used
    shipped = retrain.Run(retrain.Settings(RECIPES["colmap"], retrain.Sources("x", "train", "y")), tmp_path)
    assert "stage1" not in retrain.step_inputs(shipped.settings, patches)  # the colmap recipe's markers are as before
    assert retrain._gen_config(shipped, "vertex").stage1.fusion is None


def test_tta_benchmark_scores_what_predict_gives(synth_row):
    """benchmarks/tta_hss.py shares Stage 1 across turn counts: at the method's own count its HSS is predict's."""
    import importlib.util
    from pathlib import Path

    from s23dr.metric import hss
    from s23dr.pointnet.variants import FUSED_TTA_ROTATIONS

    spec = importlib.util.spec_from_file_location("tta_hss", Path(__file__).resolve().parents[1] / "benchmarks" / "tta_hss.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rows = [synth_row(seed, variant) for seed, variant in ((2, "2025"), (3, "2026"))]
    method = get_method("pointnet-fused-tuned")
    res = bench.measure(rows, method, [1, FUSED_TTA_ROTATIONS])
    for row, got in zip(rows, res[FUSED_TTA_ROTATIONS]["scores"]):
        scene = Scene.from_row(row)
        wf = method.predict(scene)
        assert got == pytest.approx(tuple(hss(wf.vertices, wf.edges, scene.gt.vertices, scene.gt.edges)), abs=1e-12)
    assert res[FUSED_TTA_ROTATIONS]["agree"] == [1.0, 1.0] and len(res[1]["seconds"]) == 2


def test_every_route_config_round_trips_through_json():
    """``config.from_dict`` rebuilds the nested configs (the clusters', the optional fusion) of every route."""
    import json

    from s23dr.pointnet.config import from_dict, to_dict

    for name, route in ROUTES.items():
        assert from_dict(Route, json.loads(json.dumps(to_dict(route)))) == route, name
