"""Procedural houses with exact HoHo-style roof wireframes, for synthetic training scenes.

``random_house(rng, cfg)`` samples a house: a main block with wings or lower parts
(footprints ``rect``, ``L``, ``T``, ``U``, ``multi``), a roof type (``gable``, ``hip``,
``halfhip`` (jerkinhead), ``gambrel``, ``shed``), optional gable dormers and a chimney,
windows, doors, garage doors and shutters. It returns a :class:`House`: a triangle mesh of
the visible surface with per-face part labels (keys of ``s23dr.colors.GESTALT``), the
ground-truth roof wireframe (vertices, edges, HoHo edge classes, vertex classes) and the
gestalt ``post`` and ``ground_line`` segments. ``house_stats`` and ``draw_house`` inspect one.

Geometry (see :mod:`s23dr.synth.roofs`): every block is one or two convex solids, the house
is their union, and the wireframe is computed exactly from the solids (own roof edges plus
solid/solid intersection lines, minus what lies inside another solid), so joints, valleys,
flashing and dormers are the true intersections and no hidden edge survives. Joints:

* ``L``/``T``/``U`` wings are perpendicular to the main block and share its eave line and
  pitch; a wing is at most as wide as the main, so its ridge is lower or equal and its
  valleys end on the main ridge or on a main roof plane. With ``lower_wing_prob`` a wing is
  a lower storey instead.
* Lower parts (``multi``, and extras on L/T/U): perpendicular side wings, extensions beyond
  a gable or hip end, enclosed lean-tos and open porches on columns; their roofs stay
  below the main wall top (extensions: below the gable outline) and meet the wall in
  ``step_flashing`` (sloped) or ``flashing`` (horizontal).
* Dormers: gable dormers on one plane of the main roof (flashing under the front wall,
  step flashing along the cheeks, valleys behind).

Edge classes: ``eave`` horizontal roof boundary at the low side; ``rake`` sloped roof
boundary (gable ends, dormer fronts, lean-to ends); ``ridge`` horizontal edge between
opposite slopes, and the high edge of a free-standing shed roof; ``hip`` sloped edge
between two planes of one part (hip and half-hip ends); ``transition_line`` the gambrel slope
change (``HouseConfig.gambrel_break_class``); ``valley`` roof/roof line between two parts;
``flashing`` / ``step_flashing`` horizontal / sloped roof-against-wall line. Vertex kinds:
``eave_end_point`` on an eave (or the lowest end of all its edges),
``flashing_end_point`` on flashing without eave, ``apex`` otherwise (ridge ends, gable and
hip tops, gambrel knuckles, valley tops). Chimneys are in the mesh, not in the wireframe
(they are placed clear of every wireframe edge).

Local frame: metres, z up, ground at z = 0, the main block centred at the origin with its
ridge along x.

Why one module of about 900 lines: it is the house grammar, the samplers of the main block,
wings, lower parts, lean-tos, dormers, openings and the chimney over one local frame, all
placing blocks against one another's solids; the generator's other stages (``roofs.py``: the
wireframe from the solids; ``render.py``; ``pointcloud.py``) each have their own module.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from s23dr.colors import EDGE_CLASS_NAMES, GESTALT, VERTEX_CLASSES
from s23dr.synth.roofs import (Block, Solid, block_solids, box_solid, clean_wireframe,
                               inside_any, point_face_inside, polygon_area,
                               posts_and_ground_lines, union_wireframe, vertex_kinds,
                               visible_surface)

logger = logging.getLogger(__name__)

#: Part labels of mesh faces (all keys of ``GESTALT``); ``House.face_part`` indexes this.
PARTS: tuple[str, ...] = (
    "roof", "horizontal_siding", "vertical_siding", "brick", "concrete", "other_wall",
    "window", "door", "garage", "shutter", "fascia", "soffit", "trim", "unknown",
)
assert all(p in GESTALT for p in PARTS)
_PART_ID = {p: i for i, p in enumerate(PARTS)}

FOOTPRINTS: tuple[str, ...] = ("rect", "L", "T", "U", "multi")
ROOFS: tuple[str, ...] = ("gable", "hip", "halfhip", "gambrel", "shed")
_DORMER_ROOFS = ("gable", "hip", "halfhip", "gambrel")
_OPENING_PARTS = ("window", "door", "garage", "shutter")


@dataclass(frozen=True)
class HouseConfig:
    """Ranges and probabilities of the generator (lengths in metres, angles in degrees)."""

    pitch_deg: tuple[float, float] = (15.0, 50.0)        # roof pitch (gambrel: upper slope)
    footprint_probs: tuple[tuple[str, float], ...] = (
        ("rect", 0.14), ("L", 0.26), ("T", 0.13), ("U", 0.13), ("multi", 0.34))
    roof_probs: tuple[tuple[str, float], ...] = (
        ("gable", 0.5), ("hip", 0.25), ("halfhip", 0.08), ("gambrel", 0.08), ("shed", 0.09))
    main_length: tuple[float, float] = (8.0, 16.0)        # along the main ridge
    main_width: tuple[float, float] = (6.0, 10.0)
    storey_height: tuple[float, float] = (2.5, 3.0)
    two_storey_prob: float = 0.6
    multi_two_storey_prob: float = 0.85
    wing_width_frac: tuple[float, float] = (0.55, 0.95)   # wing width / main width
    equal_wing_prob: float = 0.25                         # wing as wide as the main (equal ridges)
    wing_protrusion: tuple[float, float] = (2.5, 7.0)     # beyond the main wall
    lower_wing_prob: float = 0.3                          # an L/T/U wing is a lower storey
    n_attachments: tuple[int, int] = (1, 4)               # multi: lower parts
    attachment_probs: tuple[tuple[str, float], ...] = (
        ("lower", 0.3), ("ext", 0.25), ("leanto", 0.2), ("porch", 0.25))
    extra_parts_prob: float = 0.7                         # L/T/U: add 1-2 lower parts too
    overhang_prob: float = 0.7
    overhang: tuple[float, float] = (0.15, 0.5)
    fascia: tuple[float, float] = (0.12, 0.22)
    shed_pitch_deg: tuple[float, float] = (15.0, 25.0)
    gambrel_lower_deg: tuple[float, float] = (55.0, 70.0)
    gambrel_break_frac: tuple[float, float] = (0.25, 0.4)  # lower slope width / half span
    halfhip_pitch_deg: tuple[float, float] = (50.0, 65.0)
    halfhip_cut_frac: tuple[float, float] = (0.5, 0.75)   # gable wall height share below the hip
    dormer_prob: float = 0.55
    max_dormers: int = 4
    dormer_width: tuple[float, float] = (1.2, 2.4)
    dormer_pitch_deg: tuple[float, float] = (30.0, 50.0)
    chimney_prob: float = 0.3
    garage_prob: float = 0.35
    shutter_prob: float = 0.25
    attic_window_prob: float = 0.5
    wall_material_probs: tuple[tuple[str, float], ...] = (
        ("horizontal_siding", 0.45), ("vertical_siding", 0.12), ("brick", 0.28),
        ("concrete", 0.05), ("other_wall", 0.1))
    wing_material_change_prob: float = 0.3
    chimney_part: str = "other_wall"
    gambrel_break_class: str = "ridge"  # class of the gambrel slope change (the real 2026 barn labels it ridge)
    opening_offset: float = 0.02                 # windows/doors in front of the wall
    max_tries: int = 12


@dataclass(frozen=True, eq=False)
class House:
    """One procedural house (local frame: metres, z up, ground z = 0, centred near 0).

    ``faces`` are consistently oriented outwards; the mesh is the visible surface of the
    union of the house's solids (no interior faces, T-junctions between pieces are
    possible) plus opening quads (windows, doors, garage doors, shutters) that face out
    ``opening_offset`` in front of their wall. The bottom (z = 0) is open; porch columns and
    the chimney are part of the mesh. Every wireframe vertex and edge lies on the mesh.
    ``posts`` are the visible vertical wall corners (convex and concave) and porch columns;
    ``ground_lines`` the visible wall bases. ``solids`` are the convex solids as half-space
    arrays (K, 4), ``n.x + d <= 0`` inside, whose union is the house volume (for inside
    tests, e.g. culling sampled points).
    """

    vertices: np.ndarray        # (V, 3) float64
    faces: np.ndarray           # (F, 3) int64
    face_part: np.ndarray       # (F,) int64 index into PARTS
    wf_vertices: np.ndarray     # (N, 3) float64
    wf_edges: np.ndarray        # (M, 2) int64, i < j
    wf_classes: np.ndarray      # (M,) int64 ids of EDGE_CLASSES
    wf_vertex_kind: np.ndarray  # (N,) int64 index into VERTEX_CLASSES
    posts: np.ndarray           # (P, 2, 3) vertical wall corners, bottom first
    ground_lines: np.ndarray    # (G, 2, 3) wall bases on the ground
    kind: str                   # "<footprint>/<roof>[+dormer]"
    pitch_deg: float            # main roof pitch (gambrel: upper slope)
    roof_pitches_deg: np.ndarray  # pitches of all roof planes of all blocks (incl. dormers)
    solids: tuple[np.ndarray, ...]
    n_dormers: int = 0


# --------------------------------------------------------------------------- helpers
def _choice(rng: np.random.Generator, table: tuple[tuple[str, float], ...]) -> str:
    names = [n for n, _ in table]
    p = np.array([w for _, w in table], dtype=np.float64)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _u(rng: np.random.Generator, lohi: tuple[float, float]) -> float:
    return float(rng.uniform(*lohi))


def _within(rng_: tuple[float, float], lo: float, hi: float) -> tuple[float, float]:
    """``rng_`` narrowed to [lo, hi]; ``rng_`` itself when they do not overlap."""
    a, b = max(rng_[0], lo), min(rng_[1], hi)
    return (a, b) if a <= b else rng_


@lru_cache(maxsize=512)
def _cached_solids(b: Block) -> tuple[Solid, ...]:
    return tuple(block_solids(b))


def _solids(b: Block, index: int = -1) -> list[Solid]:
    """The solids of a block (cached: blocks are immutable)."""
    return [replace(s, block=index) for s in _cached_solids(b)]


def _wall_top(b: Block) -> float:
    """Height of the wall top (soffit) on the eave sides (the low side of a shed)."""
    return b.z_eave - (b.fascia if b.overhang > 0 else 0.0)


def _wall_top_at(main: Block, side: int) -> float:
    """Wall top of the main block's long wall on ``side`` (+1: +y, -1: -y)."""
    if main.roof != "shed":
        return _wall_top(main)
    t = np.tan(np.radians(main.pitch))
    hw = main.width / 2
    return _wall_top(main) + t * ((hw + main.half_span) if side > 0 else (main.half_span - hw))


def _roof_z(block_sols: list[Solid], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Roof height of a block (min over its roof planes) at world (x, y)."""
    z = np.full(np.shape(x), np.inf)
    for s in block_sols:
        for (nx, ny, nz, d), lab in zip(s.planes, s.labels):
            if lab == "roof":
                z = np.minimum(z, -(nx * x + ny * y + d) / nz)
    return z


def _roof_plane_index(block_sols: list[Solid], x: float, y: float) -> tuple[int, int]:
    """(solid, plane) of the roof plane that is lowest (the visible one) at world (x, y)."""
    best, arg = np.inf, (-1, -1)
    for i, s in enumerate(block_sols):
        for k, ((nx, ny, nz, d), lab) in enumerate(zip(s.planes, s.labels)):
            if lab == "roof":
                z = -(nx * x + ny * y + d) / nz
                if z < best - 1e-9:
                    best, arg = z, (i, k)
    return arg


def _x_room(main: Block, half_w: float, margin: float = 0.3) -> float:
    """Largest |x| of a perpendicular part's centre (``half_w`` wide with eaves) on ``main``."""
    return main.length / 2 - margin - half_w


def _plan_box(b: Block) -> np.ndarray:
    """World (x0, y0, x1, y1) of a block's footprint including its overhang."""
    hx, hy = b.length / 2 + b.overhang, b.width / 2 + b.overhang
    if b.rot % 2:
        hx, hy = hy, hx
    return np.array([b.center[0] - hx, b.center[1] - hy, b.center[0] + hx, b.center[1] + hy])


def _plan_overlap(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    return bool(a[0] < b[2] + gap and b[0] < a[2] + gap and a[1] < b[3] + gap and b[1] < a[3] + gap)


# --------------------------------------------------------------------------- sampling
def _sample_main(rng, cfg: HouseConfig, roof: str, footprint: str, steep: bool) -> Block:
    length, width = _u(rng, cfg.main_length), _u(rng, cfg.main_width)
    if roof == "shed":
        width = min(width, 8.0)
    if footprint in ("U", "T"):
        length = max(length, rng.uniform(12.0, 17.0))
    width = min(width, 0.9 * length)
    two = rng.random() < (cfg.multi_two_storey_prob if footprint == "multi" else cfg.two_storey_prob)
    z_top = (2 if two else 1) * _u(rng, cfg.storey_height) + rng.uniform(0.1, 0.4)
    o = _u(rng, cfg.overhang) if rng.random() < cfg.overhang_prob else 0.0
    f = _u(rng, cfg.fascia)
    lo, hi = cfg.pitch_deg
    if steep:
        lo = min(max(lo, 35.0), hi)
    pitch = float(rng.uniform(lo, hi))
    pitch2, frac = 60.0, 0.35
    if roof == "shed":
        pitch = _u(rng, _within(cfg.pitch_deg, *cfg.shed_pitch_deg))
    elif roof == "gambrel":
        pitch = _u(rng, _within(cfg.pitch_deg, -90.0, 32.0))
        pitch2, frac = _u(rng, cfg.gambrel_lower_deg), _u(rng, cfg.gambrel_break_frac)
    elif roof == "halfhip":
        pitch = _u(rng, _within((lo, hi), -90.0, 45.0))
        pitch2 = max(_u(rng, cfg.halfhip_pitch_deg), pitch + 10.0)
        frac = _u(rng, cfg.halfhip_cut_frac)
    return Block(center=(0.0, 0.0), rot=0, length=length, width=width,
                 z_eave=z_top + (f if o > 0 else 0.0), roof=roof, pitch=pitch, overhang=o,
                 fascia=f, material=_choice(rng, cfg.wall_material_probs), pitch2=pitch2,
                 frac=frac, role="main")


def _material(rng, cfg: HouseConfig, main: Block) -> str:
    if rng.random() < cfg.wing_material_change_prob:
        return _choice(rng, cfg.wall_material_probs)
    return main.material


def _cross_wing(rng, cfg: HouseConfig, main: Block, side: int, xw: float, ww: float,
                protrusion: float) -> Block:
    """A wing perpendicular to ``main`` sharing its eave line (its end hidden at y = 0)."""
    length = main.width / 2 + protrusion
    return Block(center=(xw, side * length / 2), rot=1 if side > 0 else 3, length=length,
                 width=ww, z_eave=main.z_eave, roof=main.roof, pitch=main.pitch,
                 cut=(True, False), overhang=main.overhang, fascia=main.fascia,
                 material=_material(rng, cfg, main), pitch2=main.pitch2, frac=main.frac,
                 role="wing")


def _lower_block(rng, cfg: HouseConfig, main: Block, span: float, role: str, side: int,
                 shed: bool = False, open_: bool = False) -> Block | None:
    """A one-storey part (``span`` wide) whose roof stays below the main wall top."""
    z_lim = _wall_top_at(main, side) - 0.3
    z_top = float(rng.uniform(2.3, 3.0))
    o = 0.0 if open_ else main.overhang
    f = main.fascia
    z_eave = z_top + (f if (o > 0 or open_) else 0.0)
    shed = shed or main.roof == "shed"
    roof = "shed" if shed else (main.roof if main.roof in ("gable", "hip") else "gable")
    k = 2.0 if shed else 1.0
    p_lo, p_hi = _within(cfg.pitch_deg, *cfg.shed_pitch_deg) if shed else cfg.pitch_deg
    top = np.degrees(np.arctan((z_lim - z_eave) / (k * (span / 2 + o)))) if z_lim > z_eave else 0.0
    if top < p_lo + 1.0:
        return None
    pitch = float(rng.uniform(p_lo, min(p_hi, top)))
    return Block(center=(0.0, 0.0), rot=0, length=1.0, width=span, z_eave=z_eave, roof=roof,
                 pitch=pitch, overhang=o, fascia=f, material=_material(rng, cfg, main),
                 role=role, open=open_)


def _side_lower(rng, cfg, main: Block, side: int, xw: float, ww: float,
                protrusion: float) -> Block | None:
    """A lower perpendicular wing whose roof meets the main wall (step flashing)."""
    b = _lower_block(rng, cfg, main, ww, "lower", side)
    if b is None:
        return None
    y_in = main.width / 2 - 0.6
    if b.roof == "hip":      # keep a visible ridge between the wall and the hip end
        protrusion = max(protrusion, ww / 2 + 0.8)
    length = protrusion + 0.6
    garage = bool(ww >= 3.2 and rng.random() < cfg.garage_prob)
    return replace(b, center=(xw, side * (y_in + length / 2)), rot=1 if side > 0 else 3,
                   length=length, cut=(True, False), garage=garage)


def _extension(rng, cfg, main: Block, end: int, main_sols: list[Solid]) -> Block | None:
    """A lower block continuing ``main`` beyond its end wall ``end`` (+1 / -1 along x)."""
    o = main.overhang
    room = main.width - 0.6 - 2 * o
    if room < 3.0:
        return None
    we = float(rng.uniform(3.0, max(3.0, min(room, 0.85 * main.width))))
    b = _lower_block(rng, cfg, main, we, "ext", -1)
    if b is None:
        return None
    cy = float(rng.uniform(-1, 1)) * (main.width / 2 - 0.3 - o - we / 2)
    x_in = main.length / 2 - 0.6
    length = float(rng.uniform(2.5, 6.0))
    if b.roof == "hip":
        length = max(length, we / 2 + 0.8)
    length += 0.6
    blk = replace(b, center=(end * (x_in + length / 2), cy), rot=0 if end > 0 else 2,
                  length=length, cut=(True, False),
                  garage=bool(we >= 3.2 and rng.random() < cfg.garage_prob))
    if main.roof in ("gable", "gambrel", "halfhip") and rng.random() < 0.5:
        # a taller roof, up to just under the main's end-wall outline (step flashing)
        ys = cy + np.linspace(-1, 1, 9) * blk.half_span
        limit = _roof_z(main_sols, np.full_like(ys, end * main.length / 2), ys) - 0.3
        tall = replace(blk, pitch=_u(rng, cfg.pitch_deg))
        for _ in range(4):
            top = _roof_z(_solids(tall), np.full_like(ys, end * (main.length / 2 + 0.01)), ys)
            if np.all(top < limit):
                return tall
            tall = replace(tall, pitch=max(cfg.pitch_deg[0], tall.pitch - 6.0))
    return blk


def _leanto(rng, cfg, main: Block, side: int, x0: float, x1: float, porch: bool) -> Block | None:
    """A shed roof along a long wall rising towards it (flashing); ``porch``: open, on columns."""
    depth = float(rng.uniform(1.8, 3.2)) + 0.5
    b = _lower_block(rng, cfg, main, depth, "porch" if porch else "leanto", side, shed=True,
                     open_=porch)
    if b is None:
        return None
    y_c = side * (main.width / 2 - 0.5 + depth / 2)
    return replace(b, center=((x0 + x1) / 2, y_c), rot=2 if side > 0 else 0, length=x1 - x0,
                   cut=(False, False))


def _wing_footprint(rng, cfg: HouseConfig, main: Block, footprint: str) -> list[Block]:
    """Wings of an L, T or U house (U: two wings on one side, 1 m or more apart)."""
    o = main.overhang
    side = 1 if (main.roof == "shed" or rng.random() < 0.5) else -1
    ends = {"L": [1 if rng.random() < 0.5 else -1], "T": [0], "U": [-1, 1]}[footprint]
    widths = [main.width if rng.random() < cfg.equal_wing_prob else
              _u(rng, cfg.wing_width_frac) * main.width for _ in ends]
    avail = main.length - 0.6 - 2 * len(ends) * o - (1.0 if footprint == "U" else 0.2)
    if sum(widths) > avail:
        widths = [w * avail / sum(widths) for w in widths]
    if min(widths) < 3.0:
        return []
    slack = (avail - sum(widths)) / len(ends)
    protrusion = _u(rng, cfg.wing_protrusion)
    wings: list[Block] = []
    for e, ww in zip(ends, widths):
        xmax = max(_x_room(main, ww / 2 + o), 0.0)
        if e == 0:
            xw = float(rng.uniform(-0.3, 0.3)) * xmax
        else:
            xw = e * (xmax - float(rng.uniform(0.0, min(0.8, max(slack, 0.0)))))
        prot = protrusion * (float(rng.uniform(0.8, 1.2)) if footprint == "U" else 1.0)
        wing = None
        if rng.random() < cfg.lower_wing_prob or main.roof == "shed":
            wing = _side_lower(rng, cfg, main, side, xw, min(ww, 0.8 * main.width), prot)
        if wing is None and main.roof != "shed":
            wing = _cross_wing(rng, cfg, main, side, xw, ww, prot)
        if wing is not None:
            wings.append(wing)
    return wings


def _attachments(rng, cfg: HouseConfig, main: Block, main_sols: list[Solid],
                 existing: list[Block], n: int) -> list[Block]:
    """Up to ``n`` lower parts: side wings, end extensions, lean-tos, open porches."""
    out: list[Block] = []
    o = main.overhang
    for _ in range(4 * n):
        if len(out) >= n:
            break
        kind = _choice(rng, cfg.attachment_probs)
        side = 1 if rng.random() < 0.5 else -1
        blk = None
        if kind == "ext":
            blk = _extension(rng, cfg, main, side, main_sols)
        elif kind == "lower":
            ww = float(rng.uniform(3.0, max(3.0, min(7.0, 0.9 * main.width))))
            xmax = _x_room(main, ww / 2 + o)
            if xmax > 0:
                blk = _side_lower(rng, cfg, main, side, float(rng.uniform(-xmax, xmax)), ww,
                                  _u(rng, cfg.wing_protrusion))
        else:
            span = main.length - 2 * (0.3 + 2 * o)
            if span > 3.0:
                ln = float(rng.uniform(3.0, min(span, 10.0)))
                x0 = float(rng.uniform(-span / 2, span / 2 - ln))
                blk = _leanto(rng, cfg, main, side, x0, x0 + ln, porch=kind == "porch")
        if blk is None:
            continue
        box = _plan_box(blk)
        if any(_plan_overlap(box, _plan_box(b), 0.6) for b in existing + out):
            continue
        out.append(blk)
    return out


def _dormers(rng, cfg: HouseConfig, main: Block, main_sols: list[Solid],
             others: list[Block]) -> list[Block]:
    """Gable dormers on the long roof planes of ``main``."""
    if main.roof not in _DORMER_ROOFS:
        return []
    hl, hw, o = main.length / 2, main.width / 2, main.overhang
    ridge = main.z_eave + main.roof_rise()
    sides = [1, -1] if rng.random() < 0.35 else [1 if rng.random() < 0.5 else -1]
    n_total = int(rng.integers(1, cfg.max_dormers + 1))
    out: list[Block] = []
    wd = _u(rng, cfg.dormer_width)
    p_lo, p_hi = _within(cfg.pitch_deg, *cfg.dormer_pitch_deg)
    pitch = float(rng.uniform(p_lo, p_hi))
    wall_h = float(rng.uniform(1.0, 1.5))
    setback = float(rng.uniform(0.2, 1.0))
    for side in sides:
        n = max(1, n_total // len(sides))
        blocked = [(_plan_box(b)[0] - 0.8, _plan_box(b)[2] + 0.8) for b in others
                   if b.role == "wing" and np.sign(b.center[1]) == side]
        x_lo, x_hi = -hl + 0.8, hl - 0.8
        if main.roof in ("hip", "halfhip"):
            inset = main.half_span if main.roof == "hip" else 0.5 * main.half_span
            x_lo, x_hi = -hl - o + inset + 0.3, hl + o - inset - 0.3
        span = x_hi - x_lo
        n = min(n, int((span + 0.8) // (wd + 0.8)))
        if n <= 0:
            continue
        for xd in x_lo + (np.arange(n) + 0.5) * span / n:
            if any(a < xd + wd / 2 and xd - wd / 2 < b for a, b in blocked):
                continue
            yf = side * (hw - setback)
            z_f = float(_roof_z(main_sols, np.array([xd - wd / 2, xd + wd / 2]),
                                np.full(2, yf)).min())
            room = ridge - 0.35 - z_f              # height available for wall + dormer gable
            p = pitch
            h = min(wall_h, room - np.tan(np.radians(p)) * wd / 2)
            if h < 0.8:
                p = p_lo
                h = min(wall_h, room - np.tan(np.radians(p)) * wd / 2)
            if h < 0.8:
                continue
            z_de = z_f + h
            z_dr = z_de + np.tan(np.radians(p)) * wd / 2
            ys = yf - side * np.linspace(0.0, main.width, 400)
            hit = np.nonzero(_roof_z(main_sols, np.full_like(ys, xd), ys) >= z_dr + 0.05)[0]
            if len(hit) == 0:
                continue
            # the visible part must sit on one roof plane of the main (no hip / break crossing)
            yv = np.linspace(yf, ys[hit[0]], 5)
            px = np.repeat([xd - wd / 2, xd, xd + wd / 2], 5)
            py = np.tile(yv, 3)
            if len({_roof_plane_index(main_sols, x, y) for x, y in zip(px, py)}) > 1:
                continue
            y_back = float(ys[hit[0]] - side * 0.3)
            z_base = max(_wall_top(main) + 0.05, z_f - 1.0) if o > 0 else z_f - 1.0
            d = Block(center=(float(xd), (yf + y_back) / 2), rot=1 if side > 0 else 3,
                      length=abs(yf - y_back), width=wd, z_eave=z_de, roof="gable", pitch=p,
                      cut=(True, False), material=main.material, z_base=z_base, role="dormer")
            # the hidden faces (back, bottom) must be under the main roof
            sol = _solids(d)[0]
            pts = np.concatenate([sol.polys[k] for k in sol.hide if sol.polys[k] is not None])
            zr = _roof_z(main_sols, pts[:, 0], pts[:, 1])
            if np.any(pts[:, 2] > zr - 0.02) or np.any(np.abs(pts[:, 1]) > hw + o - 0.05):
                continue
            out.append(d)
    return out[: cfg.max_dormers]


# --------------------------------------------------------------------------- openings
class _Openings:
    """Collects opening quads on wall faces, checking visibility and overlaps."""

    def __init__(self, solids: list[Solid], offset: float):
        self.solids, self.offset = solids, offset
        self.quads: list[tuple[np.ndarray, str]] = []
        self.used: dict[tuple[int, int], list[tuple[float, float, float, float]]] = {}
        self._frames: dict[tuple[int, int], tuple] = {}
        g = np.linspace(0.0, 1.0, 3)
        self._grid = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)

    def frame(self, si: int, k: int) -> tuple:
        """(normal, horizontal axis, base point, u range, solids near the face) of a face."""
        key = (si, k)
        if key not in self._frames:
            s = self.solids[si]
            n = s.planes[k, :3]
            u = np.array([-n[1], n[0], 0.0])
            poly = s.polys[k]
            us = poly @ u
            base = -s.planes[k, 3] * n
            base = base - (base @ u) * u
            base[2] = 0.0
            lo, hi = poly.min(axis=0) - 0.1, poly.max(axis=0) + 0.1
            near = [o for j, o in enumerate(self.solids) if j != si
                    and np.all(o.bbox[0] <= hi) and np.all(lo <= o.bbox[1])]
            self._frames[key] = (n, u, base, float(us.min()), float(us.max()), near)
        return self._frames[key]

    def add(self, si: int, k: int, u0: float, z0: float, w: float, h: float, part: str,
            margin: float = 0.1) -> bool:
        """Add a ``w`` x ``h`` quad at (u0, z0) of face ``k`` of solid ``si`` if it fits."""
        box = (u0 - margin, u0 + w + margin, z0 - margin, z0 + h + margin)
        for b in self.used.get((si, k), []):
            if box[0] < b[1] and b[0] < box[1] and box[2] < b[3] and b[2] < box[3]:
                return False
        n, u, base, _, _, near = self.frame(si, k)
        uz = self._grid * (w, h) + (u0, z0)
        pts = base + uz[:, :1] * u
        pts[:, 2] += uz[:, 1]
        if not point_face_inside(pts, self.solids[si], k, margin):
            return False
        if near and inside_any(pts, near, -0.05).any():
            return False
        corners = np.array([[u0, z0], [u0 + w, z0], [u0 + w, z0 + h], [u0, z0 + h]])
        quad = base + corners[:, :1] * u + self.offset * n
        quad[:, 2] += corners[:, 1]
        self.quads.append((quad, part))
        self.used.setdefault((si, k), []).append((u0, u0 + w, z0, z0 + h))
        return True


def _place_openings(rng, cfg: HouseConfig, blocks: list[Block], solids: list[Solid]) -> list:
    """Windows, doors, garage doors and shutters on the visible walls."""
    op = _Openings(solids, cfg.opening_offset)
    win_w, win_h = float(rng.uniform(0.8, 1.4)), float(rng.uniform(1.0, 1.5))
    spacing = float(rng.uniform(2.2, 3.5))
    shutters = rng.random() < cfg.shutter_prob
    main_door = False
    for si, s in enumerate(solids):
        if s.block < 0:
            continue
        b = blocks[s.block]
        if s.part == "dormer":
            k = 1                               # the front wall (local +x end)
            _, _, _, ua, ub, _ = op.frame(si, k)
            w = min(b.width - 0.5, 1.2)
            for h in (1.1, 0.9, 0.7, 0.5):
                if op.add(si, k, (ua + ub - w) / 2, b.z_eave - 0.15 - h, w, h, "window", 0.05):
                    break
            continue
        if s.part not in ("walls", "single"):
            if s.part == "roof" and b.role == "main" and rng.random() < cfg.attic_window_prob:
                for k in (0, 1):                # gable end faces of the roof slab
                    if s.labels[k] in ("fascia",) or k in s.hide:
                        continue
                    _, _, _, ua, ub, _ = op.frame(si, k)
                    op.add(si, k, (ua + ub) / 2 - 0.35, b.z_eave + 0.3, 0.7, 0.8, "window")
            continue
        z_top = _wall_top(b)
        n_st = max(1, int(z_top / 2.4))
        st_h = z_top / n_st
        faces = [k for k in range(4) if k not in s.hide]
        # garage door on the outer end of a garage part, or on the main front
        if b.garage and 1 in faces:
            _, _, _, ua, ub, _ = op.frame(si, 1)
            gw = min((ub - ua) - 0.8, float(rng.choice([2.6, 4.8])))
            if gw > 2.2:
                op.add(si, 1, (ua + ub - gw) / 2, 0.0, gw, float(rng.uniform(2.0, 2.3)), "garage",
                       0.05)
        if b.role == "main":
            order = [2, 3] if rng.random() < 0.5 else [3, 2]
            for k in order:
                _, _, _, ua, ub, _ = op.frame(si, k)
                for uc in rng.uniform(ua + 1.0, max(ua + 1.0, ub - 2.0), size=8):
                    if op.add(si, k, float(uc), 0.0, float(rng.uniform(0.9, 1.1)),
                              float(rng.uniform(2.0, 2.2)), "door", 0.05):
                        main_door = True
                        break
                if main_door:
                    break
            if not any(bb.garage for bb in blocks) and rng.random() < 0.5 * cfg.garage_prob:
                k = order[-1]
                _, _, _, ua, ub, _ = op.frame(si, k)
                op.add(si, k, float(rng.uniform(ua + 0.5, max(ua + 0.6, ub - 3.5))), 0.0, 2.6,
                       2.2, "garage", 0.05)
        for k in faces:
            _, _, _, ua, ub, _ = op.frame(si, k)
            ncol = int((ub - ua - 1.4) // spacing) + 1
            if ub - ua < win_w + 1.0:
                continue
            us = (ua + ub) / 2 + (np.arange(ncol) - (ncol - 1) / 2) * spacing - win_w / 2
            for st in range(n_st):
                z0 = st * st_h + (0.9 if st == 0 else 0.8)
                h = min(win_h, st_h - (z0 - st * st_h) - 0.3)
                if h < 0.6:
                    continue
                for u0 in us:
                    if rng.random() < 0.15:
                        continue
                    if op.add(si, k, float(u0), z0, win_w, h, "window") and shutters:
                        sw = 0.4 * win_w
                        op.add(si, k, float(u0) - sw - 0.04, z0, sw, h, "shutter", 0.0)
                        op.add(si, k, float(u0) + win_w + 0.04, z0, sw, h, "shutter", 0.0)
    return op.quads


# --------------------------------------------------------------------------- chimney
def _chimney(rng, main_sols: list[Solid], main: Block, wf_v: np.ndarray, wf_e: np.ndarray,
             part: str) -> Solid | None:
    """A box through the main roof, clear of every wireframe edge (in plan)."""
    hl, hw = main.length / 2, main.width / 2
    for _ in range(6):
        cw, cd = float(rng.uniform(0.5, 0.9)), float(rng.uniform(0.5, 1.0))
        xc = float(rng.uniform(-hl + 0.8 + cw, hl - 0.8 - cw))
        yc = float(rng.uniform(-hw + 0.8 + cd, hw - 0.8 - cd))
        lo, hi = np.array([xc - cw / 2, yc - cd / 2]), np.array([xc + cw / 2, yc + cd / 2])
        # distance in plan from the box to every edge: sample the edges
        t = np.linspace(0, 1, 25)[:, None, None]
        pts = wf_v[wf_e[:, 0], :2][None] * (1 - t) + wf_v[wf_e[:, 1], :2][None] * t
        if np.any(np.all((pts > lo - 0.35) & (pts < hi + 0.35), axis=-1)):
            continue
        cx = np.array([lo[0], hi[0], hi[0], lo[0]])
        cy = np.array([lo[1], lo[1], hi[1], hi[1]])
        zr = _roof_z(main_sols, cx, cy)
        top = float(zr.max()) + float(rng.uniform(0.7, 1.3))
        return box_solid([lo[0], lo[1], float(zr.min()) - 0.5], [hi[0], hi[1], top], part,
                         wire=False, part="chimney")
    return None


# --------------------------------------------------------------------------- assembly
def _triangulate(polys: list[tuple[np.ndarray, str]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    verts, faces, parts = [], [], []
    base = 0
    for poly, lab in polys:
        m = len(poly)
        verts.append(poly)
        idx = np.arange(1, m - 1)
        faces.append(np.column_stack([np.zeros(m - 2, np.int64), idx, idx + 1]) + base)
        parts.append(np.full(m - 2, _PART_ID.get(lab, _PART_ID["unknown"]), dtype=np.int64))
        base += m
    v = np.concatenate(verts)
    f = np.concatenate(faces)
    key = np.round(v / 1e-6).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    v, f = v[first], inv.reshape(-1)[f]
    p = np.concatenate(parts)
    t = v[f]
    cr = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    good = np.einsum("ij,ij->i", cr, cr) > 1e-14          # drop slivers (area < ~5e-8 m^2)
    f, p = f[good], p[good]
    used = np.unique(f)
    remap = np.zeros(len(v), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return v[used], remap[f], p


def _porch_columns(b: Block) -> tuple[list[Solid], list[np.ndarray]]:
    """Columns under the outer eave of an open porch: solids and post segments."""
    hl, hw = b.length / 2, b.width / 2
    t = np.tan(np.radians(b.pitch))
    top = b.z_eave - b.fascia + t * 0.2
    n = max(2, int(np.ceil(b.length / 3.0)) + 1)
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][b.rot % 4]
    sols, posts = [], []
    for xl in np.linspace(-hl + 0.15, hl - 0.15, n):
        yl = -hw + 0.15
        x, y = b.center[0] + c * xl - s * yl, b.center[1] + s * xl + c * yl
        sols.append(box_solid([x - 0.08, y - 0.08, 0.0], [x + 0.08, y + 0.08, top + 0.02],
                              "trim", hide_bottom=False, wire=False, part="column"))
        posts.append(np.array([[x, y, 0.0], [x, y, top]]))
    return sols, posts


def _build(rng, cfg: HouseConfig, blocks: list[Block], kind: str,
           chimney: bool) -> House | None:
    """Solids -> wireframe, surface, openings; None if the configuration is not supported."""
    solids: list[Solid] = []
    for i, b in enumerate(blocks):
        solids.extend(_solids(b, i))
    segs, junk = union_wireframe(solids, cfg.gambrel_break_class)
    if junk > 0.02:
        logger.debug("reject %s: roof meets fascia/soffit (%.2f m)", kind, junk)
        return None
    wf_v, wf_e, wf_c = clean_wireframe(segs)
    if len(wf_e) < 4:
        return None
    extra_posts: list[np.ndarray] = []
    for b in blocks:
        if b.open:
            cols, pp = _porch_columns(b)
            solids.extend(cols)
            extra_posts.extend(pp)
    if chimney:
        main_sols = [s for s in solids if s.block == 0]
        ch = _chimney(rng, main_sols, blocks[0], wf_v, wf_e, cfg.chimney_part)
        if ch is not None:
            solids.append(ch)
    surface = visible_surface(solids)
    polys = []
    for poly, lab, si, k in surface:
        if k in solids[si].hide:
            if polygon_area(poly) > 1e-3:
                logger.debug("reject %s: a hidden joint face is visible", kind)
                return None
            continue
        if lab != "internal":
            polys.append((poly, lab))
    polys.extend(_place_openings(rng, cfg, blocks, solids))
    v, f, p = _triangulate(polys)
    posts, ground = posts_and_ground_lines(solids)
    if extra_posts:
        posts = np.concatenate([posts, np.array(extra_posts)])
    pitches = np.unique(np.round([q for b in blocks for q in b.pitches()], 6))
    return House(vertices=v, faces=f, face_part=p, wf_vertices=wf_v, wf_edges=wf_e,
                 wf_classes=wf_c, wf_vertex_kind=vertex_kinds(wf_v, wf_e, wf_c),
                 posts=posts, ground_lines=ground, kind=kind, pitch_deg=blocks[0].pitch,
                 roof_pitches_deg=pitches, solids=tuple(s.planes.copy() for s in solids),
                 n_dormers=sum(b.role == "dormer" for b in blocks))


def _sample_blocks(rng, cfg: HouseConfig, fp: str, rf: str, want_d: bool) -> list[Block] | None:
    """Main block, wings / lower parts and dormers of one house (None: try again)."""
    steep = want_d and rf in ("gable", "hip", "halfhip")
    main = _sample_main(rng, cfg, rf, fp, steep)
    main_sols = _solids(main, 0)
    blocks = [main]
    if fp in ("L", "T", "U"):
        wings = _wing_footprint(rng, cfg, main, fp)
        if len(wings) < (2 if fp == "U" else 1):
            return None
        blocks += wings
        if rng.random() < cfg.extra_parts_prob:
            blocks += _attachments(rng, cfg, main, main_sols, blocks[1:], int(rng.integers(1, 3)))
    elif fp == "multi":
        n = int(rng.integers(cfg.n_attachments[0], cfg.n_attachments[1] + 1))
        att = _attachments(rng, cfg, main, main_sols, [], n)
        if not att:
            return None
        blocks += att
    elif rf == "shed":
        # a bare mono-pitch box has 4 roof corners only: give it a lean-to / porch
        span = main.length - 2 * (0.3 + 2 * main.overhang)
        ln = span * float(rng.uniform(0.6, 1.0))
        x0 = float(rng.uniform(-span / 2, span / 2 - ln))
        b = _leanto(rng, cfg, main, 1, x0, x0 + ln, porch=bool(rng.random() < 0.5))
        if b is None:
            return None
        blocks.append(b)
    if want_d:
        blocks += _dormers(rng, cfg, main, main_sols, blocks[1:])
    return blocks


def random_house(rng: np.random.Generator, cfg: HouseConfig = HouseConfig(),
                 footprint: str | None = None, roof: str | None = None,
                 dormers: bool | None = None) -> House:
    """Sample one house; ``footprint`` / ``roof`` / ``dormers`` force that choice.

    ``footprint`` is one of :data:`FOOTPRINTS`, ``roof`` one of :data:`ROOFS`; dormers are
    only put on gable, hip, half-hip and gambrel main roofs (``dormers=True`` makes them
    likely, not certain: each dormer must fit under the ridge). Deterministic given ``rng``.
    """
    if footprint is not None and footprint not in FOOTPRINTS:
        raise ValueError(f"unknown footprint {footprint!r}")
    if roof is not None and roof not in ROOFS:
        raise ValueError(f"unknown roof {roof!r}")
    fp = footprint or _choice(rng, cfg.footprint_probs)
    rf = roof or _choice(rng, cfg.roof_probs)
    for attempt in range(cfg.max_tries):
        if attempt == cfg.max_tries // 2:     # this type seems hard to fit: draw another
            fp = footprint or _choice(rng, cfg.footprint_probs)
            rf = roof or _choice(rng, cfg.roof_probs)
        want_d = dormers if dormers is not None else bool(rng.random() < cfg.dormer_prob)
        blocks = _sample_blocks(rng, cfg, fp, rf, want_d)
        if blocks is None:
            continue
        n_d = sum(b.role == "dormer" for b in blocks)
        kind = f"{fp}/{rf}" + ("+dormer" if n_d else "")
        house = _build(rng, cfg, blocks, kind, bool(rng.random() < cfg.chimney_prob))
        if house is not None:
            return house
        logger.debug("attempt %d for %s failed", attempt, kind)
    logger.warning("falling back to a plain gable house")
    main = _sample_main(rng, cfg, "gable", "rect", False)
    house = _build(rng, cfg, [main], "rect/gable", False)
    assert house is not None
    return house


# --------------------------------------------------------------------------- inspection
def house_stats(h: House) -> dict:
    """Counts and sizes of a house: wireframe vertices/edges, class mix, extent, mesh size."""
    ln = np.linalg.norm(h.wf_vertices[h.wf_edges[:, 0]] - h.wf_vertices[h.wf_edges[:, 1]], axis=1)
    cls = {EDGE_CLASS_NAMES[c]: int(n) for c, n in zip(*np.unique(h.wf_classes, return_counts=True))}
    vk = {VERTEX_CLASSES[c]: int(n) for c, n in zip(*np.unique(h.wf_vertex_kind, return_counts=True))}
    parts = {PARTS[c]: int(n) for c, n in zip(*np.unique(h.face_part, return_counts=True))}
    return {
        "kind": h.kind,
        "n_vertices": int(len(h.wf_vertices)),
        "n_edges": int(len(h.wf_edges)),
        "edge_classes": cls,
        "vertex_kinds": vk,
        "extent": (h.wf_vertices.max(axis=0) - h.wf_vertices.min(axis=0)).round(3).tolist(),
        "mesh_extent": (h.vertices.max(axis=0) - h.vertices.min(axis=0)).round(3).tolist(),
        "edge_length": {"min": float(ln.min()), "median": float(np.median(ln)),
                        "max": float(ln.max())},
        "n_faces": int(len(h.faces)),
        "face_parts": parts,
        "n_posts": int(len(h.posts)),
        "n_ground_lines": int(len(h.ground_lines)),
        "n_dormers": h.n_dormers,
    }


_DEBUG_EDGE_COLOURS = {
    "eave": "tab:green", "rake": "tab:olive", "ridge": "tab:red", "hip": "tab:purple",
    "valley": "tab:blue", "flashing": "tab:orange", "step_flashing": "tab:brown",
    "transition_line": "black", "cornice_return": "tab:pink", "cornice_strip": "tab:pink",
}


def draw_house(h: House, path: str,
               views: tuple[tuple[float, float], ...] = ((25, -60), (35, 120))) -> None:
    """Save a debug figure: 3D views (mesh light by part, wireframe by class) and a plan."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    fig = plt.figure(figsize=(5.5 * (len(views) + 1), 5.5))
    tri = h.vertices[h.faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
    shade = 0.75 + 0.25 * (nrm @ np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]))
    cols = np.array([GESTALT[PARTS[p]] for p in h.face_part], dtype=np.float64) / 255.0
    cols = np.clip((0.45 * cols + 0.55) * shade[:, None], 0, 1)
    lo, hi = h.vertices.min(axis=0), h.vertices.max(axis=0)
    ctr, rad = (lo + hi) / 2, (hi - lo).max() / 2
    kc = ["tab:red", "magenta", "indigo"]
    for i, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views) + 1, i + 1, projection="3d")
        ax.add_collection3d(Poly3DCollection(tri, facecolors=cols, edgecolors="none", alpha=0.5))
        for c in np.unique(h.wf_classes):
            name = EDGE_CLASS_NAMES[c]
            e = h.wf_edges[h.wf_classes == c]
            ax.add_collection3d(Line3DCollection(h.wf_vertices[e], colors=_DEBUG_EDGE_COLOURS[name],
                                                 linewidths=2.2, label=f"{name} ({len(e)})"))
        ax.scatter(*h.wf_vertices.T, c=[kc[k] for k in h.wf_vertex_kind], s=14, depthshade=False)
        if len(h.posts):
            ax.add_collection3d(Line3DCollection(h.posts, colors="violet", linewidths=1.0))
        if len(h.ground_lines):
            ax.add_collection3d(Line3DCollection(h.ground_lines, colors="yellowgreen", linewidths=1.0))
        ax.set_xlim(ctr[0] - rad, ctr[0] + rad)
        ax.set_ylim(ctr[1] - rad, ctr[1] + rad)
        ax.set_zlim(0, 2 * rad)
        ax.view_init(elev=elev, azim=azim)
        ax.set_box_aspect((1, 1, 1))
        if i == 0:
            ax.legend(loc="upper left", fontsize=7)
            ax.set_title(f"{h.kind}: {len(h.wf_vertices)} v / {len(h.wf_edges)} e", fontsize=9)
    ax = fig.add_subplot(1, len(views) + 1, len(views) + 1)
    for g in h.ground_lines:
        ax.plot(g[:, 0], g[:, 1], color="0.7", lw=1)
    for (i, j), c in zip(h.wf_edges, h.wf_classes):
        p = h.wf_vertices[[i, j]]
        ax.plot(p[:, 0], p[:, 1], color=_DEBUG_EDGE_COLOURS[EDGE_CLASS_NAMES[c]], lw=1.8)
    ax.scatter(h.wf_vertices[:, 0], h.wf_vertices[:, 1], c=[kc[k] for k in h.wf_vertex_kind], s=10,
               zorder=3)
    ax.set_aspect("equal")
    ax.set_title("plan (grey: ground lines)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
