"""Exact volumes of unions of hexagonal prisms, compiled with numba: the scorer's analytic
engine (``s23dr.metric``, ``engine="exact"``) as one loop over the prisms' faces.

Same method and the same arithmetic rules as the vectorised numpy engine
(``metric._union_volumes_numpy``), which stays the reference and the fallback where numba is
missing or a polygon outgrows its buffer:

- every prism is scaled about its centre by a distinct ``1 + O(1e-9)`` (symbolic
  perturbation, so that exact coincidences have one answer);
- ``V = 1/3 sum_faces h_f (area_f - covered_f)``: the covered part of face ``f`` of prism ``i``
  is the union of its clips by the other prisms ``j`` near it (2D Sutherland-Hodgman in the
  face frame, by the planes of ``j`` that some vertex of the face is outside of);
- the area of that union comes from Green's theorem over the parts of the clipped polygons'
  edges outside the other polygons (Liang-Barsky against their active lines, merged as 1D
  intervals); an edge on the face's own boundary is covered only by a polygon with a lower
  clipper index (so a shared boundary counts once).

One call gives the three unions a scorer needs: side 0, side 1 and both.  The first call
compiles it (~15 s, cached on disk after that: ~0.5 s to load); ``S23DR_NUMBA=0`` in the
environment turns it off (the numpy engine then, ~6x slower).
"""
from __future__ import annotations

import functools
import logging
import os

import numpy as np

log = logging.getLogger(__name__)

try:
    import numba
except ImportError:  # pragma: no cover - numba is in requirements.txt
    numba = None

__all__ = ["AVAILABLE", "MAX_VERTICES", "union_volumes"]

#: the compiled engine is used (numba importable and not turned off by ``S23DR_NUMBA=0``)
AVAILABLE = numba is not None and os.environ.get("S23DR_NUMBA", "1") != "0"
_NF = 8  # faces (and planes) per prism: 6 sides, bottom cap, top cap
_NV = 6  # max vertices of a prism face
MAX_VERTICES = 32  # vertex slots of a clipped polygon (a hexagon clipped by 8 planes has at most 14)
_GOLDEN = 0.6180339887498949


def _jit(fn=None, **kw):
    """``numba.njit`` with numpy's float semantics (x/0 = inf, no exception) and an on-disk
    cache; the plain function where numba is missing (never called then)."""
    if fn is None:
        return functools.partial(_jit, **kw)
    if numba is None:
        return fn
    return numba.njit(cache=True, error_model="numpy", nogil=True, **kw)(fn)


@_jit
def _dot(x, y):
    """``x . y`` of two 3-vectors."""
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]


@_jit
def _clip(xs, ys, labs, n, lx, ly, off, label, ox, oy, olab):
    """One Sutherland-Hodgman step: polygon ``(xs, ys)[:n]`` against ``lx u + ly v <= off``,
    into ``ox, oy, olab``; returns the new vertex count (-1 when it would overflow).
    ``labs[t]`` labels the line of the edge starting at vertex ``t``; new edges along the clip
    line get ``label``."""
    k = 0
    cap = ox.shape[0]
    for t in range(n):
        t1 = t + 1 if t + 1 < n else 0
        s0 = xs[t] * lx + ys[t] * ly - off
        s1 = xs[t1] * lx + ys[t1] * ly - off
        in_e = s1 <= 0
        if (s0 <= 0) != in_e:
            if k >= cap:
                return -1
            r = s0 / (s0 - s1)
            ox[k] = xs[t] + r * (xs[t1] - xs[t])
            oy[k] = ys[t] + r * (ys[t1] - ys[t])
            olab[k] = labs[t] if in_e else label
            k += 1
        if in_e:
            if k >= cap:
                return -1
            ox[k] = xs[t1]
            oy[k] = ys[t1]
            olab[k] = labs[t1]
            k += 1
    return k


@_jit
def _segment_distance(p0, p1, q0, q1):
    """Distance between segments ``p0p1`` and ``q0q1`` (closed form with clamping)."""
    a = e = f = c = b = 0.0
    for k in range(3):
        d1 = p1[k] - p0[k]
        d2 = q1[k] - q0[k]
        r = p0[k] - q0[k]
        a += d1 * d1
        e += d2 * d2
        f += d2 * r
        c += d1 * r
        b += d1 * d2
    denom = a * e - b * b
    s = (b * f - c * e) / denom if (denom > 1e-12 * a * e and denom > 0) else 0.0
    s = min(max(s, 0.0), 1.0)
    t = (b * s + f) / (e if e > 0 else 1.0)
    sa = a if a > 0 else 1.0
    if t < 0:
        s = min(max(-c / sa, 0.0), 1.0)
    elif t > 1:
        s = min(max((b - c) / sa, 0.0), 1.0)
    t = min(max(t, 0.0), 1.0)
    dist = 0.0
    for k in range(3):
        g = p0[k] + (p1[k] - p0[k]) * s - q0[k] - (q1[k] - q0[k]) * t
        dist += g * g
    return np.sqrt(dist)


@_jit
def _interval_union(lo, hi, n):
    """Length of the union of intervals ``[lo, hi][:n]`` (sorted here, in place)."""
    for i in range(1, n):  # insertion sort by lo: a handful of intervals per edge
        a, b = lo[i], hi[i]
        j = i - 1
        while j >= 0 and lo[j] > a:
            lo[j + 1] = lo[j]
            hi[j + 1] = hi[j]
            j -= 1
        lo[j + 1] = a
        hi[j + 1] = b
    total = 0.0
    reach = -np.inf
    for i in range(n):
        start = lo[i] if lo[i] > reach else reach
        if hi[i] > start:
            total += hi[i] - start
        if hi[i] > reach:
            reach = hi[i]
    return total


@_jit
def _faces(bottom, top, centre, perturb):
    """Rim vertices ``(m, 12, 3)`` of the perturbed prisms (each scaled about its centre by a
    distinct ``1 + O(perturb)``) and their faces ``(m, 8, 6, 3)``: 6 side quads (padded by
    vertex 0), the bottom and the top cap, CCW seen from outside."""
    m = bottom.shape[0]
    poly = np.empty((m, _NF, _NV, 3))
    verts = np.empty((m, 2 * _NV, 3))
    for i in range(m):
        s = 1.0 + perturb * (1.0 + ((i * _GOLDEN) % 1.0))
        for k in range(_NV):
            for c in range(3):
                verts[i, k, c] = centre[i, c] + s * (bottom[i, k, c] - centre[i, c])
                verts[i, _NV + k, c] = centre[i, c] + s * (top[i, k, c] - centre[i, c])
        for k in range(_NV):
            k1 = (k + 1) % _NV
            for c in range(3):
                poly[i, k, 0, c] = verts[i, k, c]
                poly[i, k, 1, c] = verts[i, k1, c]
                poly[i, k, 2, c] = verts[i, _NV + k1, c]
                poly[i, k, 3, c] = verts[i, _NV + k, c]
                poly[i, k, 4, c] = verts[i, k, c]
                poly[i, k, 5, c] = verts[i, k, c]
                poly[i, _NV, k, c] = verts[i, _NV - 1 - k, c]
                poly[i, _NV + 1, k, c] = verts[i, _NV + k, c]
    return verts, poly


@_jit
def _face_planes(poly, counts, centre):
    """Per face: outward unit normal, 2D frame ``(e1, e2)`` and centroid, plane offset, the
    vertices in the frame ``(fu, fv)``, area, and height over the prisms' mean centre."""
    m = poly.shape[0]
    nrm = np.empty((m, _NF, 3))
    e1 = np.empty((m, _NF, 3))
    e2 = np.empty((m, _NF, 3))
    cen = np.empty((m, _NF, 3))
    offs = np.empty((m, _NF))
    fu = np.empty((m, _NF, _NV))
    fv = np.empty((m, _NF, _NV))
    area = np.empty((m, _NF))
    height = np.empty((m, _NF))
    origin = np.zeros(3)
    for i in range(m):
        for c in range(3):
            origin[c] += centre[i, c]
    origin /= max(m, 1)
    for i in range(m):
        for f in range(_NF):
            nv = counts[f]
            p0, p1, p2 = poly[i, f, 0], poly[i, f, 1], poly[i, f, 2]
            a0, a1, a2 = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
            la = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            a0, a1, a2 = a0 / la, a1 / la, a2 / la
            b0, b1, b2 = p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]
            n0, n1, n2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
            ln = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            n0, n1, n2 = n0 / ln, n1 / ln, n2 / ln
            e1[i, f, 0], e1[i, f, 1], e1[i, f, 2] = a0, a1, a2
            nrm[i, f, 0], nrm[i, f, 1], nrm[i, f, 2] = n0, n1, n2
            e2[i, f, 0] = n1 * a2 - n2 * a1
            e2[i, f, 1] = n2 * a0 - n0 * a2
            e2[i, f, 2] = n0 * a1 - n1 * a0
            for c in range(3):
                acc = 0.0
                for k in range(nv):
                    acc += poly[i, f, k, c]
                cen[i, f, c] = acc / nv
            offs[i, f] = _dot(nrm[i, f], cen[i, f])
            for k in range(_NV):
                r0 = poly[i, f, k, 0] - cen[i, f, 0]
                r1 = poly[i, f, k, 1] - cen[i, f, 1]
                r2 = poly[i, f, k, 2] - cen[i, f, 2]
                fu[i, f, k] = r0 * a0 + r1 * a1 + r2 * a2
                fv[i, f, k] = r0 * e2[i, f, 0] + r1 * e2[i, f, 1] + r2 * e2[i, f, 2]
            ar = 0.0
            for k in range(nv):
                k1 = k + 1 if k + 1 < nv else 0
                ar += fu[i, f, k] * fv[i, f, k1] - fv[i, f, k] * fu[i, f, k1]
            area[i, f] = 0.5 * ar
            height[i, f] = (n0 * (cen[i, f, 0] - origin[0]) + n1 * (cen[i, f, 1] - origin[1])
                            + n2 * (cen[i, f, 2] - origin[2]))
    return nrm, e1, e2, cen, offs, fu, fv, area, height


@_jit
def _neighbours(verts):
    """The prisms near each prism (CSR: ``nbr[start[i]:start[i + 1]]``): overlapping bounds and
    axis segments closer than the two radii."""
    m = verts.shape[0]
    lo = np.empty((m, 3))
    hi = np.empty((m, 3))
    ax0 = np.zeros((m, 3))
    ax1 = np.zeros((m, 3))
    rad = np.zeros(m)
    for i in range(m):
        for c in range(3):
            lo[i, c] = verts[i, :, c].min()
            hi[i, c] = verts[i, :, c].max()
            ax0[i, c] = verts[i, :_NV, c].mean()
            ax1[i, c] = verts[i, _NV:, c].mean()
        for k in range(_NV):
            d = np.sqrt(((verts[i, k] - ax0[i]) ** 2).sum())
            if d > rad[i]:
                rad[i] = d
        rad[i] *= 1 + 1e-9
    nbr_start = np.zeros(m + 1, dtype=np.int64)
    nbr = np.empty(16 * m + 16, dtype=np.int64)  # grown below: a prism meets ~6 others
    n_nbr = 0
    for i in range(m):
        for j in range(m):
            if j == i:
                continue
            ok = True
            for c in range(3):
                if lo[i, c] > hi[j, c] or lo[j, c] > hi[i, c]:
                    ok = False
                    break
            if ok and _segment_distance(ax0[i], ax1[i], ax0[j], ax1[j]) <= rad[i] + rad[j]:
                if n_nbr == nbr.shape[0]:
                    grown = np.empty(2 * n_nbr, dtype=np.int64)
                    grown[:n_nbr] = nbr
                    nbr = grown
                nbr[n_nbr] = j
                n_nbr += 1
        nbr_start[i + 1] = n_nbr
    return nbr_start, nbr


@_jit(inline="always")
def _clip_face(i, f, nv, nbrs, verts, poly, nrm, e1, e2, cen, offs, fu, fv,
               px, py, plab, pcnt, pclip, box, lines, act, n_act, bx, by, blab):
    """The clips of face ``f`` of prism ``i`` by the prisms ``nbrs`` (those that straddle its
    plane and do not have it all outside one of their planes), into the scratch rows ``0..q-1``
    with their boxes and active lines; returns ``q`` (-1: a polygon outgrew its slots)."""
    q = 0
    for j in nbrs:
        # j must straddle the plane of f
        pos = False
        neg = False
        for k in range(2 * _NV):
            d = _dot(verts[j, k], nrm[i, f]) - offs[i, f]
            pos |= d > 0
            neg |= d < 0
            if pos and neg:
                break
        if not (pos and neg):
            continue
        # skip when a plane of j has all of f outside; else clip by the planes some
        # vertex of f is outside of, in index order
        needs = 0
        skip = False
        for p in range(_NF):
            all_out = True
            for k in range(_NV):
                d = _dot(poly[i, f, k], nrm[j, p]) - offs[j, p]
                if d > 0:
                    if k < nv:
                        needs |= 1 << p
                else:
                    all_out = False
            if all_out:
                skip = True
                break
        if skip:
            continue
        for p in range(_NF):  # the planes of j as lines in the face frame
            lines[q, p, 0] = _dot(nrm[j, p], e1[i, f])
            lines[q, p, 1] = _dot(nrm[j, p], e2[i, f])
            lines[q, p, 2] = offs[j, p] - _dot(nrm[j, p], cen[i, f])
        n = nv
        for k in range(nv):
            px[q, k] = fu[i, f, k]
            py[q, k] = fv[i, f, k]
            plab[q, k] = k
        for p in range(_NF):
            if n == 0:
                break
            if needs & (1 << p):
                n = _clip(px[q], py[q], plab[q], n, lines[q, p, 0], lines[q, p, 1], lines[q, p, 2],
                          _NV + p, bx, by, blab)
                if n < 0:
                    return -1
                px[q, :n] = bx[:n]
                py[q, :n] = by[:n]
                plab[q, :n] = blab[:n]
        if n < 3:
            continue
        pcnt[q] = n
        pclip[q] = j
        box[q, 0] = px[q, :n].min() - 1e-9
        box[q, 1] = py[q, :n].min() - 1e-9
        box[q, 2] = px[q, :n].max() + 1e-9
        box[q, 3] = py[q, :n].max() + 1e-9
        present = 0
        for k in range(n):
            if plab[q, k] >= _NV:
                present |= 1 << (plab[q, k] - _NV)
        na = 0
        for p in range(_NF):
            if present & (1 << p):
                act[q, na] = p
                na += 1
        n_act[q] = na
        q += 1
    return q


@_jit(inline="always")
def _cover_face(i, f, q, side, px, py, plab, pcnt, pclip, box, lines, act, n_act,
                part, ilo, ihi, ivar, slo, shi, covered):
    """Add to ``covered[:, i, f]`` the area of the union of the ``q`` clipped polygons, for the
    unions of side 0, side 1 and both: Green's theorem over the parts of their edges outside the
    other polygons (an edge on the face's own boundary is covered only by a polygon with a lower
    clipper index)."""
    for a in range(q):
        ka = pclip[a]
        pure = side[i] if side[i] == side[ka] else -1
        n_part = 0  # the other polygons whose boxes meet a's
        for b in range(q):
            if b == a:
                continue
            if box[a, 0] > box[b, 2] or box[b, 0] > box[a, 2]:
                continue
            if box[a, 1] > box[b, 3] or box[b, 1] > box[a, 3]:
                continue
            part[n_part] = b
            n_part += 1
        na_ = pcnt[a]
        for t in range(na_):
            t1 = t + 1 if t + 1 < na_ else 0
            x0, y0, x1, y1 = px[a, t], py[a, t], px[a, t1], py[a, t1]
            green = 0.5 * (x0 * y1 - y0 * x1)
            on_face_edge = plab[a, t] < _NV
            n_int = 0
            for r_b in range(n_part):
                b = part[r_b]
                kb = pclip[b]
                if on_face_edge and kb > ka:  # face-boundary tie rule
                    continue
                # the edge's box against b's (b lies in its box): no cover when apart
                if min(x0, x1) > box[b, 2] or max(x0, x1) < box[b, 0]:
                    continue
                if min(y0, y1) > box[b, 3] or max(y0, y1) < box[b, 1]:
                    continue
                e_lo, e_hi = 0.0, 1.0
                for r in range(n_act[b]):
                    p = act[b, r]
                    lx, ly, off = lines[b, p, 0], lines[b, p, 1], lines[b, p, 2]
                    s0 = lx * x0 + ly * y0 - off
                    s1 = lx * x1 + ly * y1 - off
                    tc = s0 / (s0 - s1)
                    if s0 > 0 and tc > e_lo:
                        e_lo = tc
                    if s1 > 0 and tc < e_hi:
                        e_hi = tc
                    if e_hi <= e_lo:
                        break
                if e_hi > e_lo:
                    ilo[n_int] = e_lo
                    ihi[n_int] = e_hi
                    ivar[n_int] = side[kb] if pure == side[kb] else -1
                    n_int += 1
            for variant in range(3):
                if variant < 2 and pure != variant:
                    continue
                n_sel = 0
                for r in range(n_int):
                    if variant == 2 or ivar[r] == variant:
                        slo[n_sel] = ilo[r]
                        shi[n_sel] = ihi[r]
                        n_sel += 1
                cov = _interval_union(slo, shi, n_sel)
                covered[variant, i, f] += green * (1.0 - cov)


@_jit
def _kernel(bottom, top, centre, side, perturb, max_vertices):
    """``(|side 0|, |side 1|, |both|, status)``; status 1: a polygon outgrew its
    ``max_vertices`` slots."""
    m = bottom.shape[0]
    counts = np.array([4, 4, 4, 4, 4, 4, 6, 6])
    verts, poly = _faces(bottom, top, centre, perturb)
    nrm, e1, e2, cen, offs, fu, fv, area, height = _face_planes(poly, counts, centre)
    nbr_start, nbr = _neighbours(verts)
    max_nbr = 1
    for i in range(m):
        max_nbr = max(max_nbr, nbr_start[i + 1] - nbr_start[i])
    # scratch: the clipped polygons of one face, their boxes and lines, one edge's intervals
    px = np.empty((max_nbr, max_vertices))
    py = np.empty((max_nbr, max_vertices))
    plab = np.empty((max_nbr, max_vertices), dtype=np.int64)
    pcnt = np.empty(max_nbr, dtype=np.int64)
    pclip = np.empty(max_nbr, dtype=np.int64)
    box = np.empty((max_nbr, 4))
    lines = np.empty((max_nbr, _NF, 3))
    act = np.empty((max_nbr, _NF), dtype=np.int64)
    n_act = np.empty(max_nbr, dtype=np.int64)
    bx = np.empty(max_vertices)
    by = np.empty(max_vertices)
    blab = np.empty(max_vertices, dtype=np.int64)
    part = np.empty(max_nbr, dtype=np.int64)
    ilo = np.empty(max_nbr)
    ihi = np.empty(max_nbr)
    ivar = np.empty(max_nbr, dtype=np.int64)
    slo = np.empty(max_nbr)
    shi = np.empty(max_nbr)
    covered = np.zeros((3, m, _NF))
    for i in range(m):
        nbrs = nbr[nbr_start[i]:nbr_start[i + 1]]
        for f in range(_NF):
            q = _clip_face(i, f, counts[f], nbrs, verts, poly, nrm, e1, e2, cen, offs, fu, fv,
                           px, py, plab, pcnt, pclip, box, lines, act, n_act, bx, by, blab)
            if q < 0:
                return 0.0, 0.0, 0.0, 1
            _cover_face(i, f, q, side, px, py, plab, pcnt, pclip, box, lines, act, n_act,
                        part, ilo, ihi, ivar, slo, shi, covered)
    vols = np.zeros(3)
    for i in range(m):
        for f in range(_NF):
            vols[2] += height[i, f] * (area[i, f] - covered[2, i, f])
            vols[side[i]] += height[i, f] * (area[i, f] - covered[side[i], i, f])
    return vols[0] / 3.0, vols[1] / 3.0, vols[2] / 3.0, 0


def union_volumes(
    bottom: np.ndarray, top: np.ndarray, centre: np.ndarray, side: np.ndarray, perturb: float,
    max_vertices: int = MAX_VERTICES,
) -> tuple[float, float, float] | None:
    """Exact ``(|A|, |B|, |A u B|)`` of the prisms (rims ``bottom``, ``top``: ``(m, 6, 3)``,
    centres ``(m, 3)``) of side 0 (A) and side 1 (B), ``side``: ``(m,)``; ``None`` where the
    compiled engine is off (``AVAILABLE``) or a clipped polygon outgrew its ``max_vertices``
    slots (the caller then takes the numpy engine).
    """
    if not AVAILABLE:
        return None
    as_f64 = functools.partial(np.ascontiguousarray, dtype=np.float64)
    va, vb, vu, status = _kernel(
        as_f64(bottom), as_f64(top), as_f64(centre), np.ascontiguousarray(side, dtype=np.int64),
        float(perturb), int(max_vertices),
    )
    if status:
        log.debug("prism_union: a clipped polygon outgrew %d vertices; numpy engine instead", max_vertices)
        return None
    return va, vb, vu
