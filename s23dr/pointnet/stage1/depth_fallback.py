"""The depth fallback (not in the paper): Stage-1 candidates where the COLMAP cloud has a hole.

Where the cloud has a hole (a whole roof plane without points is common) no cluster can land near
the vertex. Each Gestalt vertex blob's pixel centroid is then also lifted to 3D with the view's
depth map at a low percentile of the valid depths around the blob (the roof, not the sky behind an
apex), the map's scale fitted to the view's COLMAP points (median ratio, ``depth_scale``). Lifted
blobs within ``lift_radius`` of each other (transitively) form a group; a group seen from at least
``lift_min_views`` views and farther than ``lift_clearance`` from every regular candidate becomes a
candidate at the group's median, with no member points (``from_depth``). The blobs are the ones
``clusters.view_clusters`` finds, so it lifts them in the same pass (with ``depth_fallback`` set).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ...arrays import unique_sorted
from ...sample import View
from ..gestalt import blob_depths
from .candidates import Candidates



class LiftSettings(Protocol):
    """The depth fallback's settings (``clusters.CandidateConfig`` holds them, beside the clusters')."""

    min_blob_pixels: int
    lift_percentile: float
    lift_grow_px: int
    lift_radius: float
    lift_min_views: int
    lift_clearance: float


@dataclass(frozen=True)
class Lifted:
    """Blob centres lifted to 3D with the scale-fitted depth map: xyz (L, 3), view (L,), class (L,)."""

    xyz: np.ndarray
    view: np.ndarray
    cls: np.ndarray

    @classmethod
    def concat(cls, parts: list["Lifted"]) -> "Lifted":
        """One ``Lifted`` of several."""
        if not parts:
            return cls(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64))
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("xyz", "view", "cls")))


def depth_scale(view: View, xyz: np.ndarray) -> float:
    """Median ratio of COLMAP camera depth to depth-map value over the view's observed points (1 if unknown)."""
    obs = np.asarray(view.point_idx, dtype=np.int64)
    if len(obs) == 0:
        return 1.0
    uv, z = view.colmap.project(xyz[obs])
    ok = view.colmap.in_image(uv, z) & np.isfinite(uv).all(axis=1)
    px = np.floor(uv[ok]).astype(np.int64)
    d = view.depth[px[:, 1], px[:, 0]].astype(np.float64)
    good = d > 0
    return float(np.median(z[ok][good] / d[good])) if good.sum() >= 10 else 1.0


def lift_blobs(view: View, stats: np.ndarray, cents: np.ndarray, scale: float, cfg: LiftSettings,
                view_index: int, ci: int) -> Lifted:
    """Blob centroids lifted at a low percentile of the valid depths around each blob (roof, not sky)."""
    ok = stats[:, cv2.CC_STAT_AREA] >= cfg.min_blob_pixels
    z = blob_depths(view.depth, stats[ok], cfg.lift_grow_px, cfg.lift_percentile) * scale
    keep = z > 0
    if not keep.any():
        return Lifted.concat([])
    pts = view.colmap.unproject(cents[ok][keep] + 0.5, z[keep])  # pixel index -> pixel centre
    n = int(keep.sum())
    return Lifted(pts, np.full(n, view_index, np.int64), np.full(n, ci, np.int64))


def depth_candidates(lifted: Lifted, existing: np.ndarray, cfg: LiftSettings, n_classes: int) -> Candidates:
    """Groups of lifted blobs seen from ``lift_min_views`` views, away from ``existing`` centres."""
    if len(lifted.xyz) == 0:
        return Candidates.empty(n_classes)
    n = len(lifted.xyz)
    pairs = cKDTree(lifted.xyz).query_pairs(cfg.lift_radius, output_type="ndarray")
    graph = csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, group = connected_components(graph, directed=False)
    n_groups = int(group.max()) + 1
    views = unique_sorted(group * (int(lifted.view.max()) + 1) + lifted.view) // (int(lifted.view.max()) + 1)
    n_views = np.bincount(views, minlength=n_groups)
    ok = np.flatnonzero(n_views >= cfg.lift_min_views)
    centers = np.array([np.median(lifted.xyz[group == g], axis=0) for g in ok]).reshape(-1, 3)
    if len(existing) and len(centers):
        far = cKDTree(existing).query(centers)[0] > cfg.lift_clearance
        ok, centers = ok[far], centers[far]
    votes = np.zeros((n_groups, n_classes), dtype=np.int64)
    np.add.at(votes, (group, lifted.cls), 1)
    k = len(ok)
    return Candidates(centers, np.zeros(0, np.int64), np.zeros(k + 1, np.int64), votes[ok],
                      n_views[ok].astype(np.int64), np.ones(k, dtype=bool))
