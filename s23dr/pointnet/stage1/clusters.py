"""Stage 1 (paper §III-B-1): coarse 3D vertex candidates from Gestalt clusters and COLMAP points.

Per view, every connected blob (8-connectivity) of a Gestalt vertex class (``apex``,
``eave_end_point``, ``flashing_end_point``) becomes a *cluster*: the COLMAP points whose
projection falls in the blob. A blob holding fewer than ``min_points`` points is dilated
iteratively with a 3x3 square until it holds ``min_points`` (at most
``max_dilation_iters`` times). ``k`` dilations of a blob with a 3x3 square are exactly the
pixels within chessboard distance ``k`` of it, so the loop is computed in closed form from
one chessboard distance transform of the blob's neighbourhood.

Which points a view may claim: by default (``points="observed"``) the points the view
*observes* in the COLMAP model (its tracks). They were matched in that very image, so
they are visible there without any occlusion test and without trusting the monocular depth
maps (whose scale is off by 5-15 %). ``points="all"`` instead projects every point and keeps
those whose camera depth agrees with the view's depth map, after fitting the depth map's
scale to the observed points (robust median ratio); it sees more points per view.

Across views: the global cloud is reduced to the points belonging to at least one cluster;
each cluster is redefined as all kept points within ``radius`` (0.5 m) of its centroid;
clusters sharing more than ``merge_overlap`` (50 %) of their points are merged by
union-find (connected components of the overlap graph). Overlap is measured as
``|A ∩ B| / min(|A|, |B|)``: the share of the smaller cluster that the two have in common.

Depth fallback (``depth_fallback``, not in the paper; on in ``RECOMMENDED``, which the
pipeline and the training data use): the blobs found here are also lifted to 3D with the depth
maps, for vertices in the cloud's holes (``depth_fallback.py``). On 16 synthetic 2025 scenes this
recovers 16 of 72 GT vertices the regular candidates miss (by 1 m) and adds 20 candidates, 17 of
them within 1 m of a GT vertex.

As a source of a Stage-1 route (``stage1.ROUTES``) this is the first one, ``candidates``; the
others add theirs after it.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ...arrays import unique_sorted
from ...colors import GESTALT, VERTEX_CLASSES
from ...sample import Scene, View
from ..gestalt import colour_blobs
from .candidates import Candidates, concat_candidates
from .depth_fallback import Lifted, depth_candidates, depth_scale, lift_blobs

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CandidateConfig:
    """Stage-1 parameters; defaults are the paper's values where it gives one."""

    vertex_classes: tuple[str, ...] = VERTEX_CLASSES  # paper: apex, eave end point, flashing end
    min_points: int = 5  # paper: dilate until the cluster holds at least five points
    max_dilation_iters: int = 20  # cap of the 3x3 dilations (not in the paper), pixels
    min_blob_pixels: int = 1  # blobs smaller than this are ignored (not in the paper)
    min_cluster_points: int = 1  # clusters still below this after the capped dilation are dropped
    radius: float = 0.5  # paper: cluster = kept points within 0.5 m of its centroid
    merge_overlap: float = 0.5  # paper: merge clusters sharing over 50 % of their points
    points: str = "observed"  # "observed" (the view's COLMAP tracks) | "all" (depth-checked)
    depth_tolerance: float = 0.15  # "all": relative |z - s*depth| / z accepted as visible
    # depth fallback (not in the paper): candidates where the cloud has a hole, see the module doc
    depth_fallback: bool = False
    lift_percentile: float = 25.0  # depth of a blob: this percentile of its (grown) box's valid depths
    lift_grow_px: int = 3
    lift_radius: float = 1.0  # m: lifted blobs this close (transitively) form one group
    lift_min_views: int = 2  # a group needs blobs from this many views
    lift_clearance: float = 1.0  # m: groups this close to a regular candidate are dropped


#: the configuration the pipeline and the training data use: the paper's plus the depth fallback
RECOMMENDED = CandidateConfig(depth_fallback=True)


@dataclass(frozen=True)
class Clusters:
    """Per-view clusters in CSR form: cluster ``c`` holds ``members[offsets[c]:offsets[c+1]]``."""

    members: np.ndarray  # (sum sizes,) point indices
    offsets: np.ndarray  # (C + 1,)
    view: np.ndarray  # (C,) view index
    cls: np.ndarray  # (C,) index into CandidateConfig.vertex_classes

    def __len__(self) -> int:
        return len(self.view)

    def sizes(self) -> np.ndarray:
        """Points per cluster (C,)."""
        return np.diff(self.offsets)

    def get(self, c: int) -> np.ndarray:
        """Point indices of cluster ``c``."""
        return self.members[self.offsets[c] : self.offsets[c + 1]]

    @classmethod
    def from_lists(cls, members: list[np.ndarray], view: list[int], klass: list[int]) -> "Clusters":
        """Build from one index array per cluster."""
        sizes = np.array([len(m) for m in members], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        flat = np.concatenate(members).astype(np.int64) if members else np.zeros(0, np.int64)
        return cls(flat, offsets, np.asarray(view, dtype=np.int64), np.asarray(klass, dtype=np.int64))


# --------------------------------------------------------------------------- per view

def visible_points(view: View, xyz: np.ndarray, mode: str = "observed", depth_tolerance: float = 0.15
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the points ``view`` may claim and their integer pixels ``(k, 2)`` (x, y).

    ``mode="observed"``: the view's COLMAP observations; ``"all"``: every point in front of
    the camera whose depth agrees with the scale-fitted depth map (see module docstring).
    A view without observations falls back to ``"all"``.
    """
    cam = view.colmap
    obs = np.asarray(view.point_idx, dtype=np.int64)
    if mode == "observed" and len(obs):
        idx = obs
    else:
        idx = np.arange(len(xyz))
    uv, z = cam.project(xyz[idx])
    ok = cam.in_image(uv, z) & np.isfinite(uv).all(axis=1)
    idx, uv, z = idx[ok], uv[ok], z[ok]
    px = np.floor(uv).astype(np.int64)
    if mode == "observed" and len(obs):
        return idx, px
    depth = view.depth
    d = depth[px[:, 1], px[:, 0]].astype(np.float64)
    valid = d > 0
    scale = 1.0
    if len(obs):
        ref = np.isin(idx, obs) & valid
        if ref.sum() >= 10:
            scale = float(np.median(z[ref] / d[ref]))
    keep = valid & (np.abs(z - scale * d) <= depth_tolerance * z)
    return idx[keep], px[keep]


def view_clusters(view: View, xyz: np.ndarray, cfg: CandidateConfig, view_index: int = 0,
                  lifted: list[Lifted] | None = None) -> tuple[list[np.ndarray], list[int], list[int]]:
    """Clusters of one view: (member point indices, view index, class index) per blob.

    With ``lifted`` given (a list), the view's blob centres lifted with its depth map are appended.
    """
    idx, px = visible_points(view, xyz, cfg.points, cfg.depth_tolerance)
    h, w = view.gestalt.shape[:2]
    out_m: list[np.ndarray] = []
    out_v: list[int] = []
    out_c: list[int] = []
    cap = int(cfg.max_dilation_iters)
    scale = depth_scale(view, xyz) if lifted is not None else 1.0
    for ci, name in enumerate(cfg.vertex_classes):
        lab, stats, cents = colour_blobs(view.gestalt, GESTALT[name])
        n = len(stats)
        if n <= 1:
            continue
        if lifted is not None:
            lifted.append(lift_blobs(view, stats[1:], cents[1:], scale, cfg, view_index, ci))
        plab = lab[px[:, 1], px[:, 0]] if len(idx) else np.zeros(0, np.int32)
        order = np.argsort(plab, kind="stable")
        bounds = np.searchsorted(plab[order], np.arange(n + 1))
        for comp in range(1, n):
            x0, y0, bw, bh, area = stats[comp]
            if area < cfg.min_blob_pixels:
                continue
            members = idx[order[bounds[comp] : bounds[comp + 1]]]
            if len(members) < cfg.min_points and cap > 0:
                members = _dilated_members(lab, comp, (x0, y0, bw, bh), idx, px, cfg.min_points, cap, (w, h))
            if len(members) >= max(cfg.min_cluster_points, 1):
                out_m.append(members)
                out_v.append(view_index)
                out_c.append(ci)
    return out_m, out_v, out_c


def _dilated_members(lab: np.ndarray, comp: int, box: tuple[int, int, int, int], idx: np.ndarray,
                     px: np.ndarray, min_points: int, cap: int, size: tuple[int, int]) -> np.ndarray:
    """Members after the smallest number of 3x3 dilations (<= cap) giving ``min_points`` points."""
    x0, y0, bw, bh = box
    w, h = size
    xa, ya = max(x0 - cap, 0), max(y0 - cap, 0)
    xb, yb = min(x0 + bw + cap, w), min(y0 + bh + cap, h)
    inside = (px[:, 0] >= xa) & (px[:, 0] < xb) & (px[:, 1] >= ya) & (px[:, 1] < yb)
    if not inside.any():
        return idx[:0]
    roi = (lab[ya:yb, xa:xb] != comp).astype(np.uint8)  # zeros = the blob
    dist = cv2.distanceTransform(roi, cv2.DIST_C, 3)  # chessboard distance to the blob
    sel = np.flatnonzero(inside)
    d = dist[px[sel, 1] - ya, px[sel, 0] - xa]
    if len(d) >= min_points:
        k = min(float(np.partition(d, min_points - 1)[min_points - 1]), float(cap))
    else:
        k = float(cap)
    return idx[sel[d <= k + 1e-6]]


def scene_clusters(scene: Scene, cfg: CandidateConfig = CandidateConfig(), lifted: list[Lifted] | None = None
                   ) -> Clusters:
    """All per-view clusters of a scene (and the lifted blobs, when ``lifted`` is a list)."""
    xyz = scene.points.xyz
    members: list[np.ndarray] = []
    views: list[int] = []
    classes: list[int] = []
    if len(xyz) == 0:
        return Clusters.from_lists([], [], [])
    for vi, view in enumerate(scene.views):
        m, v, c = view_clusters(view, xyz, cfg, vi, lifted)
        members += m
        views += v
        classes += c
    return Clusters.from_lists(members, views, classes)


# --------------------------------------------------------------------------- across views

def regroup(xyz: np.ndarray, clusters: Clusters, radius: float) -> Clusters:
    """Keep the points of any cluster; redefine each cluster as kept points within ``radius`` of its centroid.

    Clusters left with no point are dropped.
    """
    if len(clusters) == 0:
        return clusters
    kept = unique_sorted(clusters.members)
    sizes = clusters.sizes()
    sums = np.add.reduceat(xyz[clusters.members], clusters.offsets[:-1], axis=0)
    centroids = sums / sizes[:, None]
    tree = cKDTree(xyz[kept])
    nbrs = tree.query_ball_point(centroids, r=radius, return_sorted=True)
    members, views, classes = [], [], []
    for c, nb in enumerate(nbrs):
        if len(nb):
            members.append(kept[np.asarray(nb, dtype=np.int64)])
            views.append(int(clusters.view[c]))
            classes.append(int(clusters.cls[c]))
    return Clusters.from_lists(members, views, classes)


def merge_groups(clusters: Clusters, n_points: int, overlap: float) -> np.ndarray:
    """Union-find of clusters sharing more than ``overlap`` of the smaller one's points -> group id (C,)."""
    c = len(clusters)
    if c == 0:
        return np.zeros(0, dtype=np.int64)
    rows = np.repeat(np.arange(c), clusters.sizes())
    m = csr_matrix((np.ones(len(rows), dtype=np.float64), (rows, clusters.members)), shape=(c, n_points))
    inter = (m @ m.T).tocoo()
    sizes = clusters.sizes().astype(np.float64)
    share = inter.data / np.minimum(sizes[inter.row], sizes[inter.col])
    keep = (share > overlap) & (inter.row != inter.col)
    graph = csr_matrix((np.ones(int(keep.sum())), (inter.row[keep], inter.col[keep])), shape=(c, c))
    _, groups = connected_components(graph, directed=False)
    return groups.astype(np.int64)


def merge_clusters(xyz: np.ndarray, clusters: Clusters, overlap: float, n_classes: int) -> Candidates:
    """Merge overlapping clusters into candidates (centre = mean of the union of their points)."""
    if len(clusters) == 0:
        return Candidates.empty(n_classes)
    groups = merge_groups(clusters, len(xyz), overlap)
    n_groups = int(groups.max()) + 1
    rows = np.repeat(groups, clusters.sizes())
    # unique (group, point) pairs, sorted by group
    key = unique_sorted(rows * len(xyz) + clusters.members)
    g, members = key // len(xyz), key % len(xyz)
    offsets = np.searchsorted(g, np.arange(n_groups + 1)).astype(np.int64)
    sizes = np.diff(offsets)
    centers = np.add.reduceat(xyz[members], offsets[:-1], axis=0) / sizes[:, None]
    votes = np.zeros((n_groups, n_classes), dtype=np.int64)
    np.add.at(votes, (groups, clusters.cls), 1)
    gv = unique_sorted(groups * (int(clusters.view.max()) + 1) + clusters.view) // (int(clusters.view.max()) + 1)
    n_views = np.bincount(gv, minlength=n_groups).astype(np.int64)
    return Candidates(centers, members.astype(np.int64), offsets, votes, n_views)


def find_candidates(scene: Scene, cfg: CandidateConfig = CandidateConfig(), n_classes: int = len(VERTEX_CLASSES)
                    ) -> Candidates:
    """The paper's Stage 1: per-view Gestalt clusters -> 0.5 m regrouping -> overlap merging (-> the depth
    fallback, with ``cfg.depth_fallback``); ``n_classes`` class-vote columns (more than the vertex classes
    when a later source of the route votes in columns of its own)."""
    xyz = scene.points.xyz
    lifted: list[Lifted] | None = [] if cfg.depth_fallback else None
    clusters = scene_clusters(scene, cfg, lifted)
    cands = Candidates.empty(n_classes)
    if len(clusters):
        clusters = regroup(xyz, clusters, cfg.radius)
        cands = merge_clusters(xyz, clusters, cfg.merge_overlap, n_classes)
    if lifted is not None:
        extra = depth_candidates(Lifted.concat(lifted), cands.centers, cfg, n_classes)
        cands = concat_candidates(cands, extra)
    log.debug("scene %s: %d clusters -> %d candidates (%d from depth)", scene.order_id, len(clusters), len(cands),
              int(cands.from_depth.sum()))
    return cands
