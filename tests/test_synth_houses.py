"""Tests of the procedural house generator (s23dr.synth.houses)."""
from __future__ import annotations

import numpy as np
import pytest

from s23dr.colors import EDGE_CLASSES, GESTALT, VERTEX_CLASSES
from s23dr.synth.houses import (FOOTPRINTS, PARTS, ROOFS, House, HouseConfig, draw_house,
                                house_stats, random_house)

CFG = HouseConfig()
_OPENINGS = [PARTS.index(p) for p in ("window", "door", "garage", "shutter")]


def point_mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact distance from each point to a triangle mesh (numpy, chunked over points)."""
    tri = vertices[faces]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = np.empty(len(points))
    for s in range(0, len(points), 16):
        p = points[s:s + 16, None, :]                       # (P, 1, 3)
        dp = np.einsum("pfk,fk->pf", p - a, n)              # signed plane distance
        q = p - dp[..., None] * n
        inside = np.ones(dp.shape, dtype=bool)
        for u, v in ((a, b), (b, c), (c, a)):
            inside &= np.einsum("pfk,fk->pf", np.cross(v - u, q - u), n) >= -1e-12
        best = np.full(dp.shape, np.inf)
        for u, v in ((a, b), (b, c), (c, a)):
            d = v - u
            t = np.clip(np.einsum("pfk,fk->pf", p - u, d) / np.einsum("fk,fk->f", d, d), 0, 1)
            best = np.minimum(best, np.linalg.norm(p - (u + t[..., None] * d), axis=-1))
        out[s:s + 16] = np.where(inside, np.abs(dp), best).min(axis=1)
    return out


def _houses(n: int, seed: int, **kw) -> list[House]:
    rng = np.random.default_rng(seed)
    return [random_house(rng, **kw) for _ in range(n)]


def _inside_any(points: np.ndarray, solids, eps: float) -> np.ndarray:
    """Points strictly inside (by ``eps``) any of the house's convex solids."""
    res = np.zeros(len(points), dtype=bool)
    for pl in solids:
        res |= np.all(points @ pl[:, :3].T + pl[:, 3] < -eps, axis=1)
    return res


def test_determinism():
    h1 = random_house(np.random.default_rng(123))
    h2 = random_house(np.random.default_rng(123))
    assert h1.kind == h2.kind
    for name in ("vertices", "faces", "face_part", "wf_vertices", "wf_edges", "wf_classes",
                 "wf_vertex_kind", "posts", "ground_lines"):
        np.testing.assert_array_equal(getattr(h1, name), getattr(h2, name), err_msg=name)


@pytest.mark.parametrize("footprint", FOOTPRINTS)
def test_every_footprint_and_roof(footprint):
    rng = np.random.default_rng(7)
    for roof in ROOFS:
        h = random_house(rng, footprint=footprint, roof=roof, dormers=False)
        assert h.kind == f"{footprint}/{roof}", (footprint, roof, h.kind)
        assert len(h.wf_edges) >= 4


def test_dormers_and_special_classes():
    rng = np.random.default_rng(3)
    kinds = [random_house(rng, footprint="rect", roof="gable", dormers=True).kind for _ in range(6)]
    assert any(k.endswith("+dormer") for k in kinds)
    seen = set()
    for h in _houses(60, 11):
        seen |= set(h.wf_classes.tolist())
    for name in ("eave", "rake", "ridge", "hip", "valley", "flashing", "step_flashing"):
        assert EDGE_CLASSES[name] in seen, name
    barn = random_house(np.random.default_rng(5), footprint="rect", roof="gambrel", dormers=False)
    n_ridge = int((barn.wf_classes == EDGE_CLASSES["ridge"]).sum())
    assert n_ridge >= 3  # ridge + both slope changes, as the real 2026 barn is labelled
    cfg = HouseConfig(gambrel_break_class="transition_line")
    barn = random_house(np.random.default_rng(5), cfg, footprint="rect", roof="gambrel", dormers=False)
    assert EDGE_CLASSES["transition_line"] in barn.wf_classes
    assert EDGE_CLASSES["hip"] not in barn.wf_classes


def test_wireframe_validity():
    for h in _houses(30, 21):
        v, e, c = h.wf_vertices, h.wf_edges, h.wf_classes
        assert v.dtype == np.float64 and e.dtype == np.int64 and c.dtype == np.int64
        assert v.shape[1] == 3 and e.shape[1] == 2 and len(c) == len(e) == len(set(map(tuple, e)))
        assert e.min() >= 0 and e.max() < len(v) and np.all(e[:, 0] < e[:, 1])
        assert set(np.unique(e)) == set(range(len(v))), "isolated vertices"
        assert np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).min() > 0.01
        d = np.linalg.norm(v[:, None] - v[None], axis=-1) + np.eye(len(v))
        assert d.min() > 0.01, "vertices closer than 1 cm"
        assert set(c.tolist()) <= set(EDGE_CLASSES.values())
        assert h.wf_vertex_kind.min() >= 0 and h.wf_vertex_kind.max() < len(VERTEX_CLASSES)
        assert point_mesh_distance(v, h.vertices, h.faces).max() < 0.01, h.kind
        for t in (0.25, 0.5, 0.75):
            pts = v[e[:, 0]] * (1 - t) + v[e[:, 1]] * t
            assert point_mesh_distance(pts, h.vertices, h.faces).max() < 0.02, h.kind
            assert not _inside_any(pts, h.solids, 0.01).any(), f"hidden edge in {h.kind}"


def test_vertex_count_distribution():
    counts = np.array([len(h.wf_vertices) for h in _houses(200, 99)])
    assert counts.min() <= 10 and counts.max() >= 45, (counts.min(), counts.max())
    assert counts.min() >= 6 and counts.max() <= 80, (counts.min(), counts.max())
    assert 15 <= counts.mean() <= 35, counts.mean()


def test_pitch_range():
    cfg = HouseConfig(pitch_deg=(28.0, 33.0))
    top = max(cfg.gambrel_lower_deg[1], cfg.halfhip_pitch_deg[1], cfg.pitch_deg[1] + 10)
    for h in _houses(40, 5, cfg=cfg):
        assert cfg.pitch_deg[0] - 1e-9 <= h.pitch_deg <= cfg.pitch_deg[1] + 1e-9
        assert h.roof_pitches_deg.min() >= cfg.pitch_deg[0] - 1e-9
        assert h.roof_pitches_deg.max() <= top + 1e-9
    for h in _houses(40, 6):
        assert CFG.pitch_deg[0] <= h.pitch_deg <= CFG.pitch_deg[1]
        # measured: the steepest roof face (normal vs vertical) matches the declared pitches
        roof = h.face_part == PARTS.index("roof")
        tri = h.vertices[h.faces[roof]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        ang = np.degrees(np.arccos(np.clip(n[:, 2], -1, 1)))
        assert np.all(n[:, 2] > 0), "roof faces must face up"
        assert ang.max() <= h.roof_pitches_deg.max() + 1e-6


def test_mesh_orientation_and_parts():
    for h in _houses(20, 31):
        assert h.vertices.dtype == np.float64 and h.faces.dtype == np.int64
        assert h.faces.min() >= 0 and h.faces.max() < len(h.vertices)
        assert h.face_part.min() >= 0 and h.face_part.max() < len(PARTS)
        assert all(p in GESTALT for p in PARTS)
        shell = ~np.isin(h.face_part, _OPENINGS)
        tri = h.vertices[h.faces[shell]]
        cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cr, axis=1)
        assert area.min() > 0
        vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
        assert vol > 0
        # outward: just outside each face is outside every solid, just inside is inside one
        nrm = cr / (2 * area[:, None])
        cen = tri.mean(axis=1)
        out_ok = ~_inside_any(cen + 2e-3 * nrm, h.solids, 0.0)
        in_ok = _inside_any(cen - 2e-3 * nrm, h.solids, 0.0)
        assert (area * (out_ok & in_ok)).sum() >= 0.99 * area.sum(), h.kind
        assert (h.face_part == PARTS.index("window")).sum() > 0
        assert np.all(np.abs(h.posts[:, 0, :2] - h.posts[:, 1, :2]) < 1e-6)
        assert np.all(h.posts[:, 1, 2] > h.posts[:, 0, 2])
        assert np.all(np.abs(h.ground_lines[..., 2]) < 1e-6)
        assert len(h.posts) >= 4 and len(h.ground_lines) >= 4


def test_stats_and_drawing(tmp_path):
    h = random_house(np.random.default_rng(4), footprint="L", roof="gable", dormers=True)
    st = house_stats(h)
    assert st["n_vertices"] == len(h.wf_vertices) and st["n_edges"] == len(h.wf_edges)
    assert sum(st["edge_classes"].values()) == len(h.wf_edges)
    assert len(st["extent"]) == 3 and st["kind"] == h.kind
    path = tmp_path / "house.png"
    draw_house(h, str(path), views=((30, -60),))
    assert path.stat().st_size > 1000


def test_unknown_type_rejected():
    with pytest.raises(ValueError):
        random_house(np.random.default_rng(0), footprint="X")
    with pytest.raises(ValueError):
        random_house(np.random.default_rng(0), roof="dome")
