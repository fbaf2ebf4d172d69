"""Per-point inputs, neighbour lists and training targets of the vote net, from a (fused) scene.

Inputs (``N_CHANNELS`` per point), all from what a real sample holds:

- position (4): patch-frame (up = +z, ``patches.up_rotation``) xyz minus the scene's median point,
  and the height above the scene's 2nd-percentile point, in units of 10 m;
- colour (3) in [-1, 1] (fused depth points are neutral grey) and the point-source flag (1: a
  depth point fused into the cloud, ``fusion.py``);
- labels (30): the share of the views labelling the point (``SceneContext.view_pixels``: its COLMAP
  tracks and its own depth points, or every view for points none observes) that put each Gestalt
  class under it (28), the ADE house share (1) and the number of such views / 8 (1);
- dots (6): per Gestalt vertex class (apex, eave end, flashing end), the smallest pixel distance
  over those views from the point's projection to a pixel of that class (at 1024 px width, clipped
  at ``DOT_CLIP_PX``, / ``DOT_CLIP_PX``) and the share of the views that see it within
  ``DOT_NEAR_PX``.

Neighbours (``neighbours``): per point the ``K_NEAR`` nearest points (itself first) and
``K_FAR`` of the next ``2 K_FAR`` (every second), the two neighbourhoods of ``model.VoteNet``.

The net runs on one point per 0.2 m voxel (``voxel_pick``, ``VoteNetConfig.voxel``), the features
computed over the whole cloud.

Targets (``targets``): the distance to the nearest GT vertex and the offset to it, patch frame.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ...colors import GESTALT, VERTEX_CLASSES
from ...pointnet.fusion import point_source
from ...pointnet.gestalt import colour_mask
from ...pointnet.patches import GESTALT_NAMES, SceneContext

K_NEAR = 16
K_FAR = 16
DOT_CLIP_PX = 32.0
DOT_NEAR_PX = 3.0
N_CHANNELS = 4 + 3 + 1 + len(GESTALT_NAMES) + 2 + 2 * len(VERTEX_CLASSES)


def dot_features(ctx: SceneContext) -> np.ndarray:
    """(N, 6) float32: per vertex class, min clipped pixel distance to its dots and share of views near one."""
    n = len(ctx.xyz)
    k = len(VERTEX_CLASSES)
    best = np.full((n, k), DOT_CLIP_PX, np.float32)
    near = np.zeros((n, k), np.float32)
    seen = np.zeros(n, np.float32)
    for vi, idx, px in ctx.view_pixels:
        view = ctx.scene.views[vi]
        per_px = 1024.0 / view.gestalt.shape[1]
        seen[idx] += 1
        for c, name in enumerate(VERTEX_CLASSES):
            mask = colour_mask(view.gestalt, GESTALT[name])
            if not mask.any():
                continue
            dist = cv2.distanceTransform(cv2.bitwise_not(mask), cv2.DIST_L2, 3)
            d = np.minimum(dist[px[:, 1], px[:, 0]] * per_px, DOT_CLIP_PX)
            np.minimum.at(best[:, c], idx, d)
            near[idx, c] += d <= DOT_NEAR_PX
    return np.concatenate([best / DOT_CLIP_PX, near / np.maximum(seen, 1.0)[:, None]], axis=1)


def point_features(ctx: SceneContext) -> np.ndarray:
    """(N, ``N_CHANNELS``) float32 inputs of the vote net (module docstring)."""
    xyz = ctx.xyz_f
    n = len(xyz)
    if n == 0:
        return np.zeros((0, N_CHANNELS), np.float32)
    rel = (xyz - np.median(xyz, axis=0)) / 10.0
    height = (xyz[:, 2] - np.percentile(xyz[:, 2], 2.0)) / 10.0
    votes, house, seen = ctx.label_votes
    share = votes / np.maximum(seen, 1)[:, None]
    src = point_source(ctx.scene).astype(np.float32)
    out = np.concatenate([rel, height[:, None], ctx.rgb, src[:, None], share, (house / np.maximum(seen, 1))[:, None],
                          (seen / 8.0)[:, None], dot_features(ctx)], axis=1).astype(np.float32)
    assert out.shape[1] == N_CHANNELS
    return out


def voxel_pick(xyz: np.ndarray, size: float) -> np.ndarray:
    """(M,) int64 sorted indices: the first point of each occupied voxel of edge ``size`` (all if ``size <= 0``)."""
    if size <= 0 or len(xyz) == 0:
        return np.arange(len(xyz), dtype=np.int64)
    _, first = np.unique(np.floor(np.asarray(xyz) / size).astype(np.int64), axis=0, return_index=True)
    return np.sort(first).astype(np.int64)


def neighbours(xyz: np.ndarray) -> np.ndarray:
    """(N, K_NEAR + K_FAR) int64: the near then the far neighbourhood of each point (repeats when N is small)."""
    n = len(xyz)
    k = K_NEAR + 2 * K_FAR
    if n == 0:
        return np.zeros((0, K_NEAR + K_FAR), np.int64)
    kk = min(k, n)
    _, nb = cKDTree(xyz).query(xyz, k=kk)
    nb = np.asarray(nb, np.int64).reshape(n, kk)
    if kk < k:  # too few points: repeat the farthest
        nb = np.concatenate([nb, np.repeat(nb[:, -1:], k - kk, axis=1)], axis=1)
    return np.concatenate([nb[:, :K_NEAR], nb[:, K_NEAR::2]], axis=1)


def net_inputs(ctx: SceneContext, voxel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the net reads of a scene: the kept point indices (M,) (``voxel_pick``), their features
    (M, ``N_CHANNELS``) float32 and their neighbour lists (M, K_NEAR + K_FAR) among the kept points."""
    keep = voxel_pick(ctx.xyz_f, voxel)
    if len(keep) == 0:
        return keep, np.zeros((0, N_CHANNELS), np.float32), np.zeros((0, K_NEAR + K_FAR), np.int64)
    return keep, point_features(ctx)[keep], neighbours(ctx.xyz_f[keep])


def targets(xyz: np.ndarray, gt_vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point (patch frame): the distance (N,) to the nearest GT vertex (inf if none) and the offset (N, 3) to it."""
    n = len(xyz)
    if len(gt_vertices) == 0:
        return np.full(n, np.inf, np.float32), np.zeros((n, 3), np.float32)
    d, j = cKDTree(gt_vertices).query(xyz)
    return d.astype(np.float32), (gt_vertices[j] - xyz).astype(np.float32)
