"""Patch frame, per-point labels, vertex/edge patch shapes, ranges, padding, labels, up-axis invariance."""
from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from rowfactory import tiny_row
from s23dr.geometry import Camera, rotation_about
from s23dr.pointnet.stage1.clusters import find_candidates
from s23dr.pointnet.patches import (GESTALT_NAMES, GESTALT_RGB, EdgePatchConfig, SceneContext, VertexPatchConfig, edge_patches,
                                    up_rotation, vertex_class_of_gt, vertex_patches, vertex_targets, yaw_rotations)
from s23dr.sample import Points, Scene, Wireframe


@functools.lru_cache(maxsize=None)
def tiny_scene(variant: str = "2025") -> Scene:
    return Scene.from_row(tiny_row(variant, n_views=4, size=(160, 120), n_points=1500))


def transformed(scene: Scene, Q: np.ndarray, shift: np.ndarray = np.zeros(3)) -> Scene:
    """The same scene in another world frame ``x' = Q x + shift`` (cameras, points, GT, up)."""
    def cam(c: Camera | None) -> Camera | None:
        if c is None:
            return None
        R = c.R @ Q.T
        return Camera(c.K, R, c.t - R @ shift, c.width, c.height)

    views = [dataclasses.replace(v, colmap=cam(v.colmap), bpo=cam(v.bpo)) for v in scene.views]
    pts = scene.points
    points = Points(pts.xyz @ Q.T + shift, pts.rgb, pts.ids, pts.track_len)
    gt = Wireframe(scene.gt.vertices @ Q.T + shift, scene.gt.edges, scene.gt.classes)
    return dataclasses.replace(scene, views=views, points=points, up=Q @ scene.up, gt=gt)


def test_up_rotation():
    rng = np.random.default_rng(0)
    ups = [np.array(u, float) for u in ([0, -1, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1], [1, 0, 0])]
    ups += list(rng.normal(size=(5, 3)))
    for u in ups:
        R = up_rotation(u)
        np.testing.assert_allclose(R @ (u / np.linalg.norm(u)), [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
    # Y-down and Y-up both become a quarter turn about x: world x stays patch x
    np.testing.assert_allclose(up_rotation([0, -1, 0]) @ [1, 0, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(up_rotation([0, 1, 0]) @ [1, 0, 0], [1, 0, 0], atol=1e-12)


def test_point_labels_majority():
    ctx = SceneContext(tiny_scene())
    house, cls = ctx.labels
    assert house.shape == cls.shape == (len(ctx.xyz),)
    named = np.array(GESTALT_NAMES)[cls[cls >= 0]]
    # the tiny house's points are coloured by the face class they were sampled on; its views
    # "observe" every point in the image (no occlusion test), so back faces vote too
    rgb = tiny_scene().points.rgb[cls >= 0]
    from s23dr.colors import GESTALT
    truth = np.array([GESTALT[n] for n in named])
    assert (np.all(rgb == truth, axis=1)).mean() > 0.6
    assert house.mean() > 0.9  # every point lies on the house


def test_vertex_patch_shapes_ranges_padding():
    scene = tiny_scene()
    ctx = SceneContext(scene)
    cands = find_candidates(scene)
    members = [cands.get(k) for k in range(len(cands))]
    n = 2048  # more than any cube holds here: forces padding
    p = vertex_patches(ctx, cands.centers, members, VertexPatchConfig(), np.random.default_rng(0), n_points=n)
    assert p.points.shape == (len(cands), n, 11) and p.points.dtype == np.float32
    x = p.points
    assert np.abs(x[..., :3]).max() <= 2.0 + 1e-5
    assert x[..., 3:6].min() >= -1 and x[..., 3:6].max() <= 1
    assert set(np.unique(x[..., 6])) <= {0.0, 1.0} and set(np.unique(x[..., 10])) <= {0.0, 1.0}
    assert x[..., 7:10].min() >= -1 and x[..., 7:10].max() <= 1
    for k in range(len(cands)):
        nv = p.n_valid[k]
        assert 0 < nv < n
        real = x[k, :nv]
        assert len(np.unique(real, axis=0)) == nv  # distinct real points first
        assert (real[:, 10] == 1).sum() == len(members[k])  # the candidate's own points are flagged
        # the rest are repeats of real points
        pad = {r.tobytes() for r in x[k, nv:]}
        assert pad <= {r.tobytes() for r in real}
    small = vertex_patches(ctx, cands.centers, members, VertexPatchConfig(), np.random.default_rng(0), n_points=16)
    assert small.points.shape[1] == 16 and (small.n_valid == 16).all()


def test_empty_patch_is_zero():
    ctx = SceneContext(tiny_scene())
    far = np.array([[1000.0, 1000, 1000]])
    p = vertex_patches(ctx, far, [np.zeros(0, np.int64)], n_points=8)
    assert p.n_valid.tolist() == [0] and not p.points.any()
    e = edge_patches(ctx, far, far + 1, n_points=8)
    assert e.n_valid.tolist() == [0] and not e.points.any()


def test_vertex_targets_toy():
    scene = tiny_scene()
    ctx = SceneContext(scene)
    gt = scene.gt
    centers = np.array([gt.vertices[0] + [0.3, 0, 0], gt.vertices[4] + [0, 0.9, 0], gt.vertices[4] + [0, 1.5, 0]])
    t = vertex_targets(ctx, centers, gt)
    assert t.is_vertex.tolist() == [1.0, 1.0, 0.0]
    np.testing.assert_allclose(t.offset[0], ctx.R @ [-0.3, 0, 0], atol=1e-6)
    np.testing.assert_allclose(t.offset[1], ctx.R @ [0, -0.9, 0], atol=1e-6)
    assert t.offset[2].tolist() == [0, 0, 0] and t.vertex_class[2] == -1
    # Y-down scene: world -y is up, so moving 0.9 m along +y in the world is 0.9 m *down*
    assert t.offset[1][2] == pytest.approx(0.9)


def test_vertex_class_of_gt():
    # eave (2) 0-1, rake (5) 1-2, flashing (3) 2-3
    gt = Wireframe(np.zeros((5, 3)), [[0, 1], [1, 2], [2, 3]], [2, 5, 3])
    assert vertex_class_of_gt(gt).tolist() == [1, 1, 2, 2, 0]


def test_edge_patches_cylinder_and_frame():
    scene = tiny_scene()
    ctx = SceneContext(scene)
    v = scene.gt.vertices
    a, b = v[scene.gt.edges[:, 0]], v[scene.gt.edges[:, 1]]
    for frame in ("yaw", "up"):
        p = edge_patches(ctx, a, b, EdgePatchConfig(frame=frame), np.random.default_rng(0), n_points=512)
        assert p.points.shape == (len(a), 512, 6)
        length = np.linalg.norm(b - a, axis=1)
        for q in range(len(a)):
            rel = p.points[q, : p.n_valid[q], :3].astype(np.float64)
            u = ctx.R @ ((b[q] - a[q]) / length[q])
            dirs = [u]
            if frame == "yaw":
                u = yaw_rotations(u[None])[0] @ u
                assert abs(u[1]) < 1e-9  # the segment lies in the xz-plane ...
                assert rel[:, 1].mean() >= 0  # ... with the points' centroid on +y
                dirs = [u, u * [-1, -1, 1]]  # up to the half turn that settles the centroid
            fits = []
            for d in dirs:
                s = rel @ d
                perp = np.linalg.norm(rel - s[:, None] * d, axis=1)
                fits.append(np.abs(s).max() <= length[q] / 2 + 1.0 + 1e-4 and perp.max() <= 1.0 + 1e-4)
            assert any(fits)
    # the yaw frame does not depend on the segment's direction
    p1 = edge_patches(ctx, a, b, rng=np.random.default_rng(1), n_points=64)
    p2 = edge_patches(ctx, b, a, rng=np.random.default_rng(1), n_points=64)
    np.testing.assert_allclose(p1.points, p2.points, atol=1e-5)


def test_edge_patches_gestalt_features():
    scene = tiny_scene()
    ctx = SceneContext(scene)
    v = scene.gt.vertices
    a, b = v[scene.gt.edges[:, 0]], v[scene.gt.edges[:, 1]]
    plain = edge_patches(ctx, a, b, rng=np.random.default_rng(3), n_points=128)
    rich = edge_patches(ctx, a, b, EdgePatchConfig(features="xyz_rgb_gestalt"), np.random.default_rng(3), n_points=128)
    assert rich.points.shape == (len(a), 128, 10)
    np.testing.assert_array_equal(rich.points[..., :6], plain.points)  # the paper's channels come first, unchanged
    labels = rich.points[rich.mask()][:, 6:]
    assert set(np.unique(labels[:, 0])) <= {0.0, 1.0} and labels[:, 0].max() == 1.0  # house flag
    gest = {tuple(np.round(c, 5)) for c in GESTALT_RGB / 127.5 - 1.0} | {(0.0, 0.0, 0.0)}
    assert {tuple(np.round(c, 5)) for c in labels[:, 1:]} <= gest  # Gestalt class colours (or none)
    assert (np.abs(labels[:, 1:]).sum(axis=1) > 0).any()
    with pytest.raises(ValueError, match="unknown edge features"):
        EdgePatchConfig(features="normals")


def _patches(scene: Scene, n_vertex: int = 256):
    ctx = SceneContext(scene)
    cands = find_candidates(scene)
    vp = vertex_patches(ctx, cands.centers, [cands.get(k) for k in range(len(cands))],
                        rng=np.random.default_rng(0), n_points=n_vertex)
    v = scene.gt.vertices
    ep = edge_patches(ctx, v[scene.gt.edges[:, 0]], v[scene.gt.edges[:, 1]], rng=np.random.default_rng(0), n_points=256)
    return cands, vp, ep


def test_up_axis_invariance():
    base = tiny_scene("2025")  # Y-down
    # the same scene in a Y-up frame: a half turn about x swaps the up axis sign
    flipped = transformed(base, rotation_about([1, 0, 0], np.pi), np.array([3.0, -2.0, 1.0]))
    assert flipped.up @ [0, 1, 0] == pytest.approx(1.0)
    c0, v0, e0 = _patches(base)
    c1, v1, e1 = _patches(flipped)
    assert len(c0) == len(c1)
    np.testing.assert_allclose(v0.points, v1.points, atol=1e-4)
    np.testing.assert_allclose(e0.points, e1.points, atol=1e-4)
    # any rotation: patch frames differ by a rotation about +z only; the cube's content inside its
    # inscribed cylinder is the same up to that yaw; yaw-aligned edge patches are identical
    Q = rotation_about(np.random.default_rng(3).normal(size=3), 1.1)
    other = transformed(base, Q)
    yaw = SceneContext(other).R @ Q @ SceneContext(base).R.T
    np.testing.assert_allclose(yaw[2], [0, 0, 1], atol=1e-9)
    c2, v2, e2 = _patches(other, n_vertex=4096)
    _, v0, _ = _patches(base, n_vertex=4096)
    assert len(c2) == len(c0)
    for k in range(len(c0)):
        a = _cylinder_content(v0.points[k, : v0.n_valid[k]])
        b = _cylinder_content(v2.points[k, : v2.n_valid[k]])
        np.testing.assert_allclose(a, b, atol=1e-4)
    np.testing.assert_allclose(e2.points, e0.points, atol=1e-4)


def _cylinder_content(p: np.ndarray) -> np.ndarray:
    """Yaw-invariant description of a vertex patch: (z, horizontal radius, other channels), sorted."""
    r = np.linalg.norm(p[:, :2], axis=1)
    keep = r < 1.9
    rows = np.column_stack([p[keep, 2], r[keep], p[keep, 3:]]).round(3)
    return rows[np.lexsort(rows.T[::-1])]
