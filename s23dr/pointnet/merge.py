"""Greedy merging of nearby vertices (used by the pipeline, the dot candidates and the training data)."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def merge_vertices(xyz: np.ndarray, weight: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """Greedy merging: the most confident unassigned vertex absorbs the unassigned ones within ``distance``.

    Returns merged positions (weighted means) and the group of each input vertex. Unlike
    connected components of the radius graph, chains of close vertices do not collapse.
    """
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    n = len(xyz)
    group = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return xyz, group
    w = np.maximum(np.asarray(weight, dtype=np.float64).reshape(-1), 1e-6)
    nbrs = cKDTree(xyz).query_ball_point(xyz, r=distance)
    g = 0
    for i in np.argsort(-w, kind="stable"):
        if group[i] >= 0:
            continue
        nb = np.asarray(nbrs[i], dtype=np.int64)
        nb = nb[group[nb] < 0]
        group[nb] = g
        g += 1
    sums = np.zeros((g, 3))
    np.add.at(sums, group, xyz * w[:, None])
    wsum = np.bincount(group, weights=w, minlength=g)
    return sums / wsum[:, None], group
