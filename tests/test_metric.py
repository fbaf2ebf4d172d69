"""Tests of ``s23dr.metric`` against the official ``hoho2025.metric_helper.hss`` (the oracle).

Generated cases (fixed seeds) cover typical roof scenes, random scenes, empty sides,
duplicate vertices and edges, zero-length edges, out-of-range and negative indices, disjoint
scenes, collinear overlapping edges, axis-aligned edges, identical scenes, scenes with 60+
edges, float32-coarse scenes (tiny edges, far coordinates), realistic predictions against
exact (synthetic-like) ground truth and small joints whose prisms touch cap to cap, and
136 noise-free cases with touching caps or repeated edges where, on the manifold3d releases
that ``auto`` trusts there, the exact engine alone must match the official.
``tests/data/metric_regression.npz`` holds baseline predictions on synthetic validation scenes
where the exact engine alone missed the official (with manifold3d 3.5.5) by up to 1.2e-4.
Known values are checked by hand without the oracle.
"""
from __future__ import annotations

import functools
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from s23dr.metric import (
    HSSResult,
    _coplanar_replay,
    _edge_endpoints,
    _has_duplicate_prisms,
    _prisms,
    _touching_caps,
    aggregate,
    corner_f1,
    edge_iou,
    hss,
    score_scenes,
)

TOL = 1e-4

Case = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # pred_v, pred_e, gt_v, gt_e


# ----------------------------------------------------------------------------- generators


def _roof_block(rng: np.random.Generator, box: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """One gable or hip roof: 4 eave corners and a 2-vertex ridge, 9 edges."""
    w, d = rng.uniform(4, 12), rng.uniform(4, 9)
    x0, z0 = rng.uniform(0, box - w), rng.uniform(0, box - d)
    he = rng.uniform(2.5, 6.0)
    hr = he + rng.uniform(1.5, 4.0)
    inset = min(w, d) / 2 if rng.random() < 0.5 else 0.0
    v = np.array(
        [[x0, he, z0], [x0 + w, he, z0], [x0 + w, he, z0 + d], [x0, he, z0 + d],
         [x0 + inset, hr, z0 + d / 2], [x0 + w - inset, hr, z0 + d / 2]]
    )
    if rng.random() < 0.5:  # rotate 90 degrees in plan about the block centre
        c = v[:, [0, 2]].mean(axis=0)
        v[:, [0, 2]] = (v[:, [2, 0]] - c[::-1]) * [1, -1] + c
    e = np.array([(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (0, 4), (3, 4), (1, 5), (2, 5)])
    return v, e


def roof_scene(rng: np.random.Generator, n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    """A roof-like wireframe of ``n_blocks`` (possibly intersecting) blocks in a 20 m box."""
    vs, es = [], []
    for _ in range(n_blocks):
        v, e = _roof_block(rng)
        es.append(e + sum(len(x) for x in vs))
        vs.append(v)
    v = np.concatenate(vs)
    return v + rng.normal(0, 0.02, v.shape), np.concatenate(es)


def predict(
    rng: np.random.Generator, v: np.ndarray, e: np.ndarray, noise: float = 0.25
) -> tuple[np.ndarray, np.ndarray]:
    """A plausible prediction: noisy vertices, dropped edges, a few spurious edges."""
    pv = v + rng.normal(0, noise, v.shape)
    pe = e[rng.random(len(e)) > 0.15]
    extra = rng.integers(0, len(v), size=(int(rng.integers(0, 6)), 2))
    return pv, np.concatenate([pe, extra]).reshape(-1, 2)


def random_scene(rng: np.random.Generator, nv: int, ne: int, box: float = 6.0) -> tuple[np.ndarray, np.ndarray]:
    v = rng.uniform(0, box, size=(nv, 3))
    return v, rng.integers(0, nv, size=(ne, 2))


def _cases_roof(rng: np.random.Generator) -> list[Case]:
    out = []
    for i in range(14):
        gv, ge = roof_scene(rng, 3 + i % 4)
        pv, pe = predict(rng, gv, ge, noise=rng.uniform(0.05, 0.4))
        out.append((pv, pe, gv, ge))
    return out


def _cases_large(rng: np.random.Generator) -> list[Case]:
    out = []
    for _ in range(3):
        gv, ge = roof_scene(rng, 7)  # 63 edges
        pv, pe = predict(rng, gv, ge)
        out.append((pv, np.concatenate([pe, rng.integers(0, len(gv), (8, 2))]), gv, ge))
    gv, ge = random_scene(rng, 40, 64, box=15.0)
    out.append((gv + rng.normal(0, 0.3, gv.shape), ge, gv, ge))
    return out


def _cases_random(rng: np.random.Generator) -> list[Case]:
    out = []
    for i in range(84):
        nv, ne = int(rng.integers(2, 12)), int(rng.integers(1, 12))
        gv, ge = random_scene(rng, nv, ne, box=rng.uniform(2, 8))
        if i % 3 == 0:  # a noisy copy
            pv, pe = gv + rng.normal(0, 0.3, gv.shape), ge.copy()
        else:
            pv, pe = random_scene(rng, int(rng.integers(2, 12)), int(rng.integers(1, 12)), box=rng.uniform(2, 8))
        out.append((pv, pe, gv, ge))
    return out


def _cases_empty(rng: np.random.Generator) -> list[Case]:
    gv, ge = roof_scene(rng, 2)
    pv, pe = predict(rng, gv, ge)
    z3, z2 = np.zeros((0, 3)), np.zeros((0, 2), dtype=int)
    origin = (np.zeros((2, 3)), np.array([[0, 1]]))  # the official "empty solution"
    return [
        (z3, z2, gv, ge), (pv, pe, z3, z2), (z3, z2, z3, z2), (pv, z2, gv, ge), (pv, pe, gv, z2),
        (z3, pe, gv, ge), (pv, pe, z3, ge), (*origin, gv, ge), (gv, ge, *origin), (*origin, *origin),
        (pv, np.array([[0, 0], [1, 1]]), gv, ge),  # only zero-length edges
        (pv, np.array([[len(pv), 0], [0, len(pv) + 3]]), gv, ge),  # only out-of-range edges
        (pv[:1], pe[:0], gv, ge), (pv[:1], np.array([[0, 0]]), gv[:1], np.array([[0, 0]])),
    ]


def _cases_duplicates(rng: np.random.Generator) -> list[Case]:
    out = []
    for i in range(24):
        gv, ge = roof_scene(rng, 1 + i % 2)
        pv, pe = predict(rng, gv, ge, noise=0.1)
        dup = rng.integers(0, len(pv), size=4)
        pv = np.concatenate([pv, pv[dup]])  # duplicate vertices (exact copies)
        rev = pe[rng.integers(0, len(pe), size=3)][:, ::-1]
        again = pe[rng.integers(0, len(pe), size=3)]
        zero = np.stack([dup, len(gv) + np.arange(4)], 1)  # zero-length: between the copies
        pe = np.concatenate([pe, rev, again, zero])  # reversed, duplicate and zero-length edges
        if i % 3 == 0:
            gv = np.concatenate([gv, gv[:2]])
            ge = np.concatenate([ge, ge[:2], [[0, len(gv) - 2]]])
        out.append((pv, pe, gv, ge))
    return out


def _cases_indices(rng: np.random.Generator) -> list[Case]:
    out = []
    for i in range(24):
        gv, ge = roof_scene(rng, 1 + i % 2)
        pv, pe = predict(rng, gv, ge, noise=0.15)
        n = len(pv)
        bad = np.array([[n, 0], [0, n + 5], [n + 1, -n - 7], [-1, 2], [-n, 3], [1, -2], [-3, -4]])
        pe = np.concatenate([pe, bad[rng.permutation(len(bad))[: 3 + i % 4]]])
        if i % 2:
            ge = np.concatenate([ge, [[-1, 0], [len(gv), 1]]])
        if i % 5 == 0:
            pe = pe.astype(float) + 0.4  # float indices are truncated like the official
        out.append((pv, pe, gv, ge))
    gv, ge = roof_scene(rng, 1)
    out.append((gv, np.array([[0, 1], [2, -len(gv) - 1]]), gv, ge))  # below -len: IndexError in both
    out.append((gv, ge, gv, np.array([[-len(gv) - 2, 0]])))
    return out


def _cases_zero_length(rng: np.random.Generator) -> list[Case]:
    out = []
    for i in range(20):
        gv, ge = random_scene(rng, 6, 6, box=4.0)
        pv = gv + rng.normal(0, 0.2, gv.shape)
        pv[1] = pv[0] + [5e-7, 0, 0]  # below the 1e-6 threshold: skipped
        pv[3] = pv[2] + rng.normal(0, 1e-3, 3)  # a millimetre edge: kept
        pe = np.concatenate([ge, [[0, 1], [2, 3], [4, 4], [5, 5]]])
        out.append((pv, pe, gv, ge))
    return out


def _cases_disjoint(rng: np.random.Generator) -> list[Case]:
    out = []
    for i in range(15):
        gv, ge = roof_scene(rng, 2)
        pv, pe = predict(rng, gv, ge)
        if i % 3 == 0:
            pv = pv + [50.0, 0, 0]  # bounding boxes apart: the early exit
        elif i % 3 == 1:
            pv = pv + [0, 0.0, 0] + rng.choice([-1, 1]) * np.array([0, 3.0, 0])  # shifted in height
        else:  # interleaved parallel edges 2 m apart, overlapping boxes
            pv = np.array([[x, 0, 0] for x in (0.0, 10.0)] + [[x, 0, 4.0] for x in (0.0, 10.0)])
            pe = np.array([[0, 1], [2, 3]])
            gv = pv + [0, 0, 2.0]
            ge = np.array([[0, 1], [2, 3]])
        out.append((pv, pe, gv, ge))
    return out


def _cases_collinear(rng: np.random.Generator) -> list[Case]:
    out = []
    for i in range(30):
        p0 = rng.uniform(-5, 5, 3)
        d = rng.normal(size=3)
        if i % 4 == 0:
            d = np.eye(3)[i % 3]  # axis aligned
        d /= np.linalg.norm(d)
        ts = np.sort(rng.uniform(0, 10, 8))
        gv = p0 + ts[:, None] * d
        ge = np.array([[0, 3], [2, 5], [4, 7], [6, 1]])  # overlapping segments of one line
        tp = np.sort(rng.uniform(0, 10, 6))
        pv = p0 + tp[:, None] * d
        pe = np.array([[0, 2], [1, 4], [5, 3], [0, 5]])
        if i % 3 == 1:
            pv = pv + rng.normal(0, 0.05, 3)  # a parallel line slightly off
        if i % 5 == 2:  # abutting collinear edges sharing end points
            pv, pe = gv.copy(), np.array([[k, k + 1] for k in range(7)])
        out.append((pv, pe, gv, ge))
    return out


def _cases_axis_and_frames(rng: np.random.Generator) -> list[Case]:
    """Edges along the axes, at |dx| == |dy| (the frame switch) and meeting at shared joints."""
    out = []
    dirs = np.array(
        [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 0], [1, 1, 1], [1, 1, -2], [0, 1, 1], [2, 1, 0]]
    )
    for i in range(25):
        c = rng.uniform(0, 5, 3)
        ds = dirs[rng.permutation(len(dirs))[:5]] * rng.uniform(1, 4, (5, 1))
        gv = np.concatenate([c[None], c + ds, c - ds[:2]])
        ge = np.array([[0, k] for k in range(1, len(gv))])  # a star: all edges share vertex 0
        pv = gv + (rng.normal(0, 0.2, gv.shape) if i % 2 else 0.0)
        pe = ge[rng.permutation(len(ge))[: 4 + i % 3]]
        if i % 4 == 3:
            pe = pe[:, ::-1]
        out.append((pv, pe, gv, ge))
    return out


def _cases_identical(rng: np.random.Generator) -> list[Case]:
    out = []
    for i in range(10):
        gv, ge = roof_scene(rng, 1 + i % 3) if i % 2 else random_scene(rng, 8, 10, box=5.0)
        out.append((gv.copy(), ge.copy(), gv, ge))
    return out


def _cases_float32(rng: np.random.Generator) -> list[Case]:
    """Where the official's float32 meshes are coarse: tiny edges, coordinates far away."""
    out = []
    for i in range(12):
        base = [0.0, 10.0, 100.0, 3000.0][i % 4]
        length = [2e-6, 1e-5, 1e-4][i // 4]
        p = np.array([[base, base, base], [base + length, base, base], [base + 3, base + 1, base]])
        out.append((p[:2], np.array([[0, 1]]), p[:2], np.array([[0, 1]])))
        out.append((p, np.array([[0, 1], [1, 2]]), p, np.array([[1, 2]])))
    for off in (500.0, 2500.0, 1e4):
        gv, ge = roof_scene(rng, 2)
        pv, pe = predict(rng, gv, ge)
        out.append((pv + off, pe, gv + off, ge))
    return out


def _yaw(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Two horizontal unit vectors (plan axes) at a random yaw."""
    a = rng.uniform(0, 2 * np.pi)
    return np.array([np.cos(a), 0.0, np.sin(a)]), np.array([-np.sin(a), 0.0, np.cos(a)])


def exact_roof(rng: np.random.Generator, n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free ground truth like the synthetic data: gable, hip and clipped-gable blocks at a
    shared eave height, some with a wing whose ridge ends on the main ridge (split there: a
    T-junction), the whole house at a random yaw.  Rakes and the level edges of a gable wall lie
    in one vertical plane, so the official's sheared frames give their prisms coplanar caps."""
    vs: list[np.ndarray] = []
    es: list[np.ndarray] = []
    he = rng.uniform(2.5, 6.0)
    for _ in range(n_blocks):
        w, d = rng.uniform(4, 12), rng.uniform(4, 9)
        x0, z0 = rng.uniform(-10, 10 - w), rng.uniform(-10, 10 - d)
        h = he if rng.random() < 0.7 else rng.uniform(2.5, 6.0)
        hr = h + rng.uniform(0.2, 1.0) * d / 2  # pitch 11-45 degrees
        style = rng.choice(["gable", "hip", "clipped"])
        inset = {"gable": 0.0, "hip": min(w, d) / 2, "clipped": rng.uniform(0.5, 1.5)}[str(style)]
        v = np.array(
            [[x0, h, z0], [x0 + w, h, z0], [x0 + w, h, z0 + d], [x0, h, z0 + d],
             [x0 + inset, hr, z0 + d / 2], [x0 + w - inset, hr, z0 + d / 2]]
        )
        e = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (0, 4), (3, 4), (1, 5), (2, 5)]
        if style == "clipped":  # the gable wall is a trapezoid, with hips above it
            f = rng.uniform(0.3, 0.8)
            hc, a = h + f * (hr - h), f * d / 2
            clip = [[x0, hc, z0 + a], [x0, hc, z0 + d - a], [x0 + w, hc, z0 + a], [x0 + w, hc, z0 + d - a]]
            v = np.concatenate([v, clip])
            e = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (0, 6), (6, 7), (7, 3), (6, 4), (7, 4),
                 (1, 8), (8, 9), (9, 2), (8, 5), (9, 5)]
        if rng.random() < 0.5:  # rotate 90 degrees in plan about the block centre
            c = v[:, [0, 2]].mean(axis=0)
            v[:, [0, 2]] = (v[:, [2, 0]] - c[::-1]) * [1, -1] + c
        if rng.random() < 0.5 and np.linalg.norm(v[5] - v[4]) > 1.0:  # a wing, T-junction on the ridge
            m = v[4] + rng.uniform(0.3, 0.7) * (v[5] - v[4])
            side = np.cross(v[5] - v[4], [0, 1, 0])
            side /= np.linalg.norm(side)
            far = m + side * rng.uniform(5, 8)
            half = rng.uniform(1.5, 3.0) * np.cross([0, 1, 0], side) + [0, h - far[1], 0]
            v = np.concatenate([v, [m, far, far + half, far - half]])
            e = [x for x in e if x != (4, 5)] + [(4, 6), (6, 5), (6, 7), (7, 8), (7, 9), (8, 9)]
        es.append(np.array(e) + sum(len(x) for x in vs))
        vs.append(v)
    u, w_ = _yaw(rng)
    v = np.concatenate(vs)
    v = v[:, :1] * u + v[:, 1:2] * np.array([0, 1.0, 0]) + v[:, 2:] * w_
    return v + rng.uniform(-5, 5, 3), np.concatenate(es)


def realistic_prediction(
    rng: np.random.Generator, gv: np.ndarray, ge: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """What a method predicts: GT vertices perturbed by 0.1-0.6 m, a few merged (edges moved to
    another vertex) or duplicated (exact copy or 1 cm off, with an edge of its own), dropped
    edges, near-parallel overlapping edges, a T-junction (a vertex on an edge, the edge split
    there, a branch) and a reversed duplicate edge."""
    pv = gv + rng.normal(0, rng.uniform(0.1, 0.6) / np.sqrt(3), gv.shape)
    pe = ge[rng.random(len(ge)) > 0.1].copy()
    n = len(pv)
    for _ in range(int(rng.integers(0, 3))):  # merge vertex j into i
        i, j = rng.choice(n, 2, replace=False)
        pe[pe == j] = i
    extra: list[tuple[int, int]] = []
    for _ in range(int(rng.integers(0, 3))):
        i = int(rng.integers(n))
        copy = pv[i] + (0.0 if rng.random() < 0.5 else rng.normal(0, 0.01, 3))
        pv = np.concatenate([pv, copy[None]])
        extra.append((len(pv) - 1, int(rng.integers(n))))
    for _ in range(int(rng.integers(0, 3))):  # beside an existing edge, overlapping most of it
        a, b = pe[rng.integers(len(pe))]
        pv = np.concatenate([pv, [pv[a] + rng.normal(0, 0.05, 3) + 0.3 * (pv[b] - pv[a])]])
        extra.append((len(pv) - 1, int(b)))
    if rng.random() < 0.6:
        a, b = pe[rng.integers(len(pe))]
        k = len(pv)
        pv = np.concatenate([pv, [pv[a] + rng.uniform(0.3, 0.7) * (pv[b] - pv[a]), pv[a] + rng.normal(0, 2, 3)]])
        extra += [(int(a), k), (k, int(b)), (k, k + 1)]
    if rng.random() < 0.4:
        extra.append(tuple(int(x) for x in pe[rng.integers(len(pe))][::-1]))
    pe = np.concatenate([pe, np.array(extra, dtype=int).reshape(-1, 2)])
    return pv, pe[pe[:, 0] != pe[:, 1]]


def _cases_realistic(rng: np.random.Generator) -> list[Case]:
    """Realistic predictions against exact, synthetic-like ground truth."""
    out = []
    for i in range(24):
        gv, ge = exact_roof(rng, 1 + i % 3)
        out.append((*realistic_prediction(rng, gv, ge), gv, ge))
    return out


def _cases_touching_caps(rng: np.random.Generator) -> list[Case]:
    """Small exact joints whose prisms touch cap to cap (the official's union, re-imported in
    float32, then intersects wrongly in about one case in five): a rake continued by a level
    edge, two rakes at an apex, abutting collinear edges; against a noisy copy (or the other
    way round), sometimes with an unrelated edge."""
    out = []
    up = np.array([0, 1.0, 0])
    for i in range(36):
        c = rng.uniform(-10, 10, 3)
        u, _ = _yaw(rng)
        run = rng.uniform(0.3, 6)
        rise = rng.uniform(0.1, 1.0) * run
        kind = i % 3
        if kind == 0:
            v = [c, c + run * u + rise * up, c - rng.uniform(0.3, 8) * u]
        elif kind == 1:
            v = [c, c + run * u - rise * up, c - rng.uniform(0.3, 6) * u - rng.uniform(0.1, 1.0) * run * up]
        else:
            d = rng.normal(size=3) * [1, 0.3, 1]
            d /= np.linalg.norm(d)
            v = [c, c + rng.uniform(0.5, 5) * d, c - rng.uniform(0.5, 5) * d]
        e = [(0, 1), (0, 2)]
        if rng.random() < 0.5:
            v += [c + rng.normal(0, 2, 3), c + rng.normal(0, 2, 3)]
            e.append((3, 4))
        gv, ge = np.array(v), np.array(e)
        pv = gv + rng.normal(0, rng.uniform(0.1, 0.6) / np.sqrt(3), gv.shape)
        out.append((pv, ge.copy(), gv, ge) if i % 4 else (gv, ge, pv, ge.copy()))
    return out


CATEGORIES: dict[str, Callable[[np.random.Generator], list[Case]]] = {
    "roof": _cases_roof,
    "large": _cases_large,
    "random": _cases_random,
    "empty": _cases_empty,
    "duplicates": _cases_duplicates,
    "indices": _cases_indices,
    "zero_length": _cases_zero_length,
    "disjoint": _cases_disjoint,
    "collinear": _cases_collinear,
    "axis_frames": _cases_axis_and_frames,
    "identical": _cases_identical,
    "float32": _cases_float32,
    "realistic": _cases_realistic,
    "touching_caps": _cases_touching_caps,
}


@functools.lru_cache(maxsize=None)
def make_cases(category: str) -> list[Case]:
    """The generated cases of one category (fixed seed; do not mutate)."""
    seed = 1000 + list(CATEGORIES).index(category)
    return CATEGORIES[category](np.random.default_rng(seed))


Score = tuple[float, float, float] | type[IndexError]


def _official(*case: np.ndarray) -> Score:
    """The oracle's ``(hss, f1, iou)``, or ``IndexError`` where it raises one."""
    oracle = pytest.importorskip("hoho2025.metric_helper")
    try:
        r = oracle.hss(*case)
        return float(r.hss), float(r.f1), float(r.iou)
    except IndexError:
        return IndexError


@functools.lru_cache(maxsize=None)
def _official_case(category: str, idx: int) -> Score:
    return _official(*make_cases(category)[idx])


def _ours(*case: np.ndarray, engine: str = "auto") -> Score:
    try:
        r = hss(*case, engine=engine)
        return r.hss, r.f1, r.iou
    except IndexError:
        return IndexError


# ----------------------------------------------------------------------------- oracle tests


def test_case_count() -> None:
    assert sum(len(make_cases(c)) for c in CATEGORIES) >= 300


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # trimesh, inside the official scorer
@pytest.mark.parametrize("category", list(CATEGORIES))
def test_matches_official(category: str) -> None:
    pytest.importorskip("hoho2025.metric_helper")
    worst, t_off, t_ours = 0.0, 0.0, 0.0
    for idx, case in enumerate(make_cases(category)):
        t0 = time.perf_counter()
        expect = _official_case(category, idx)
        t1 = time.perf_counter()
        got = _ours(*case)
        t_ours += time.perf_counter() - t1
        t_off += t1 - t0
        if expect is IndexError or got is IndexError:
            assert got is expect, f"{category}[{idx}]: official {expect}, ours {got}"
            continue
        diff = float(np.max(np.abs(np.subtract(got, expect))))
        worst = max(worst, diff)
        assert diff <= TOL, f"{category}[{idx}]: ours {got} vs official {expect}"
    print(f"{category}: max |diff| {worst:.2e}, official {t_off:.2f} s, ours {t_ours:.2f} s")


@pytest.mark.parametrize(
    ("engine", "picks", "tol"),
    [
        ("replica", {"roof": range(3), "collinear": range(5), "duplicates": range(18, 24)}, 1e-9),
        ("exact", {"roof": range(3), "collinear": range(10), "identical": range(5), "axis_frames": range(5)}, TOL),
    ],
)
def test_engine_matches_official(engine: str, picks: dict[str, range], tol: float) -> None:
    """The replica is the official bit for bit; the exact engine agrees where there are no duplicates."""
    pytest.importorskip("hoho2025.metric_helper")
    for category, idxs in picks.items():
        for idx in idxs:
            expect, got = _official_case(category, idx), _ours(*make_cases(category)[idx], engine=engine)
            diff = np.max(np.abs(np.subtract(got, expect)))
            assert diff <= tol, f"{engine} {category}[{idx}]: {got} vs {expect}"


REGRESSION = Path(__file__).parent / "data" / "metric_regression.npz"


@functools.lru_cache(maxsize=None)
def _regression() -> dict[str, tuple[Case, tuple[float, float, float]]]:
    """name -> (case, the official's (hss, f1, iou) with manifold3d 3.5.5)."""
    with np.load(REGRESSION) as z:
        names = sorted({k.split("__")[0] for k in z.files})
        return {
            n: ((z[f"{n}__pred_v"], z[f"{n}__pred_e"], z[f"{n}__gt_v"], z[f"{n}__gt_e"]), tuple(z[f"{n}__official"]))
            for n in names
        }


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("name", sorted(_regression()))
def test_regression_synth_val(name: str) -> None:
    """Baseline predictions where the official's union of the exact GT (prisms touching cap to
    cap) re-imported in float32 intersects wrongly with manifold3d 3.5.5: ``auto`` must take the
    replica there (on 4.0 the official gives the exact volumes and ``auto`` the exact engine)."""
    case, stored = _regression()[name]
    try:
        expect: Score = _official(*case)
    except pytest.skip.Exception:  # no oracle: the values it gave with manifold3d 3.5.5
        if not _coplanar_replay():
            pytest.skip("stored official values are manifold3d 3.5.5's; this manifold3d gives the exact ones")
        expect = stored
    assert _touching_caps(_prisms(*_edge_endpoints(case[2], case[3]), 0.5))
    diff = float(np.max(np.abs(np.subtract(_ours(*case), expect))))
    assert diff <= 1e-6, f"{name}: ours {_ours(*case)} vs official {expect}"


def test_touching_caps_screen() -> None:
    """Coplanar caps with opposite outward normals (a rake continued by a level edge, two rakes
    at an apex, abutting collinear edges) are found; caps on one side of their plane are not,
    nor are noisy copies."""
    up, u = np.array([0, 1.0, 0]), np.array([0.6, 0, 0.8])
    c = np.array([1.0, 2.0, 3.0])
    e = np.array([[0, 1], [0, 2]])

    def touching(*v: np.ndarray) -> bool:
        return _touching_caps(_prisms(*_edge_endpoints(np.array(v), e), 0.5))

    assert touching(c, c + 3 * u + up, c - 2 * u)  # rake + level edge continuing it
    assert touching(c, c + 3 * u - up, c - 3 * u - up)  # apex
    assert touching(c, c + 3 * u, c - 2 * u)  # collinear, abutting
    assert not touching(c, c + 3 * u + up, c + 2 * u)  # rake + level edge on one side
    assert not touching(c, c + 3 * u + up + [0.01, 0, 0], c - 2 * u + [0, 0.02, 0.01])  # noisy
    assert not touching(c, c + 3 * u + up, c + 2 * np.cross(up, u))  # a corner


def _coplanar_cases(rng: np.random.Generator) -> list[tuple[str, Case]]:
    """Noise-free, CAD-like scenes with touching caps and identical prisms, where manifold3d
    3.x made the official miss the exact volumes: realistic predictions against exact roofs,
    exact roofs against exact subsets of themselves (both sides touching), small exact joints,
    and predictions with repeated (and reversed) edges against exact or noisy ground truth."""
    out: list[tuple[str, Case]] = []
    for i in range(40):
        gv, ge = exact_roof(rng, 1 + i % 3)
        out.append(("realistic", (*realistic_prediction(rng, gv, ge), gv, ge)))
    for i in range(30):
        gv, ge = exact_roof(rng, 1 + i % 2)
        keep = rng.random(len(ge)) > 0.25
        keep[0] = True
        out.append(("exact_subset", (gv, ge[keep], gv, ge) if i % 2 else (gv, ge, gv, ge[keep])))
    out += [("joint", case) for case in _cases_touching_caps(rng)]
    for i in range(30):
        gv, ge = exact_roof(rng, 1 + i % 3) if i % 2 else roof_scene(rng, 2)
        pv, pe = realistic_prediction(rng, gv, ge)
        rep = pe[rng.integers(len(pe), size=int(rng.integers(1, 5)))]
        pe = np.concatenate([pe, rep[:, ::-1] if i % 3 else rep])
        ge = np.concatenate([ge, ge[rng.integers(len(ge), size=i % 3)]])
        out.append(("repeated", (pv, pe, gv, ge) if i % 4 else (gv, ge, pv, pe)))
    return out


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_coplanar_cases_exact() -> None:
    """136 noise-free cases with touching caps or identical prisms: ``auto`` within 1e-4 of the
    official; where the installed manifold3d is a release validated not to need the replica
    there (``_coplanar_replay() is False``), the exact engine alone is within 1e-5 too."""
    pytest.importorskip("hoho2025.metric_helper")
    cases = _coplanar_cases(np.random.default_rng(4242))
    worst = {"auto": 0.0, "exact": 0.0}
    n_touch = n_dup = 0
    for name, case in cases:
        expect = _official(*case)
        ends = [_edge_endpoints(*case[:2]), _edge_endpoints(*case[2:])]
        n_touch += any(_touching_caps(_prisms(*e, 0.5)) for e in ends if len(e[0]))
        n_dup += any(_has_duplicate_prisms(*e) for e in ends)
        engines = ("auto",) if _coplanar_replay() else ("auto", "exact")
        for engine in engines:
            got = _ours(*case, engine=engine)
            diff = float(np.max(np.abs(np.subtract(got, expect))))
            worst[engine] = max(worst[engine], diff)
            assert diff <= (TOL if engine == "auto" else 1e-5), f"{engine} {name}: ours {got} vs official {expect}"
    assert len(cases) >= 130 and n_touch >= 80 and n_dup >= 30, (len(cases), n_touch, n_dup)
    print(f"coplanar: {len(cases)} cases ({n_touch} touching, {n_dup} duplicates), max |diff| {worst}")


def test_torch_and_list_inputs() -> None:
    import torch

    pv, pe, gv, ge = make_cases("roof")[0]
    ref = hss(pv, pe, gv, ge)
    as_torch = hss(torch.tensor(pv), torch.tensor(pe), torch.tensor(gv, dtype=torch.float32), torch.tensor(ge))
    as_list = hss(pv.tolist(), pe.tolist(), gv.tolist(), ge.tolist())
    assert np.allclose(as_list, ref, atol=1e-12)
    assert np.allclose(as_torch, ref, atol=1e-5)


# ----------------------------------------------------------------------------- known values


def _edge(a, b) -> tuple[np.ndarray, np.ndarray]:
    return np.array([a, b], dtype=float), np.array([[0, 1]])


def test_identical_single_edge() -> None:
    v, e = _edge([0, 0, 0], [3, 1, 2])
    assert hss(v, e, v, e) == pytest.approx((1.0, 1.0, 1.0), abs=1e-7)


def test_parallel_edge_two_metres_away() -> None:
    v, e = _edge([0, 0, 0], [4, 0, 0])
    r = hss(v + [0, 0, 2.0], e, v, e)
    assert r.iou == 0.0 and r.f1 == 0.0 and r.hss == 0.0


def test_half_collinear_edge() -> None:
    """Same line, same frame, half the length: IoU is exactly 1/2; one of 2 vertices matches."""
    gv, ge = _edge([0, 0, 0], [4, 0, 0])
    pv, pe = _edge([0, 0, 0], [2, 0, 0])
    r = hss(pv, pe, gv, ge)
    assert r.iou == pytest.approx(0.5, abs=1e-6)
    assert r.f1 == pytest.approx(0.5)
    assert r.hss == pytest.approx(0.5, abs=1e-6)


def test_empty_prediction() -> None:
    gv, ge = _edge([0, 0, 0], [4, 0, 0])
    assert hss(np.zeros((0, 3)), np.zeros((0, 2), dtype=int), gv, ge) == (0.0, 0.0, 0.0)
    assert hss(gv, np.zeros((0, 2), dtype=int), gv, ge) == (0.0, 1.0, 0.0)


def test_negative_indices_wrap_and_too_negative_raises() -> None:
    gv, ge = _edge([0, 0, 0], [4, 0, 0])
    assert edge_iou(gv, [[-2, -1]], gv, ge) == pytest.approx(1.0)
    assert edge_iou(gv, [[0, 5]], gv, ge) == 0.0  # out of range: skipped, nothing left
    with pytest.raises(IndexError):
        edge_iou(gv, [[-3, 0]], gv, ge)


def test_corner_f1_hungarian_then_threshold() -> None:
    """The min-sum matching (0 + 0.6) beats the one with two pairs within 0.5 (0.45 + 0.45)."""
    gt = np.array([[0.0, 0, 0], [0.45, 0, 0]])
    pred = np.array([[0.0, 0, 0], [0.05, np.sqrt(0.2), 0]])
    assert corner_f1(pred, gt, 0.5) == pytest.approx(0.5)
    assert corner_f1(pred[:1], gt, 0.5) == pytest.approx(2 * 1 * 0.5 / 1.5)


def test_aggregate_and_score_scenes() -> None:
    results = [HSSResult(0.2, 0.4, 0.1), HSSResult(0.6, 0.8, 0.5), HSSResult(0.0, 0.0, 0.0), HSSResult(1.0, 1.0, 1.0)]
    agg = aggregate(results)
    hs = np.array([0.2, 0.6, 0.0, 1.0])
    assert agg["n"] == 4
    assert agg["hss"] == pytest.approx(hs.mean())
    assert agg["f1"] == pytest.approx(0.55) and agg["iou"] == pytest.approx(0.4)
    for q in (5, 25, 50, 75, 95):
        assert agg[f"q{q}"] == pytest.approx(np.quantile(hs, q / 100))
    assert aggregate([])["n"] == 0
    v, e = _edge([0, 0, 0], [3, 0, 0])
    per_scene, summary = score_scenes([(v, e), (v + 5, e)], [(v, e), (v, e)])
    assert [r.hss for r in per_scene] == pytest.approx([1.0, 0.0])
    assert summary["hss"] == pytest.approx(0.5)
