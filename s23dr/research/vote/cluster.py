"""Votes -> clusters, vectorised: density peaks within a radius.

Each vote ``i`` (a position and a weight, its objectness) has a density: the summed weight of the
votes within ``radius`` of it (itself included). A vote is a *peak* when no vote within ``radius``
has a higher density (ties: the lower index wins), so two peaks are never within ``radius`` of
each other. Each peak's cluster is the votes within ``radius`` of it: its centre is their
weighted mean, its score their summed weight (the peak's density). A vote may count towards
two peaks' clusters; the peaks themselves are distinct.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree


def cluster_votes(votes: np.ndarray, weights: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Cluster centres (C, 3) and scores (C,) of ``votes`` (V, 3) with ``weights`` (V,), best score first."""
    votes = np.asarray(votes, np.float64).reshape(-1, 3)
    w = np.asarray(weights, np.float64).reshape(-1)
    v = len(votes)
    if v == 0:
        return np.zeros((0, 3)), np.zeros(0)
    pairs = cKDTree(votes).query_pairs(radius, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(v)])
    j = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(v)])
    adj = coo_matrix((np.ones(len(i)), (i, j)), shape=(v, v)).tocsr()
    density = adj @ w
    # i is beaten by a neighbour j with a higher density (or the same density and a lower index)
    beaten = (density[j] > density[i]) | ((density[j] == density[i]) & (j < i))
    peak = np.ones(v, bool)
    peak[i[beaten]] = False
    p = np.flatnonzero(peak)
    rows = adj[p]  # (C, V) the votes of each peak's cluster
    score = rows @ w
    centres = (rows @ (votes * w[:, None])) / np.maximum(score, 1e-12)[:, None]
    order = np.argsort(-score, kind="stable")
    return centres[order], score[order]
