"""Stage 3 pair proposal: which vertex pairs the edge classifier gets to see, and their labels.

Sending every pair to EdgeNet (the paper: "the edge prediction model must run on all pairs")
is where re-implementations of this design lose their edge precision: with ~40 vertices
there are ~800 pairs for ~50 true edges. ``propose_pairs`` keeps few true edges lost and hands
the classifier realistic, hard negatives instead:

1. length in ``[min_length, max_length]``;
2. *Gestalt support*, per view: where both ends project in front of the camera, the 2D
   segment is at least ``min_px_length`` long and not seen end-on (``min_foreshortening``:
   2D length over the length a segment parallel to the image plane would have; end-on views
   put a short segment on top of whatever stroke is there), the fraction of ``n_samples``
   points along the inner part of the segment (``end_margin`` cut off at both ends, where the
   vertex blobs are) landing on a Gestalt edge-class pixel after dilating the edge masks by
   ``tolerance_px`` (given at 1024 px width, scaled to the view). A pair needs
   ``min_support`` in at least ``min_views`` views (strokes are only drawn where an edge is
   visible, so one good view is enough);
3. a pitch prior: near-vertical pairs (``vertical_deg``) need ``vertical_min_support``;
4. a score ``best view support + w_points * point support + w_views * share of views that
   support it``; *point support* is the fraction of 3D samples every ``point_step`` along the
   segment with a COLMAP point within ``point_radius`` (a score term only: clouds have holes);
5. a per-vertex degree cap: pairs are accepted greedily by score while both ends have fewer
   than ``max_degree`` accepted pairs.

``collinear_redundant`` (a pair i-j with a vertex k near its interior and i-k, k-j both
present) is not applied to proposals by default: a false vertex k on a ridge would then remove
the true ridge i-j from the classifier's view. ``predict.py`` applies it to the *accepted*
edges instead (the HSS edge IoU is volumetric, so i-k-j covers i-j).

Labels: ``match_vertices`` assigns each vertex the nearest GT vertex within ``radius`` (or a
one-to-one Hungarian matching); a pair is positive when its ends match the two ends of a GT
edge. ``balanced_indices`` subsamples to the paper's balanced positive/negative set.
``proposal_recall`` is the share of GT edges with both ends matched that are proposed.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from ..colors import EDGE_CLASSES, GESTALT, GESTALT_EDGE_CLASSES
from ..sample import Wireframe
from .gestalt import GESTALT_COLOURS, colour_mask, gestalt_classes
from .patches import SceneContext

log = logging.getLogger(__name__)

#: Gestalt edge class -> HoHo ``wf_classifications`` id.
GESTALT_TO_EDGE_ID: dict[str, int] = {name: EDGE_CLASSES[name] for name in (*GESTALT_EDGE_CLASSES, "transition_line")}


@dataclass(frozen=True)
class PairConfig:
    """Pair-proposal parameters (none are in the paper, which sends all pairs)."""

    min_length: float = 0.25  # m
    max_length: float = 20.0  # m; real GT edges reach 16 m
    edge_classes: tuple[str, ...] = GESTALT_EDGE_CLASSES + ("transition_line",)
    tolerance_px: float = 5.0  # dilation radius of the edge masks at 1024 px image width
    n_samples: int = 24  # samples along each projected segment
    end_margin: float = 0.12  # fraction cut off at both ends of the 2D segment
    min_px_length: float = 12.0  # at 1024 px width; shorter projections give no evidence
    min_inside: float = 0.5  # fraction of samples that must fall inside the image
    min_foreshortening: float = 0.3  # 2D length / (f * 3D length / depth); end-on views give no evidence
    min_support: float = 0.5  # Gestalt support a view must give ...
    min_views: int = 1  # ... in at least this many views
    min_cover: float | None = None  # or: share of samples supported in any view (None: off; too permissive)
    vertical_deg: float = 70.0  # pitch above which a pair counts as near-vertical
    vertical_min_support: float = 0.8  # near-vertical pairs need this much support
    point_step: float = 0.5  # m between 3D samples for the point support
    point_radius: float = 0.4  # m
    w_points: float = 0.5  # score = gestalt + w_points * points + w_views * supporting share of views
    w_views: float = 0.5
    collinear_dist: float = 0.4  # m from the segment interior for collinear suppression
    suppress_collinear: bool = False  # see the module docstring
    max_degree: int = 8


@dataclass(frozen=True)
class Proposals:
    """Proposed pairs (P, 2) (i < j) with their evidence; ``edge_class`` is a HoHo edge id (0 when none)."""

    pairs: np.ndarray
    score: np.ndarray
    gestalt: np.ndarray  # best view's support
    n_views: np.ndarray  # views giving at least min_support
    points: np.ndarray  # point support
    edge_class: np.ndarray
    n_all: int  # candidate pairs before any filter (all pairs)

    def __len__(self) -> int:
        return len(self.pairs)


# --------------------------------------------------------------------------- evidence

def edge_labels(ctx: SceneContext, cfg: PairConfig) -> list[np.ndarray]:
    """Per view a uint8 image: 1 + index into ``cfg.edge_classes`` of an edge-class pixel within the
    tolerance (the highest index where strokes of several classes are near), 0 elsewhere."""
    key = ("edge_labels", cfg.edge_classes, cfg.tolerance_px)
    if key in ctx.cache:
        return ctx.cache[key]
    out = []
    table = np.zeros(256, dtype=np.uint8)  # colour index (gestalt_classes) -> 1 + edge class index
    for c, name in enumerate(cfg.edge_classes):  # a colour named twice keeps the higher index, as np.maximum did
        table[GESTALT_COLOURS.index(tuple(GESTALT[name]))] = c + 1
    for view in ctx.scene.views:
        seg = view.gestalt
        if seg.dtype == np.uint8 and seg.ndim == 3 and seg.shape[2] == 3:
            lab = cv2.LUT(gestalt_classes(seg), table)
        else:
            lab = np.zeros(seg.shape[:2], dtype=np.uint8)
            for c, name in enumerate(cfg.edge_classes):
                np.maximum(lab, colour_mask(seg, GESTALT[name]) & np.uint8(c + 1), out=lab)
        r = max(0, int(round(cfg.tolerance_px * seg.shape[1] / 1024.0)))
        if r > 0:
            lab = cv2.dilate(lab, np.ones((2 * r + 1, 2 * r + 1), np.uint8))  # max filter of the labels
        out.append(lab)
    ctx.cache[key] = out
    return out


def gestalt_support(ctx: SceneContext, vertices: np.ndarray, pairs: np.ndarray, cfg: PairConfig
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pair and view the support fraction (P, V) (NaN: no evidence), the share of samples
    supported in any view (P,) and class hits (P, n_classes)."""
    n_cls = len(cfg.edge_classes)
    p, nv = len(pairs), len(ctx.scene.views)
    frac = np.full((p, nv), np.nan)
    class_hits = np.zeros((p, n_cls))
    any_on = np.zeros((p, cfg.n_samples), dtype=bool)
    if p == 0:
        return frac, np.zeros(0), class_hits
    labels = edge_labels(ctx, cfg)
    t = np.linspace(cfg.end_margin, 1 - cfg.end_margin, cfg.n_samples)
    for vi, view in enumerate(ctx.scene.views):
        cam = view.colmap
        uv, z = cam.project(vertices)
        a, b = uv[pairs[:, 0]], uv[pairs[:, 1]]
        za, zb = z[pairs[:, 0]], z[pairs[:, 1]]
        front = (za > 1e-3) & (zb > 1e-3)
        plen = np.linalg.norm(b - a, axis=1)
        length3d = np.linalg.norm(vertices[pairs[:, 1]] - vertices[pairs[:, 0]], axis=1)
        with np.errstate(all="ignore"):
            fs = plen * 0.5 * (za + zb) / (cam.K[0, 0] * np.maximum(length3d, 1e-9))
        good = front & np.isfinite(plen) & (plen >= cfg.min_px_length * cam.width / 1024.0)
        good &= fs >= cfg.min_foreshortening
        if not good.any():
            continue
        g = np.flatnonzero(good)
        s = a[g, None, :] + t[None, :, None] * (b[g] - a[g])[:, None, :]  # (G, S, 2)
        x, y = np.floor(s[..., 0]).astype(np.int64), np.floor(s[..., 1]).astype(np.int64)
        inside = (x >= 0) & (x < cam.width) & (y >= 0) & (y < cam.height)
        n_in = inside.sum(axis=1)
        lab = labels[vi][np.clip(y, 0, cam.height - 1), np.clip(x, 0, cam.width - 1)]
        lab = np.where(inside, lab, 0).astype(np.int64)
        on = lab != 0
        ok = n_in >= cfg.min_inside * cfg.n_samples
        frac[g[ok], vi] = on[ok].sum(axis=1) / n_in[ok]
        any_on[g[ok]] |= on[ok]
        rows = np.repeat(g[ok], cfg.n_samples)
        np.add.at(class_hits, (rows, np.maximum(lab[ok].ravel() - 1, 0)), on[ok].ravel())
    cover = np.where(np.isfinite(frac).any(axis=1), any_on.mean(axis=1), 0.0)
    return frac, cover, class_hits


def point_support(ctx: SceneContext, vertices: np.ndarray, pairs: np.ndarray, cfg: PairConfig) -> np.ndarray:
    """Fraction of 3D samples along each segment with a COLMAP point within ``point_radius`` (P,)."""
    p = len(pairs)
    if p == 0 or len(ctx.xyz) == 0:
        return np.zeros(p)
    a, b = vertices[pairs[:, 0]], vertices[pairs[:, 1]]
    length = np.linalg.norm(b - a, axis=1)
    n_s = np.clip(np.ceil(length / cfg.point_step).astype(np.int64), 2, 64)
    owner = np.repeat(np.arange(p), n_s)
    rank = np.arange(len(owner)) - np.repeat(np.cumsum(n_s) - n_s, n_s)
    t = (rank + 0.5) / n_s[owner]
    samples = a[owner] + t[:, None] * (b - a)[owner]
    d, _ = ctx.tree.query(ctx.to_frame(samples), k=1, distance_upper_bound=cfg.point_radius)
    hit = np.isfinite(d)
    return np.bincount(owner, weights=hit, minlength=p) / n_s


def _pitch_deg(vertices_f: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    d = vertices_f[pairs[:, 1]] - vertices_f[pairs[:, 0]]
    return np.degrees(np.arctan2(np.abs(d[:, 2]), np.linalg.norm(d[:, :2], axis=1)))


def collinear_redundant(vertices: np.ndarray, pairs: np.ndarray, dist: float) -> np.ndarray:
    """Mask of pairs (i, j) with a vertex k near their interior and both (i, k), (k, j) in ``pairs``."""
    p, m = len(pairs), len(vertices)
    if p == 0 or m < 3:
        return np.zeros(p, dtype=bool)
    have = np.zeros((m, m), dtype=bool)
    have[pairs[:, 0], pairs[:, 1]] = have[pairs[:, 1], pairs[:, 0]] = True
    a, b = vertices[pairs[:, 0]], vertices[pairs[:, 1]]
    d = b - a
    l2 = np.maximum((d * d).sum(axis=1), 1e-12)
    rel = vertices[None, :, :] - a[:, None, :]  # (P, M, 3)
    t = (rel * d[:, None, :]).sum(axis=2) / l2[:, None]
    perp = np.linalg.norm(rel - t[..., None] * d[:, None, :], axis=2)
    near = (t > 0.02) & (t < 0.98) & (perp < dist)
    near[np.arange(p), pairs[:, 0]] = near[np.arange(p), pairs[:, 1]] = False
    bridged = near & have[pairs[:, 0]] & have[pairs[:, 1]]  # (P, M): k linked to both ends
    return bridged.any(axis=1)


def all_pairs(m: int) -> np.ndarray:
    """All (i < j) index pairs of ``m`` vertices (P, 2)."""
    i, j = np.triu_indices(m, k=1)
    return np.stack([i, j], axis=1).astype(np.int64)


def propose_pairs(ctx: SceneContext, vertices: np.ndarray, cfg: PairConfig = PairConfig()) -> Proposals:
    """Score all pairs of ``vertices`` (M, 3) world and keep the supported ones (see module docstring)."""
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    m = len(vertices)
    n_all = m * (m - 1) // 2
    empty = Proposals(np.zeros((0, 2), np.int64), np.zeros(0), np.zeros(0), np.zeros(0, np.int64), np.zeros(0),
                      np.zeros(0, np.int64), n_all)
    if m < 2:
        return empty
    pairs = all_pairs(m)
    length = np.linalg.norm(vertices[pairs[:, 1]] - vertices[pairs[:, 0]], axis=1)
    pairs = pairs[(length >= cfg.min_length) & (length <= cfg.max_length)]
    frac, cover, hits = gestalt_support(ctx, vertices, pairs, cfg)
    with np.errstate(all="ignore"):
        best = np.where(np.isfinite(frac).any(axis=1), np.nanmax(np.where(np.isfinite(frac), frac, -1), axis=1), 0.0)
    n_valid = np.isfinite(frac).sum(axis=1)
    n_views = (np.nan_to_num(frac, nan=0.0) >= cfg.min_support).sum(axis=1)
    pitch = _pitch_deg(ctx.to_frame(vertices), pairs)
    keep = n_views >= cfg.min_views
    if cfg.min_cover is not None:
        keep |= cover >= cfg.min_cover
    keep &= (pitch <= cfg.vertical_deg) | (best >= cfg.vertical_min_support)
    pairs, best, n_views, n_valid, hits, cover = (x[keep] for x in (pairs, best, n_views, n_valid, hits, cover))
    if len(pairs) == 0:
        return empty
    pts = point_support(ctx, vertices, pairs, cfg)
    score = best + cfg.w_points * pts + cfg.w_views * n_views / np.maximum(n_valid, 1)
    if cfg.suppress_collinear:
        red = collinear_redundant(vertices, pairs, cfg.collinear_dist)
        sel = ~red
        pairs, best, n_views, pts, hits, score = pairs[sel], best[sel], n_views[sel], pts[sel], hits[sel], score[sel]
    sel = _degree_cap(pairs, score, m, cfg.max_degree)
    pairs, best, n_views, pts, hits, score = pairs[sel], best[sel], n_views[sel], pts[sel], hits[sel], score[sel]
    ids = np.array([GESTALT_TO_EDGE_ID.get(c, 0) for c in cfg.edge_classes], dtype=np.int64)
    edge_class = np.where(hits.sum(axis=1) > 0, ids[hits.argmax(axis=1)], 0)
    return Proposals(pairs, score, best, n_views, pts, edge_class, n_all)


def _degree_cap(pairs: np.ndarray, score: np.ndarray, m: int, max_degree: int) -> np.ndarray:
    """Greedy by descending score: accept a pair while both ends have < ``max_degree`` accepted pairs."""
    order = np.argsort(-score, kind="stable")
    deg = np.zeros(m, dtype=np.int64)
    ok = np.zeros(len(pairs), dtype=bool)
    for q in order:  # one pass over the (few hundred) surviving pairs
        i, j = pairs[q]
        if deg[i] < max_degree and deg[j] < max_degree:
            ok[q] = True
            deg[i] += 1
            deg[j] += 1
    return np.sort(np.flatnonzero(ok))


# --------------------------------------------------------------------------- labels

def match_vertices(pred: np.ndarray, gt: np.ndarray, radius: float = 0.5, method: str = "nearest") -> np.ndarray:
    """GT vertex index per predicted vertex (-1: none within ``radius``).

    ``nearest``: many-to-one (duplicates of one GT vertex all match it); ``hungarian``:
    one-to-one assignment on the full distance matrix (as the metric), then thresholded.
    """
    pred = np.asarray(pred, dtype=np.float64).reshape(-1, 3)
    gt = np.asarray(gt, dtype=np.float64).reshape(-1, 3)
    out = np.full(len(pred), -1, dtype=np.int64)
    if len(pred) == 0 or len(gt) == 0:
        return out
    if method == "nearest":
        d, j = cKDTree(gt).query(pred)
        out[d <= radius] = j[d <= radius]
    elif method == "hungarian":
        dist = cdist(pred, gt)
        r, c = linear_sum_assignment(dist)
        ok = dist[r, c] <= radius
        out[r[ok]] = c[ok]
    else:
        raise ValueError(f"unknown matching {method!r}")
    return out


def _edge_keys(edges: np.ndarray, n: int) -> np.ndarray:
    e = np.sort(np.asarray(edges, dtype=np.int64).reshape(-1, 2), axis=1)
    return e[:, 0] * n + e[:, 1]


def pair_labels(vertices: np.ndarray, pairs: np.ndarray, gt: Wireframe, radius: float = 0.5,
                method: str = "nearest") -> tuple[np.ndarray, np.ndarray]:
    """Positive (P,) when the pair's ends match the two ends of a GT edge; also the GT edge index (P,) (-1)."""
    p = len(pairs)
    if p == 0 or len(gt.edges) == 0:
        return np.zeros(p, dtype=bool), np.full(p, -1, np.int64)
    g = match_vertices(vertices, gt.vertices, radius, method)
    n = len(gt.vertices)
    gi, gj = g[pairs[:, 0]], g[pairs[:, 1]]
    ok = (gi >= 0) & (gj >= 0) & (gi != gj)
    keys = np.minimum(gi, gj) * n + np.maximum(gi, gj)
    gkeys = _edge_keys(gt.edges, n)
    order = np.argsort(gkeys)
    pos = np.clip(np.searchsorted(gkeys[order], keys), 0, len(gkeys) - 1)
    hit = ok & (gkeys[order][pos] == keys)
    return hit, np.where(hit, order[pos], -1)


@dataclass(frozen=True)
class ProposalRecall:
    """Per-scene proposal quality: GT edges, those with both ends matched, those proposed, pair counts."""

    n_gt: int
    n_matchable: int
    n_covered: int
    n_proposals: int
    n_positive: int
    n_all_pairs: int

    @property
    def recall(self) -> float:
        """Covered / matchable GT edges (1.0 when none is matchable)."""
        return self.n_covered / self.n_matchable if self.n_matchable else 1.0


def proposal_recall(vertices: np.ndarray, props: Proposals, gt: Wireframe, radius: float = 0.5) -> ProposalRecall:
    """The brief's measure: of the GT edges whose both ends have a vertex within ``radius``, how many are proposed."""
    g = match_vertices(vertices, gt.vertices, radius, "nearest")
    matched = np.zeros(len(gt.vertices), dtype=bool)
    matched[g[g >= 0]] = True
    e = gt.edges
    matchable = matched[e[:, 0]] & matched[e[:, 1]] & (e[:, 0] != e[:, 1]) if len(e) else np.zeros(0, bool)
    lab, which = pair_labels(vertices, props.pairs, gt, radius, "nearest")
    covered = np.zeros(len(e), dtype=bool)
    covered[which[lab]] = True
    return ProposalRecall(len(e), int(matchable.sum()), int((covered & matchable).sum()), len(props),
                          int(lab.sum()), props.n_all)


def balanced_indices(labels: np.ndarray, rng: np.random.Generator, neg_per_pos: float = 1.0,
                     min_negatives: int = 0) -> np.ndarray:
    """Indices of all positives plus ``neg_per_pos`` times as many random negatives (sorted)."""
    labels = np.asarray(labels).astype(bool)
    pos, neg = np.flatnonzero(labels), np.flatnonzero(~labels)
    k = min(len(neg), max(int(round(neg_per_pos * len(pos))), min_negatives))
    pick = rng.choice(neg, size=k, replace=False) if k else np.zeros(0, np.int64)
    return np.sort(np.concatenate([pos, pick]).astype(np.int64))
