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
pipeline and the training data use). Where the COLMAP cloud has a hole (a whole roof plane
without points is common) no cluster can land near the vertex. Each blob's pixel centroid is
then also lifted to 3D with the view's depth map at a low percentile of the valid depths
around the blob (the roof, not the sky behind an apex), the map's scale fitted to the view's
COLMAP points (median ratio). Lifted blobs within ``lift_radius`` of each other
(transitively) form a group; a group seen from at least ``lift_min_views`` views and farther
than ``lift_clearance`` from every regular candidate becomes a candidate at the group's
median, with no member points (``from_depth``). On 16 synthetic 2025 scenes this recovers
16 of 72 GT vertices the regular candidates miss (by 1 m) and adds 20 candidates, 17 of them
within 1 m of a GT vertex.

Line ends (``line_ends``, not in the paper, issue 19): the ends of the Gestalt edge strokes
(``lines.py``) are blobs of one more class, clustered like the dots. With the cloud fused with
aligned depth (``fusion.py``) the two are the ``fused-lines`` route of ``stage1.py``.

Vote candidates (``vote``, not in the paper, issue 19): a per-point net over the (fused) cloud votes
for the nearest vertex; clusters of the votes farther than a clearance from the other candidates are
added last (``vote/``; the ``fused-vote`` routes).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..arrays import unique_sorted
from ..colors import GESTALT, VERTEX_CLASSES
from ..sample import Scene, View
from .gestalt import _IMAGE_CACHE, blob_depths, blob_stats, colour_blobs, colour_mask, gestalt_classes  # noqa: F401
# (re-exported: the class-image helpers lived here before gestalt.py; tests/test_fast_paths.py reads them here)
from .lines import LineEndConfig, line_end_blobs
from .lines3d import Lines3DConfig, line_candidates
from .vote.config import VoteConfig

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
    #: line ends (lines.py, not in the paper): junctions of Gestalt edge strokes away from the dots
    #: are blobs of one more class, ``line_end`` (the last column of ``class_votes``); None = off
    line_ends: LineEndConfig | None = None
    #: lines triangulated across views (lines3d.py, not in the paper): candidates at the ends and
    #: crossings of 3D roof edges, voting in the ``line_end`` column; None = off
    lines3d: Lines3DConfig | None = None
    #: a learned Stage 1 (vote/, not in the paper): clusters of the vote net's per-point votes for the
    #: nearest vertex, away from the other candidates; no class votes (they come from no blob); None = off
    vote: VoteConfig | None = None

    @property
    def n_classes(self) -> int:
        """Columns of ``Candidates.class_votes``: the vertex classes (and ``line_end``)."""
        return len(self.vertex_classes) + int(self.line_ends is not None or self.lines3d is not None)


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


@dataclass(frozen=True)
class Candidates:
    """Stage-1 output: ``K`` coarse vertex candidates (CSR member lists as in ``Clusters``)."""

    centers: np.ndarray  # (K, 3) world metres: mean of the member points
    members: np.ndarray  # (sum sizes,) point indices into scene.points
    offsets: np.ndarray  # (K + 1,)
    class_votes: np.ndarray  # (K, n_classes) clusters of each Gestalt vertex class merged in
    n_views: np.ndarray  # (K,) distinct views contributing a cluster
    from_depth: np.ndarray | None = None  # (K,) True for depth-fallback candidates (no member points)

    def __post_init__(self) -> None:
        if self.from_depth is None:
            object.__setattr__(self, "from_depth", np.zeros(len(self.centers), dtype=bool))

    def __len__(self) -> int:
        return len(self.centers)

    def get(self, k: int) -> np.ndarray:
        """Point indices of candidate ``k``."""
        return self.members[self.offsets[k] : self.offsets[k + 1]]

    def sizes(self) -> np.ndarray:
        """Member points per candidate (K,)."""
        return np.diff(self.offsets)

    @classmethod
    def empty(cls, n_classes: int = len(VERTEX_CLASSES)) -> "Candidates":
        """No candidates."""
        z = np.zeros(0, dtype=np.int64)
        return cls(np.zeros((0, 3)), z, np.zeros(1, np.int64), np.zeros((0, n_classes), np.int64), z)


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
    sources = [(ci, name) for ci, name in enumerate(cfg.vertex_classes)]
    if cfg.line_ends is not None:
        sources.append((len(cfg.vertex_classes), None))
    for ci, name in sources:
        lab, stats, cents = (colour_blobs(view.gestalt, GESTALT[name]) if name is not None
                             else line_end_blobs(view, cfg.line_ends))
        n = len(stats)
        if n <= 1:
            continue
        if lifted is not None:
            lifted.append(_lift_blobs(view, stats[1:], cents[1:], scale, cfg, view_index, ci))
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


def _lift_blobs(view: View, stats: np.ndarray, cents: np.ndarray, scale: float, cfg: CandidateConfig,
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


def depth_candidates(lifted: Lifted, existing: np.ndarray, cfg: CandidateConfig, n_classes: int) -> Candidates:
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


def _member_candidates(centres: np.ndarray, members: list[np.ndarray], votes: np.ndarray, views: np.ndarray,
                       n_classes: int) -> Candidates:
    """``Candidates`` (not from depth) of centres with their member point indices, class votes and view counts."""
    k = len(centres)
    if k == 0:
        return Candidates.empty(n_classes)
    sizes = np.array([len(m) for m in members], np.int64)
    return Candidates(centres, np.concatenate(members).astype(np.int64),
                      np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64), votes,
                      np.asarray(views, np.int64), np.zeros(k, dtype=bool))


def _line_candidates(scene: Scene, existing: np.ndarray, cfg: Lines3DConfig, n_classes: int) -> Candidates:
    """``lines3d.line_candidates`` as ``Candidates``: one ``line_end`` vote (the last column) each."""
    centres, members, views = line_candidates(scene, existing, cfg)
    votes = np.zeros((len(centres), n_classes), np.int64)
    votes[:, -1] = 1
    return _member_candidates(centres, members, votes, views, n_classes)


def _vote_candidates(scene: Scene, existing: np.ndarray, cfg: VoteConfig, n_classes: int) -> Candidates:
    """``vote.infer.vote_candidates`` as ``Candidates``: member points within ``member_radius``, no class votes."""
    from .vote.infer import vote_candidates

    centres, members, _score = vote_candidates(scene, existing, cfg)
    k = len(centres)
    return _member_candidates(centres, members, np.zeros((k, n_classes), np.int64), np.zeros(k, np.int64), n_classes)


def concat_candidates(a: Candidates, b: Candidates) -> Candidates:
    """Candidates of ``a`` then ``b``; class votes of fewer columns (e.g. no ``line_end``) are padded with zeros."""
    width = max(a.class_votes.shape[1], b.class_votes.shape[1])
    votes = [np.pad(v, ((0, 0), (0, width - v.shape[1]))) for v in (a.class_votes, b.class_votes)]
    return Candidates(
        np.concatenate([a.centers, b.centers]), np.concatenate([a.members, b.members]),
        np.concatenate([a.offsets, a.offsets[-1] + b.offsets[1:]]), np.concatenate(votes),
        np.concatenate([a.n_views, b.n_views]), np.concatenate([a.from_depth, b.from_depth]),
    )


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


def find_candidates(scene: Scene, cfg: CandidateConfig = CandidateConfig()) -> Candidates:
    """Stage 1: per-view Gestalt clusters -> 0.5 m regrouping -> overlap merging (-> depth fallback)."""
    xyz = scene.points.xyz
    n_classes = cfg.n_classes
    lifted: list[Lifted] | None = [] if cfg.depth_fallback else None
    clusters = scene_clusters(scene, cfg, lifted)
    cands = Candidates.empty(n_classes)
    if len(clusters):
        clusters = regroup(xyz, clusters, cfg.radius)
        cands = merge_clusters(xyz, clusters, cfg.merge_overlap, n_classes)
    if lifted is not None:
        extra = depth_candidates(Lifted.concat(lifted), cands.centers, cfg, n_classes)
        cands = concat_candidates(cands, extra)
    if cfg.lines3d is not None:
        cands = concat_candidates(cands, _line_candidates(scene, cands.centers, cfg.lines3d, n_classes))
    if cfg.vote is not None:
        cands = concat_candidates(cands, _vote_candidates(scene, cands.centers, cfg.vote, n_classes))
    log.debug("scene %s: %d clusters -> %d candidates (%d from depth)", scene.order_id, len(clusters), len(cands),
              int(cands.from_depth.sum()))
    return cands
