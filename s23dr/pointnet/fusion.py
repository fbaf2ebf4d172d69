"""Depth fused and aligned (not in the paper): monocular depth points where the COLMAP cloud has holes.

The paper's Stage 1 clusters COLMAP points under the Gestalt vertex dots, so a vertex with no
COLMAP point near it (a whole roof plane without points is common) gets no candidate: on our
validation splits 91 % of the missed GT vertices have no COLMAP point within 0.5 m
(docs/RESULTS.md). Every view also has a metric depth map (Metric3Dv2 in 2025, MoGe in
2026) whose scale is off by 5-15 % and which has a low-frequency error on top. This module

1. **aligns** each view's depth map to the COLMAP points that view observes: a robust fit of the
   camera depth ``z`` of those points against the map's value ``d`` under them (``fit``):
   ``"scale"``: ``z = s d`` (median ratio, what the depth fallback of ``candidates.py`` does);
   ``"scale_shift"``: ``z = s d + b``; ``"plane"``: ``z = s d + b + c_u u + c_v v`` (a low-order
   correction over the image, ``u, v`` in half-widths from the centre); each by least squares on
   the points whose residual is within ``trim`` robust deviations (MAD) of the last fit,
   ``iterations`` times. A view with fewer than ``min_fit_points`` usable points adds nothing;
2. **samples** each aligned map every ``stride_px`` pixels (at 1024 px width) on the house
   (Gestalt classes other than ``unclassified`` / ``unknown``: the Gestalt segmentation sees
   through trees and cars), away from depth discontinuities (``max_jump``: the map's relative
   range over the sample's 3x3 neighbourhood of samples; the mixed "flying" pixels of a
   monocular map lie there), and lifts the samples with the view's COLMAP camera;
3. **fuses** the lifted samples that lie farther than ``hole_radius`` from every COLMAP point
   into the cloud: where COLMAP has points they are kept as they are, and the paper's Stage 1 is
   unchanged there.

``fuse(scene, cfg)`` returns a ``Scene`` whose points are the COLMAP points followed by the
depth points (colour: neutral grey, COLMAP id -1, track length 0), whose views observe their own
depth points as well as their COLMAP tracks (so Stage 1's ``points="observed"`` clusters take
them under the view's dots), and whose ``extras`` hold ``point_source`` (N,) uint8 (0 COLMAP,
1 depth; the patches' point-source flag, ``patches.py``), ``n_colmap_points`` and the scene it
was made of (``unfused``). Everything downstream (candidates, patches, pair proposals) reads the
fused scene as it would a denser COLMAP cloud.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..colors import GESTALT
from ..sample import Points, Scene, View
from .gestalt import GESTALT_COLOURS, NO_CLASS, gestalt_classes

log = logging.getLogger(__name__)

#: the ``point_source`` values of a fused scene's points
COLMAP, DEPTH = 0, 1
FITS = ("scale", "scale_shift", "plane")


@dataclass(frozen=True)
class FusionConfig:
    """Depth alignment and fusion settings (not in the paper; see the module docstring)."""

    fit: str = "scale_shift"  # "scale" | "scale_shift" | "plane"
    trim: float = 2.5  # robust deviations (1.4826 MAD) a fit point's residual may have
    iterations: int = 3
    min_fit_points: int = 20  # a view with fewer observed points with depth adds no depth points
    stride_px: float = 8.0  # one depth sample every this many pixels (at 1024 px width)
    #: relative depth range over a sample's 3x3 sample neighbourhood: 0.1 gave the best recall of
    #: 0.02 / 0.05 / 0.1 / 0.2 / 1 on 40 tune scenes
    max_jump: float = 0.1
    hole_radius: float = 0.5  # m: samples this close to a COLMAP point are not added
    max_depth: float = 60.0  # m: farther samples are dropped
    #: Gestalt classes whose pixels are sampled: every house part
    exclude_classes: tuple[str, ...] = ("unclassified", "unknown")

    def __post_init__(self) -> None:
        """Reject an unknown fit early."""
        if self.fit not in FITS:
            raise ValueError(f"unknown depth fit {self.fit!r}; choose from {FITS}")


@dataclass(frozen=True)
class DepthFit:
    """One view's alignment ``z = scale * d + shift + cu * u + cv * v`` and the points it was fitted on."""

    scale: float
    shift: float = 0.0
    cu: float = 0.0
    cv: float = 0.0
    n_points: int = 0
    residual: float = float("nan")  # robust deviation (1.4826 MAD) of the final residuals, metres

    def apply(self, d: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Aligned camera depth of map values ``d`` at normalised pixel coordinates ``u``, ``v``."""
        return self.scale * d + self.shift + self.cu * u + self.cv * v


def _normalised(px: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates in half-widths from the image centre (the ``plane`` fit's ``u``, ``v``)."""
    half = width / 2.0
    return (px[:, 0] - half) / half, (px[:, 1] - height / 2.0) / half


def fit_depth(view: View, xyz: np.ndarray, cfg: FusionConfig = FusionConfig()) -> DepthFit | None:
    """The robust alignment of ``view``'s depth map to the COLMAP points it observes (None: too few)."""
    obs = np.asarray(view.point_idx, dtype=np.int64)
    if len(obs) < cfg.min_fit_points:
        return None
    cam = view.colmap
    uv, z = cam.project(xyz[obs])
    ok = cam.in_image(uv, z) & np.isfinite(uv).all(axis=1)
    px = np.floor(uv[ok]).astype(np.int64)
    z = z[ok]
    d = view.depth[px[:, 1], px[:, 0]].astype(np.float64)
    good = d > 0
    px, z, d = px[good], z[good], d[good]
    if len(d) < cfg.min_fit_points:
        return None
    u, v = _normalised(px + 0.5, cam.width, cam.height)
    cols = {"scale": [d], "scale_shift": [d, np.ones_like(d)], "plane": [d, np.ones_like(d), u, v]}[cfg.fit]
    A = np.column_stack(cols)
    use = np.ones(len(d), dtype=bool)
    coef = np.array([np.median(z / d)] + [0.0] * (A.shape[1] - 1))  # start: the median ratio
    for _ in range(max(1, cfg.iterations)):
        res = z - A @ coef
        sigma = 1.4826 * np.median(np.abs(res - np.median(res))) + 1e-6
        use = np.abs(res) <= cfg.trim * sigma
        if use.sum() < max(cfg.min_fit_points, A.shape[1] + 1):
            break
        coef = np.linalg.lstsq(A[use], z[use], rcond=None)[0]
    if not np.isfinite(coef).all() or coef[0] <= 0:
        return None
    coef = np.concatenate([coef, np.zeros(4 - len(coef))])
    res = z - A @ coef[: A.shape[1]]
    sigma = float(1.4826 * np.median(np.abs(res - np.median(res))))
    return DepthFit(float(coef[0]), float(coef[1]), float(coef[2]), float(coef[3]), int(use.sum()), sigma)


def _house_lut(exclude: tuple[str, ...]) -> np.ndarray:
    """(256,) bool over ``gestalt_classes`` values: True for the sampled (house) classes."""
    lut = np.zeros(256, dtype=bool)
    bad = {tuple(GESTALT[n]) for n in exclude if n in GESTALT}
    for i, c in enumerate(GESTALT_COLOURS):
        lut[i] = c not in bad
    lut[NO_CLASS] = False
    return lut


def view_depth_points(view: View, fit: DepthFit, cfg: FusionConfig = FusionConfig()) -> np.ndarray:
    """World points (M, 3) lifted from ``view``'s aligned depth map on its house pixels (see the module doc)."""
    cam = view.colmap
    w, h = cam.width, cam.height
    step = max(1, int(round(cfg.stride_px * w / 1024.0)))
    ys = np.arange(step // 2, h, step)
    xs = np.arange(step // 2, w, step)
    d = view.depth[np.ix_(ys, xs)].astype(np.float32)
    cls = gestalt_classes(view.gestalt)[np.ix_(ys, xs)]
    keep = _house_lut(cfg.exclude_classes)[cls] & (d > 0)
    # depth discontinuities: the range of the valid neighbours among the 3x3 samples around each sample
    big = np.float32(1e9)
    hi = cv2.dilate(np.where(d > 0, d, -big), np.ones((3, 3), np.uint8))
    lo = cv2.erode(np.where(d > 0, d, big), np.ones((3, 3), np.uint8))
    keep &= (hi - lo) <= cfg.max_jump * np.maximum(d, 1e-6)
    yy, xx = np.nonzero(keep)
    if len(yy) == 0:
        return np.zeros((0, 3))
    px = np.column_stack([xs[xx], ys[yy]]).astype(np.float64) + 0.5
    u, v = _normalised(px, w, h)
    z = fit.apply(d[yy, xx].astype(np.float64), u, v)
    ok = (z > 0) & (z <= cfg.max_depth)
    return cam.unproject(px[ok], z[ok])


def point_source(scene: Scene) -> np.ndarray:
    """(N,) uint8 per point of ``scene``: ``COLMAP`` (0) or ``DEPTH`` (1) (all COLMAP for an unfused scene)."""
    src = scene.extras.get("point_source")
    return np.asarray(src, dtype=np.uint8) if src is not None else np.zeros(len(scene.points), np.uint8)


def fuse(scene: Scene, cfg: FusionConfig = FusionConfig()) -> Scene:
    """``scene`` with its views' aligned depth points added where the COLMAP cloud has holes (module doc)."""
    if "point_source" in scene.extras:  # already fused
        return scene
    xyz = np.asarray(scene.points.xyz, dtype=np.float64)
    tree = cKDTree(xyz) if len(xyz) else None
    parts: list[np.ndarray] = []
    owners: list[int] = []
    fits: list[DepthFit | None] = []
    for vi, view in enumerate(scene.views):
        fit = fit_depth(view, xyz, cfg) if len(xyz) else None
        fits.append(fit)
        if fit is None:
            continue
        pts = view_depth_points(view, fit, cfg)
        if tree is not None and len(pts):
            pts = pts[tree.query(pts, distance_upper_bound=cfg.hole_radius)[0] > cfg.hole_radius]
        if len(pts):
            parts.append(pts)
            owners.append(vi)
    n0 = len(xyz)
    added = np.concatenate(parts) if parts else np.zeros((0, 3))
    m = len(added)
    pts = scene.points
    fused = Points(np.concatenate([xyz, added]),
                   np.concatenate([np.asarray(pts.rgb, dtype=np.uint8).reshape(-1, 3), np.full((m, 3), 128, np.uint8)]),
                   np.concatenate([np.asarray(pts.ids).reshape(-1), np.full(m, -1, dtype=np.asarray(pts.ids).dtype)]),
                   np.concatenate([np.asarray(pts.track_len).reshape(-1),
                                   np.zeros(m, dtype=np.asarray(pts.track_len).dtype)]))
    views = list(scene.views)
    start = n0
    for vi, p in zip(owners, parts):
        own = np.arange(start, start + len(p), dtype=np.int64)
        views[vi] = replace(views[vi], point_idx=np.concatenate([np.asarray(views[vi].point_idx, np.int64), own]))
        start += len(p)
    source = np.concatenate([np.zeros(n0, np.uint8), np.ones(m, np.uint8)])
    extras = {**scene.extras, "point_source": source, "n_colmap_points": n0, "unfused": scene, "depth_fits": fits}
    log.debug("scene %s: %d depth points fused into %d COLMAP points (%d of %d views aligned)", scene.order_id, m,
              n0, sum(f is not None for f in fits), len(fits))
    return replace(scene, points=fused, views=views, extras=extras)


def unfused(scene: Scene) -> Scene:
    """The scene a fused one was made of (``scene`` itself when it is not fused)."""
    return scene.extras.get("unfused", scene)
