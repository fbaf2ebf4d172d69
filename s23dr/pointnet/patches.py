"""Patches of the point cloud fed to the two PointNets (paper §III-B-2 and -3), and their labels.

This module is the single place where patches are cut, for training-data generation
(``dataset_gen.py``) and for inference (``predict.py``) alike, so the two cannot drift.

The patch frame. Patch coordinates are metres in a world-aligned frame whose ``+z`` is the
scene's up vector: ``up_rotation(up)`` is the smallest rotation taking ``up`` to ``+z``
(Rodrigues about ``up x z``; a half turn about ``+x`` when ``up = -z``). For the 2025
(Y-down, up = -y) and 2026 (Y-up, up = +y) frames it is a quarter turn about ``x``; heading
(yaw) stays that of the world.

Per-point labels (``SceneContext``), computed once per scene for all points: each view
votes for the points it observes (its COLMAP tracks) with the ADE "house" mask and the
Gestalt class under the point's projection; a point takes the majority. Points observed by no
view are voted on by every view they project into.

Vertex patch (11 channels): the points in a 4 x 4 x 4 m axis-aligned cube around the
candidate (L-inf ball of the patch-frame KD-tree) -> xyz relative to the centre (3), RGB in
[-1, 1] (3), ADE house flag 0/1 (1), Gestalt class colour in [-1, 1] (3; zeros when no view
labelled the point), candidate flag 0/1 (1: the point is a member of the candidate); with
``VertexPatchConfig.source_flag`` (not in the paper) a 12th, the point-source flag 0/1 (1: a
depth point fused into the cloud, ``fusion.py``).

Edge patch: the points within 1 m of the segment, extended 1 m past both ends. Channels
(``EdgePatchConfig.features``): ``"xyz_rgb"`` (the paper's 6) -> xyz relative to the segment
midpoint (3), RGB in [-1, 1] (3); ``"xyz_rgb_gestalt"`` (10, not in the paper) adds the
vertex patch's per-point labels, ADE house flag (1) and Gestalt class colour (3), so the net
sees whether the points along the segment were labelled ridge, eave, hip...;
``"xyz_rgb_gestalt_source"`` (11) adds the point-source flag too. ``EdgePatchConfig.frame``:
``"yaw"`` (default) turns the up=+z frame about ``z`` so the segment's horizontal direction is
``+x`` (the segment then lies in the xz-plane) and the remaining half turn puts the centroid
of the patch's points on ``+y`` (the house side of an eave, say). Heading carries no
information about edge-ness, so removing it spares the small network from learning it, and
the patch is the same in any world frame with the same up. ``"up"`` keeps the world heading
(the paper's plain relative xyz).

Patches hold at most ``n_points`` points: a seeded random subset when there are more, all of
them then repeats when fewer (``models.pad_points``; the first ``n_valid`` rows are the real,
distinct points). Empty patches are zeros with ``n_valid = 0``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property
from itertools import chain

import numpy as np
from scipy.spatial import cKDTree

from ..arrays import unique_sorted
from ..colors import ADE, ADE_HOUSE_CLASSES, EDGE_CLASSES, GESTALT
from ..sample import Scene, Wireframe
from .config import EDGE_FEATURES
from .models import pad_points

log = logging.getLogger(__name__)

GESTALT_NAMES: tuple[str, ...] = tuple(GESTALT)
GESTALT_RGB: np.ndarray = np.array([GESTALT[n] for n in GESTALT_NAMES], dtype=np.float32)
VERTEX_CHANNELS = 11  # the paper's; 12 with the point-source flag


# --------------------------------------------------------------------------- frame

def up_rotation(up: np.ndarray) -> np.ndarray:
    """The smallest rotation ``R`` (3, 3) with ``R @ up = +z`` (patch frame = ``x @ R.T``)."""
    u = np.asarray(up, dtype=np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    c = float(u @ z)
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])  # half turn about +x
    axis = np.cross(u, z)
    s = np.linalg.norm(axis)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def _pack(seg: np.ndarray) -> np.ndarray:
    s = seg.astype(np.int32)
    return (s[..., 0] << 16) | (s[..., 1] << 8) | s[..., 2]


_GESTALT_KEYS = np.array([(r << 16) | (g << 8) | b for r, g, b in GESTALT.values()], dtype=np.int64)
_GESTALT_ORDER = np.argsort(_GESTALT_KEYS)
_HOUSE_KEYS = np.array([(ADE[c][0] << 16) | (ADE[c][1] << 8) | ADE[c][2] for c in ADE_HOUSE_CLASSES], dtype=np.int64)


def gestalt_index(packed: np.ndarray) -> np.ndarray:
    """Packed Gestalt colours -> index into ``GESTALT_NAMES`` (-1 for colours not in the table)."""
    keys = _GESTALT_KEYS[_GESTALT_ORDER]
    pos = np.clip(np.searchsorted(keys, packed), 0, len(keys) - 1)
    return np.where(keys[pos] == packed, _GESTALT_ORDER[pos], -1)


# --------------------------------------------------------------------------- per-scene cache

class SceneContext:
    """Everything patches need from one scene, computed once: frame, KD-tree, point features."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.R = up_rotation(scene.up)
        self.xyz = np.asarray(scene.points.xyz, dtype=np.float64)
        self.xyz_f = self.xyz @ self.R.T
        self.cache: dict = {}  # other per-scene products (e.g. pairs.py's dilated edge masks)

    @cached_property
    def source(self) -> np.ndarray:
        """(N,) float32 point-source flag: 1 for depth points fused into the cloud (``fusion.py``), else 0."""
        from .fusion import point_source

        return point_source(self.scene).astype(np.float32)

    def to_frame(self, xyz: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> patch-frame points."""
        return np.asarray(xyz, dtype=np.float64) @ self.R.T

    def from_frame(self, v: np.ndarray) -> np.ndarray:
        """Patch-frame vectors/points (..., 3) -> world."""
        return np.asarray(v, dtype=np.float64) @ self.R

    @cached_property
    def tree(self) -> cKDTree:
        """KD-tree of the points in the patch frame."""
        return cKDTree(self.xyz_f if len(self.xyz_f) else np.zeros((0, 3)))

    @cached_property
    def rgb(self) -> np.ndarray:
        """(N, 3) float32 colours in [-1, 1]."""
        return (np.asarray(self.scene.points.rgb, dtype=np.float32) / 127.5 - 1.0).reshape(-1, 3)

    @cached_property
    def view_pixels(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """Per view that sees any: (view index, point indices, integer pixels (k, 2) x, y) of the points
        it labels: those it observes (its COLMAP tracks), and the points no view observes that project into it."""
        n = len(self.xyz)
        observed = np.zeros(n, dtype=bool)
        for view in self.scene.views:
            observed[np.asarray(view.point_idx, dtype=np.int64)] = True
        extra = np.flatnonzero(~observed)  # unobserved points: every view they project into
        out = []
        for vi, view in enumerate(self.scene.views):
            idx = np.asarray(view.point_idx, dtype=np.int64)
            idx = np.concatenate([idx, extra]) if len(extra) else idx
            if len(idx) == 0:
                continue
            uv, z = view.colmap.project(self.xyz[idx])
            ok = view.colmap.in_image(uv, z) & np.isfinite(uv).all(axis=1)
            out.append((vi, idx[ok], np.floor(uv[ok]).astype(np.int64)))
        return out

    @cached_property
    def label_votes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per point: Gestalt class votes (N, len(GESTALT_NAMES)) int32, ADE house votes (N,) and views (N,)
        that labelled it (``view_pixels``)."""
        n = len(self.xyz)
        n_cls = len(GESTALT_NAMES)
        keys = [np.zeros(0, dtype=np.int64)]  # (point, class) of every view's vote, counted once at the end
        house = np.zeros(n, dtype=np.int32)
        seen = np.zeros(n, dtype=np.int32)
        for vi, idx, px in self.view_pixels:
            view = self.scene.views[vi]
            g = gestalt_index(_pack(view.gestalt[px[:, 1], px[:, 0]]))
            a = _pack(view.ade[px[:, 1], px[:, 0]])
            good = g >= 0
            keys.append(idx[good] * n_cls + g[good])
            house[idx] += np.isin(a, _HOUSE_KEYS)
            seen[idx] += 1
        votes = np.bincount(np.concatenate(keys), minlength=n * n_cls).astype(np.int32)
        return votes.reshape(n, n_cls), house, seen

    @cached_property
    def labels(self) -> tuple[np.ndarray, np.ndarray]:
        """Majority vote over views: ADE house flag (N,) bool and Gestalt class index (N,) (-1 none)."""
        votes, house, seen = self.label_votes
        n = len(self.xyz)
        cls = np.where(votes.max(axis=1) > 0, votes.argmax(axis=1), -1) if n else np.zeros(0, np.int64)
        return 2 * house > seen, cls

    @cached_property
    def point_features(self) -> np.ndarray:
        """(N, 10) float32: patch-frame xyz (3), RGB (3), house (1), Gestalt colour (3)."""
        house, cls = self.labels
        gcol = np.zeros((len(cls), 3), dtype=np.float32)
        has = cls >= 0
        gcol[has] = GESTALT_RGB[cls[has]] / 127.5 - 1.0
        return np.concatenate(
            [self.xyz_f.astype(np.float32), self.rgb, house[:, None].astype(np.float32), gcol], axis=1
        )


# --------------------------------------------------------------------------- configs / outputs

@dataclass(frozen=True)
class VertexPatchConfig:
    """Stage-2 patch: a cube of side ``size`` (paper: 4 m) holding at most ``n_points`` (paper: 1024)."""

    size: float = 4.0
    n_points: int = 1024
    #: a candidate is a true vertex when a GT vertex lies within this radius of its centre.
    #: 1.0 m (not in the paper): twice the metric's 0.5 m, so candidates the offset head can
    #: still bring within 0.5 m count as positives, and well inside the +-2 m patch.
    positive_radius: float = 1.0
    #: a 12th channel, the point-source flag (1: a fused depth point; not in the paper)
    source_flag: bool = False

    @property
    def channels(self) -> int:
        """Channels per point of these patches."""
        return VERTEX_CHANNELS + int(self.source_flag)


@dataclass(frozen=True)
class EdgePatchConfig:
    """Stage-3 patch: a cylinder of ``radius`` (paper: 1 m) around the segment, ``extend`` (1 m) past each end."""

    radius: float = 1.0
    extend: float = 1.0
    n_points: int = 1024
    frame: str = "yaw"  # "yaw" (segment heading = +x) | "up" (world heading); up = +z in both
    features: str = "xyz_rgb"  # a key of EDGE_FEATURES: the paper's xyz + RGB, or with the Gestalt labels

    def __post_init__(self) -> None:
        """Reject unknown feature sets early."""
        if self.features not in EDGE_FEATURES:
            raise ValueError(f"unknown edge features {self.features!r}; choose from {sorted(EDGE_FEATURES)}")

    @property
    def channels(self) -> int:
        """Channels per point of these patches."""
        return EDGE_FEATURES[self.features]


@dataclass(frozen=True)
class Patches:
    """A batch of patches: ``points`` (P, N, C) float32 and ``n_valid`` (P,) real points in front."""

    points: np.ndarray
    n_valid: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    def mask(self) -> np.ndarray:
        """(P, N) True for real, distinct points."""
        return np.arange(self.points.shape[1])[None, :] < self.n_valid[:, None]


def _gather(rows: list[np.ndarray], n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Per patch point-index lists -> (P, N) index matrix (subset / repeats) and ``n_valid``; -1 = empty."""
    idx = np.full((len(rows), n), -1, dtype=np.int64)
    n_valid = np.zeros(len(rows), dtype=np.int64)
    for p, r in enumerate(rows):
        if len(r):
            idx[p] = pad_points(np.asarray(r, dtype=np.int64)[:, None], n, rng)[:, 0]
            n_valid[p] = min(len(r), n)
    return idx, n_valid


# --------------------------------------------------------------------------- vertex patches

def vertex_patches(ctx: SceneContext, centers: np.ndarray, members: list[np.ndarray] | None,
                   cfg: VertexPatchConfig = VertexPatchConfig(), rng: np.random.Generator | None = None,
                   n_points: int | None = None) -> Patches:
    """Cube patches around world ``centers`` (K, 3); ``members[k]`` are candidate-flagged point indices."""
    rng = rng if rng is not None else np.random.default_rng(0)
    n = int(n_points or cfg.n_points)
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    k = len(centers)
    if k == 0 or len(ctx.xyz) == 0:
        return Patches(np.zeros((k, n, cfg.channels), np.float32), np.zeros(k, np.int64))
    c_f = ctx.to_frame(centers)
    rows = ctx.tree.query_ball_point(c_f, r=cfg.size / 2, p=np.inf, return_sorted=True)
    idx, n_valid = _gather([np.asarray(r, dtype=np.int64) for r in rows], n, rng)
    feats = ctx.point_features
    safe = np.maximum(idx, 0)
    out = np.zeros((k, n, cfg.channels), dtype=np.float32)
    out[..., :10] = feats[safe]
    if cfg.source_flag:
        out[..., VERTEX_CHANNELS] = ctx.source[safe]
    out[..., :3] -= c_f[:, None, :].astype(np.float32)
    if members is not None:
        flat = np.concatenate([np.asarray(m, dtype=np.int64) for m in members]) if k else np.zeros(0, np.int64)
        owner = np.repeat(np.arange(k), [len(m) for m in members])
        key = owner * len(ctx.xyz) + flat
        query = np.arange(k)[:, None] * len(ctx.xyz) + safe
        out[..., 10] = np.isin(query, key)
    out[idx < 0] = 0.0
    return Patches(out, n_valid)


def vertex_class_of_gt(gt: Wireframe) -> np.ndarray:
    """A Gestalt vertex class per GT vertex from its edges (GT has none): 2 flashing end, 1 eave end, 0 apex.

    A vertex touching a flashing or step-flashing edge is a flashing end point; else one touching
    an eave is an eave end point; else an apex.
    """
    n = len(gt.vertices)
    out = np.zeros(n, dtype=np.int64)
    if gt.classes is None or len(gt.edges) == 0:
        return out
    e, c = gt.edges, gt.classes
    for ids, value in (((EDGE_CLASSES["eave"],), 1), ((EDGE_CLASSES["flashing"], EDGE_CLASSES["step_flashing"]), 2)):
        hit = np.isin(c, ids)
        out[unique_sorted(e[hit])] = value
    return out


@dataclass(frozen=True)
class VertexTargets:
    """Stage-2 labels per candidate: ``is_vertex``, ``offset`` (K, 3) in the patch frame (zeros for
    negatives), ``vertex_class`` and ``gt_index`` (-1 for negatives), ``distance`` to the nearest GT vertex."""

    is_vertex: np.ndarray
    offset: np.ndarray
    vertex_class: np.ndarray
    gt_index: np.ndarray
    distance: np.ndarray


def vertex_targets(ctx: SceneContext, centers: np.ndarray, gt: Wireframe,
                   cfg: VertexPatchConfig = VertexPatchConfig()) -> VertexTargets:
    """Label candidates against the GT: nearest GT vertex within ``positive_radius``; offset in the patch frame."""
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    k = len(centers)
    if k == 0 or len(gt.vertices) == 0:
        return VertexTargets(np.zeros(k, np.float32), np.zeros((k, 3), np.float32), np.full(k, -1, np.int64),
                             np.full(k, -1, np.int64), np.full(k, np.inf))
    d, j = cKDTree(gt.vertices).query(centers)
    pos = d <= cfg.positive_radius
    off = ctx.to_frame(gt.vertices[j] - centers)
    off[~pos] = 0.0
    vclass = np.where(pos, vertex_class_of_gt(gt)[j], -1)
    return VertexTargets(pos.astype(np.float32), off.astype(np.float32), vclass.astype(np.int64),
                         np.where(pos, j, -1).astype(np.int64), d)


# --------------------------------------------------------------------------- edge patches

def edge_patches(ctx: SceneContext, a: np.ndarray, b: np.ndarray, cfg: EdgePatchConfig = EdgePatchConfig(),
                 rng: np.random.Generator | None = None, n_points: int | None = None) -> Patches:
    """Cylinder patches around world segments ``a[p] -> b[p]`` (P, 3 each)."""
    rng = rng if rng is not None else np.random.default_rng(0)
    n = int(n_points or cfg.n_points)
    a_f, b_f = ctx.to_frame(np.reshape(a, (-1, 3))), ctx.to_frame(np.reshape(b, (-1, 3)))
    p = len(a_f)
    if p == 0 or len(ctx.xyz) == 0:
        return Patches(np.zeros((p, n, cfg.channels), np.float32), np.zeros(p, np.int64))
    mid = 0.5 * (a_f + b_f)
    d = b_f - a_f
    length = np.linalg.norm(d, axis=1)
    u = d / np.maximum(length, 1e-9)[:, None]
    # candidates: balls of radius sqrt(2) r every 2 r along each axis cover its cylinder (a point
    # within r of the axis is within r, along it, of a centre); one query for all proposals, then
    # the (proposal, point) pairs made unique: each proposal's points sorted, as before
    half = length / 2 + cfg.extend
    n_c = np.maximum(np.ceil(half / cfg.radius), 1).astype(np.int64)
    c_owner = np.repeat(np.arange(p), n_c)
    k = np.arange(len(c_owner)) - np.repeat(np.cumsum(n_c) - n_c, n_c)
    t = -half[c_owner] + cfg.radius * (2 * k + 1)
    centres = mid[c_owner] + t[:, None] * u[c_owner]
    balls = ctx.tree.query_ball_point(centres, r=cfg.radius * np.sqrt(2.0) * (1 + 1e-9) + 1e-12)
    counts = np.array([len(b) for b in balls], dtype=np.int64)
    flat = np.fromiter(chain.from_iterable(balls), dtype=np.int64, count=int(counts.sum()))
    key = unique_sorted(np.repeat(c_owner, counts) * len(ctx.xyz_f) + flat)
    owner, cand = key // len(ctx.xyz_f), key % len(ctx.xyz_f)
    rel = ctx.xyz_f[cand] - mid[owner]
    uo = u[owner]
    s = (rel * uo).sum(axis=1)
    perp = np.linalg.norm(rel - s[:, None] * uo, axis=1)
    inside = (np.abs(s) <= length[owner] / 2 + cfg.extend) & (perp <= cfg.radius)
    rows = np.split(cand[inside], np.cumsum(np.bincount(owner[inside], minlength=p))[:-1])
    idx, n_valid = _gather(rows, n, rng)
    safe = np.maximum(idx, 0)
    rel = (ctx.xyz_f[safe] - mid[:, None, :]).astype(np.float32)
    if cfg.frame == "yaw":
        rel = np.einsum("pij,pnj->pni", yaw_rotations(u), rel).astype(np.float32)
        # settle the remaining half turn about z intrinsically: the points' centroid on +y
        real = np.arange(n)[None, :] < n_valid[:, None]
        mean_y = (rel[..., 1] * real).sum(axis=1) / np.maximum(n_valid, 1)
        rel[mean_y < 0, :, :2] *= -1
    elif cfg.frame != "up":
        raise ValueError(f"unknown edge patch frame {cfg.frame!r}")
    parts = [rel, ctx.rgb[safe]]
    if cfg.features in ("xyz_rgb_gestalt", "xyz_rgb_gestalt_source"):
        parts.append(ctx.point_features[safe, 6:10])  # house flag, Gestalt colour
    if cfg.features == "xyz_rgb_gestalt_source":
        parts.append(ctx.source[safe][..., None])  # point-source flag
    out = np.concatenate(parts, axis=2)
    out[idx < 0] = 0.0
    return Patches(out.astype(np.float32), n_valid)


def yaw_rotations(u: np.ndarray) -> np.ndarray:
    """Rotations about +z (P, 3, 3) taking the horizontal part of directions ``u`` (P, 3) to +x.

    Near-vertical directions keep the identity. The sign is canonical: the horizontal part is
    flipped to the half-plane ``x > 0 or (x == 0 and y > 0)`` first, so a -> b and b -> a agree.
    """
    h = np.asarray(u, dtype=np.float64)[:, :2].copy()
    flip = (h[:, 0] < 0) | ((h[:, 0] == 0) & (h[:, 1] < 0))
    h[flip] *= -1
    norm = np.linalg.norm(h, axis=1)
    c = np.where(norm > 1e-6, h[:, 0] / np.maximum(norm, 1e-12), 1.0)
    s = np.where(norm > 1e-6, h[:, 1] / np.maximum(norm, 1e-12), 0.0)
    rot = np.zeros((len(h), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, s, -s, c, 1.0
    return rot
