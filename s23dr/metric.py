"""The S23DR HSS metric: the numbers of ``hoho2025.metric_helper.hss``, about 30x faster with
the compiled analytic engine (noisy or noise-free ground truth with manifold3d 4.0; 4-5x with
the numpy engine, where numba is missing; ~2x on noise-free ground truth with manifold3d 3.x, where
it must replay the official's mesh booleans).

``hss(pred_v, pred_e, gt_v, gt_e)`` returns the harmonic mean of the vertex F1 and the
edge-volume IoU of one scene (see ``docs/hoho_format.md`` §5).  The official scorer turns
every edge into a trimesh ``Cylinder(sections=6)`` (a hexagonal prism whose cross-section is
sheared by the frame that ``get_one_primitive`` builds), unions each side with manifold3d and
takes the volume IoU; mesh booleans dominate its run time.

Engines (``engine=``):

- ``"exact"`` never builds a mesh.  It computes the volumes ``|A|``, ``|B|`` and ``|A u B|``
  of the two unions of convex prisms with the divergence theorem,
  ``V = 1/3 sum_faces (n . x) * exposed_area(face)``.  The part of a face covered by other
  prisms is a union of convex polygons (2D Sutherland-Hodgman clips, vectorised over all
  face/prism pairs); its area comes from Green's theorem over the uncovered parts of the
  polygons' edges (Liang-Barsky clips, merged as 1D intervals).  Exact coincidences
  (duplicate or collinear edges, shared caps) are resolved by scaling every prism about its
  centre by a distinct ``1 + O(1e-9)`` (a simulation of simplicity).  It agrees with the
  official to ~1e-6 (the official rounds its meshes to float32).  It runs compiled
  (``s23dr.prism_union``, numba: one loop over the faces) and falls back to the vectorised
  numpy version here (``_union_volumes_numpy``, the compiled one's reference in the tests).
- ``"replica"`` makes the official's manifold3d calls bit for bit (same float32 meshes in
  trimesh's vertex order, same pairwise union cascade, same fallback) without trimesh.
- ``"auto"`` (default): ``"exact"``, or ``"replica"`` where the official number may not be
  the exact volume: float32-coarse scenes (far coordinates, tiny edges), and, with a
  manifold3d release not in ``_REIMPORT_EXACT_RELEASES`` (3.x), a side with two identical
  prisms (3.5.5's cascaded union loses volume there: ~1e-3 of IoU seen) or with two prisms
  touching cap to cap (coplanar caps, opposite outward normals: exact joints such as a gable's
  rake continued by a level edge, two rakes at an apex, abutting collinear edges; 3.5.5
  re-imports the official's float32 union of that side into a solid of smaller volume, so
  the intersection comes out low, by 1e-5 to 2e-2 of IoU, in most such scenes).  manifold3d
  4.0 does neither (``_coplanar_replay``).  Exact (noise-free) ground truth such as the
  synthetic data has touching caps in nearly every scene, noisy predictions practically
  never; the replica caches the ground truth's union (the last ``_UNION_CACHE_SIZE``), so a
  scene scored against many predictions pays for it once.

Official quirks kept on purpose: Hungarian matching on the full distance matrix, then the
threshold; F1 and IoU clipped to [0, 1]; edges with an index ``>= len(vertices)`` skipped but
negative indices wrapped the numpy way (below ``-len(vertices)`` raises ``IndexError``);
float indices truncated; edges shorter than 1e-6 skipped; the prisms' exact vertex layout
and non-orthonormal frame; the early exit when the two sides' bounding boxes do not overlap;
the fallback to pairwise intersections when a union is not a volume.

Why one module of about 1,000 lines: the scorer has one job, to give the official number, and
its parts only make sense together. The prism construction is shared by both engines (the exact
analytic one and the replay of the official mesh booleans), and ``_auto_engine`` picks between
them per scene by the official's own quirks above. The public API is small (``hss``,
``hss_many``, ``GTCache``, ``edge_iou``, ``corner_f1``, ``aggregate``, ``score_scenes``); the
compiled kernel of the exact engine is its own module (``prism_union.py``).
"""
from __future__ import annotations

import functools
import importlib.metadata
import logging
import threading
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from . import prism_union

log = logging.getLogger(__name__)

__all__ = ["HSSResult", "hss", "hss_many", "GTCache", "corner_f1", "edge_iou", "aggregate", "score_scenes"]

_SECTIONS = 6
_THETA = np.linspace(0.0, np.pi * 2.0, _SECTIONS + 1)[:-1]  # as trimesh.creation.revolve
_COS = np.cos(_THETA)
_SIN = np.sin(_THETA)
_MIN_LENGTH = 1e-6  # get_one_primitive skips shorter edges
_PERTURB = 1e-9  # relative size of the symbolic perturbation (scale about each centre)
_NF = _SECTIONS + 2  # faces (and planes) per prism: 6 sides, bottom cap, top cap
_NV = _SECTIONS  # max vertices of a prism face
_COPLANAR_ANGLE = 1e-5  # cap planes of two prisms closer than this (rad) ...
_COPLANAR_DIST = 1e-5  # ... and this (times max(1, |coordinate|)) are coplanar
# row c: np.argsort(~bits, kind="stable") of the 8 bits of c (least significant first), i.e.
# the indices of the set bits, then those of the clear ones, each in order
_TRUE_FIRST = np.array([sorted(range(_NF), key=lambda k: not (c >> k) & 1) for c in range(1 << _NF)], dtype=np.intp)


class HSSResult(NamedTuple):
    """One scene's score: harmonic mean ``hss`` of vertex ``f1`` and edge ``iou``."""

    hss: float
    f1: float
    iou: float


# ----------------------------------------------------------------------------- inputs


def _as_array(x: Any, dtype: Any = np.float64) -> np.ndarray:
    """Torch tensor / list / array -> numpy array (the official's conversions)."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        x = x.detach().cpu().numpy()
    if dtype is np.int64:
        return np.asarray(x, dtype=np.int64)  # truncates floats, as the official
    return np.asarray(x, dtype=dtype)


def _edge_endpoints(vertices: Any, edges: Any) -> tuple[np.ndarray, np.ndarray]:
    """Endpoints ``(p1, p2)`` of the edges the official turns into prisms.

    Skips edges with an index ``>= len(vertices)``; wraps negative indices like numpy (and
    raises ``IndexError`` below ``-len``); drops edges shorter than 1e-6.
    """
    v = _as_array(vertices)
    e = _as_array(edges, np.int64)
    n = len(v)
    if e.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    e = e.reshape(len(e), -1)[:, :2]
    e = e[(e[:, 0] < n) & (e[:, 1] < n)]
    if np.any(e < -n):
        bad = int(e[e < -n][0])
        raise IndexError(f"index {bad} is out of bounds for axis 0 with size {n}")
    if len(e) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    v = v.reshape(n, -1)
    p1, p2 = v[e[:, 0]], v[e[:, 1]]
    length = np.sqrt(((p2 - p1) ** 2).sum(axis=1))
    keep = ~(length < _MIN_LENGTH)  # NaN lengths are kept (and rejected below)
    p1, p2 = p1[keep], p2[keep]
    if not (np.isfinite(p1).all() and np.isfinite(p2).all()):
        raise ValueError("Not all meshes are volumes!")  # the official's failure mode
    return p1, p2


# ----------------------------------------------------------------------------- vertex F1


def corner_f1(pred_vertices: Any, gt_vertices: Any, thresh: float = 0.5) -> float:
    """Vertex F1: Hungarian matching on the full distance matrix, then ``dist <= thresh``."""
    pv, gv = _as_array(pred_vertices), _as_array(gt_vertices)
    if len(pv) == 0 or len(gv) == 0:
        return 0.0
    dists = np.sqrt(((pv[:, None, :] - gv[None, :, :]) ** 2).sum(axis=-1))
    rows, cols = linear_sum_assignment(dists)
    tp = int((dists[rows, cols] <= thresh).sum())
    precision, recall = tp / len(pv), tp / len(gv)
    denom = precision + recall
    return 2 * precision * recall / denom if denom > 0 else 0.0


# ----------------------------------------------------------------------------- prisms


class _Prisms(NamedTuple):
    """Hexagonal prisms of one side, exactly as ``get_one_primitive`` places them."""

    bottom: np.ndarray  # (m, 6, 3) rim vertices at the p1 end
    top: np.ndarray  # (m, 6, 3) rim vertices at the p2 end
    centre: np.ndarray  # (m, 3)


def _prisms(p1: np.ndarray, p2: np.ndarray, radius: float) -> _Prisms:
    """Vertices of trimesh ``Cylinder(radius, l, T, sections=6)`` for every edge.

    The frame is the official one: ``T[:3, 2] = d``; if ``|d_x| < |d_y|`` then
    ``T[:3, 1] = -(e_x x d)`` (``T[:3, 0]`` stays ``e_x``), else ``T[:3, 0] = e_y x d``
    (``T[:3, 1]`` stays ``e_y``). It is not orthonormal: the hexagon is sheared.
    """
    seg = p2 - p1
    length = np.sqrt((seg**2).sum(axis=1))
    d = seg / length[:, None]
    mid = (p1 + p2) / 2
    m = len(d)
    zero, one = np.zeros(m), np.ones(m)
    case_a = np.abs(d[:, 0]) < np.abs(d[:, 1])
    col0 = np.where(case_a[:, None], np.stack([one, zero, zero], 1), np.stack([d[:, 2], zero, -d[:, 0]], 1))
    col1 = np.where(case_a[:, None], np.stack([zero, d[:, 2], -d[:, 1]], 1), np.stack([zero, one, zero], 1))
    ring = radius * (_COS[None, :, None] * col0[:, None, :] + _SIN[None, :, None] * col1[:, None, :])
    half = (length / 2)[:, None, None] * d[:, None, :]
    return _Prisms(mid[:, None, :] - half + ring, mid[:, None, :] + half + ring, mid)


def _bounds(pr: _Prisms) -> tuple[np.ndarray, np.ndarray]:
    """Per-prism axis-aligned bounds ``(lo, hi)``, each ``(m, 3)``."""
    allv = np.concatenate([pr.bottom, pr.top], axis=1)
    return allv.min(axis=1), allv.max(axis=1)


def _faces(pr: _Prisms) -> tuple[np.ndarray, np.ndarray]:
    """Face polygons ``(m, 8, 6, 3)`` (CCW seen from outside) and their vertex counts ``(8,)``.

    Faces 0..5 are the side quads (padded by repeating vertex 0), 6 the bottom, 7 the top cap.
    """
    b, t = pr.bottom, pr.top
    b1, t1 = np.roll(b, -1, axis=1), np.roll(t, -1, axis=1)
    sides = np.stack([b, b1, t1, t, b, b], axis=2)  # (m, 6, 6, 3)
    caps = np.stack([b[:, ::-1], t], axis=1)  # (m, 2, 6, 3)
    polys = np.concatenate([sides, caps], axis=1)
    counts = np.array([4] * _SECTIONS + [_SECTIONS] * 2)
    return polys, counts


# ----------------------------------------------------------------------------- exact engine


def _clip_2d(
    z: np.ndarray, cnt: np.ndarray, lab: np.ndarray, line: np.ndarray, off: np.ndarray, line_label: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Sutherland-Hodgman step: N polygons ``z`` (complex ``u + iv``, ``(N, W)``) against the
    half-planes ``Re(conj(line) z) <= off``.

    ``lab[:, t]`` labels the line that the edge starting at vertex ``t`` lies on; edges created
    along the clip line get ``line_label`` (one per row).
    """
    n_rows, width = z.shape
    idx = np.arange(width)
    valid = idx[None, :] < cnt[:, None]
    s = z.real * line.real[:, None] + z.imag * line.imag[:, None] - off[:, None]
    # values at the end of edge t (vertex t + 1, vertex 0 after the row's last vertex; past it, any)
    rows, last = np.arange(n_rows), cnt - 1
    s_end = np.concatenate([s[:, 1:], s[:, :1]], axis=1)
    s_end[rows, last] = s[:, 0]
    in_e = s_end <= 0
    cross = ((s <= 0) != in_e) & valid
    keep = np.stack([cross, in_e & valid], axis=2).ravel()
    # slot 0 of edge t: its crossing point (entering: lies on the old edge; exiting: on the line),
    # slot 1: its end vertex
    vals = np.empty((n_rows, width, 2), dtype=complex)
    labs = np.empty((n_rows, width, 2), dtype=lab.dtype)
    for out, src_ in ((vals, z), (labs, lab)):
        out[:, :-1, 1] = src_[:, 1:]
        out[:, -1, 1] = src_[:, 0]
        out[rows, last, 1] = src_[:, 0]
    ci = np.flatnonzero(cross)
    s_c, z_c = s.ravel()[ci], z.ravel()[ci]
    vals.reshape(-1, 2)[ci, 0] = z_c + (s_c / (s_c - s_end.ravel()[ci])) * (vals.reshape(-1, 2)[ci, 1] - z_c)
    labs.reshape(-1, 2)[ci, 0] = np.where(in_e.ravel()[ci], lab.ravel()[ci], line_label[ci // width])
    src = np.flatnonzero(keep)
    new_cnt = keep.reshape(n_rows, -1).view(np.uint8).sum(axis=1, dtype=np.int64)
    new_width = max(int(new_cnt.max(initial=0)), 1)
    dst = np.arange(len(src)) + np.repeat(np.arange(n_rows) * new_width - (np.cumsum(new_cnt) - new_cnt), new_cnt)
    res_z = np.zeros(n_rows * new_width, dtype=complex)
    res_lab = np.zeros(n_rows * new_width, dtype=lab.dtype)
    res_z[dst] = vals.ravel()[src]
    res_lab[dst] = labs.ravel()[src]
    return res_z.reshape(n_rows, new_width), new_cnt, res_lab.reshape(n_rows, new_width)


def _union_lengths(
    key: np.ndarray, lo: np.ndarray, hi: np.ndarray, masks: Sequence[np.ndarray], n_keys: int
) -> list[np.ndarray]:
    """Length of the union of intervals ``[lo, hi]`` (within ``[0, 1]``) grouped by ``key``,
    once per boolean mask of the intervals to include."""
    if len(key) == 0:
        return [np.zeros(n_keys) for _ in masks]
    shift = 2.0 * key  # keys 2 apart: one running maximum serves all groups
    lo_s = lo + shift
    order = np.argsort(lo_s)
    key, lo_s, hi_s = key[order], lo_s[order], (hi + shift)[order]
    out = []
    for mask in masks:
        sel = mask[order]  # a sorted subsequence stays sorted
        k, a, b = key[sel], lo_s[sel], hi_s[sel]
        reach = np.maximum.accumulate(b)
        prev = np.concatenate([[-np.inf], reach[:-1]])
        gain = np.maximum(b - np.maximum(a, prev), 0.0)
        out.append(np.bincount(k, weights=gain, minlength=n_keys))
    return out


def _segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Distance between segments ``p0p1`` and ``q0q1`` (row-wise, closed form with clamping)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = (d1 * d1).sum(-1)
    e = (d2 * d2).sum(-1)
    f = (d2 * r).sum(-1)
    c = (d1 * r).sum(-1)
    b = (d1 * d2).sum(-1)
    denom = a * e - b * b
    safe_a = np.where(a > 0, a, 1.0)
    safe_e = np.where(e > 0, e, 1.0)
    s = np.where(denom > 1e-12 * a * e, (b * f - c * e) / np.where(denom > 0, denom, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    t = (b * s + f) / safe_e
    s = np.where(t < 0, np.clip(-c / safe_a, 0.0, 1.0), np.where(t > 1, np.clip((b - c) / safe_a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(p0 + d1 * s[:, None] - q0 - d2 * t[:, None], axis=-1)


def _union_volumes(pa: _Prisms, pb: _Prisms) -> tuple[float, float, float]:
    """Exact volumes ``(|A|, |B|, |A u B|)`` of the unions of two sets of convex prisms: the
    compiled kernel (``s23dr.prism_union``), or the numpy engine where numba is missing."""
    if prism_union.AVAILABLE:
        side = np.r_[np.zeros(len(pa.centre), dtype=np.int64), np.ones(len(pb.centre), dtype=np.int64)]
        vols = prism_union.union_volumes(
            np.concatenate([pa.bottom, pb.bottom]), np.concatenate([pa.top, pb.top]),
            np.concatenate([pa.centre, pb.centre]), side, _PERTURB,
        )
        if vols is not None:
            return vols
    return _union_volumes_numpy(pa, pb)


def _union_volumes_numpy(pa: _Prisms, pb: _Prisms) -> tuple[float, float, float]:
    """Exact volumes ``(|A|, |B|, |A u B|)`` of the unions of two sets of convex prisms
    (vectorised numpy; the reference of ``s23dr.prism_union``).

    ``V = 1/3 sum_faces h_f (area_f - covered_f)`` with ``h_f = n_f . (o_f - origin)``; the
    covered part of face ``f`` is the union of its intersections with the other prisms.
    """
    ma, mb = len(pa.centre), len(pb.centre)
    m = ma + mb
    ctr = np.concatenate([pa.centre, pb.centre])
    side = np.r_[np.zeros(ma, dtype=np.int8), np.ones(mb, dtype=np.int8)]
    # symbolic perturbation: scale prism j about its centre by 1 + eps_j (eps_j distinct)
    scale = (1.0 + _PERTURB * (1.0 + ((np.arange(m) * 0.6180339887498949) % 1.0)))[:, None, None]
    bottom = ctr[:, None] + scale * (np.concatenate([pa.bottom, pb.bottom]) - ctr[:, None])
    top = ctr[:, None] + scale * (np.concatenate([pa.top, pb.top]) - ctr[:, None])
    polys, counts = _faces(_Prisms(bottom, top, ctr))
    # face planes (outward unit normals through the face centroids) and 2D face frames
    e1 = polys[:, :, 1] - polys[:, :, 0]
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    nrm = np.cross(e1, polys[:, :, 2] - polys[:, :, 1])
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    e2 = np.cross(nrm, e1)
    quad = (counts == 4)[None, :, None]
    centroid = (polys.sum(axis=2) - quad * polys[:, :, 4:].sum(axis=2)) / counts[None, :, None]
    offs = (nrm * centroid).sum(-1)
    rel = polys - centroid[:, :, None]
    uv = (rel * e1[:, :, None]).sum(-1) + 1j * (rel * e2[:, :, None]).sum(-1)  # (m, 8, 6) complex
    uv_next = np.concatenate([uv[:, :, 1:], uv[:, :, :1]], axis=2)
    uv_next[:, :_SECTIONS, 3] = uv[:, :_SECTIONS, 0]  # quads close after 4 vertices
    cross = (np.conj(uv) * uv_next).imag
    area = 0.5 * np.where(np.arange(_NV)[None, None, :] < counts[None, :, None], cross, 0.0).sum(-1)
    height = (nrm * (centroid - ctr.mean(axis=0))).sum(-1)
    covered = {v: np.zeros((m, _NF)) for v in (0, 1, 2)}
    # candidate prism pairs: overlapping bounds and axis segments closer than the two radii
    verts = np.concatenate([bottom, top], axis=1)  # (m, 12, 3)
    lo, hi = verts.min(axis=1), verts.max(axis=1)
    ov = np.all((lo[:, None, :] <= hi[None, :, :]) & (lo[None, :, :] <= hi[:, None, :]), axis=-1)
    np.fill_diagonal(ov, False)
    pi, pj = np.nonzero(ov)
    axis0, axis1 = bottom.mean(axis=1), top.mean(axis=1)
    rad = np.linalg.norm(bottom - axis0[:, None], axis=-1).max(axis=1) * (1 + 1e-9)
    near = _segment_distance(axis0[pi], axis1[pi], axis0[pj], axis1[pj]) <= rad[pi] + rad[pj]
    pi, pj = pi[near], pj[near]
    if len(pi):
        # face f of prism i vs prism j: skip when a plane of j has all of f outside, or when
        # j does not straddle the plane of f
        d_jv = verts[pj] @ nrm[pi].transpose(0, 2, 1) - offs[pi][:, None, :]  # (P, 12, 8)
        straddle = (d_jv > 0).any(axis=1) & (d_jv < 0).any(axis=1)
        rows_p, rows_f = np.nonzero(straddle)
        # signed distances of the straddled faces' vertices from the planes of j: (R, 6, 8)
        d_fv = polys[pi[rows_p], rows_f] @ nrm[pj[rows_p]].transpose(0, 2, 1) - offs[pj[rows_p]][:, None, :]
        inside = ~(d_fv > 0).all(axis=1).any(axis=-1)
        rows_p, rows_f, d_fv = rows_p[inside], rows_f[inside], d_fv[inside]
        if len(rows_p):
            covered = _covered_areas(
                pi[rows_p], pj[rows_p], rows_f, d_fv, uv, counts, nrm, offs, e1, e2, centroid, side, m
            )
    vols = []
    for variant in (0, 1, 2):
        members = (side == variant) if variant < 2 else np.ones(m, dtype=bool)
        vols.append(float((height[members] * (area - covered[variant])[members]).sum() / 3.0))
    return vols[0], vols[1], vols[2]


def _covered_areas(
    owner: np.ndarray,
    clipper: np.ndarray,
    face: np.ndarray,
    d_fv: np.ndarray,
    uv: np.ndarray,
    counts: np.ndarray,
    nrm: np.ndarray,
    offs: np.ndarray,
    e1: np.ndarray,
    e2: np.ndarray,
    centroid: np.ndarray,
    side: np.ndarray,
    m: int,
) -> dict[int, np.ndarray]:
    """Covered area of every face, for the unions of side A (0), side B (1) and both (2).

    Each row clips face ``face`` of prism ``owner`` by prism ``clipper`` (2D Sutherland-Hodgman in
    the face frame).  The union area of a face's clipped polygons comes from Green's theorem over
    the parts of their edges outside the other polygons (Liang-Barsky against their active
    lines, merged as 1D intervals); an edge on the face's own boundary (label < 6) is covered
    only by polygons with a lower clipper index (tie rule, so shared boundary counts once).
    """
    n_rows = len(owner)
    # the clipper's planes as lines Re(conj(L) z) <= c in the face frame
    frame = np.stack([e1[owner, face], e2[owner, face], centroid[owner, face]], axis=2)  # (N, 3, 3)
    proj = nrm[clipper] @ frame  # (N, 8, 3): n.e1, n.e2, n.o
    lines = proj[..., 0] + 1j * proj[..., 1]
    line_off = offs[clipper] - proj[..., 2]
    # clip by the needed planes only: rows sorted by how many they need, so that the rows
    # still clipping in round k are a prefix
    needs = np.any((d_fv > 0) & (np.arange(_NV)[None, :] < counts[face][:, None])[..., None], axis=1)  # (N, 8)
    n_needs = needs.sum(axis=1)
    order = np.argsort(-n_needs, kind="stable")
    owner, clipper, face, lines, line_off, needs, n_needs = (
        x[order] for x in (owner, clipper, face, lines, line_off, needs, n_needs)
    )
    plane_seq = _TRUE_FIRST[np.packbits(needs, axis=1, bitorder="little")[:, 0]]  # needed planes first
    seq_lines = np.take_along_axis(lines, plane_seq, axis=1)
    seq_off = np.take_along_axis(line_off, plane_seq, axis=1)
    seq_lab = (plane_seq + _NV).astype(np.int8)
    width = _NV + _NF  # a hexagon clipped by 8 lines; grown below in degenerate cases
    z = np.zeros((n_rows, width), dtype=complex)
    lab = np.zeros((n_rows, width), dtype=np.int8)
    z[:, :_NV] = uv[owner, face]
    lab[:, :_NV] = np.arange(_NV)
    cnt = counts[face].copy()
    cur = _NV  # current width in use
    for k in range(int(n_needs.max(initial=0))):
        n_k = int(np.searchsorted(-n_needs, -k, side="left"))  # rows with n_needs > k
        cz, cc, cl = _clip_2d(
            z[:n_k, :cur], cnt[:n_k], lab[:n_k, :cur], seq_lines[:n_k, k], seq_off[:n_k, k], seq_lab[:n_k, k]
        )
        w = cz.shape[1]
        if w > width:
            z = np.concatenate([z, np.zeros((n_rows, w - width), dtype=complex)], axis=1)
            lab = np.concatenate([lab, np.zeros((n_rows, w - width), dtype=lab.dtype)], axis=1)
            width = w
        z[:n_k, :w] = cz
        lab[:n_k, :w] = cl
        cnt[:n_k] = cc
        cur = max(cur, w)
    z, lab = z[:, :cur], lab[:, :cur]
    face_id = owner * _NF + face
    n_rows, width = lab.shape
    idx = np.arange(width)
    valid = idx[None, :] < cnt[:, None]
    # Green's theorem terms of every polygon edge (row, t): vertex t -> t + 1
    nxt = np.where(idx[None, :] + 1 < cnt[:, None], idx[None, :] + 1, 0)
    green = 0.5 * (np.conj(z) * np.take_along_axis(z, nxt, axis=1)).imag * valid
    z_pad = np.where(valid, z, z[:, :1])  # padded by repeating vertex 0
    zx, zy = z_pad.real.copy(), z_pad.imag.copy()
    box = [zx.min(axis=1) - 1e-9, zy.min(axis=1) - 1e-9, zx.max(axis=1) + 1e-9, zy.max(axis=1) + 1e-9]
    # active lines of each polygon (those its edges lie on); the face's own edge lines are never
    # needed, every polygon being inside the face; void lines pad the lists
    is_line = valid & (lab >= _NV)
    present = np.zeros((n_rows, _NF), dtype=bool)
    present[np.nonzero(is_line)[0], lab[is_line] - _NV] = True
    n_act = present.sum(axis=1)
    n_a = max(int(n_act.max(initial=0)), 1)
    act_q = _TRUE_FIRST[np.packbits(present, axis=1, bitorder="little")[:, 0]][:, :n_a]
    act_ok = np.arange(n_a)[None, :] < n_act[:, None]
    act_lines = np.where(act_ok, np.take_along_axis(lines, act_q, axis=1), 0.0)  # (N, A) complex
    act_off = np.where(act_ok, np.take_along_axis(line_off, act_q, axis=1), 1.0)
    ax, ay = act_lines.real.copy(), act_lines.imag.copy()
    on_face_edge = lab < _NV  # edges on the face's own boundary (the tie rule below)
    # pairs of polygons (rows a != b) in the same face with overlapping boxes
    good = np.flatnonzero(cnt >= 3)
    by_face = good[np.argsort(face_id[good], kind="stable")]
    _, start, size = np.unique(face_id[by_face], return_index=True, return_counts=True)
    row_start = np.repeat(start, size)
    n_partners = np.repeat(size, size) - 1
    sa = np.repeat(np.arange(len(by_face)), n_partners)
    r = np.arange(len(sa)) - np.repeat(np.cumsum(n_partners) - n_partners, n_partners)
    pa, pb = by_face[sa], by_face[row_start[sa] + r + (r >= (sa - row_start[sa]))]
    hit = (np.take(box[0], pa) <= np.take(box[2], pb)) & (np.take(box[0], pb) <= np.take(box[2], pa))
    hit &= (np.take(box[1], pa) <= np.take(box[3], pb)) & (np.take(box[1], pb) <= np.take(box[3], pa))
    pa, pb = pa[hit], pb[hit]
    # which unions an entry counts for: both sides (always) and side s when the polygon's face
    # and clipper and the covering prism are all on side s
    pure = np.where(side[owner] == side[clipper], side[owner], -1)
    # interval of every edge of a inside b: Liang-Barsky against b's active lines, dense per
    # bucket of pairs of similar (vertex count of a, active line count of b); the padding
    # vertices give zero-length edges, dropped
    ca, nb = cnt[pa], n_act[pb]
    key = np.minimum(ca, 7) * (_NF + 1) + np.where(nb > 4, _NF, nb)
    order = np.argsort(key, kind="stable")
    pa, pb, ca, nb, key = pa[order], pb[order], ca[order], nb[order], key[order]
    bounds = np.flatnonzero(np.diff(key)) + 1
    q_edge, e_lo, e_hi, e_var = [], [], [], []
    groups = zip(np.r_[0, bounds], np.r_[bounds, len(key)]) if len(key) else ()
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo_i, hi_i in groups:
            g_a, g_b = pa[lo_i:hi_i], pb[lo_i:hi_i]
            n_v, n_l = int(ca[lo_i:hi_i].max()), int(nb[lo_i:hi_i].max())
            if n_l == 0:  # polygon b is the whole face: every edge of a is covered entirely
                g_lo, g_hi = np.zeros((len(g_a), n_v)), np.ones((len(g_a), n_v))
            else:
                # signed distances (L, G, V) of a's vertices from b's lines (lines first: the
                # reductions over them are then elementwise)
                vx, vy = np.take(zx, g_a, axis=0)[None, :, :n_v], np.take(zy, g_a, axis=0)[None, :, :n_v]
                lx, ly = np.take(ax, g_b, axis=0)[:, :n_l].T[..., None], np.take(ay, g_b, axis=0)[:, :n_l].T[..., None]
                s0 = lx * vx
                s0 += ly * vy
                s0 -= np.take(act_off, g_b, axis=0)[:, :n_l].T[..., None]
                s1 = np.concatenate([s0[..., 1:], s0[..., :1]], axis=2)
                tc = s0 / (s0 - s1)
                # a line with the start outside raises the start to the crossing, one with the end
                # outside lowers the end; with both ends outside one line, the start passes the end
                # (tc > 1 or +inf) or the end the start (tc < 0): the edge is dropped below
                g_lo = np.where(s0 > 0, tc, 0.0).max(axis=0)
                g_hi = np.where(s1 > 0, tc, 1.0).min(axis=0)
            k_a, k_b = np.take(clipper, g_a), np.take(clipper, g_b)
            ok = (g_hi > g_lo) & (idx[None, :n_v] < np.take(cnt, g_a)[:, None])
            ok &= ~(np.take(on_face_edge, g_a, axis=0)[:, :n_v] & (k_b > k_a)[:, None])  # face-boundary tie rule
            rr, tt = np.nonzero(ok)
            q_edge.append(g_a[rr] * width + tt)
            e_lo.append(g_lo[rr, tt])
            e_hi.append(g_hi[rr, tt])
            e_var.append(np.where(np.take(pure, g_a[rr]) == np.take(side, k_b[rr]), np.take(side, k_b[rr]), -1))
    q_edge = np.concatenate(q_edge) if q_edge else np.zeros(0, dtype=np.int64)
    e_lo, e_hi, e_var = (np.concatenate(x) if x else np.zeros(0) for x in (e_lo, e_hi, e_var))
    # union of the covered intervals per edge, for each union
    masks = [e_var == 0, e_var == 1, np.ones(len(q_edge), dtype=bool)]
    covs = _union_lengths(q_edge, e_lo, e_hi, masks, n_rows * width)
    green = green * (cnt >= 3)[:, None]
    result = {}
    for variant, cov in enumerate(covs):
        contrib = (green * (1.0 - cov.reshape(n_rows, width))).sum(axis=1)
        if variant < 2:
            contrib = contrib * (pure == variant)
        result[variant] = np.bincount(face_id, weights=contrib, minlength=m * _NF).reshape(m, _NF)
    return result


def _iou_exact(pa: _Prisms, pb: _Prisms) -> float:
    """IoU ``|A n B| / |A u B|`` from the exact union volumes."""
    va, vb, vu = _union_volumes(pa, pb)
    inter = va + vb - vu
    return inter / vu if vu > 0 else 0.0


# ----------------------------------------------------------------------------- manifold replica

# trimesh.creation.cylinder(sections=6) after its vertex merge: [bottom centre, rim 0 bottom,
# rim 0 top, top centre, rim 1 bottom, rim 1 top, ...]; these are its triangles, in its order
_TRIMESH_FACES = np.array(
    [[1, 0, 4], [1, 4, 2], [2, 4, 5], [2, 5, 3], [4, 0, 6], [4, 6, 5], [5, 6, 7], [5, 7, 3],
     [6, 0, 8], [6, 8, 7], [7, 8, 9], [7, 9, 3], [8, 0, 10], [8, 10, 9], [9, 10, 11], [9, 11, 3],
     [10, 0, 12], [10, 12, 11], [11, 12, 13], [11, 13, 3], [12, 0, 1], [12, 1, 13], [13, 1, 2], [13, 2, 3]],
    dtype=np.uint32,
)
_MERGED = np.array([0, 1, 2, 3] + [4 * k + p for k in range(1, _SECTIONS) for p in (1, 2)])


def _official_vertices(p1: np.ndarray, p2: np.ndarray, radius: float) -> np.ndarray:
    """Float64 vertices ``(m, 14, 3)`` of the official primitives, computed as trimesh does."""
    points = np.column_stack((np.cos(_THETA), np.sin(_THETA)))
    out = np.empty((len(p1), len(_MERGED), 3))
    for i in range(len(p1)):  # one np.dot per edge, bit-compatible with trimesh
        a, b = p1[i], p2[i]
        length = np.linalg.norm(b - a)
        direction = (b - a) / length
        T = np.eye(4)
        T[:3, 2] = direction
        T[:3, 3] = (a + b) / 2
        b0, b1 = T[:3, 0], T[:3, 1]
        if np.abs(np.dot(b0, direction)) < np.abs(np.dot(b1, direction)):
            T[:3, 1] = -np.cross(b0, direction)
        else:
            T[:3, 0] = np.cross(b1, direction)
        half = abs(float(length)) / 2.0
        line = np.array([[0, -half], [radius, -half], [radius, half], [0, half]], dtype=np.float64)
        ring = np.tile(points, (1, 4)).reshape((-1, 2)) * np.tile(line[:, 0], len(points)).reshape((-1, 1))
        local = np.column_stack((ring, np.tile(line[:, 1], len(points))))
        world = np.dot(T, np.column_stack((local, np.ones(len(local)))).T).T[:, :3]
        out[i] = world[_MERGED]
    return out


def _mesh_is_volume(verts: np.ndarray, tris: np.ndarray) -> bool:
    """``trimesh.Trimesh(process=False).is_volume`` on a mesh: watertight, consistently wound,
    finite and of positive volume."""
    if len(tris) == 0:
        return False
    edges = tris[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).astype(np.int64)
    srt = np.sort(edges, axis=1)
    _, inverse, counts = np.unique(srt, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    if not np.all(counts[inverse] == 2):
        return False
    order = np.argsort(inverse, kind="stable")
    pairs = edges[order].reshape(-1, 2, 2)
    if not np.all(pairs[:, 0, 0] == pairs[:, 1, 1]) or not np.all(pairs[:, 0, 1] == pairs[:, 1, 0]):
        return False
    vol = _mesh_volume(verts, tris)
    return bool(np.isfinite(verts).all() and np.isfinite(vol) and vol > 0)


def _mesh_volume(verts: np.ndarray, tris: np.ndarray) -> float:
    v = np.asarray(verts, dtype=np.float64)[tris.astype(np.int64)]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def _cascade(operation: Any, items: list) -> Any:
    """``trimesh.iteration.reduce_cascade``: pairwise rounds in list order."""
    if len(items) == 1:
        return items[0]
    while len(items) > 1:
        nxt = [operation(items[i], items[i + 1]) for i in range(0, len(items) - 1, 2)]
        if len(items) % 2:
            nxt.append(items[-1])
        items = nxt
    return items[0]


def _solids(verts: np.ndarray) -> list:
    """manifold3d solids of the official primitives (float32 meshes, trimesh's triangles)."""
    from manifold3d import Manifold, Mesh

    return [Manifold(Mesh(vert_properties=np.array(v, dtype=np.float32), tri_verts=_TRIMESH_FACES)) for v in verts]


def _as_mesh(x: Any) -> tuple[np.ndarray, np.ndarray]:
    """A manifold3d solid as the float32 mesh ``(vertices, triangles)`` that trimesh receives."""
    mesh = x.to_mesh()
    return np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)


def _from_mesh(mesh: tuple[np.ndarray, np.ndarray]) -> Any:
    """A mesh back into manifold3d, as ``trimesh.boolean`` hands a ``Trimesh`` to it."""
    from manifold3d import Manifold, Mesh

    verts, tris = np.array(mesh[0], dtype=np.float32), np.array(mesh[1], dtype=np.uint32)
    return Manifold(Mesh(vert_properties=verts, tri_verts=tris))


def _union_mesh(ends: tuple[np.ndarray, np.ndarray], radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The official union of one side: ``trimesh.boolean.union(primitives, engine="manifold")``
    (pairwise cascade in edge order), as its float32 mesh."""
    return _as_mesh(_cascade(lambda x, y: x + y, _solids(_official_vertices(*ends, radius))))


def _iou_replica(
    pa_ends: tuple[np.ndarray, np.ndarray], pb_ends: tuple[np.ndarray, np.ndarray], radius: float,
    gt: "GTCache | None" = None,
) -> float:
    """IoU exactly as ``compute_mesh_iou_VOLUME`` computes it: same float32 meshes, same
    pairwise cascade of manifold unions, same intersection of the two unions' meshes and the
    same fallback (union of pairwise prism intersections) when a union is not a volume.
    ``gt`` (the ``GTCache`` of side b) keeps side b's union, its re-imported solid and prisms."""
    ua = _side_union(pa_ends, radius, cache=False)
    ub = gt.union() if gt is not None else _side_union(pb_ends, radius)
    if ua.is_volume and ub.is_volume:
        solid_b = gt.union_solid() if gt is not None else _from_mesh(ub.mesh)
        inter = _mesh_volume(*_as_mesh(_from_mesh(ua.mesh) ^ solid_b))
    else:  # the official's fallback
        va = _official_vertices(*pa_ends, radius)
        vb = gt.official_vertices() if gt is not None else _official_vertices(*pb_ends, radius)
        sa, sb = _solids(va), (gt.solids() if gt is not None else _solids(vb))
        lo_a, hi_a = va.min(axis=1), va.max(axis=1)
        lo_b, hi_b = vb.min(axis=1), vb.max(axis=1)
        pieces = []
        for i in range(len(sa)):
            for j in range(len(sb)):
                if np.any(hi_a[i] < lo_b[j]) or np.any(lo_a[i] > hi_b[j]):
                    continue
                piece = _as_mesh(sa[i] ^ sb[j])
                if _mesh_is_volume(*piece):
                    pieces.append(piece)
        inter = 0.0
        if pieces:
            inter = _mesh_volume(*_as_mesh(_cascade(lambda x, y: x + y, [_from_mesh(p) for p in pieces])))
    union = ua.volume + ub.volume - inter
    return inter / union if union > 0 else 0.0


def _has_duplicate_prisms(p1: np.ndarray, p2: np.ndarray) -> bool:
    """Whether two edges of one side give the same prism (same float32 end points, either way)."""
    if len(p1) < 2:
        return False
    a, b = p1.astype(np.float32), p2.astype(np.float32)
    a_first = np.ones(len(a), dtype=bool)
    for col in (2, 1, 0):  # lexicographic order of the two end points
        a_first = np.where(a[:, col] != b[:, col], a[:, col] < b[:, col], a_first)
    key = np.where(a_first[:, None], np.concatenate([a, b], axis=1), np.concatenate([b, a], axis=1))
    return len(np.unique(key, axis=0)) < len(key)


def _needs_replica(ends_a: tuple[np.ndarray, np.ndarray], ends_b: tuple[np.ndarray, np.ndarray], radius: float) -> bool:
    """Whether the official's number may differ from the exact volumes by more than ~1e-5.

    That happens where manifold3d 3.x mis-unions identical prisms (duplicate edges; not 4.0:
    ``_coplanar_replay``), and where the official's float32 meshes are coarse: coordinates far
    from the origin (float32 step ``>= 2e-4 * radius``) or a side whose total edge length is
    under ``1e5`` float32 steps.
    """
    if _coplanar_replay() and (_has_duplicate_prisms(*ends_a) or _has_duplicate_prisms(*ends_b)):
        return True
    coords = np.concatenate([*ends_a, *ends_b])
    step = float(np.spacing(np.float32(np.abs(coords).max())))
    total = min(float(np.linalg.norm(e[1] - e[0], axis=1).sum()) for e in (ends_a, ends_b))
    return step >= 2e-4 * radius or total < 1e5 * step


def _touching_caps(pr: _Prisms) -> bool:
    """Whether two prisms of one side touch cap to cap: (nearly) coplanar caps with opposite
    outward normals whose hexagons may overlap.

    The sheared frames make this common at exact joints: with ``|d_x| >= |d_y|`` the cap plane
    is spanned by ``e_y`` and ``e_y x d``, so two edges that meet in one vertical plane and go
    opposite ways in plan (a rake continued by a level edge, two rakes at an apex) touch with
    coplanar caps; with ``|d_x| < |d_y|`` the same holds in the planes that contain ``e_x``.
    Collinear edges that abut touch the same way.  manifold3d's union of such a side, rounded
    to float32 and re-imported by the official for the intersection, loses or misplaces volume
    near the joint in roughly one case in five (IoU off by 1e-5 to 1e-1; on some ground truths
    against almost any prediction, on others only against some) with manifold3d 3.x; 4.0
    gets them right (``_coplanar_replay``).  Caps on the same side of their plane were never
    seen to go wrong; noisy predictions have no such joints.
    """
    m = len(pr.centre)
    if m < 2:
        return False
    lo, hi = _bounds(pr)
    ov = np.all((lo[:, None, :] <= hi[None, :, :]) & (lo[None, :, :] <= hi[:, None, :]), axis=-1)
    i, j = np.nonzero(np.triu(ov, 1))
    if len(i) == 0:
        return False
    caps = np.stack([pr.bottom[:, ::-1], pr.top], axis=1)  # (m, 2, 6, 3), CCW seen from outside
    nrm = np.cross(caps[:, :, 1] - caps[:, :, 0], caps[:, :, 2] - caps[:, :, 1])
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    off = (nrm * caps[:, :, 0]).sum(-1)
    dot = np.einsum("pfk,pgk->pfg", nrm[i], nrm[j])
    centre = caps.mean(axis=2)  # a hexagon lies within its circumradius of its centre
    reach = np.linalg.norm(caps - centre[:, :, None], axis=-1).max(axis=(1, 2))
    apart = np.linalg.norm(centre[i][:, :, None] - centre[j][:, None, :], axis=-1)
    scale = max(1.0, float(np.abs(lo).max()), float(np.abs(hi).max()))
    hit = (1.0 + dot < 0.5 * _COPLANAR_ANGLE**2)  # opposite outward normals ...
    hit &= np.abs(off[i][:, :, None] + off[j][:, None, :]) < _COPLANAR_DIST * scale  # ... one plane
    hit &= apart <= (reach[i] + reach[j])[:, None, None] * (1 + 1e-9)
    return bool(hit.any())


# manifold3d releases (major, minor) on which the official was checked to give the exact volumes
# where a side has touching caps or identical prisms (to ~4e-7 of IoU, where 3.5.5 misses by up
# to 2e-2): ``tests/test_metric.py::test_coplanar_cases_exact``.  Other releases replay them.
_REIMPORT_EXACT_RELEASES = frozenset({(4, 0)})


@functools.lru_cache(maxsize=1)
def _coplanar_replay() -> bool:
    """Whether, with the installed manifold3d, a side with touching caps or identical prisms
    (coplanar faces) must send the scene to the replica.

    manifold3d 3.x (3.5.5 seen) re-imports the official's float32 union mesh of a side with
    touching caps into a solid of smaller volume (the mesh's own volume is right; the solid
    loses 1e-5 to 1e-3 of it near the joints), so the official's intersection, and IoU, come
    out low by up to ~2e-2; its cascaded union of identical prisms loses volume (~1e-3 of
    IoU).  On 4.0 neither happens and the official equals the exact volumes.  A release not
    validated (or none found) replays, as before; float32-coarse scenes replay on any release.
    """
    try:
        version = importlib.metadata.version("manifold3d")
    except importlib.metadata.PackageNotFoundError:
        return True
    parts = version.split(".")
    try:
        release = (int(parts[0]), int(parts[1]))
    except (IndexError, ValueError):
        return True
    return release not in _REIMPORT_EXACT_RELEASES


class _Union(NamedTuple):
    """The official union of one side: its float32 mesh, that mesh's volume and ``is_volume``."""

    mesh: tuple[np.ndarray, np.ndarray]
    volume: float
    is_volume: bool


_UNION_CACHE: OrderedDict[tuple, _Union] = OrderedDict()
_UNION_CACHE_SIZE = 128  # ground-truth sides (one scene scored against many predictions); ~0.1 MB each
_UNION_LOCK = threading.Lock()


def _side_union(ends: tuple[np.ndarray, np.ndarray], radius: float, cache: bool = True) -> _Union:
    """``_union_mesh`` of one side; with ``cache``, kept by its end points in an LRU of
    ``_UNION_CACHE_SIZE`` (for the ground truth, which recurs)."""
    key = (float(radius), ends[0].shape, ends[0].tobytes(), ends[1].tobytes())
    with _UNION_LOCK:
        hit = _UNION_CACHE.get(key)
        if hit is not None:
            _UNION_CACHE.move_to_end(key)
            return hit
    mesh = _union_mesh(ends, radius)
    result = _Union(mesh, _mesh_volume(*mesh), _mesh_is_volume(*mesh))
    if not cache:
        return result
    for arr in mesh:
        arr.flags.writeable = False  # shared by later calls
    with _UNION_LOCK:
        _UNION_CACHE[key] = result
        while len(_UNION_CACHE) > _UNION_CACHE_SIZE:
            _UNION_CACHE.popitem(last=False)
    return result


def _auto_engine(
    ends_a: tuple[np.ndarray, np.ndarray], ends_b: tuple[np.ndarray, np.ndarray], pa: _Prisms, pb: _Prisms,
    radius: float,
) -> str:
    """The engine ``auto`` takes for two non-empty sides: ``"replica"`` where the official's
    number may not be the exact volumes (``_needs_replica``; touching caps where
    ``_coplanar_replay``), else ``"exact"``."""
    if _needs_replica(ends_a, ends_b, radius):
        return "replica"
    if _coplanar_replay() and (_touching_caps(pa) or _touching_caps(pb)):
        return "replica"
    return "exact"


# ----------------------------------------------------------------------------- public API


def edge_iou(
    pred_vertices: Any, pred_edges: Any, gt_vertices: Any, gt_edges: Any, radius: float = 0.5, engine: str = "auto"
) -> float:
    """Volume IoU of the two wireframes' hexagonal-prism unions (``compute_mesh_iou_VOLUME``).

    ``engine``: ``"exact"`` (analytic volumes), ``"replica"`` (the official's manifold3d calls,
    bit for bit) or ``"auto"``: exact, except the replica where the official number may not be
    the exact volume (float32-coarse scenes; with manifold3d 3.x also identical prisms or prisms
    touching cap to cap on one side; see ``_auto_engine``).
    """
    if len(pred_edges) == 0 or len(gt_edges) == 0:
        return 0.0
    ends_a = _edge_endpoints(pred_vertices, pred_edges)
    ends_b = _edge_endpoints(gt_vertices, gt_edges)
    if len(ends_a[0]) == 0 or len(ends_b[0]) == 0:
        return 0.0
    pa, pb = _prisms(*ends_a, radius), _prisms(*ends_b, radius)
    lo_a, hi_a = _bounds(pa)
    lo_b, hi_b = _bounds(pb)
    a_min, a_max, b_min, b_max = lo_a.min(0), hi_a.max(0), lo_b.min(0), hi_b.max(0)
    if np.any(a_max < b_min) or np.any(a_min > b_max):
        return 0.0
    if engine == "auto":
        engine = _auto_engine(ends_a, ends_b, pa, pb, radius)
    if engine == "exact":
        return _iou_exact(pa, pb)
    if engine == "replica":
        return _iou_replica(ends_a, ends_b, radius)
    raise ValueError(f"unknown engine {engine!r}")


def hss(
    pred_vertices: Any,
    pred_edges: Any,
    gt_vertices: Any,
    gt_edges: Any,
    vert_thresh: float = 0.5,
    edge_thresh: float = 0.5,
    engine: str = "auto",
) -> HSSResult:
    """HSS of one scene, same call and numbers as ``hoho2025.metric_helper.hss``."""
    f1 = float(np.clip(corner_f1(pred_vertices, gt_vertices, thresh=vert_thresh), 0, 1))
    iou = float(np.clip(edge_iou(pred_vertices, pred_edges, gt_vertices, gt_edges, edge_thresh, engine), 0, 1))
    score = 2 * f1 * iou / (f1 + iou) if (f1 + iou) > 0 else 0.0
    return HSSResult(hss=float(score), f1=f1, iou=iou)


class GTCache:
    """The ground-truth side of ``hss`` computed once, for scoring many predictions against one
    GT (threshold sweeps, tuning): its vertex array, prisms and bounds, the replica screens of
    that side (duplicate prisms, touching caps, float32 coarseness inputs), and lazily the
    official union of its prisms, re-imported as manifold3d does, and its primitives.

    ``cache.hss(pred_vertices, pred_edges)`` returns what ``hss(pred_vertices, pred_edges,
    gt_vertices, gt_edges, vert_thresh, edge_thresh, engine)`` returns, errors included.
    """

    def __init__(self, gt_vertices: Any, gt_edges: Any, vert_thresh: float = 0.5, edge_thresh: float = 0.5,
                 engine: str = "auto") -> None:
        self.vert_thresh, self.radius, self.engine = vert_thresh, edge_thresh, engine
        self.gt_vertices = _as_array(gt_vertices)
        self.n_edges = len(gt_edges)
        self.error: Exception | None = None  # raised (as by hss) only when a prediction reaches it
        self.ends = (np.zeros((0, 3)), np.zeros((0, 3)))
        self.prisms: _Prisms | None = None
        if self.n_edges:
            try:
                self.ends = _edge_endpoints(gt_vertices, gt_edges)
            except (IndexError, ValueError) as exc:
                self.error = exc
        if len(self.ends[0]):
            self.prisms = _prisms(*self.ends, edge_thresh)
            lo, hi = _bounds(self.prisms)
            self.box = (lo.min(0), hi.max(0))
            self.duplicate = _has_duplicate_prisms(*self.ends)
            self.abs_max = float(np.abs(np.concatenate(self.ends)).max())
            self.total_length = float(np.linalg.norm(self.ends[1] - self.ends[0], axis=1).sum())
            self._touching: bool | None = None
        self._union: _Union | None = None
        self._solid: Any = None
        self._vertices: np.ndarray | None = None
        self._solids: list | None = None

    def touching(self) -> bool:
        """``_touching_caps`` of the GT prisms (computed on first need)."""
        if self._touching is None:
            self._touching = _touching_caps(self.prisms)
        return self._touching

    def union(self) -> _Union:
        """The official union of the GT prisms (``_side_union``)."""
        if self._union is None:
            self._union = _side_union(self.ends, self.radius)
        return self._union

    def union_solid(self) -> Any:
        """The GT union's mesh back in manifold3d, as the official intersects it."""
        if self._solid is None:
            self._solid = _from_mesh(self.union().mesh)
        return self._solid

    def official_vertices(self) -> np.ndarray:
        """``_official_vertices`` of the GT edges."""
        if self._vertices is None:
            self._vertices = _official_vertices(*self.ends, self.radius)
        return self._vertices

    def solids(self) -> list:
        """manifold3d solids of the GT primitives (the official's fallback path)."""
        if self._solids is None:
            self._solids = _solids(self.official_vertices())
        return self._solids

    def edge_iou(self, pred_vertices: Any, pred_edges: Any) -> float:
        """``edge_iou(pred_vertices, pred_edges, gt_vertices, gt_edges, edge_thresh, engine)``."""
        if len(pred_edges) == 0 or self.n_edges == 0:
            return 0.0
        ends_a = _edge_endpoints(pred_vertices, pred_edges)
        if self.error is not None:
            raise self.error
        if len(ends_a[0]) == 0 or self.prisms is None:
            return 0.0
        pa = _prisms(*ends_a, self.radius)
        lo_a, hi_a = _bounds(pa)
        b_min, b_max = self.box
        if np.any(hi_a.max(0) < b_min) or np.any(lo_a.min(0) > b_max):
            return 0.0
        engine = self.engine
        if engine == "auto":
            replica = self._needs_replica(ends_a) or (_coplanar_replay() and (_touching_caps(pa) or self.touching()))
            engine = "replica" if replica else "exact"
        if engine == "exact":
            return _iou_exact(pa, self.prisms)
        if engine == "replica":
            return _iou_replica(ends_a, self.ends, self.radius, gt=self)
        raise ValueError(f"unknown engine {engine!r}")

    def _needs_replica(self, ends_a: tuple[np.ndarray, np.ndarray]) -> bool:
        """``_needs_replica(ends_a, gt ends, radius)`` from the cached GT terms."""
        if _coplanar_replay() and (self.duplicate or _has_duplicate_prisms(*ends_a)):
            return True
        step = float(np.spacing(np.float32(max(float(np.abs(np.concatenate(ends_a)).max()), self.abs_max))))
        total = min(float(np.linalg.norm(ends_a[1] - ends_a[0], axis=1).sum()), self.total_length)
        return step >= 2e-4 * self.radius or total < 1e5 * step

    def hss(self, pred_vertices: Any, pred_edges: Any) -> HSSResult:
        """``hss`` of one prediction against this GT."""
        f1 = float(np.clip(corner_f1(pred_vertices, self.gt_vertices, thresh=self.vert_thresh), 0, 1))
        iou = float(np.clip(self.edge_iou(pred_vertices, pred_edges), 0, 1))
        score = 2 * f1 * iou / (f1 + iou) if (f1 + iou) > 0 else 0.0
        return HSSResult(hss=float(score), f1=f1, iou=iou)


def hss_many(
    preds: Iterable[tuple[Any, Any]],
    gt_vertices: Any,
    gt_edges: Any,
    vert_thresh: float = 0.5,
    edge_thresh: float = 0.5,
    engine: str = "auto",
) -> list[HSSResult]:
    """``hss`` of every ``(vertices, edges)`` prediction against one GT, its side computed once
    (``GTCache``): the same numbers as one ``hss`` call each."""
    cache = GTCache(gt_vertices, gt_edges, vert_thresh, edge_thresh, engine)
    return [cache.hss(v, e) for v, e in preds]


def aggregate(results: Sequence[HSSResult]) -> dict[str, float]:
    """Leaderboard summary: mean per-scene hss, mean f1, mean iou, n and hss quantiles."""
    arr = np.array([[r.hss, r.f1, r.iou] for r in results], dtype=np.float64).reshape(-1, 3)
    out: dict[str, float] = {"n": len(arr)}
    if len(arr) == 0:
        out.update({k: float("nan") for k in ("hss", "f1", "iou", "q5", "q25", "q50", "q75", "q95")})
        return out
    out.update(hss=float(arr[:, 0].mean()), f1=float(arr[:, 1].mean()), iou=float(arr[:, 2].mean()))
    for q in (5, 25, 50, 75, 95):
        out[f"q{q}"] = float(np.quantile(arr[:, 0], q / 100))
    return out


def score_scenes(
    preds: Iterable[tuple[Any, Any]],
    gts: Iterable[tuple[Any, Any]],
    vert_thresh: float = 0.5,
    edge_thresh: float = 0.5,
    engine: str = "auto",
) -> tuple[list[HSSResult], dict[str, float]]:
    """Score paired ``(vertices, edges)`` scenes; returns per-scene results and ``aggregate``."""
    results = [
        hss(pv, pe, gv, ge, vert_thresh=vert_thresh, edge_thresh=edge_thresh, engine=engine)
        for (pv, pe), (gv, ge) in zip(preds, gts, strict=True)
    ]
    summary = aggregate(results)
    log.debug("scored %d scenes: hss %.4f", summary["n"], summary.get("hss", float("nan")))
    return results, summary
