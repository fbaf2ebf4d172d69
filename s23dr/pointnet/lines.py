"""Line ends (not in the paper): Stage-1 blobs where Gestalt edge strokes end, for vertices no view shows as a dot.

A GT vertex ends the roof edges that meet there, and the Gestalt segmentation draws those edges
as strokes (``ridge``, ``rake``, ``eave``, ``hip``, ``valley``, ``flashing``, ``step_flashing``)
even where it draws no vertex dot: on our validation splits 23 % of the vertices that Stage 1
misses are a dot in no view (docs/RESULTS.md §5). Per view, each 8-connected stroke of an edge
class of at least ``min_stroke_px`` pixels (at 1024 px width) gives its two ends: the extreme
pixels along its principal axis (the mean of the pixels within ``end_band_px`` of each
extreme). Ends within ``border_px`` of the image border (the stroke leaves the picture) are
dropped. Ends within ``join_px`` of each other are one *junction* (where edges meet); one
with at least ``min_strokes`` ends (1: every stroke end counts) and farther than ``dot_clearance_px`` from every vertex dot
of the view becomes a disk blob of radius ``blob_px`` at the junction's mean, which
``candidates.view_clusters`` treats like a dot blob of its own class (``line_end``): it
claims the view's points under it, dilated until it holds ``min_points``, and is regrouped and
merged with the others across views.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..colors import GESTALT, GESTALT_EDGE_CLASSES, VERTEX_CLASSES
from ..sample import View
from .gestalt import _COLOUR_INDEX, blob_stats, pixel_crop, subsampled_pixels

#: the Gestalt classes drawn as roof-edge strokes
STROKE_CLASSES: tuple[str, ...] = GESTALT_EDGE_CLASSES


@dataclass(frozen=True)
class LineEndConfig:
    """Stroke-end blobs (see the module docstring); pixel sizes at a 1024-px-wide image."""

    classes: tuple[str, ...] = STROKE_CLASSES
    min_stroke_px: int = 40  # strokes with fewer pixels are noise
    end_band_px: float = 3.0
    border_px: float = 4.0
    join_px: float = 14.0
    min_strokes: int = 1  # 1: every stroke end (recall 0.863 against 0.845 for 2 on 20 tune scenes)
    dot_clearance_px: float = 16.0
    blob_px: int = 4
    work_width: int = 512  # px: the class image is subsampled to at most about this width first


def stroke_ends(view: View, cfg: LineEndConfig = LineEndConfig()) -> np.ndarray:
    """(E, 2) pixel positions (x, y) of the ends of the view's edge strokes (two per stroke).

    Computed on the class image subsampled to at most ``work_width`` pixels across (strokes are
    several pixels wide), vectorised over the strokes of a class: the principal axis of each
    stroke from its pixels' second moments, the ends from the extreme projections on it.
    """
    w = view.colmap.width
    f = max(1, int(round(w / cfg.work_width)))
    k = w / 1024.0 / f  # pixel sizes at 1024 px -> pixels of the subsampled image
    ends: list[np.ndarray] = []
    for name in cfg.classes:
        idx = _COLOUR_INDEX.get(tuple(GESTALT[name]))
        if idx is None:
            continue
        ys, xs = subsampled_pixels(view.gestalt, idx, f)
        if not len(ys):
            continue
        crop, bx, by = pixel_crop(ys, xs)  # the class's bounding box
        n, lab, stats, _ = cv2.connectedComponentsWithStats(crop, connectivity=8, ltype=cv2.CV_32S)
        big = stats[:, cv2.CC_STAT_AREA] >= cfg.min_stroke_px * k * k
        big[0] = False
        if not big.any():
            continue
        comp = lab[ys - by, xs - bx]
        on = big[comp]
        comp = comp[on]
        x = xs[on].astype(np.float64) + 0.5
        y = ys[on].astype(np.float64) + 0.5
        cnt = np.bincount(comp, minlength=n).astype(np.float64)
        c = np.maximum(cnt, 1)
        mx, my = np.bincount(comp, x, n) / c, np.bincount(comp, y, n) / c
        dx, dy = x - mx[comp], y - my[comp]
        sxx, syy, sxy = np.bincount(comp, dx * dx, n), np.bincount(comp, dy * dy, n), np.bincount(comp, dx * dy, n)
        theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # principal axis of each stroke
        s = dx * np.cos(theta)[comp] + dy * np.sin(theta)[comp]
        lo = np.full(n, np.inf)
        hi = np.full(n, -np.inf)
        np.minimum.at(lo, comp, s)
        np.maximum.at(hi, comp, s)
        band = cfg.end_band_px * k
        for sel in (s <= lo[comp] + band, s >= hi[comp] - band):
            m = np.bincount(comp[sel], minlength=n).astype(np.float64)
            ex = np.bincount(comp[sel], x[sel], n) / np.maximum(m, 1)
            ey = np.bincount(comp[sel], y[sel], n) / np.maximum(m, 1)
            ends.append(np.column_stack([ex, ey])[big])
    if not ends:
        return np.zeros((0, 2))
    return np.concatenate(ends) * f  # back to full-size pixel coordinates


def junctions(view: View, cfg: LineEndConfig = LineEndConfig()) -> np.ndarray:
    """(J, 2) pixel positions where ``min_strokes`` stroke ends meet, away from the border and the dots."""
    w, h = view.colmap.width, view.colmap.height
    k = w / 1024.0
    e = stroke_ends(view, cfg)
    if len(e) == 0:
        return np.zeros((0, 2))
    pairs = cKDTree(e).query_pairs(cfg.join_px * k, output_type="ndarray")
    graph = csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(e), len(e)))
    _, group = connected_components(graph, directed=False)
    size = np.bincount(group)
    ok = np.flatnonzero(size >= cfg.min_strokes)
    if not len(ok):
        return np.zeros((0, 2))
    sums = np.zeros((group.max() + 1, 2))
    np.add.at(sums, group, e)
    j = sums[ok] / size[ok, None]
    inside = (j[:, 0] >= cfg.border_px * k) & (j[:, 0] < w - cfg.border_px * k) & \
             (j[:, 1] >= cfg.border_px * k) & (j[:, 1] < h - cfg.border_px * k)
    j = j[inside]
    dots = [blob_stats(view.gestalt, GESTALT[c])[1][1:] for c in VERTEX_CLASSES]
    dots = np.concatenate(dots) if dots else np.zeros((0, 2))
    if len(dots) and len(j):
        j = j[cKDTree(dots).query(j)[0] > cfg.dot_clearance_px * k]
    return j


def line_end_blobs(view: View, cfg: LineEndConfig = LineEndConfig()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Junction disks as ``colour_blobs`` gives dot blobs: label image (H, W), stats (n, 5), centroids (n, 2), row 0 background."""
    w, h = view.colmap.width, view.colmap.height
    j = junctions(view, cfg)
    lab = np.zeros((h, w), dtype=np.int32)
    r = max(1, int(round(cfg.blob_px * w / 1024.0)))
    stats = [np.array([0, 0, w, h, 0])]
    cents = [np.zeros(2)]
    for i, (x, y) in enumerate(j, start=1):
        cv2.circle(lab, (int(x), int(y)), r, i, -1)
        x0, y0 = max(int(x) - r, 0), max(int(y) - r, 0)
        x1, y1 = min(int(x) + r + 1, w), min(int(y) + r + 1, h)
        area = int((lab[y0:y1, x0:x1] == i).sum())
        stats.append(np.array([x0, y0, x1 - x0, y1 - y0, area]))
        cents.append(np.array([x, y]) - 0.5)  # as cv2's centroids: pixel indices
    return lab, np.array(stats, dtype=np.int32), np.array(cents, dtype=np.float64)
