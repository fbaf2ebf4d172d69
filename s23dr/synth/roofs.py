"""Convex-solid geometry behind the procedural houses of :mod:`s23dr.synth.houses`.

A house is a union of convex solids: per building block a wall box and a roof slab (or a
single solid when there is no eave overhang), dormers, chimneys. Every solid is an
intersection of half-spaces ``n . x + d <= 0`` (unit outward normals), one per face, and
each face carries a label: ``"roof"``, a wall material, ``"fascia"``, ``"soffit"``,
``"ground"`` (the z = 0 floor) or ``"internal"`` (a face that is never visible).

Because every solid is convex, everything the houses need is exact and cheap:

* the visible surface of the union: each face polygon minus the interiors of the other
  solids, as convex pieces (no hidden interior faces are left in the mesh);
* the roof wireframe: the solids' own roof edges plus the face-face intersection lines
  between solids, each cut to the parts not inside another solid. On a union of convex
  solids a crease between two solids is always concave, so roof/roof joints are valleys
  and roof/wall joints are flashing (horizontal) or step flashing (sloped);
* wall-corner posts and ground lines the same way.

``clean_wireframe`` turns the raw segments into a HoHo wireframe (vertices merged within
1 cm, T-junctions split, duplicates and collinear same-class chains merged) and
``vertex_kinds`` labels its vertices.

Why one module of about 700 lines: the roof solids and the wireframe read off them are one
construction (each edge class comes from how two solids' faces meet), and ``clean_wireframe``
must see every segment that construction made.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scipy.spatial import cKDTree

from s23dr.colors import EDGE_CLASSES, VERTEX_CLASSES

#: Labels a face may carry besides the wall materials.
NON_WALL_LABELS = frozenset({"roof", "fascia", "soffit", "ground", "internal"})

_EPS_FACE = 1e-9      # tolerance when building face polygons
_EPS_STRICT = 1e-4    # "strictly inside" margin (m): touching is not hiding
_EPS_ON = 2e-4        # tolerance of "on the closure" interval tests
_MIN_LEN = 1e-3       # shorter pieces of segments are dropped


# --------------------------------------------------------------------------- blocks
@dataclass(frozen=True)
class Block:
    """One rectangular building part with its roof, in a local frame turned by ``rot``.

    Local frame: the ridge runs along local x, the block spans ``[-length/2, length/2]``
    by ``[-width/2, width/2]`` (wall faces); local +x points to world direction
    ``rot * 90`` degrees; ``center`` is the world (x, y) of the local origin.
    ``z_eave`` is the height of the roof's lower edge (the eave line, at the overhang).
    """

    center: tuple[float, float]
    rot: int
    length: float
    width: float
    z_eave: float
    roof: str = "gable"            # gable | hip | halfhip | gambrel | shed
    pitch: float = 35.0            # degrees; upper slope for gambrel
    cut: tuple[bool, bool] = (False, False)  # (-x end, +x end) hidden vertical cut (joint end)
    overhang: float = 0.0          # eave overhang on the long sides (and hip ends)
    fascia: float = 0.15           # height of the fascia board when overhang > 0
    material: str = "horizontal_siding"
    z_base: float = 0.0            # > 0: a dormer, its hidden bottom at this height
    pitch2: float = 60.0           # gambrel lower slope / half-hip end slope (degrees)
    frac: float = 0.35             # gambrel break inset (fraction of half width) / half-hip cut height
    role: str = "main"             # main | wing | lower | ext | leanto | porch | dormer
    garage: bool = False           # a garage door goes on its outer end wall
    open: bool = False             # roof slab only (an open porch on columns)

    @property
    def half_span(self) -> float:
        """Half width at the eave line (walls plus overhang)."""
        return self.width / 2 + self.overhang

    def roof_rise(self) -> float:
        """Height of the highest roof point above ``z_eave``."""
        t, ye = np.tan(np.radians(self.pitch)), self.half_span
        if self.roof == "gambrel":
            b = self.frac * ye
            return float(np.tan(np.radians(self.pitch2)) * b + t * (ye - b))
        if self.roof == "shed":
            return float(2 * t * ye)
        return float(t * ye)

    def pitches(self) -> tuple[float, ...]:
        """Pitches (degrees) of the roof planes of this block."""
        if self.roof == "gambrel":
            return (self.pitch, self.pitch2)
        if self.roof == "halfhip" and not all(self.cut):
            return (self.pitch, self.pitch2)
        return (self.pitch,)


@dataclass(frozen=True, eq=False)
class Solid:
    """A convex solid: half-spaces, per-face labels and the face polygons."""

    planes: np.ndarray                 # (K, 4): n (unit), d ; inside: n.x + d <= 0
    labels: tuple[str, ...]            # (K,)
    polys: tuple                       # (K,) face polygon (m, 3) CCW seen from outside, or None
    tags: tuple                        # (K,) per polygon edge i->i+1: index of the neighbour plane
    block: int = -1                    # index of the block it belongs to (-1: none)
    wire: bool = True                  # enters the wireframe and hides wireframe edges
    grounded: bool = False             # stands on z = 0: posts, ground lines, windows
    hide: tuple[int, ...] = ()         # planes whose faces must end up invisible
    part: str = "walls"                # walls | roof | single | dormer | chimney | column
    bbox: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    active: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    """Planes used by inside tests: all but the ground (nothing is below z = 0)."""
    box6: tuple = ()                   # bbox as (x0, y0, z0, x1, y1, z1)
    pbox6: tuple = ()                  # per face: its bbox like box6, or None


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = _cross(a, n)
    u /= np.linalg.norm(u)
    return u, _cross(n, u)


def clip_polygon(poly: np.ndarray, n: np.ndarray, d: float, eps: float = 0.0,
                 tags: list | None = None, tag: int = -1):
    """Sutherland-Hodgman: keep the part of a planar polygon with ``n.x + d <= eps``.

    Returns ``(poly, tags)`` (``tags`` only tracked when given), ``(None, None)`` if empty.
    """
    s = poly @ n + d
    inside = s <= eps
    if inside.all():
        return poly, tags
    if not inside.any():
        return None, None
    out, otags = [], []
    m = len(poly)
    for i in range(m):
        j = (i + 1) % m
        if inside[i]:
            out.append(poly[i])
            otags.append(tags[i] if tags is not None else -1)
            if not inside[j]:
                t = min(max(s[i] / (s[i] - s[j]), 0.0), 1.0)
                out.append(poly[i] + t * (poly[j] - poly[i]))
                otags.append(tag)
        elif inside[j]:
            t = min(max(s[i] / (s[i] - s[j]), 0.0), 1.0)
            out.append(poly[i] + t * (poly[j] - poly[i]))
            otags.append(tags[i] if tags is not None else -1)
    # drop zero-length edges (keep the later vertex: its tag names the next edge)
    keep_p, keep_t = [], []
    for i in range(len(out)):
        if np.abs(out[i] - out[(i + 1) % len(out)]).max() > 1e-9:
            keep_p.append(out[i])
            keep_t.append(otags[i])
    if len(keep_p) < 3:
        return None, None
    return np.array(keep_p), (keep_t if tags is not None else None)


def polygon_area(poly: np.ndarray) -> float:
    """Area of a planar polygon (m, 3)."""
    a = poly[1:-1] - poly[0]
    b = poly[2:] - poly[0]
    c = np.array([(a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]).sum(),
                  (a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]).sum(),
                  (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum()])
    return 0.5 * float(np.sqrt(c @ c))


_TRIPLES: dict[int, np.ndarray] = {}


def _triples(k: int) -> np.ndarray:
    if k not in _TRIPLES:
        i, j, m = np.meshgrid(np.arange(k), np.arange(k), np.arange(k), indexing="ij")
        sel = (i < j) & (j < m)
        _TRIPLES[k] = np.column_stack([i[sel], j[sel], m[sel]])
    return _TRIPLES[k]


def make_solid(planes: np.ndarray, labels, **kw) -> Solid:
    """Build a :class:`Solid` from half-spaces, computing every face polygon."""
    planes = np.asarray(planes, dtype=np.float64)
    planes = planes / np.linalg.norm(planes[:, :3], axis=1, keepdims=True)
    # vertices: feasible intersections of plane triples
    tri = _triples(len(planes))
    a = planes[tri, :3]
    det = np.linalg.det(a)
    ok = np.abs(det) > 1e-10
    x = np.linalg.solve(a[ok], -planes[tri[ok], 3][..., None])[..., 0]
    res = x @ planes[:, :3].T + planes[:, 3]
    x = x[np.all(res <= 1e-7, axis=1)]
    dist = np.linalg.norm(x[:, None] - x[None], axis=-1)
    dup = np.tril(dist < 1e-7, k=-1).any(axis=1)
    verts = x[~dup]
    on = np.abs(verts @ planes[:, :3].T + planes[:, 3]) < 1e-6
    polys, tags = [], []
    for k, n in enumerate(planes[:, :3]):
        idx = np.flatnonzero(on[:, k])
        if len(idx) < 3:
            polys.append(None)
            tags.append(None)
            continue
        u, v = _basis(n)
        rel = verts[idx] - verts[idx].mean(axis=0)
        pu, pv = rel @ u, rel @ v
        srt = np.argsort(np.arctan2(pv, pu))
        pu, pv = pu[srt], pv[srt]
        pu1, pv1 = np.concatenate([pu[1:], pu[:1]]), np.concatenate([pv[1:], pv[:1]])
        if abs(float(pu @ pv1 - pv @ pu1)) < 2e-8:
            polys.append(None)
            tags.append(None)
            continue
        order = idx[srt]
        common = on[order] & on[np.concatenate([order[1:], order[:1]])]
        common[:, k] = False
        tg = np.where(common.any(axis=1), common.argmax(axis=1), -1)
        polys.append(verts[order])
        tags.append(tuple(tg.tolist()))
    pts = np.concatenate([p for p in polys if p is not None])
    bbox = np.stack([pts.min(axis=0), pts.max(axis=0)])
    active = planes[[lab != "ground" for lab in labels]]
    pbox6 = tuple(None if p is None else (*p.min(axis=0).tolist(), *p.max(axis=0).tolist())
                  for p in polys)
    return Solid(planes=planes, labels=tuple(labels), polys=tuple(polys), tags=tuple(tags),
                 bbox=bbox, active=active, box6=(*bbox[0].tolist(), *bbox[1].tolist()),
                 pbox6=pbox6, **kw)


def _plane(n, point) -> list[float]:
    n = np.asarray(n, dtype=np.float64)
    n = n / np.linalg.norm(n)
    return [*n, -float(n @ np.asarray(point, dtype=np.float64))]


def block_solids(b: Block, index: int = -1) -> list[Solid]:
    """The convex solids of one block, in world coordinates."""
    hl, hw, o = b.length / 2, b.width / 2, b.overhang
    ye, ze = b.half_span, b.z_eave
    t = np.tan(np.radians(b.pitch))
    t2 = np.tan(np.radians(b.pitch2))
    dormer = b.z_base > 0
    split = (o > 0 or b.open) and not dormer
    ends = []
    for e, cut in ((-1, b.cut[0]), (1, b.cut[1])):
        if cut or b.roof in ("gable", "gambrel", "shed"):
            ends.append((e, "cut" if cut else "gable"))
        else:
            ends.append((e, b.roof))
    # roof planes (label roof), local frame
    roof: list[list[float]] = []
    if b.roof == "shed":   # low side at -y, rises towards +y
        roof.append(_plane((0, -t, 1), (0, -ye, ze)))
    elif b.roof == "gambrel":
        yb = ye - b.frac * ye
        zb = ze + t2 * (ye - yb)
        for s in (1, -1):
            roof.append(_plane((0, s * t2, 1), (0, s * ye, ze)))
            roof.append(_plane((0, s * t, 1), (0, s * yb, zb)))
    else:
        for s in (1, -1):
            roof.append(_plane((0, s * t, 1), (0, s * ye, ze)))
    ridge_z = ze + b.roof_rise()
    for e, kind in ends:
        if kind == "hip":
            xe = hl + o
            roof.append(_plane((e * t, 0, 1), (e * xe, 0, ze)))
        elif kind == "halfhip":
            zc = ze + b.frac * (ridge_z - ze)
            roof.append(_plane((e * t2, 0, 1), (e * hl, 0, zc)))

    def soffit_plane(up: bool) -> list[float]:
        zs = ze - b.fascia
        if b.roof == "shed":
            n = (0, -t, 1) if up else (0, t, -1)
            return _plane(n, (0, -ye, zs))
        return _plane((0, 0, 1) if up else (0, 0, -1), (0, 0, zs))

    def walls(x_ext: dict[int, float], y_ext: float, end_label: dict[int, str],
              side_label: str) -> tuple[list, list, list]:
        pl, lab, hide = [], [], []
        for e in (-1, 1):
            pl.append(_plane((e, 0, 0), (e * x_ext[e], 0, 0)))
            lab.append(end_label[e])
            if dict(ends)[e] == "cut":
                hide.append(len(pl) - 1)
        for s in (-1, 1):
            pl.append(_plane((0, s, 0), (0, s * y_ext, 0)))
            lab.append(side_label)
        return pl, lab, hide

    out: list[tuple[list, list, list, str, bool]] = []
    mat = b.material
    if split:
        # wall box up to the soffit, then the roof slab over the overhanging footprint
        if not b.open:
            pl, lab, hide = walls({-1: hl, 1: hl}, hw, {-1: mat, 1: mat}, mat)
            pl += [_plane((0, 0, -1), (0, 0, 0)), soffit_plane(True)]
            lab += ["ground", "internal"]
            out.append((pl, lab, hide, "walls", True))
        x_ext = {e: (hl + o if k == "hip" else hl) for e, k in ends}
        end_lab = {e: ("fascia" if k == "hip" or b.open else mat) for e, k in ends}
        pl, lab, hide = walls(x_ext, ye, end_lab, "fascia")
        pl.append(soffit_plane(False))
        lab.append("soffit")
        pl += roof
        lab += ["roof"] * len(roof)
        out.append((pl, lab, hide, "roof", False))
    else:
        pl, lab, hide = walls({-1: hl, 1: hl}, hw, {-1: mat, 1: mat}, mat)
        if dormer:
            pl.append(_plane((0, 0, -1), (0, 0, b.z_base)))
            lab.append("internal")
            hide.append(len(pl) - 1)
        else:
            pl.append(_plane((0, 0, -1), (0, 0, 0)))
            lab.append("ground")
        pl += roof
        lab += ["roof"] * len(roof)
        out.append((pl, lab, hide, "dormer" if dormer else "single", not dormer))
    # to world: rotate by rot * 90 degrees and translate
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][b.rot % 4]
    rmat = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)
    ctr = np.array([b.center[0], b.center[1], 0.0])
    solids = []
    for pl, lab, hide, part, grounded in out:
        p = np.asarray(pl)
        n = p[:, :3] @ rmat.T
        d = p[:, 3] - n @ ctr
        solids.append(make_solid(np.column_stack([n, d]), lab, block=index, hide=tuple(hide),
                                 part=part, grounded=grounded))
    return solids


def box_solid(lo, hi, label: str, hide_bottom: bool = True, **kw) -> Solid:
    """Axis-aligned box (e.g. a chimney); its bottom face is listed in ``hide``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pl, lab = [], []
    for ax in range(3):
        for s in (-1, 1):
            n = np.zeros(3)
            n[ax] = s
            pl.append([*n, -(hi[ax] if s > 0 else -lo[ax])])
            lab.append(label)
    lab[4] = "internal"
    return make_solid(np.array(pl), lab, hide=(4,) if hide_bottom else (), **kw)


# --------------------------------------------------------------------------- tests
def _ov(a: tuple, b: tuple, tol: float = 1e-3) -> bool:
    """Overlap of two boxes given as (x0, y0, z0, x1, y1, z1)."""
    return (a[0] <= b[3] + tol and a[1] <= b[4] + tol and a[2] <= b[5] + tol
            and b[0] <= a[3] + tol and b[1] <= a[4] + tol and b[2] <= a[5] + tol)


def _box6(p: np.ndarray) -> tuple:
    return (*p.min(axis=0).tolist(), *p.max(axis=0).tolist())


def inside_strict(points: np.ndarray, solid: Solid, eps: float = _EPS_STRICT) -> np.ndarray:
    """(N,) bool: points strictly inside ``solid`` (by ``eps``; the ground is ignored)."""
    a = solid.active
    return np.all(points @ a[:, :3].T + a[:, 3] < -eps, axis=1)


def inside_any(points: np.ndarray, solids, eps: float = _EPS_STRICT) -> np.ndarray:
    """(N,) bool: points strictly inside any of ``solids``."""
    points = np.atleast_2d(points)
    res = np.zeros(len(points), dtype=bool)
    for s in solids:
        res |= inside_strict(points, s, eps)
    return res


def _interval(alpha: np.ndarray, beta: np.ndarray, lo: float, hi: float, bound: float,
              strict: bool) -> tuple[float, float]:
    """Range of t in [lo, hi] where ``alpha + beta t`` is below ``bound`` for all rows."""
    flat = np.abs(beta) < 1e-12
    if np.any(flat & ((alpha >= bound) if strict else (alpha > bound))):
        return 1.0, 0.0
    nz = ~flat
    tt = (bound - alpha[nz]) / beta[nz]
    pos = beta[nz] > 0
    if pos.any():
        hi = min(hi, float(tt[pos].min()))
    if (~pos).any():
        lo = max(lo, float(tt[~pos].max()))
    return lo, hi


def subtract_solids(a: np.ndarray, b: np.ndarray, solids) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pieces of segment ``a``-``b`` that are not strictly inside any of ``solids``."""
    keep = [(0.0, 1.0)]
    box = _box6(np.stack([a, b]))
    for s in solids:
        if not _ov(box, s.box6, 0.0):
            continue
        p = s.active
        sa, sb = p[:, :3] @ a + p[:, 3], p[:, :3] @ b + p[:, 3]
        lo, hi = _interval(sa, sb - sa, 0.0, 1.0, -_EPS_STRICT, True)
        if hi - lo <= 1e-9:
            continue
        nxt = []
        for k0, k1 in keep:
            if hi <= k0 or lo >= k1:
                nxt.append((k0, k1))
                continue
            if lo > k0:
                nxt.append((k0, lo))
            if hi < k1:
                nxt.append((hi, k1))
        keep = nxt
        if not keep:
            return []
    length = float(np.linalg.norm(b - a))
    return [(a + t0 * (b - a), a + t1 * (b - a)) for t0, t1 in keep
            if (t1 - t0) * length > _MIN_LEN]


def face_intersection(sa: Solid, fa: int, sb: Solid, fb: int):
    """Segment where face ``fa`` of ``sa`` meets face ``fb`` of ``sb`` (closed faces), or None."""
    na, nb = sa.planes[fa, :3], sb.planes[fb, :3]
    u = _cross(na, nb)
    nu = float(np.linalg.norm(u))
    if nu < 1e-6:
        return None
    ha, hb = -sa.planes[fa, 3], -sb.planes[fb, 3]
    p0 = (ha * _cross(nb, u) + hb * _cross(u, na)) / nu**2
    u = u / nu
    lo, hi = -1e3, 1e3
    for s, f in ((sa, fa), (sb, fb)):
        p = np.delete(s.planes, f, axis=0)
        lo, hi = _interval(p[:, :3] @ p0 + p[:, 3], p[:, :3] @ u, lo, hi, _EPS_ON, False)
        if hi - lo < _MIN_LEN:
            return None
    return p0 + lo * u, p0 + hi * u


# --------------------------------------------------------------------------- wireframe
def _is_wall(label: str) -> bool:
    return label not in NON_WALL_LABELS


def _horizontal(a: np.ndarray, b: np.ndarray) -> bool:
    d = b - a
    return abs(d[2]) <= 2e-3 * np.linalg.norm(d) + 1e-6


def _roof_boundary_class(solid: Solid, f: int, a: np.ndarray, b: np.ndarray) -> str:
    """eave (roof descends to the edge), ridge (shed top) or rake (sloped)."""
    if not _horizontal(a, b):
        return "rake"
    n = solid.planes[f, :3]
    c = solid.polys[f].mean(axis=0)
    m = 0.5 * (a + b)
    return "eave" if float(n[:2] @ (m - c)[:2]) > 0 else "ridge"


def _roof_roof_class(n1: np.ndarray, n2: np.ndarray, a: np.ndarray, b: np.ndarray,
                     break_class: str) -> str:
    if not _horizontal(a, b):
        return "hip"
    return "ridge" if float(n1[:2] @ n2[:2]) < 0 else break_class


def union_wireframe(solids: list[Solid], break_class: str = "transition_line"):
    """Roof wireframe of the union of the ``wire`` solids.

    Returns ``(segments, junk)``: segments are ``(a, b, class_name)``; ``junk`` is the
    total length of visible roof lines against fascia/soffit of another solid (a joint the
    generator does not model: callers reject such houses).
    """
    wire = [s for s in solids if s.wire]
    segs: list[tuple[np.ndarray, np.ndarray, str]] = []
    junk = 0.0
    for ia, sa in enumerate(wire):
        others = [s for j, s in enumerate(wire) if j != ia]
        # own edges
        for f, g, a, b in _solid_edges(sa):
            lf, lg = sa.labels[f], sa.labels[g]
            if "roof" not in (lf, lg) or np.linalg.norm(b - a) < _MIN_LEN:
                continue
            if lf == "roof" and lg == "roof":
                cls = _roof_roof_class(sa.planes[f, :3], sa.planes[g, :3], a, b, break_class)
            elif lf == "roof":
                cls = _roof_boundary_class(sa, f, a, b)
            else:
                cls = _roof_boundary_class(sa, g, a, b)
            for p, q in subtract_solids(a, b, others):
                segs.append((p, q, cls))
        # intersections of this solid's roof faces with other solids' faces
        for ib, sb in enumerate(wire):
            if ib == ia or not _ov(sa.box6, sb.box6):
                continue
            rest = [s for j, s in enumerate(wire) if j not in (ia, ib)]
            for f, pa in enumerate(sa.polys):
                if pa is None or sa.labels[f] != "roof":
                    continue
                box_a = sa.pbox6[f]
                for g, pb in enumerate(sb.polys):
                    lg = sb.labels[g]
                    if pb is None or lg in ("ground", "internal"):
                        continue
                    if lg == "roof" and ib < ia:
                        continue   # roof/roof pairs are done once
                    if not _ov(box_a, sb.pbox6[g]):
                        continue
                    seg = face_intersection(sa, f, sb, g)
                    if seg is None:
                        continue
                    pieces = subtract_solids(seg[0], seg[1], rest)
                    if lg == "roof":
                        cls = "valley"
                    elif _is_wall(lg):
                        cls = "flashing" if _horizontal(*seg) else "step_flashing"
                    else:
                        junk += sum(float(np.linalg.norm(q - p)) for p, q in pieces)
                        continue
                    segs.extend((p, q, cls) for p, q in pieces)
    assert all(c in EDGE_CLASSES for _, _, c in segs)
    return segs, junk


def _solid_edges(sa: "Solid"):
    """Each edge of a convex solid once: ``(face f, neighbour face g, end a, end b)``."""
    seen = set()
    for f, (poly, tg) in enumerate(zip(sa.polys, sa.tags)):
        if poly is None:
            continue
        for i, g in enumerate(tg):
            key = (min(f, g), max(f, g))
            if g < 0 or key in seen:
                continue
            seen.add(key)
            yield f, g, poly[i], poly[(i + 1) % len(poly)]


def posts_and_ground_lines(solids: list[Solid]) -> tuple[np.ndarray, np.ndarray]:
    """Visible vertical wall corners (convex and concave) and wall-base lines."""
    ground = [s for s in solids if s.grounded and s.part in ("walls", "single")]
    posts, lines = [], []
    for ia, sa in enumerate(ground):
        others = [s for s in solids if s is not sa]
        for f, g, a, b in _solid_edges(sa):
            lf, lg = sa.labels[f], sa.labels[g]
            if _is_wall(lf) and _is_wall(lg) and abs(sa.planes[f, 2]) < 1e-6 and abs(sa.planes[g, 2]) < 1e-6:
                posts.extend(subtract_solids(a, b, others))
            elif "ground" in (lf, lg) and (_is_wall(lf) or _is_wall(lg)):
                lines.extend(subtract_solids(a, b, others))
        for sb in ground[ia + 1:]:
            if not _ov(sa.box6, sb.box6):
                continue
            rest = [s for s in solids if s is not sa and s is not sb]
            for f, pa in enumerate(sa.polys):
                if pa is None or not _is_wall(sa.labels[f]) or abs(sa.planes[f, 2]) > 1e-6:
                    continue
                for g, pb in enumerate(sb.polys):
                    if pb is None or not _is_wall(sb.labels[g]) or abs(sb.planes[g, 2]) > 1e-6:
                        continue
                    seg = face_intersection(sa, f, sb, g)
                    if seg is not None:
                        posts.extend(subtract_solids(seg[0], seg[1], rest))
    posts = [(p, q) if p[2] <= q[2] else (q, p) for p, q in posts]
    return (np.array(posts, dtype=np.float64).reshape(-1, 2, 3),
            np.array(lines, dtype=np.float64).reshape(-1, 2, 3))


# --------------------------------------------------------------------------- cleanup
def clean_wireframe(segs: list[tuple[np.ndarray, np.ndarray, str]], tol: float = 0.01):
    """Merge close vertices, drop duplicates, split T-junctions, merge collinear chains."""
    if not segs:
        return np.zeros((0, 3)), np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    pts = np.array([p for a, b, _ in segs for p in (a, b)])
    cls = np.array([EDGE_CLASSES[c] for _, _, c in segs], dtype=np.int64)
    # union-find clustering of endpoints within tol
    parent = np.arange(len(pts))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in sorted(cKDTree(pts).query_pairs(tol)):
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    roots = np.array([find(i) for i in range(len(pts))])
    uniq, inv = np.unique(roots, return_inverse=True)
    verts = pts[uniq]
    edges = inv.reshape(-1, 2)

    def dedupe(edges: np.ndarray, cls: np.ndarray):
        keep = edges[:, 0] != edges[:, 1]
        edges, cls = np.sort(edges[keep], axis=1), cls[keep]
        _, first = np.unique(edges, axis=0, return_index=True)
        first = np.sort(first)
        return edges[first], cls[first]

    edges, cls = dedupe(edges, cls)
    # split edges at vertices lying on them (T-junctions, overlapping collinear pieces)
    new_e, new_c = [], []
    for (i, j), c in zip(edges, cls):
        a, b = verts[i], verts[j]
        d = b - a
        ln2 = float(d @ d)
        t = (verts - a) @ d / ln2
        dist = np.linalg.norm(verts - a - t[:, None] * d, axis=1)
        on = np.nonzero((dist < tol) & (t * np.sqrt(ln2) > tol) & ((1 - t) * np.sqrt(ln2) > tol))[0]
        chain = [i, *on[np.argsort(t[on])].tolist(), j]
        for p, q in zip(chain[:-1], chain[1:]):
            new_e.append((p, q))
            new_c.append(c)
    edges, cls = dedupe(np.array(new_e, dtype=np.int64), np.array(new_c, dtype=np.int64))
    # merge degree-2 vertices between collinear edges of one class
    changed = True
    while changed:
        changed = False
        deg = np.bincount(edges.ravel(), minlength=len(verts))
        for v in np.nonzero(deg == 2)[0]:
            idx = np.nonzero((edges == v).any(axis=1))[0]
            if len(idx) != 2 or cls[idx[0]] != cls[idx[1]]:
                continue
            o1 = edges[idx[0]][edges[idx[0]] != v][0]
            o2 = edges[idx[1]][edges[idx[1]] != v][0]
            d1, d2 = verts[o1] - verts[v], verts[o2] - verts[v]
            cos = d1 @ d2 / (np.linalg.norm(d1) * np.linalg.norm(d2))
            if cos > -0.9999:
                continue
            edges = np.delete(edges, idx[1], axis=0)
            c = cls[idx[0]]
            cls = np.delete(cls, idx[1])
            edges[idx[0]] = sorted((o1, o2))
            cls[idx[0]] = c
            changed = True
            break
    edges, cls = dedupe(edges, cls)
    used = np.unique(edges)
    remap = -np.ones(len(verts), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[edges], cls


def vertex_kinds(verts: np.ndarray, edges: np.ndarray, cls: np.ndarray) -> np.ndarray:
    """apex / eave_end_point / flashing_end_point per wireframe vertex."""
    apex, eave_end, flash_end = (VERTEX_CLASSES.index(k) for k in
                                 ("apex", "eave_end_point", "flashing_end_point"))
    kinds = np.full(len(verts), apex, dtype=np.int64)
    eave_id = EDGE_CLASSES["eave"]
    flash_ids = (EDGE_CLASSES["flashing"], EDGE_CLASSES["step_flashing"])
    for v in range(len(verts)):
        inc = np.nonzero((edges == v).any(axis=1))[0]
        c = set(cls[inc].tolist())
        nb = edges[inc][edges[inc] != v]
        if eave_id in c:
            kinds[v] = eave_end
        elif c & set(flash_ids):
            kinds[v] = flash_end
        elif np.all(verts[nb, 2] > verts[v, 2] + 0.05):
            kinds[v] = eave_end      # a lowest roof corner without an eave edge
    return kinds


# --------------------------------------------------------------------------- surface
def _sliver(poly: np.ndarray) -> bool:
    """True for pieces thinner than about a millimetre."""
    d = np.diff(np.concatenate([poly, poly[:1]]), axis=0)
    perim = float(np.sqrt((d * d).sum(axis=1)).sum())
    return polygon_area(poly) < 5e-4 * perim


def _subtract_polygon(poly: np.ndarray, normal: np.ndarray, q: Solid) -> list[np.ndarray]:
    """Convex pieces of ``poly`` (a face with outward ``normal``) outside ``q``'s interior.

    A plane of ``q`` that coincides with the face and faces the other way (the two solids
    touch back to back) is ignored, so the contact area is removed; one that coincides and
    faces the same way means the face lies on ``q``'s surface and is kept whole.
    """
    a = q.active
    sv = poly @ a[:, :3].T + a[:, 3]                  # (m, K)
    smin, smax = sv.min(axis=0), sv.max(axis=0)
    cn = a[:, :3] @ normal
    cop = (np.abs(cn) > 1 - 1e-9) & (np.maximum(-smin, smax) < 1e-6)
    if np.any(cop & (cn > 0)) or np.any(~cop & (smin >= -_EPS_STRICT)):
        return [poly]
    pieces, rest = [], poly
    for row in a[~cop & (smax >= -_EPS_STRICT)]:
        n, d = row[:3], float(row[3])
        outside, _ = clip_polygon(rest, -n, -d - _EPS_STRICT)
        if outside is not None and not _sliver(outside):
            pieces.append(outside)
        rest, _ = clip_polygon(rest, n, d + _EPS_STRICT)
        if rest is None:
            break
    return pieces


def visible_surface(solids: list[Solid]):
    """Visible surface of the union of ``solids`` as convex polygons.

    Returns a list of ``(polygon, label, solid_index, plane_index)`` (no ground or internal
    faces; pieces of faces hidden inside other solids removed).
    """
    out = []
    for i, s in enumerate(solids):
        others = [o for j, o in enumerate(solids) if j != i and _ov(s.box6, o.box6)]
        for k, poly in enumerate(s.polys):
            if poly is None or s.labels[k] in ("ground",):
                continue
            pieces = [poly]
            box = s.pbox6[k]
            for q in others:
                if not _ov(box, q.box6):
                    continue
                nxt = []
                for pc in pieces:
                    nxt.extend(_subtract_polygon(pc, s.planes[k, :3], q))
                pieces = nxt
                if not pieces:
                    break
            out.extend((pc, s.labels[k], i, k) for pc in pieces)
    return out


def point_face_inside(points: np.ndarray, solid: Solid, face: int, margin: float) -> bool:
    """True if all points (on the plane of ``face``) lie inside that face by ``margin``.

    The ground is not a face boundary here: doors may stand on it.
    """
    keep = [j for j, lab in enumerate(solid.labels) if j != face and lab != "ground"]
    p = solid.planes[keep]
    return bool(np.all(points @ p[:, :3].T + p[:, 3] <= -margin))
