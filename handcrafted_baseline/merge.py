"""Merging per-view 3D vertices across views, and pruning the merged wireframe.

The official merge is not a transitive closure: each not-yet-covered vertex ``k`` (in
order) opens a group of its 2-hop neighbourhood under "same type and within ``merge_th``";
a vertex may fall in several groups (each mean includes it) and maps to the last one.
``merge_mode="components"`` uses connected components instead. Edges are mapped to the
groups, self-loops dropped and duplicates removed in first-occurrence order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .params import Params


@dataclass(frozen=True)
class Graph:
    """A 3D wireframe under construction, with per-vertex and per-edge view votes."""

    vertices: np.ndarray  # (N, 3)
    edges: np.ndarray  # (M, 2) int64
    eclass: np.ndarray  # (M,) int64
    vertex_views: np.ndarray  # (N,) number of distinct views per vertex
    edge_views: np.ndarray  # (M,) number of distinct views per edge

    def subset(self, keep: np.ndarray) -> "Graph":
        """The graph on the vertices ``keep`` (bool (N,)); edges need both ends kept; order kept."""
        new_index = np.cumsum(keep) - 1
        ok = keep[self.edges].all(axis=1) if len(self.edges) else np.zeros(0, dtype=bool)
        return Graph(self.vertices[keep], new_index[self.edges[ok]].reshape(-1, 2), self.eclass[ok],
                     self.vertex_views[keep], self.edge_views[ok])

    def keep_edges(self, ok: np.ndarray) -> "Graph":
        """The graph with only the edges ``ok`` (bool (M,))."""
        return Graph(self.vertices, self.edges[ok], self.eclass[ok], self.vertex_views, self.edge_views[ok])


def official_groups(adj: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Groups of the official merge from a symmetric boolean adjacency (with diagonal).

    Returns the member indices of each group and the group each vertex maps to (the last).
    """
    n = len(adj)
    reach = (adj.astype(np.float32) @ adj.astype(np.float32)) > 0
    covered = np.zeros(n, dtype=bool)
    target = np.zeros(n, dtype=np.int64)
    groups: list[np.ndarray] = []
    for k in range(n):
        if covered[k]:
            continue
        members = np.flatnonzero(reach[k])
        target[members] = len(groups)
        covered[members] = True
        groups.append(members)
    return groups, target


def component_groups(adj: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Groups as connected components, numbered by their smallest member."""
    _, labels = connected_components(csr_matrix(adj), directed=False)
    _, first, target = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    target = rank[target]
    groups = [np.flatnonzero(target == g) for g in range(len(order))]
    return groups, target


def merge_views(xyz: np.ndarray, is_apex: np.ndarray, view_of: np.ndarray, edges: np.ndarray,
                eclass: np.ndarray, params: Params) -> Graph:
    """Merge the concatenated per-view vertices (N, 3) and their edges (M, 2) into one graph."""
    n = len(xyz)
    if n == 0:
        return Graph(np.zeros((0, 3)), np.zeros((0, 2), np.int64), np.zeros(0, np.int64),
                     np.zeros(0, np.int64), np.zeros(0, np.int64))
    dist = np.sqrt(((xyz[:, None, :] - xyz[None, :, :]) ** 2).sum(axis=-1))
    adj = dist <= params.merge_th
    if params.merge_same_type:
        adj &= is_apex[:, None] == is_apex[None, :]
    groups, target = official_groups(adj) if params.merge_mode == "official" else component_groups(adj)
    vertices = np.stack([xyz[g].mean(axis=0) for g in groups])
    n_views = int(view_of.max()) + 1
    vviews = np.zeros((len(groups), n_views), dtype=bool)
    for gi, g in enumerate(groups):
        vviews[gi, view_of[g]] = True

    new_edges = np.sort(target[edges], axis=1) if len(edges) else np.zeros((0, 2), np.int64)
    ok = new_edges[:, 0] != new_edges[:, 1]
    new_edges, new_class, src_view = new_edges[ok], eclass[ok], view_of[edges[ok, 0]]
    if len(new_edges) == 0:
        return Graph(vertices, new_edges, new_class, vviews.sum(axis=1), np.zeros(0, np.int64))
    key = new_edges[:, 0] * len(groups) + new_edges[:, 1]
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    eviews = np.zeros((len(first), n_views), dtype=bool)
    eviews[inverse.reshape(-1), src_view] = True
    order = np.argsort(first)  # first-occurrence order, as a dict would keep them
    return Graph(vertices, new_edges[first[order]], new_class[first[order]], vviews.sum(axis=1),
                 eviews[order].sum(axis=1))


def filter_votes(g: Graph, min_vertex_views: int, min_edge_views: int) -> Graph:
    """Drop edges drawn in fewer than ``min_edge_views`` views and vertices seen in fewer than ``min_vertex_views``."""
    if min_edge_views > 1:
        g = g.keep_edges(g.edge_views >= min_edge_views)
    if min_vertex_views > 1:
        g = g.subset(g.vertex_views >= min_vertex_views)
    return g


def prune_far(g: Graph, sfm: cKDTree | None, max_dist: float) -> Graph:
    """Drop vertices farther than ``max_dist`` from every SfM point (``sfm``: their KD-tree; None keeps all)."""
    if len(g.vertices) == 0 or sfm is None:
        return g
    d, _ = sfm.query(g.vertices, k=1)
    return g.subset(d <= max_dist)


def prune_unconnected(g: Graph, keep_largest: bool) -> Graph:
    """Drop vertices without edges; with ``keep_largest`` keep only the largest component."""
    used = np.zeros(len(g.vertices), dtype=bool)
    used[g.edges.reshape(-1)] = True
    if keep_largest and used.any():
        n = len(g.vertices)
        adj = csr_matrix((np.ones(len(g.edges)), (g.edges[:, 0], g.edges[:, 1])), shape=(n, n))
        _, labels = connected_components(adj, directed=False)
        sizes = np.bincount(labels[used])
        best = set(np.flatnonzero(sizes == sizes.max()).tolist())
        # Ties go to the component met first in the iteration order of the official's set of used vertices.
        first = next(i for i in set(g.edges.reshape(-1).tolist()) if labels[i] in best)
        used &= labels == labels[first]
    return g.subset(used)


def snap_heights(vertices: np.ndarray, up: np.ndarray, th: float) -> np.ndarray:
    """Snap heights along ``up`` of vertices whose sorted heights chain within ``th`` to their mean."""
    if th <= 0 or len(vertices) < 2:
        return vertices
    h = vertices @ up
    order = np.argsort(h)
    group = np.concatenate([[0], np.cumsum(np.diff(h[order]) > th)])
    mean = np.bincount(group, h[order]) / np.bincount(group)
    new_h = np.empty_like(h)
    new_h[order] = mean[group]
    return vertices + (new_h - h)[:, None] * up[None, :]
