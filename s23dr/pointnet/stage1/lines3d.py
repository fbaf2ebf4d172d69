"""Lines triangulated across views (not in the paper): candidates at the ends and crossings of 3D roof edges.

The Gestalt edge strokes (``STROKE_CLASSES``) show a roof edge where no view draws the corner
dot, and their 3D lines reach corners where COLMAP has no point. Per view:

1. **strokes**: each 8-connected component of an edge class of at least ``min_stroke_px`` pixels
   (at 1024 px width, found on the class image subsampled to about ``work_width``), split at its
   bends Douglas-Peucker style (at the pixel farthest from the chord between its tips, the pixel
   farthest from its centre and the one farthest from that, when farther than ``split_px`` plus
   half the stroke's width, its pixels over the chord's length; at most ``max_depth`` levels),
   each part a 2D segment from its extreme pixels along its own principal axis. An end within
   ``border_px`` of the image border is flagged (the edge leaves the picture there);
2. **depth along the stroke**: the camera depths ``z`` at positions ``s`` along the segment of the
   (fused) points the view observes that project within ``support_px`` of it, and with
   ``use_depth`` (off: on the outlines the map's 3D ends were a median 1.2 m off, the points'
   0.3 m) of the view's depth map (aligned to COLMAP by ``fusion.fit_depth``; the nearest valid
   depth within ``depth_window_px``) every ``depth_step_px``. A 3D line projecting onto the segment has ``1 / z`` affine in ``s``: it is
   fitted by RANSAC (``ransac_pairs`` pairs, inliers within ``inlier_rel`` relative depth), refined
   by least squares on the inliers; a stroke with fewer than ``min_support`` inliers, or inliers
   spanning less than ``min_span`` of it, gives no segment. The 3D ends are the 2D ends lifted.

Across views, segments whose directions are within ``merge_angle_deg``, whose midpoints lie within
``merge_dist`` of the other's line and whose extents overlap or leave a gap of at most
``merge_gap`` are one 3D line (connected components). With ``triangulate`` and two views whose
stroke planes (through the camera centre and the stroke) meet at more than ``plane_angle_deg``, the
line is the least-squares intersection of its members' planes (exact with exact cameras, whatever
the depth); otherwise the principal axis of its members' ends. Its ends are the extreme members'
ends (their rays met with the line), border ends excluded; a line needs ``min_views`` views.

Candidates: the lines' ends and the crossings of two lines (closest points within
``cross_dist`` of each other, each within ``cross_end`` of an end of its line and at least
``cross_angle_deg`` apart), clustered within ``merge_radius`` (a crossing beats ends in a
cluster's centre), those within ``clearance`` of an existing candidate dropped, those confirmed by
fewer than ``min_end_views`` views (``end_views``: a stroke end off the border or a vertex dot
within ``confirm_px`` of the projection) dropped, ranked by confirming views, then by the views of
their lines, crossings first, and capped at ``max_new``. Members: the scene's points within
``member_radius``. As a Stage-1 source (``candidates``, the ``lines3d`` of a route's ``extra``) their
class votes go to one column of their own, ``line_end`` (``EXTRA_CLASSES``).

Why one module of about 570 lines: the strokes, their depth fits, the merge across views and the
choice of candidates are one algorithm whose settings (``Lines3DConfig``) reach through all four
steps; split apart, every part would import the whole config and the others' arrays.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ...colors import GESTALT, GESTALT_EDGE_CLASSES, VERTEX_CLASSES
from ...sample import Scene, View
from ..fusion import DepthFit, fit_depth
from ..gestalt import _COLOUR_INDEX, blob_stats, pixel_crop, subsampled_pixels
from .candidates import Candidates, member_candidates

#: the Gestalt classes drawn as roof-edge strokes
STROKE_CLASSES: tuple[str, ...] = GESTALT_EDGE_CLASSES


@dataclass(frozen=True)
class Lines3DConfig:
    """3D line candidates (see the module docstring); pixel sizes at a 1024-px-wide image."""

    classes: tuple[str, ...] = STROKE_CLASSES
    min_stroke_px: int = 40
    work_width: int = 512
    split_px: float = 6.0
    max_depth: int = 3
    border_px: float = 4.0
    support_px: float = 6.0
    use_points: bool = True
    use_depth: bool = False  # the depth map's samples on the outlines: 3D end error median 1.2 m (points: 0.3 m)
    depth_step_px: float = 6.0
    depth_window_px: int = 5
    inlier_rel: float = 0.03
    ransac_pairs: int = 64
    min_support: int = 5
    min_span: float = 0.3
    max_depth_m: float = 60.0
    merge_angle_deg: float = 10.0
    merge_dist: float = 0.5
    merge_gap: float = 0.5
    triangulate: bool = False  # the stroke planes' intersection: no better on 20+20 tune scenes
    plane_angle_deg: float = 5.0
    min_views: int = 1
    cross_dist: float = 0.5
    cross_end: float = 1.0
    cross_angle_deg: float = 20.0
    ends: bool = True
    merge_radius: float = 0.5
    clearance: float = 0.5
    confirm_px: float = 16.0
    confirm_dots: bool = True
    min_end_views: int = 1
    max_new: int | None = 15  # per scene, the best-confirmed first (2x the colmap route's count over ``fused``)
    member_radius: float = 0.5


@dataclass(frozen=True)
class Strokes2D:
    """One view's stroke segments: ends ``p0``, ``p1`` (S, 2) pixels, class (S,), border flags (S, 2)."""

    p0: np.ndarray
    p1: np.ndarray
    cls: np.ndarray
    border: np.ndarray

    def __len__(self) -> int:
        return len(self.cls)


@dataclass(frozen=True)
class Segments3D:
    """3D segments: ends ``a``, ``b`` (K, 3), view (K,), class (K,), border flags (K, 2), stroke-plane
    normals (K, 3), camera centres (K, 3) and the end rays' directions ``ra``, ``rb`` (K, 3)."""

    a: np.ndarray
    b: np.ndarray
    view: np.ndarray
    cls: np.ndarray
    border: np.ndarray
    normal: np.ndarray
    center: np.ndarray
    ra: np.ndarray
    rb: np.ndarray

    def __len__(self) -> int:
        return len(self.view)

    @classmethod
    def concat(cls, parts: list["Segments3D"]) -> "Segments3D":
        """One ``Segments3D`` of several."""
        names = ("a", "b", "view", "cls", "border", "normal", "center", "ra", "rb")
        if not parts:
            z3 = np.zeros((0, 3))
            return cls(z3, z3, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2), bool), z3, z3, z3, z3)
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in names))


# --------------------------------------------------------------------------- per view, 2D

def _split(p: np.ndarray, tol: float, min_px: int, depth: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Segments (end, end) of the pixel set ``p`` (n, 2), split at its farthest pixel from the chord."""
    m = p.mean(axis=0)
    q = p - m
    w, v = np.linalg.eigh(q.T @ q)
    u = v[:, 1]
    s = q @ u
    a, b = m + u * s.min(), m + u * s.max()
    if depth > 0 and len(p) >= 2 * min_px:
        ta = p[np.argmax(((p - m) ** 2).sum(axis=1))]  # the tips: the pixel farthest from the centre,
        tb = p[np.argmax(((p - ta) ** 2).sum(axis=1))]  # and the one farthest from it
        ab = tb - ta
        L = np.linalg.norm(ab)
        if L > 0:
            d = np.abs((p[:, 0] - ta[0]) * ab[1] - (p[:, 1] - ta[1]) * ab[0]) / L
            k = int(np.argmax(d))
            if d[k] > tol + 0.5 * len(p) / L:  # beyond the tolerance and half the stroke's width
                c = p[k]
                near_ac = _seg_dist(p, ta, c) <= _seg_dist(p, c, tb)
                out: list[tuple[np.ndarray, np.ndarray]] = []
                for part in (p[near_ac], p[~near_ac]):
                    if len(part) >= min_px:
                        out += _split(part, tol, min_px, depth - 1)
                return out
    return [(a, b)]


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of points ``p`` (n, 2) to the segment ``a``-``b``."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def view_strokes(view: View, cfg: Lines3DConfig = Lines3DConfig()) -> Strokes2D:
    """The view's edge strokes as 2D segments, split at their bends (full-size pixel coordinates)."""
    w, h = view.colmap.width, view.colmap.height
    f = max(1, int(round(w / cfg.work_width)))
    k = w / 1024.0 / f  # 1024-px sizes -> subsampled pixels
    min_px = max(3, int(cfg.min_stroke_px * k * k))
    p0, p1, cl = [], [], []
    for ci, name in enumerate(cfg.classes):
        idx = _COLOUR_INDEX.get(tuple(GESTALT[name]))
        if idx is None:
            continue
        ys, xs = subsampled_pixels(view.gestalt, idx, f)
        if len(ys) < min_px:
            continue
        crop, x0, y0 = pixel_crop(ys, xs, even=True)
        n, lab = cv2.connectedComponents(crop, connectivity=8, ltype=cv2.CV_32S)
        if n <= 1:
            continue
        comp = lab[ys - y0, xs - x0]
        order = np.argsort(comp, kind="stable")
        bounds = np.searchsorted(comp[order], np.arange(n + 1))
        pts = np.column_stack([xs, ys]).astype(np.float64)[order] + 0.5
        for c in range(1, n):
            p = pts[bounds[c]:bounds[c + 1]]
            if len(p) < min_px:
                continue
            for a, b in _split(p, cfg.split_px * k, min_px, cfg.max_depth):
                p0.append(a * f)
                p1.append(b * f)
                cl.append(ci)
    if not cl:
        z = np.zeros((0, 2))
        return Strokes2D(z, z, np.zeros(0, np.int64), np.zeros((0, 2), bool))
    p0, p1 = np.array(p0), np.array(p1)
    bp = cfg.border_px * w / 1024.0

    def at_border(p: np.ndarray) -> np.ndarray:
        return (p[:, 0] < bp) | (p[:, 0] > w - bp) | (p[:, 1] < bp) | (p[:, 1] > h - bp)

    return Strokes2D(p0, p1, np.array(cl, np.int64), np.column_stack([at_border(p0), at_border(p1)]))


# --------------------------------------------------------------------------- per view, 3D

def _near_depth(view: View, window: int) -> np.ndarray:
    """The depth map with each pixel the nearest valid depth within ``window`` px (0 where none)."""
    d = view.depth.astype(np.float32)
    big = np.float32(1e9)
    e = cv2.erode(np.where(d > 0, d, big), np.ones((window, window), np.uint8))
    return np.where(e < big, e, 0).astype(np.float32)


def _fit_inverse_depth(s: np.ndarray, z: np.ndarray, cfg: Lines3DConfig, rng: np.random.Generator
                       ) -> tuple[float, float, np.ndarray] | None:
    """Robust ``1 / z = a + b s``: (a, b, inlier mask), or None with too few inliers."""
    n = len(s)
    if n < cfg.min_support:
        return None
    wv = 1.0 / z
    i = rng.integers(0, n, cfg.ransac_pairs)
    j = rng.integers(0, n, cfg.ransac_pairs)
    ds = s[j] - s[i]
    ok = np.abs(ds) > 1.0
    b = np.where(ok, (wv[j] - wv[i]) / np.where(ok, ds, 1.0), 0.0)
    a = wv[i] - b * s[i]
    a = np.concatenate([a, [np.median(wv)]])  # and the constant depth
    b = np.concatenate([b, [0.0]])
    pred = a[:, None] + b[:, None] * s[None]
    inl = np.abs(pred / wv[None] - 1.0) <= cfg.inlier_rel
    best = int(np.argmax(inl.sum(axis=1)))
    use = inl[best]
    for _ in range(2):
        if use.sum() < cfg.min_support:
            return None
        if np.ptp(s[use]) > 1.0:
            bb, aa = np.polyfit(s[use], wv[use], 1)
        else:
            aa, bb = float(np.median(wv[use])), 0.0
        use = np.abs((aa + bb * s) / wv - 1.0) <= cfg.inlier_rel
    if use.sum() < cfg.min_support:
        return None
    return float(aa), float(bb), use


def _stroke_support(uv: np.ndarray, p0: np.ndarray, p1: np.ndarray, u: np.ndarray, nrm: np.ndarray,
                    length: np.ndarray, sup: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (stroke, point) pairs where point ``uv`` (N, 2) lies within ``sup`` of stroke ``p0``-``p1`` (S, 2; unit
    direction ``u``, normal ``nrm``, ``length``): stroke ids, point ids (stroke-major, points ascending) and the
    points' positions along their strokes. Only the points whose x falls in a stroke's box grown by more than
    ``sup * sqrt(2)`` are tested (a sorted x and two ``searchsorted``), with the same arithmetic as the test of
    every pair, so the pairs and positions are those of the full (S, N) test."""
    z = np.zeros(0, np.int64)
    if not len(uv) or not len(p0):
        return z, z, np.zeros(0)
    margin = 1.5 * sup + 1.0
    ox = np.argsort(uv[:, 0], kind="stable")
    xs = uv[ox, 0]
    lo = np.searchsorted(xs, np.minimum(p0[:, 0], p1[:, 0]) - margin, "left")
    hi = np.searchsorted(xs, np.maximum(p0[:, 0], p1[:, 0]) + margin, "right")
    n = np.maximum(hi - lo, 0)
    si = np.repeat(np.arange(len(p0)), n)
    pi = ox[np.arange(len(si)) - np.repeat(np.cumsum(n) - n - lo, n)]
    y = uv[pi, 1]
    near = (y >= np.minimum(p0[si, 1], p1[si, 1]) - margin) & (y <= np.maximum(p0[si, 1], p1[si, 1]) + margin)
    si, pi = si[near], pi[near]
    rel = uv[pi] - p0[si]
    s = rel[:, 0] * u[si, 0] + rel[:, 1] * u[si, 1]
    t = rel[:, 0] * nrm[si, 0] + rel[:, 1] * nrm[si, 1]
    hit = (np.abs(t) <= sup) & (s >= -sup) & (s <= length[si] + sup)
    si, pi, s = si[hit], pi[hit], s[hit]
    order = np.lexsort((pi, si))
    return si[order], pi[order], s[order]


def view_segments(view: View, xyz: np.ndarray, fit: DepthFit | None, view_index: int,
                  cfg: Lines3DConfig = Lines3DConfig(), strokes: Strokes2D | None = None) -> Segments3D:
    """The view's strokes (``view_strokes`` unless given) lifted to 3D segments by the depths along them."""
    st = view_strokes(view, cfg) if strokes is None else strokes
    if not len(st):
        return Segments3D.concat([])
    cam = view.colmap
    w = cam.width
    k = w / 1024.0
    d = st.p1 - st.p0
    length = np.linalg.norm(d, axis=1)
    u = d / np.maximum(length, 1e-9)[:, None]
    nrm = np.column_stack([-u[:, 1], u[:, 0]])
    sid_parts, s_parts, z_parts = [], [], []
    if cfg.use_points and len(view.point_idx):
        obs = np.asarray(view.point_idx, np.int64)
        uv, z = cam.project(xyz[obs])
        ok = cam.in_image(uv, z) & np.isfinite(uv).all(axis=1)
        uv, z = uv[ok], z[ok]
        sup = cfg.support_px * k
        si, pi, s = _stroke_support(uv, st.p0, st.p1, u, nrm, length, sup)
        sid_parts.append(si)
        s_parts.append(s)
        z_parts.append(z[pi])
    if cfg.use_depth and fit is not None:
        step = cfg.depth_step_px * k
        n_s = np.maximum(2, np.ceil(length / step).astype(np.int64) + 1)
        si = np.repeat(np.arange(len(st)), n_s)
        frac = np.concatenate([np.linspace(0.0, 1.0, m) for m in n_s])
        s = frac * length[si]
        px = st.p0[si] + u[si] * s[:, None]
        ix = np.clip(np.floor(px).astype(np.int64), 0, [w - 1, cam.height - 1])
        dm = _near_depth(view, max(1, int(round(cfg.depth_window_px * k))))[ix[:, 1], ix[:, 0]].astype(np.float64)
        half = w / 2.0
        zz = fit.apply(dm, (px[:, 0] - half) / half, (px[:, 1] - cam.height / 2.0) / half)
        good = (dm > 0) & (zz > 0)
        sid_parts.append(si[good])
        s_parts.append(s[good])
        z_parts.append(zz[good])
    if not sid_parts:
        return Segments3D.concat([])
    sid = np.concatenate(sid_parts)
    ss = np.concatenate(s_parts)
    zs = np.concatenate(z_parts)
    good = (zs > 0) & (zs <= cfg.max_depth_m)
    sid, ss, zs = sid[good], ss[good], zs[good]
    order = np.argsort(sid, kind="stable")
    sid, ss, zs = sid[order], ss[order], zs[order]
    bounds = np.searchsorted(sid, np.arange(len(st) + 1))
    rng = np.random.default_rng(view_index)
    keep, za, zb = [], [], []
    for c in range(len(st)):
        lo, hi = bounds[c], bounds[c + 1]
        r = _fit_inverse_depth(ss[lo:hi], zs[lo:hi], cfg, rng)
        if r is None:
            continue
        a, b, use = r
        if np.ptp(ss[lo:hi][use]) < cfg.min_span * length[c]:
            continue
        w0, w1 = a, a + b * length[c]
        if w0 <= 1.0 / cfg.max_depth_m or w1 <= 1.0 / cfg.max_depth_m:
            continue
        keep.append(c)
        za.append(1.0 / w0)
        zb.append(1.0 / w1)
    if not keep:
        return Segments3D.concat([])
    keep = np.array(keep)
    pa, pb = cam.unproject(st.p0[keep], np.array(za)), cam.unproject(st.p1[keep], np.array(zb))
    c0 = cam.center
    ra = cam.unproject(st.p0[keep], np.ones(len(keep))) - c0
    rb = cam.unproject(st.p1[keep], np.ones(len(keep))) - c0
    normal = np.cross(ra, rb)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    n = len(keep)
    return Segments3D(pa, pb, np.full(n, view_index, np.int64), st.cls[keep], st.border[keep], normal,
                      np.tile(c0, (n, 1)), ra, rb)


def scene_segments(scene: Scene, cfg: Lines3DConfig = Lines3DConfig(), strokes: list[Strokes2D] | None = None
                   ) -> Segments3D:
    """Every view's 3D segments; the depth maps aligned as the fusion did (or fitted here when unfused)."""
    xyz = np.asarray(scene.points.xyz, dtype=np.float64)
    fits = scene.extras.get("depth_fits")
    n0 = int(scene.extras.get("n_colmap_points", len(xyz)))
    parts = []
    for vi, view in enumerate(scene.views):
        fit = None
        if cfg.use_depth:
            fit = fits[vi] if fits is not None else (fit_depth(view, xyz[:n0]) if n0 else None)
        parts.append(view_segments(view, xyz, fit, vi, cfg, strokes[vi] if strokes is not None else None))
    return Segments3D.concat(parts)


def end_views(scene: Scene, centres: np.ndarray, strokes: list[Strokes2D], cfg: Lines3DConfig = Lines3DConfig()
              ) -> np.ndarray:
    """Per centre (M,), the views with a stroke end (off the border) or a vertex dot within ``confirm_px`` of its
    projection: an end where a stroke is cut by an occluder moves with the view, a corner does not."""
    out = np.zeros(len(centres), np.int64)
    if not len(centres):
        return out
    for view, st in zip(scene.views, strokes):
        cam = view.colmap
        pts = [st.p0[~st.border[:, 0]], st.p1[~st.border[:, 1]]]
        if cfg.confirm_dots:
            pts += [blob_stats(view.gestalt, GESTALT[c])[1][1:] + 0.5 for c in VERTEX_CLASSES]
        pts = np.concatenate(pts)
        if not len(pts):
            continue
        uv, z = cam.project(centres)
        ok = cam.in_image(uv, z) & np.isfinite(uv).all(axis=1)
        if ok.any():
            out[ok] += cKDTree(pts).query(uv[ok])[0] <= cfg.confirm_px * cam.width / 1024.0
    return out


# --------------------------------------------------------------------------- across views

@dataclass(frozen=True)
class Lines3D:
    """Merged 3D lines: point ``p`` and unit direction ``d`` (G, 3), end parameters ``lo``/``hi`` (G,)
    of the whole extent, of the non-border ends ``end_lo``/``end_hi`` (G,; NaN: none), views (G,) and
    the member segments' group ids (K,)."""

    p: np.ndarray
    d: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    end_lo: np.ndarray
    end_hi: np.ndarray
    n_views: np.ndarray
    group: np.ndarray
    view_sets: list[frozenset]

    def __len__(self) -> int:
        return len(self.p)


def _ray_param(p: np.ndarray, d: np.ndarray, c: np.ndarray, r: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Parameters on lines (p, d) of their closest points to rays (c, r); ``fallback`` where near-parallel."""
    r = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-12)
    w0 = p - c
    b = np.einsum("ij,ij->i", d, r)
    dd = np.einsum("ij,ij->i", d, w0)
    e = np.einsum("ij,ij->i", r, w0)
    den = 1.0 - b * b
    t = (b * e - dd) / np.where(den > 1e-3, den, 1.0)
    return np.where(den > 1e-3, t, fallback)


def merge_segments(seg: Segments3D, cfg: Lines3DConfig = Lines3DConfig()) -> Lines3D:
    """Near-collinear segments (of any views) as one 3D line each, and its ends (module doc)."""
    k = len(seg)
    ab = seg.b - seg.a
    length = np.linalg.norm(ab, axis=1)
    u = ab / np.maximum(length, 1e-9)[:, None]
    mid = 0.5 * (seg.a + seg.b)
    if k == 0:
        return Lines3D(np.zeros((0, 3)), np.zeros((0, 3)), *(np.zeros(0) for _ in range(4)), np.zeros(0, np.int64),
                       np.zeros(0, np.int64), [])
    cos = np.abs(u @ u.T)
    rel = mid[None] - mid[:, None]  # (i, j): mid_j - mid_i
    along = np.einsum("ijk,ik->ij", rel, u)
    perp = np.linalg.norm(rel - along[..., None] * u[:, None], axis=2)  # mid_j off line i
    # j's ends on line i
    ta = np.einsum("ijk,ik->ij", seg.a[None] - seg.a[:, None], u)
    tb = np.einsum("ijk,ik->ij", seg.b[None] - seg.a[:, None], u)
    gap = np.maximum(np.minimum(ta, tb) - length[:, None], -np.maximum(ta, tb))
    ok = (cos >= np.cos(np.radians(cfg.merge_angle_deg))) & (perp <= cfg.merge_dist) & (perp.T <= cfg.merge_dist) \
        & (gap <= cfg.merge_gap)
    ii, jj = np.nonzero(np.triu(ok, 1))
    _, group = connected_components(csr_matrix((np.ones(len(ii)), (ii, jj)), shape=(k, k)), directed=False)
    n_g = int(group.max()) + 1
    P, D = np.zeros((n_g, 3)), np.zeros((n_g, 3))
    view_sets: list[frozenset] = []
    sin_min = np.sin(np.radians(cfg.plane_angle_deg))
    order = np.argsort(group, kind="stable")
    bounds = np.searchsorted(group[order], np.arange(n_g + 1))
    for g in range(n_g):
        m = order[bounds[g]:bounds[g + 1]]
        view_sets.append(frozenset(seg.view[m].tolist()))
        ends = np.concatenate([seg.a[m], seg.b[m]])
        centre = mid[m].mean(axis=0)
        q = ends - ends.mean(axis=0)
        dvec = np.linalg.eigh(q.T @ q)[1][:, 2]
        point = centre
        if cfg.triangulate and len(view_sets[-1]) >= 2:
            N = seg.normal[m]
            sv, vt = np.linalg.svd(N, full_matrices=False)[1:]
            if len(sv) >= 2 and sv[1] / max(sv[0], 1e-12) >= sin_min:
                dt = vt[-1] if len(sv) == 3 else np.cross(vt[0], vt[1])
                h = np.einsum("ij,ij->i", N, seg.center[m])
                lam = 1e-3 * len(m)
                pt = np.linalg.solve(N.T @ N + lam * np.eye(3), N.T @ h + lam * centre)
                dev = np.linalg.norm(np.cross(mid[m] - pt, dt), axis=1)
                if np.median(dev) <= 2 * cfg.merge_dist:
                    dvec, point = dt / np.linalg.norm(dt), pt
        P[g], D[g] = point, dvec
    # the members' ends on their line: the end rays met with it
    pg, dg = P[group], D[group]
    fa = np.einsum("ij,ij->i", seg.a - pg, dg)
    fb = np.einsum("ij,ij->i", seg.b - pg, dg)
    t = np.column_stack([_ray_param(pg, dg, seg.center, seg.ra, fa), _ray_param(pg, dg, seg.center, seg.rb, fb)])
    lo, hi = np.full(n_g, np.inf), np.full(n_g, -np.inf)
    np.minimum.at(lo, group, t.min(axis=1))
    np.maximum.at(hi, group, t.max(axis=1))
    free = ~seg.border
    tf_lo = np.where(free, t, np.inf).min(axis=1)
    tf_hi = np.where(free, t, -np.inf).max(axis=1)
    e_lo, e_hi = np.full(n_g, np.inf), np.full(n_g, -np.inf)
    np.minimum.at(e_lo, group, tf_lo)
    np.maximum.at(e_hi, group, tf_hi)
    e_lo[~np.isfinite(e_lo)] = np.nan
    e_hi[~np.isfinite(e_hi)] = np.nan
    n_views = np.array([len(v) for v in view_sets], np.int64)
    return Lines3D(P, D, lo, hi, e_lo, e_hi, n_views, group, view_sets)


def line_points(lines: Lines3D, cfg: Lines3DConfig = Lines3DConfig()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw candidate points (M, 3), their views (M,) and whether each is a crossing (M,)."""
    sel = np.flatnonzero(lines.n_views >= cfg.min_views)
    pts, nv, cross = [], [], []
    if cfg.ends:
        for end in (lines.end_lo, lines.end_hi):
            g = sel[np.isfinite(end[sel])]
            pts.append(lines.p[g] + lines.d[g] * end[g, None])
            nv.append(lines.n_views[g])
            cross.append(np.zeros(len(g), bool))
    if len(sel) >= 2:
        p, d = lines.p[sel], lines.d[sel]
        b = d @ d.T
        w0 = p[:, None] - p[None]  # (i, j): p_i - p_j
        dd = np.einsum("ijk,ik->ij", w0, d)  # d_i . (p_i - p_j)
        e = np.einsum("ijk,jk->ij", w0, d)  # d_j . (p_i - p_j)
        den = 1.0 - b * b
        okd = den >= np.sin(np.radians(cfg.cross_angle_deg)) ** 2
        den = np.where(okd, den, 1.0)
        ti = (b * e - dd) / den
        tj = (e - b * dd) / den
        qi = p[:, None] + ti[..., None] * d[:, None]
        qj = p[None] + tj[..., None] * d[None]
        gap = np.linalg.norm(qi - qj, axis=2)
        lo, hi = lines.lo[sel], lines.hi[sel]
        ce = cfg.cross_end
        near_i = (ti >= lo[:, None] - ce) & (ti <= hi[:, None] + ce) & \
            (np.minimum(np.abs(ti - lo[:, None]), np.abs(ti - hi[:, None])) <= ce)
        near_j = (tj >= lo[None] - ce) & (tj <= hi[None] + ce) & \
            (np.minimum(np.abs(tj - lo[None]), np.abs(tj - hi[None])) <= ce)
        ok = np.triu(okd & (gap <= cfg.cross_dist) & near_i & near_j, 1)
        ii, jj = np.nonzero(ok)
        pts.append(0.5 * (qi[ii, jj] + qj[ii, jj]))
        nv.append(np.array([len(lines.view_sets[sel[a]] | lines.view_sets[sel[c]]) for a, c in zip(ii, jj)],
                           np.int64).reshape(-1))
        cross.append(np.ones(len(ii), bool))
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, bool)
    return np.concatenate(pts).reshape(-1, 3), np.concatenate(nv), np.concatenate(cross)


def line_candidates(scene: Scene, existing: np.ndarray, cfg: Lines3DConfig = Lines3DConfig()
                    ) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """New candidate centres (M, 3), their member point indices and views (M,), away from ``existing``."""
    strokes = [view_strokes(v, cfg) for v in scene.views]
    pts, nv, cross = line_points(merge_segments(scene_segments(scene, cfg, strokes), cfg), cfg)
    if not len(pts):
        return np.zeros((0, 3)), [], np.zeros(0, np.int64)
    pairs = cKDTree(pts).query_pairs(cfg.merge_radius, output_type="ndarray")
    _, grp = connected_components(csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                                             shape=(len(pts), len(pts))), directed=False)
    n_g = int(grp.max()) + 1
    has_cross = np.bincount(grp, cross.astype(np.float64), n_g) > 0
    wgt = np.where(cross | ~has_cross[grp], 1.0, 0.0)  # a crossing beats the ends in its cluster
    centres = np.column_stack([np.bincount(grp, wgt * pts[:, i], n_g) for i in range(3)])
    centres /= np.bincount(grp, wgt, n_g)[:, None]
    views = np.zeros(n_g, np.int64)
    np.maximum.at(views, grp, nv)
    if len(existing):
        far = cKDTree(existing).query(centres)[0] > cfg.clearance
        centres, views, has_cross = centres[far], views[far], has_cross[far]
    confirmed = end_views(scene, centres, strokes, cfg)
    keep = confirmed >= cfg.min_end_views
    centres, views, has_cross, confirmed = centres[keep], views[keep], has_cross[keep], confirmed[keep]
    rank = np.lexsort((~has_cross, -views, -confirmed))
    if cfg.max_new is not None:
        rank = rank[: cfg.max_new]
    centres, views = centres[rank], views[rank]
    return centres, _members(np.asarray(scene.points.xyz, dtype=np.float64), centres, cfg.member_radius), views


def _members(xyz: np.ndarray, centres: np.ndarray, radius: float) -> list[np.ndarray]:
    """Per centre, the indices (ascending) of the points within ``radius`` of it: the squared distances summed
    over x, y, z in that order against ``radius ** 2``, as a KD-tree's ball query tests them, without building a
    tree of the whole cloud for the few centres (at most ``max_new``; a KD-tree for more)."""
    if len(centres) > 32:
        return [np.asarray(m, np.int64) for m in cKDTree(xyz).query_ball_point(centres, radius)] if len(xyz) \
            else [np.zeros(0, np.int64) for _ in range(len(centres))]
    r2 = radius * radius
    out = []
    for c in centres:
        d = xyz - c
        out.append(np.flatnonzero(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2] <= r2))
    return out


#: class-vote columns this source adds after the vertex classes: ``line_end``
EXTRA_CLASSES = 1
DEFAULT = Lines3DConfig()


def candidates(scene: Scene, existing: Candidates, n_classes: int, cfg: Lines3DConfig = DEFAULT) -> Candidates:
    """The Stage-1 source: ``line_candidates`` away from ``existing`` as ``Candidates``, one vote each in the
    last class column (``line_end``)."""
    centres, members, views = line_candidates(scene, existing.centers, cfg)
    votes = np.zeros((len(centres), n_classes), np.int64)
    votes[:, -1] = 1
    return member_candidates(centres, members, votes, views, n_classes)
