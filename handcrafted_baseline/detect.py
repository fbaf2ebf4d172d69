"""2D wireframe detection in one view from its Gestalt (and ADE) segmentation.

Vertices are the centroids of the connected blobs of the vertex classes (apex,
eave_end_point); every connected stroke of an edge class (after a morphological close)
is fitted with a least-squares line, cut to the extent of its pixels, and joined to the
vertex blob nearest to each end among the blobs within ``edge_th`` px of the segment.
Vertices on ADE background classes are dropped. Everything is vectorised over pixels,
components and vertices.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from s23dr.colors import ADE, EDGE_CLASSES, GESTALT

from .params import Params

Memo = dict[tuple, Any]


@dataclass(frozen=True)
class Blobs:
    """Connected blobs of one vertex class: centroids (N, 2) in px and areas (N,)."""

    xy: np.ndarray
    area: np.ndarray


@dataclass(frozen=True)
class Segments:
    """Fitted stroke segments of one edge class: end points (S, 2) each, pixel counts (S,)."""

    p1: np.ndarray
    p2: np.ndarray
    npix: np.ndarray


@dataclass(frozen=True)
class Detections:
    """2D wireframe of one view: vertices (N, 2) px, their class names, edges (M, 2), edge classes (M,)."""

    xy: np.ndarray
    vclass: np.ndarray  # (N,) vertex class names
    edges: np.ndarray  # (M, 2) sorted index pairs into xy (duplicates allowed)
    eclass: np.ndarray  # (M,) HoHo edge class ids

    @property
    def is_apex(self) -> np.ndarray:
        """(N,) True for apex vertices (the official merge keeps apex and non-apex apart)."""
        return self.vclass == "apex"

    @property
    def usable(self) -> bool:
        """At least two vertices and one edge, as the official requires of a view."""
        return len(self.xy) >= 2 and len(self.edges) >= 1


def color_mask(seg: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    """uint8 mask of ``seg`` pixels matching ``rgb`` as ``cv2.inRange(seg, rgb-0.5, rgb+0.5)``.

    This is the official matching; note OpenCV rounds the bounds half-to-even, so odd
    channel values also accept +-1.
    """
    c = np.asarray(rgb, dtype=np.float64)
    return cv2.inRange(seg, c - 0.5, c + 0.5)


def _crop(mask: np.ndarray, pad: int) -> tuple[np.ndarray, int, int] | None:
    """The mask cut to its non-zero bounding box plus ``pad`` px, and the cut's origin; None if empty.

    The origin is even: OpenCV labels components in the raster order of 2x2 blocks, so an
    even cut keeps the label order of the full image (the official's vertex order).
    """
    x, y, w, h = cv2.boundingRect(mask)
    if w == 0 or h == 0:
        return None
    x0, y0 = max(0, x - pad) & ~1, max(0, y - pad) & ~1
    x1, y1 = min(mask.shape[1], x + w + pad), min(mask.shape[0], y + h + pad)
    return np.ascontiguousarray(mask[y0:y1, x0:x1]), x0, y0


def vertex_blobs(gestalt: np.ndarray, cls: str) -> Blobs:
    """8-connected blobs of a Gestalt vertex class (labelled inside the mask's bounding box)."""
    crop = _crop(color_mask(gestalt, GESTALT[cls]), 0)
    if crop is None:
        return Blobs(np.zeros((0, 2)), np.zeros(0, dtype=np.int64))
    mask, x0, y0 = crop
    _, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    xy = np.asarray(centroids[1:], dtype=np.float64) + [x0, y0]
    return Blobs(xy, stats[1:, cv2.CC_STAT_AREA].astype(np.int64))


def edge_segments(gestalt: np.ndarray, cls: str, close_kernel: int) -> Segments:
    """Least-squares segments of the 8-connected strokes of a Gestalt edge class.

    Reproduces ``cv2.fitLine(DIST_L2)`` per component (the angle of the principal axis,
    in float32 as OpenCV computes it) for all components at once.
    """
    empty = Segments(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64))
    # A close only reaches 2 * (k // 2) px beyond the strokes: a k px margin keeps it exact.
    crop = _crop(color_mask(gestalt, GESTALT[cls]), close_kernel)
    if crop is None:
        return empty
    mask, cx, cy = crop
    if close_kernel > 0:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((close_kernel, close_kernel), np.uint8))
    n, labels, _, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    if n < 2:
        return empty
    ys, xs = np.nonzero(labels)
    lab = labels[ys, xs]
    xs = xs.astype(np.float64) + cx
    ys = ys.astype(np.float64) + cy
    cnt = np.bincount(lab, minlength=n).astype(np.float64)
    cnt[0] = 1.0  # background, unused
    mx = np.bincount(lab, xs, n) / cnt
    my = np.bincount(lab, ys, n) / cnt
    dx2 = np.bincount(lab, xs * xs, n) / cnt - mx * mx
    dy2 = np.bincount(lab, ys * ys, n) / cnt - my * my
    dxy = np.bincount(lab, xs * ys, n) / cnt - mx * my
    theta = np.arctan2(2 * dxy, dx2 - dy2).astype(np.float32) / np.float32(2)
    vx = np.cos(theta.astype(np.float64)).astype(np.float32).astype(np.float64)
    vy = np.sin(theta.astype(np.float64)).astype(np.float32).astype(np.float64)
    x0 = mx.astype(np.float32).astype(np.float64)
    y0 = my.astype(np.float32).astype(np.float64)

    proj = (xs - x0[lab]) * vx[lab] + (ys - y0[lab]) * vy[lab]
    order = np.argsort(lab, kind="stable")
    starts = np.searchsorted(lab[order], np.arange(1, n))
    tmin = np.minimum.reduceat(proj[order], starts)
    tmax = np.maximum.reduceat(proj[order], starts)
    ids = np.arange(1, n)
    p1 = np.column_stack([x0[ids] + tmin * vx[ids], y0[ids] + tmin * vy[ids]])
    p2 = np.column_stack([x0[ids] + tmax * vx[ids], y0[ids] + tmax * vy[ids]])
    return Segments(p1, p2, cnt[ids].astype(np.int64))


def point_segment_dist(pts: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """(S, N) distances of points (N, 2) to segments p1->p2 (S, 2); degenerate ones act as points."""
    d = p2 - p1
    degenerate = np.isclose(p1, p2).all(axis=1)
    len2 = np.where(degenerate, 1.0, (d * d).sum(axis=1))
    w = pts[None, :, :] - p1[:, None, :]
    t = np.clip((w * d[:, None, :]).sum(axis=2) / len2[:, None], 0.0, 1.0)
    t[degenerate] = 0.0
    foot = p1[:, None, :] + t[..., None] * d[:, None, :]
    return np.linalg.norm(pts[None, :, :] - foot, axis=2)


def connect(xy: np.ndarray, segs: Segments, edge_th: float) -> np.ndarray:
    """One edge per segment: the near vertex closest to each end, if there are two distinct ones."""
    if len(xy) < 2 or len(segs.p1) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    near = point_segment_dist(xy, segs.p1, segs.p2) <= edge_th
    d1 = np.where(near, np.linalg.norm(xy[None] - segs.p1[:, None], axis=2), np.inf)
    d2 = np.where(near, np.linalg.norm(xy[None] - segs.p2[:, None], axis=2), np.inf)
    a, b = d1.argmin(axis=1), d2.argmin(axis=1)
    ok = (near.sum(axis=1) >= 2) & (a != b)
    return np.sort(np.column_stack([a[ok], b[ok]]), axis=1).astype(np.int64)


def background_mask(ade: np.ndarray, classes: tuple[str, ...]) -> np.ndarray:
    """Boolean (H, W) mask of the ADE background classes."""
    mask = np.zeros(ade.shape[:2], dtype=bool)
    for cls in classes:
        mask |= color_mask(ade, ADE[cls]) > 0
    return mask


def cached(memo: Memo | None, key: tuple, fn: Any, *args: Any) -> Any:
    """``fn(*args)``, stored in ``memo`` under ``key`` when a memo is given."""
    if memo is None:
        return fn(*args)
    if key not in memo:
        memo[key] = fn(*args)
    return memo[key]


def detect_view(gestalt: np.ndarray, ade: np.ndarray, params: Params, memo: Memo | None = None) -> Detections:
    """The 2D wireframe of one view; ``memo`` caches per-class blobs and strokes across calls."""
    scale = params.px_scale(gestalt.shape[1])
    kernel = params.close_kernel
    if scale != 1 and kernel > 0:
        kernel = max(1, round(kernel * scale))
    xy_parts, cls_parts = [], []
    for cls in params.vertex_classes:
        blobs: Blobs = cached(memo, ("blobs", cls), vertex_blobs, gestalt, cls)
        keep = blobs.area >= params.min_blob_px * scale * scale
        xy_parts.append(blobs.xy[keep])
        cls_parts.append(np.full(int(keep.sum()), cls, dtype=object))
    xy = np.concatenate(xy_parts) if xy_parts else np.zeros((0, 2))
    vclass = np.concatenate(cls_parts) if cls_parts else np.zeros(0, dtype=object)

    edge_parts, eclass_parts = [], []
    for cls in params.edge_classes:
        segs: Segments = cached(memo, ("segs", cls, kernel), edge_segments, gestalt, cls, kernel)
        keep = segs.npix >= params.min_stroke_px
        e = connect(xy, Segments(segs.p1[keep], segs.p2[keep], segs.npix[keep]), params.edge_th * scale)
        edge_parts.append(e)
        eclass_parts.append(np.full(len(e), EDGE_CLASSES[cls], dtype=np.int64))
    edges = np.concatenate(edge_parts) if edge_parts else np.zeros((0, 2), dtype=np.int64)
    eclass = np.concatenate(eclass_parts) if eclass_parts else np.zeros(0, dtype=np.int64)

    if params.background_classes and len(xy):
        bg = cached(memo, ("bg", params.background_classes), background_mask, ade, params.background_classes)
        h, w = bg.shape
        px = np.clip(np.rint(xy).astype(np.int64), 0, [w - 1, h - 1])
        keep = ~bg[px[:, 1], px[:, 0]]
        if not keep.all():
            new_index = np.cumsum(keep) - 1
            ok = keep[edges].all(axis=1) if len(edges) else np.zeros(0, dtype=bool)
            edges, eclass = new_index[edges[ok]], eclass[ok]
            xy, vclass = xy[keep], vclass[keep]
    return Detections(xy, vclass, edges.reshape(-1, 2), eclass)
