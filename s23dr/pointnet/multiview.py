"""Multi-view vertex refinement (not in the paper): triangulate refined vertices from Gestalt dots.

VertexNet moves a candidate to within ~0.32 m of its vertex (docs/RESULTS.md). The Gestalt
vertex dots (``apex``, ``eave_end_point``, ``flashing_end_point``) mark the same vertex in
every view that sees it, with an error of a few pixels, i.e. a few centimetres at the
cameras' distances, so triangulating them is far more precise, where two or more views see
the vertex.

For each vertex estimate ``x0`` and each view: project ``x0`` with the view's COLMAP camera
and take the nearest dot centroid (any vertex class) within ``match_m`` metres at the
vertex's depth, and only where the dot is the estimate's own: where another estimate farther than
``ownership`` metres projects nearer the dot, the dot is that one's (a vertex hidden in a view would
otherwise take the dot of a neighbour the view shows, and two such wrong rays agree well enough to pass
the gate). Each match is a ray from the camera centre through the dot. The refined
vertex is the MAP point of a Gaussian prior ``N(x0, prior_sigma^2 I)`` and one isotropic
Gaussian per ray on the point's perpendicular distance, ``sigma_i = pixel_sigma * z_i / f_i``:

    (w0 I + sum_i w_i P_i) x = w0 x0 + sum_i w_i P_i c_i,    P_i = I - d_i d_i^T,

with ``w = 1 / sigma^2``. Matches whose reprojection of the solution lies more than
``gate_px`` from their dot are dropped and the system solved again (``rejection``: all of them at once,
``iterations`` times, or the worst of each vertex one at a time).
A vertex keeps ``x0`` unless ``min_views`` views remain and the solution moved at most
``max_shift``. Everything is vectorised over (vertex, view) pairs.

Candidates from dots (``dot_candidates``). Stage 1 finds no candidate where the COLMAP cloud
has a hole, and a third of the GT vertices of our synthetic scenes lie in one. Where two
views see such a vertex, their dots still meet in 3D: every pair of same-class dots of two
views whose rays pass within ``pair_gap`` of each other (at an angle of at least
``min_angle_deg``) is a hypothesis at the rays' closest point. A hypothesis counts as
*support* each view with a same-class dot within ``gate_px`` of its projection; those with
``min_support`` views, within ``max_cloud_distance`` of some COLMAP point and farther than
``clearance`` from every Stage-1 candidate are merged (greedily, by support, within
``merge_distance``) and triangulated from all their views.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..colors import GESTALT, VERTEX_CLASSES
from ..sample import Scene, View
from .stage1.candidates import Candidates
from .stage1.depth_fallback import depth_scale
from .gestalt import blob_depths, blob_stats
from .merge import merge_vertices

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MultiViewConfig:
    """Triangulation settings (not in the paper; see the module docstring)."""

    vertex_classes: tuple[str, ...] = VERTEX_CLASSES
    min_blob_pixels: int = 2  # dots smaller than this are noise
    depth_percentile: float = 25.0  # a dot's depth: this percentile of the depths around it
    depth_grow_px: int = 3
    match_m: float = 1.0  # m at the vertex's depth: how far from x0's projection a dot may be
    #: pixel sizes are at a 1024-px-wide image and scaled to each view's width (camera errors are angular)
    pixel_sigma: float = 4.0  # px: dot centroid error, camera pose error included
    prior_sigma: float = 0.3  # m: the VertexNet estimate's error
    gate_px: float = 16.0  # px: matches whose reprojection error exceeds this are dropped
    #: how: "all": every match beyond the gate at once, ``iterations`` times, each round from all matches again
    #: (a wrong dot that pulls the solution off can take the right ones with it, and the vertex goes
    #: untriangulated); "worst": per vertex the match of largest error beyond the gate, one at a time, solving
    #: again after each (one wrong dot then costs only itself, but two wrong dots that agree can outvote the
    #: right ones, and a dropped match never comes back). On our validation splits the two are within noise
    rejection: str = "all"
    iterations: int = 2  # rounds of the "all" rejection
    min_views: int = 2
    max_shift: float = 1.0  # m: a solution farther than this from x0 is not trusted
    #: m; 0 = off: a dot is matched only to the estimate whose projection lies nearest it (of ``triangulate``'s
    #: ``owners``) and to those within this of it (one vertex's duplicates), so that a vertex whose own dot is
    #: hidden in a view does not take a neighbour's
    ownership: float = 0.0
    # candidates from dots (dot_candidates; PointNetPipeline adds them to Stage 1's when ``candidates``)
    candidates: bool = False
    pair_gap: float = 0.25  # m: two rays this close meet
    min_angle_deg: float = 4.0  # rays closer to parallel than this give no depth
    min_support: int = 3  # views with a same-class dot at the hypothesis' projection
    max_cloud_distance: float = 3.0  # m: hypotheses farther from every COLMAP point are ghosts
    clearance: float = 1.0  # m: hypotheses this close to a Stage-1 candidate are dropped
    merge_distance: float = 0.5  # m
    depth_tolerance: float = 0.12  # relative: a dot supports a point whose depth agrees with the dot's


@dataclass(frozen=True)
class Dots:
    """Gestalt vertex dots of all views: pixel centroids (D, 2), view index (D,), class index (D,),
    and the scale-fitted depth map's depth near the dot (D,; 0 = unknown)."""

    uv: np.ndarray
    view: np.ndarray
    cls: np.ndarray
    depth: np.ndarray

    def subset(self, m: np.ndarray) -> "Dots":
        """The dots where ``m``."""
        return Dots(self.uv[m], self.view[m], self.cls[m], self.depth[m])


def view_dots(view: View, xyz: np.ndarray, cfg: MultiViewConfig, depth: bool = True
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids (pixel coordinates, pixel centres at +0.5), class indices and depths of one view's dots.

    A dot's depth (with ``depth``; else 0) is the ``depth_percentile`` of the valid depth-map
    values in its box grown by ``depth_grow_px`` (the roof next to an apex, not the sky behind
    it), times the map's scale fitted to the view's COLMAP points.
    """
    scale = depth_scale(view, xyz) if depth else 0.0
    uv, cls, dep = [], [], []
    for ci, name in enumerate(cfg.vertex_classes):
        stats, cents = blob_stats(view.gestalt, GESTALT[name])  # Stage 1's blobs, when it ran
        ok = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= cfg.min_blob_pixels) + 1
        uv.append(cents[ok] + 0.5)
        cls.append(np.full(len(ok), ci, np.int64))
        dep.append(blob_depths(view.depth, stats[ok], cfg.depth_grow_px, cfg.depth_percentile) * scale
                   if depth else np.zeros(len(ok)))
    return np.concatenate(uv).reshape(-1, 2), np.concatenate(cls), np.concatenate(dep)


def scene_dots(scene: Scene, cfg: MultiViewConfig = MultiViewConfig(), depth: bool = True) -> Dots:
    """The vertex dots of every view of ``scene`` (their depths only with ``depth``)."""
    parts = [view_dots(v, scene.points.xyz, cfg, depth) for v in scene.views]
    uv = np.concatenate([p[0] for p in parts]).reshape(-1, 2)
    view = np.concatenate([np.full(len(p[0]), i, np.int64) for i, p in enumerate(parts)])
    return Dots(uv, view, np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts]))


def dot_view_counts(scene: Scene, xyz: np.ndarray, gate_px: float, cfg: MultiViewConfig = MultiViewConfig()
                    ) -> np.ndarray:
    """Per point (N,), the views with a vertex dot within ``gate_px`` (at 1024 px width) of its projection."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    dots = scene_dots(scene, cfg, depth=False)
    n = np.zeros(len(xyz), np.int64)
    for vi, view in enumerate(scene.views):
        sel = dots.view == vi
        if not sel.any():
            continue
        uv, z = view.colmap.project(xyz)
        ok = view.colmap.in_image(uv, z) & np.isfinite(uv).all(axis=1)
        if ok.any():
            n[ok] += cKDTree(dots.uv[sel]).query(uv[ok])[0] <= gate_px * view.colmap.width / 1024.0
    return n


def _matches(scene: Scene, xyz: np.ndarray, dots: Dots, cfg: MultiViewConfig
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest dot per (vertex, view) within ``match_m`` at the vertex's depth: vertex index (M,),
    dot index (M,) and the ray's sigma in metres at the vertex (M,)."""
    vid, dot, sigma = [], [], []
    for vi, view in enumerate(scene.views):
        sel = np.flatnonzero(dots.view == vi)
        if not len(sel):
            continue
        cam = view.colmap
        uv, z = cam.project(xyz)
        k = np.flatnonzero(np.isfinite(uv).all(axis=1) & (z > 1e-3))
        if not len(k):
            continue
        f = float(np.sqrt(cam.K[0, 0] * cam.K[1, 1]))
        dist, j = cKDTree(dots.uv[sel]).query(uv[k])
        hit = dist <= cfg.match_m * f / z[k]
        vid.append(k[hit])
        dot.append(sel[j[hit]])
        sigma.append(cfg.pixel_sigma * _px(cam) * z[k[hit]] / f)
    if not vid:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(vid), np.concatenate(dot), np.concatenate(sigma)


def _owned(scene: Scene, xyz: np.ndarray, dots: Dots, vid: np.ndarray, dot: np.ndarray, radius: float,
           owners: np.ndarray | None = None) -> np.ndarray:
    """Per match (M,): whether its vertex is within ``radius`` of the estimate (of ``owners``) whose projection is
    nearest its dot (True where no owner projects into the view)."""
    owner = np.full(len(dots.uv), -1, np.int64)
    may = np.ones(len(xyz), bool) if owners is None else np.asarray(owners, bool)
    for vi, view in enumerate(scene.views):
        sel = np.flatnonzero(dots.view == vi)
        uv, z = view.colmap.project(xyz)
        k = np.flatnonzero(np.isfinite(uv).all(axis=1) & (z > 1e-3) & may)
        if len(sel) and len(k):
            owner[sel] = k[cKDTree(uv[k]).query(dots.uv[sel])[1]]
    o = owner[dot]
    return (o == vid) | (o < 0) | (np.linalg.norm(xyz[np.maximum(o, 0)] - xyz[vid], axis=1) <= radius)


def _px(cam) -> float:
    """Pixels of this camera's image per pixel of a 1024-px-wide one."""
    return cam.width / 1024.0


def _solve(x0: np.ndarray, vid: np.ndarray, c: np.ndarray, d: np.ndarray, w: np.ndarray, w0: float) -> np.ndarray:
    """MAP points (V, 3) of the prior at ``x0`` and the weighted rays of each vertex."""
    n = len(x0)
    proj = np.eye(3)[None] - d[:, :, None] * d[:, None, :]  # (M, 3, 3)
    a = np.repeat(np.eye(3)[None] * w0, n, axis=0)
    b = x0 * w0
    np.add.at(a, vid, proj * w[:, None, None])
    np.add.at(b, vid, np.einsum("mij,mj->mi", proj, c) * w[:, None])
    return np.linalg.solve(a, b[:, :, None])[:, :, 0]


def triangulate(scene: Scene, xyz: np.ndarray, cfg: MultiViewConfig = MultiViewConfig(),
                dots: Dots | None = None, owners: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Refined vertices (V, 3) and the number of views each was triangulated from (V,; 0 = kept ``x0``);
    ``owners`` (V,) bool: the estimates that may own a dot (``ownership``; default all)."""
    x0 = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    n_used = np.zeros(len(x0), np.int64)
    if len(x0) == 0:
        return x0.copy(), n_used
    dots = scene_dots(scene, cfg, depth=False) if dots is None else dots
    vid, dot, sigma = _matches(scene, x0, dots, cfg)
    if cfg.ownership > 0 and len(vid):
        own = _owned(scene, x0, dots, vid, dot, cfg.ownership, owners)
        vid, dot, sigma = vid[own], dot[own], sigma[own]
    if len(vid) == 0:
        return x0.copy(), n_used
    c, d = _rays(scene, dots)
    c, d, duv, view = c[dot], d[dot], dots.uv[dot], dots.view[dot]
    w, w0 = 1.0 / sigma**2, 1.0 / cfg.prior_sigma**2
    gate = cfg.gate_px * np.array([_px(v.colmap) for v in scene.views])[view]

    def errors(x: np.ndarray) -> np.ndarray:
        err = np.full(len(vid), np.inf)
        for vi in np.unique(view):
            m = view == vi
            uv, _ = scene.views[vi].colmap.project(x[vid[m]])
            err[m] = np.linalg.norm(uv - duv[m], axis=1)
        return np.nan_to_num(err, nan=np.inf)

    keep = np.ones(len(vid), bool)
    if cfg.rejection == "all":
        for _ in range(max(1, cfg.iterations)):
            keep = errors(_solve(x0, vid[keep], c[keep], d[keep], w[keep], w0)) <= gate
    elif cfg.rejection == "worst":
        for _ in range(int(np.bincount(vid).max())):  # at most every match of a vertex, one at a time
            err = errors(_solve(x0, vid[keep], c[keep], d[keep], w[keep], w0))
            e = np.where(keep, err, -np.inf)
            worst = np.full(len(x0), -np.inf)
            np.maximum.at(worst, vid, e)
            drop = keep & (err > gate) & (e >= worst[vid])
            if not drop.any():
                break
            keep &= ~drop
    else:
        raise ValueError(f"rejection must be 'worst' or 'all', not {cfg.rejection!r}")
    x = _solve(x0, vid[keep], c[keep], d[keep], w[keep], w0)
    n_used = np.bincount(vid[keep], minlength=len(x0))
    ok = (n_used >= cfg.min_views) & (np.linalg.norm(x - x0, axis=1) <= cfg.max_shift)
    n_used[~ok] = 0
    log.debug("%s: %d of %d vertices triangulated", scene.order_id, int(ok.sum()), len(x0))
    return np.where(ok[:, None], x, x0), n_used


def _rays(scene: Scene, dots: Dots) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres (D, 3) and unit world directions (D, 3) of the dots' rays."""
    c = np.zeros((len(dots.uv), 3))
    d = np.zeros((len(dots.uv), 3))
    for vi, view in enumerate(scene.views):
        m = dots.view == vi
        if m.any():
            cam = view.colmap
            pix = np.column_stack([dots.uv[m], np.ones(int(m.sum()))])
            d[m] = (pix @ np.linalg.inv(cam.K).T) @ cam.R
            c[m] = cam.center
    return c, d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def _hypotheses(scene: Scene, dots: Dots, cfg: MultiViewConfig) -> np.ndarray:
    """Closest points (H, 3) of every meeting pair of same-class dot rays from two views."""
    c, d = _rays(scene, dots)
    n_views = len(scene.views)
    sin_min = np.sin(np.radians(cfg.min_angle_deg))
    out = []
    for a in range(n_views):
        for b in range(a + 1, n_views):
            ia = np.flatnonzero(dots.view == a)
            ib = np.flatnonzero(dots.view == b)
            if not len(ia) or not len(ib):
                continue
            ia, ib = (x.ravel() for x in np.meshgrid(ia, ib, indexing="ij"))
            same = dots.cls[ia] == dots.cls[ib]
            ia, ib = ia[same], ib[same]
            da, db = d[ia], d[ib]
            w = c[ia] - c[ib]
            bb = np.einsum("ij,ij->i", da, db)
            dd = np.einsum("ij,ij->i", da, w)
            ee = np.einsum("ij,ij->i", db, w)
            den = 1.0 - bb**2
            ok = den > sin_min**2
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (bb * ee - dd) / den
                t = (ee - bb * dd) / den
            p = c[ia] + s[:, None] * da
            q = c[ib] + t[:, None] * db
            ok &= (s > 1.0) & (t > 1.0) & (np.linalg.norm(p - q, axis=1) <= cfg.pair_gap)
            ok &= _depth_ok(scene, p, a, dots.depth[ia], cfg.depth_tolerance)
            ok &= _depth_ok(scene, q, b, dots.depth[ib], cfg.depth_tolerance)
            out.append(0.5 * (p[ok] + q[ok]))
    return np.concatenate(out).reshape(-1, 3) if out else np.zeros((0, 3))


def _depth_ok(scene: Scene, xyz: np.ndarray, view: int, depth: np.ndarray, tol: float) -> np.ndarray:
    """Points whose depth in ``view`` agrees with the dots' ``depth`` within ``tol`` (unknown depth: True)."""
    z = scene.views[view].colmap.project(xyz)[1]
    return (depth <= 0) | (np.abs(z - depth) <= tol * np.maximum(depth, 1e-6))


def _support(scene: Scene, xyz: np.ndarray, dots: Dots, cls: np.ndarray, gate_px: float, tol: float) -> np.ndarray:
    """Views (H,) with a dot of class ``cls`` within ``gate_px`` of each point's projection, at its depth."""
    support = np.zeros(len(xyz), np.int64)
    for vi, view in enumerate(scene.views):
        for ci in np.unique(cls):
            m = (dots.view == vi) & (dots.cls == ci)
            h = np.flatnonzero(cls == ci)
            if not m.any() or not len(h):
                continue
            uv, z = view.colmap.project(xyz[h])
            ok = np.isfinite(uv).all(axis=1) & (z > 1e-3)
            dist = np.full(len(h), np.inf)
            j = np.zeros(len(h), np.int64)
            if ok.any():
                dist[ok], j[ok] = cKDTree(dots.uv[m]).query(uv[ok])
            dep = dots.depth[m][j]
            support[h] += (dist <= gate_px * _px(view.colmap)) & ((dep <= 0) | (np.abs(z - dep) <= tol * np.maximum(dep, 1e-6)))
    return support


def dot_candidates(scene: Scene, existing: np.ndarray, cfg: MultiViewConfig = MultiViewConfig(),
                   dots: Dots | None = None) -> Candidates:
    """Vertex candidates triangulated from dots where Stage 1 has none (see the module docstring).

    They have no member points (``from_depth`` is True: like the depth fallback's); ``n_views``
    is the number of supporting views and ``class_votes`` names the Gestalt class of the dots.
    """
    n_classes = len(cfg.vertex_classes)
    dots = scene_dots(scene, cfg) if dots is None else dots
    if len(dots.uv) == 0 or len(scene.points.xyz) == 0:
        return Candidates.empty(n_classes)
    hyp, hcls = [], []
    for ci in np.unique(dots.cls):
        m = dots.cls == ci
        h = _hypotheses(scene, dots.subset(m), cfg)
        hyp.append(h)
        hcls.append(np.full(len(h), ci, np.int64))
    hyp, hcls = np.concatenate(hyp).reshape(-1, 3), np.concatenate(hcls)
    if len(hyp):
        near = cKDTree(scene.points.xyz).query(hyp, distance_upper_bound=cfg.max_cloud_distance)[0]
        ok = np.isfinite(near)
        if len(existing):
            ok &= cKDTree(existing).query(hyp)[0] > cfg.clearance
        hyp, hcls = hyp[ok], hcls[ok]
    if not len(hyp):
        return Candidates.empty(n_classes)
    support = _support(scene, hyp, dots, hcls, cfg.gate_px, cfg.depth_tolerance)
    ok = support >= cfg.min_support
    hyp, hcls, support = hyp[ok], hcls[ok], support[ok]
    if not len(hyp):
        return Candidates.empty(n_classes)
    centers, group = merge_vertices(hyp, support.astype(np.float64), cfg.merge_distance)
    klass = np.zeros(len(centers), np.int64)
    best = np.zeros(len(centers), np.int64)
    for h in np.argsort(support, kind="stable"):  # the most supported hypothesis of a group names its class
        klass[group[h]], best[group[h]] = hcls[h], support[h]
    loose = replace(cfg, prior_sigma=10.0 * cfg.prior_sigma)  # a weak prior: the dots place the candidate
    centers, n_used = triangulate(scene, centers, loose, dots)
    keep = n_used >= cfg.min_views
    if len(existing):
        keep &= cKDTree(existing).query(centers)[0] > cfg.clearance
    k = int(keep.sum())
    votes = np.zeros((k, n_classes), np.int64)
    votes[np.arange(k), klass[keep]] = best[keep]
    z = np.zeros(0, np.int64)
    return Candidates(centers[keep], z, np.zeros(k + 1, np.int64), votes, best[keep], np.ones(k, bool))
