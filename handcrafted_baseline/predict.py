"""The handcrafted baseline end to end: detect per view -> lift -> merge -> prune.

``predict(scene, params)`` with default ``Params`` reproduces the organisers'
``predict_wireframe``. A ``SceneMemo`` may be passed to reuse per-view work (blobs,
strokes, projected points) across calls with different params, as the tuner does.
"""
from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

from s23dr.sample import Scene, Wireframe

from .detect import Memo, cached, detect_view
from .lift import lift_view
from .merge import filter_votes, merge_views, prune_far, prune_unconnected, snap_heights
from .params import Params

log = logging.getLogger(__name__)

SceneMemo = dict[int, Memo]  # view index -> its memo; -1 -> scene-level entries


def _sfm_tree(xyz: np.ndarray) -> cKDTree | None:
    return cKDTree(xyz) if len(xyz) else None


def predict(scene: Scene, params: Params = Params(), memo: SceneMemo | None = None) -> Wireframe:
    """Predict the wireframe of ``scene``; the empty solution when nothing survives."""
    scene_memo = memo.setdefault(-1, {}) if memo is not None else None
    xyz, is_apex, view_of, edges, eclass = [], [], [], [], []
    offset = 0
    for i, view in enumerate(scene.views):
        vmemo = memo.setdefault(i, {}) if memo is not None else None
        det = detect_view(view.gestalt, view.ade, params, vmemo)
        if not det.usable:
            continue
        xyz.append(lift_view(view, scene.points, det.xy, params, vmemo))
        is_apex.append(det.is_apex)
        view_of.append(np.full(len(det.xy), i))
        edges.append(det.edges + offset)
        eclass.append(det.eclass)
        offset += len(det.xy)
    if not xyz:
        log.debug("scene %s: no view with two vertices and an edge", scene.order_id)
        return Wireframe.empty()

    g = merge_views(np.concatenate(xyz), np.concatenate(is_apex), np.concatenate(view_of),
                    np.concatenate(edges), np.concatenate(eclass), params)
    g = filter_votes(g, params.min_vertex_views, params.min_edge_views)
    g = prune_far(g, cached(scene_memo, ("sfm",), _sfm_tree, scene.points.xyz), params.prune_dist)
    g = prune_unconnected(g, params.keep_largest)
    if len(g.vertices) < 2 or len(g.edges) < 1:
        log.debug("scene %s: nothing left after pruning", scene.order_id)
        return Wireframe.empty()
    vertices = snap_heights(g.vertices, np.asarray(scene.up, dtype=np.float64), params.snap_th)
    return Wireframe(vertices, g.edges, g.eclass)
