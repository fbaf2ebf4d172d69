"""Lines triangulated across views (``s23dr/pointnet/stage1/lines3d.py``): 2D strokes split at their bends, the
robust depth along a stroke, and candidates where two strokes meet at a corner with no dot and no point."""
from __future__ import annotations

import functools
import json

import cv2
import numpy as np

from rowfactory import tiny_row
from s23dr.colors import GESTALT
from s23dr.geometry import Camera, look_at
from s23dr.pointnet.config import from_dict, to_dict
from s23dr.pointnet.stage1.lines3d import (Lines3DConfig, _fit_inverse_depth, line_candidates, merge_segments,
                                    scene_segments, view_strokes)
from s23dr.pointnet.stage1 import ROUTES, lines3d, run_stage1
from s23dr.sample import Points, Scene, View

W, H = 512, 384
CORNER = np.array([0.0, 0.0, 0.0])
ARMS = (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))  # two eaves leave the corner, 6 m long


def _view(center: np.ndarray, n_points: int) -> View:
    R, t = look_at(center, CORNER + [3.0, 0.0, 3.0], np.array([0.0, -1.0, 0.0]))
    cam = Camera(np.array([[400.0, 0, W / 2], [0, 400.0, H / 2], [0, 0, 1]]), R, t, W, H)
    g = np.zeros((H, W, 3), np.uint8)
    g[:] = GESTALT["unclassified"]
    for arm in ARMS:
        uv, _ = cam.project(np.stack([CORNER, CORNER + 6.0 * arm]))
        a, b = (tuple(int(round(x)) for x in p) for p in uv)
        cv2.line(g, a, b, tuple(int(c) for c in GESTALT["eave"]), 5)
    return View(f"v{center[0]:.0f}", g, g.copy(), np.zeros((H, W), np.float32), cam, None, np.arange(n_points))


@functools.lru_cache(maxsize=None)
def corner_scene() -> Scene:
    """Two views of an L of eaves meeting at ``CORNER``: no vertex dot, and no point within 1.5 m of it."""
    rng = np.random.default_rng(0)
    s = rng.uniform(1.5, 6.0, 120)
    xyz = np.concatenate([CORNER + s[:60, None] * ARMS[0], CORNER + s[60:, None] * ARMS[1]])
    xyz += rng.normal(0.0, 0.01, xyz.shape)
    n = len(xyz)
    views = [_view(np.array([-4.0, -6.0, -9.0]), n), _view(np.array([-9.0, -5.0, -3.0]), n)]
    pts = Points(xyz, np.zeros((n, 3), np.uint8), np.arange(n), np.full(n, 2))
    return Scene("corner", views, pts, np.array([0.0, -1.0, 0.0]), "2025")


def test_an_l_stroke_splits_at_its_bend():
    st = view_strokes(corner_scene().views[0])
    assert len(st) == 2  # one connected eave component, split into its two arms
    uv, _ = corner_scene().views[0].colmap.project(CORNER[None])
    ends = np.concatenate([st.p0, st.p1])
    assert (np.linalg.norm(ends - uv, axis=1) < 6).sum() == 2  # each arm ends at the corner
    assert not st.border.any()


def test_inverse_depth_fit_ignores_background_points():
    rng = np.random.default_rng(1)
    s = rng.uniform(0, 200, 60)
    z = 1.0 / (0.1 + 2e-4 * s)
    z[:20] *= rng.uniform(1.3, 2.0, 20)  # a third of the points lie behind the edge
    a, b, use = _fit_inverse_depth(s, z, Lines3DConfig(), np.random.default_rng(0))
    assert abs(a - 0.1) < 1e-3 and abs(b - 2e-4) < 1e-5
    assert not use[:20].any() and use[20:].all()


def test_a_corner_without_dot_or_point_gets_a_candidate_from_the_lines():
    scene = corner_scene()
    seg = scene_segments(scene)
    assert len(seg) == 4 and set(seg.view.tolist()) == {0, 1}
    lines = merge_segments(seg)
    assert len(lines) == 2 and (lines.n_views == 2).all()  # each arm seen by both views, one 3D line
    centres, members, views = line_candidates(scene, np.zeros((0, 3)), Lines3DConfig())
    assert np.linalg.norm(centres - CORNER, axis=1).min() < 0.3
    assert all(len(m) == 0 or m.max() < len(scene.points.xyz) for m in members)
    # the far ends of the eaves too, and nothing else
    truth = np.stack([CORNER] + [CORNER + 6.0 * a for a in ARMS])
    assert len(centres) == 3 and np.linalg.norm(centres[:, None] - truth[None], axis=2).min(axis=1).max() < 0.5
    _, cands = run_stage1(scene, ROUTES["fused-3d"])
    assert np.linalg.norm(cands.centers - CORNER, axis=1).min() < 0.3
    assert cands.class_votes.shape[1] == ROUTES["fused-3d"].n_classes == 4
    assert (cands.class_votes[:, -1] >= 1).all()  # votes in the line_end column
    _, colmap = run_stage1(scene, ROUTES["colmap"])  # the dot routes see nothing here
    assert len(colmap) == 0 or np.linalg.norm(colmap.centers - CORNER, axis=1).min() > 1.0


def test_candidates_stay_away_from_existing_ones_and_within_the_cap():
    scene = corner_scene()
    centres, _, _ = line_candidates(scene, CORNER[None], Lines3DConfig())
    assert len(centres) == 0 or np.linalg.norm(centres - CORNER, axis=1).min() > 0.5
    assert len(line_candidates(scene, np.zeros((0, 3)), Lines3DConfig(max_new=1))[0]) <= 1


def test_routes_run_on_tiny_scenes():
    for variant in ("2025", "2026"):
        scene = Scene.from_row(tiny_row(variant, n_views=4, size=(160, 120), n_points=1500))
        _, base = run_stage1(scene, ROUTES["fused"])
        s, cands = run_stage1(scene, ROUTES["fused-3d"])
        assert len(cands) >= len(base) and cands.class_votes.shape == (len(cands), 4)
        assert len(cands.members) == 0 or cands.members.max() < len(s.points.xyz)
        assert cands.sizes().sum() == len(cands.members) and len(cands.n_views) == len(cands)
        assert len(cands) - len(base) <= lines3d.DEFAULT.max_new


def test_config_round_trips():
    cfg = Lines3DConfig(max_new=None, classes=("eave", "ridge"), min_views=2)
    assert from_dict(Lines3DConfig, json.loads(json.dumps(to_dict(cfg)))) == cfg
    assert from_dict(Lines3DConfig, json.loads(json.dumps(to_dict(Lines3DConfig())))) == Lines3DConfig()
