"""The synthetic COLMAP sparse cloud: points on visible textured surfaces, with SfM-like flaws.

Points are sampled on the house mesh (area-weighted, per-material density), a little on the
ground, trees and cars. A point is kept when the TRUE cameras see it (full-scene z-buffer)
in at least two views. Flaws, as the winning paper describes real HoHo clouds: whole
facades/roof planes and spherical regions have no points, density is uneven (log-normal per
plane, more points where more views overlap), points are noisy (a few cm) and a few % are
outliers. 2D observations are projections through the ESTIMATED cameras plus pixel noise.
All in the house's local frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import Camera
from .config import SynthConfig
from .render import FAR, NEAR, Buffers, Environment, Mesh, ground_label, GRASS, EARTH, ROAD, SIDEWALK

#: relative point density per Gestalt part (texture-poor surfaces get few points)
PART_DENSITY: dict[str, float] = {
    "roof": 1.0, "horizontal_siding": 0.9, "vertical_siding": 0.9, "brick": 1.3, "concrete": 0.8,
    "other_wall": 0.8, "window": 0.25, "door": 0.6, "garage": 0.5, "shutter": 0.6, "trim": 0.5,
    "fascia": 0.5, "soffit": 0.4, "unknown": 0.6,
}
#: parts whose whole plane can be missing from the cloud
DROPPABLE = {"roof", "horizontal_siding", "vertical_siding", "brick", "concrete", "other_wall", "unknown"}

#: plausible base colours (RGB) per material; a scene picks one and adds noise
MATERIAL_COLOURS: dict[str, list[tuple[int, int, int]]] = {
    "roof": [(70, 70, 75), (95, 80, 70), (120, 60, 50), (60, 65, 80), (140, 135, 130)],
    "wall": [(200, 195, 185), (225, 220, 205), (150, 150, 145), (190, 175, 150), (120, 130, 140)],
    "brick": [(150, 75, 55), (170, 95, 70), (125, 65, 50)],
    "window": [(60, 70, 80), (90, 100, 110)],
    "door": [(110, 60, 40), (200, 200, 200), (60, 60, 60)],
    "trim": [(235, 235, 230), (90, 90, 90)],
}
GROUND_COLOURS = {GRASS: (85, 120, 55), EARTH: (115, 100, 75), ROAD: (110, 110, 112), SIDEWALK: (170, 165, 160)}
TREE_COLOUR = (50, 85, 40)
CAR_COLOUR = (80, 80, 90)


@dataclass(frozen=True)
class Cloud:
    """Sparse cloud and its tracks (local frame)."""

    xyz: np.ndarray  # (N,3)
    rgb: np.ndarray  # (N,3) uint8
    error: np.ndarray  # (N,) mean reprojection error, px
    obs_point: np.ndarray  # (M,)
    obs_image: np.ndarray  # (M,)
    obs_uv: np.ndarray  # (M,2)
    source: np.ndarray  # (N,) 0 house, 1 ground, 2 tree, 3 car, 4 outlier
    dropped_planes: int  # how many house planes got no points


def face_planes(mesh: Mesh) -> np.ndarray:
    """Plane id of each face: faces with (nearly) the same normal and offset share a plane."""
    tri = mesh.vertices[mesh.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    d = (n * tri[:, 0]).sum(1)
    key = np.column_stack([np.round(n / 0.1), np.round(d / 0.3)]).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    return inv.reshape(-1)


def _sample_triangles(rng: np.random.Generator, tri: np.ndarray, weights: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    if n == 0 or weights.sum() <= 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    f = rng.choice(len(tri), size=n, p=weights / weights.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    a, b, c = 1 - s, s * (1 - r2), s * r2
    pts = a[:, None] * tri[f, 0] + b[:, None] * tri[f, 1] + c[:, None] * tri[f, 2]
    return pts, f


def _material(part: str) -> str:
    if part in ("roof", "brick", "window", "door", "trim"):
        return part
    if part in ("garage", "shutter"):
        return "door"
    if part in ("fascia", "soffit"):
        return "trim"
    return "wall"


def _visibility(cams: list[Camera], bufs: list[Buffers], pts: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, V) masks: unoccluded in the full-scene z-buffer of each true camera, and |cos| of the
    viewing angle to the surface normal (1 where the normal is NaN: no preferred direction).
    Face winding is not trusted, so there is no back-face culling: the z-buffer decides."""
    vis = np.zeros((len(pts), len(cams)), dtype=bool)
    cos = np.ones((len(pts), len(cams)), dtype=np.float32)
    has_n = ~np.isnan(normals[:, 0])
    p32 = pts.astype(np.float32)
    n32 = np.nan_to_num(normals).astype(np.float32)
    for j, (cam, buf) in enumerate(zip(cams, bufs)):
        ray = cam.center.astype(np.float32)[None] - p32
        dist = np.sqrt((ray * ray).sum(1))
        c = np.abs((ray * n32).sum(1)) / (dist + 1e-6)
        # grazing points are almost never observed: skip projecting them
        idx = np.flatnonzero(~has_n | (c > 0.02))
        P = (cam.K @ np.column_stack([cam.R, cam.t.reshape(3, 1)])).astype(np.float32)
        uvw = p32[idx] @ P[:, :3].T + P[:, 3]
        z = uvw[:, 2]
        ok = z > NEAR
        zs = np.where(ok, z, 1.0)
        ui = np.round(uvw[:, 0] / zs).astype(np.int64)
        vi = np.round(uvw[:, 1] / zs).astype(np.int64)
        ok &= (ui >= 0) & (ui < cam.width) & (vi >= 0) & (vi < cam.height)
        zb = np.full(len(idx), -1.0, dtype=np.float32)
        zb[ok] = buf.z[vi[ok], ui[ok]]
        vis[idx, j] = ok & (z <= zb * 1.02 + 0.1) & (zb < FAR / 2)
        cos[has_n, j] = c[has_n]
    return vis, cos


def make_cloud(rng: np.random.Generator, mesh: Mesh, env: Environment, true_cams: list[Camera],
               est_cams: list[Camera], bufs: list[Buffers], cfg: SynthConfig, density_scale: float = 1.0) -> Cloud:
    """Sample, filter and corrupt the sparse cloud; returns it with its 2D tracks."""
    tri = mesh.vertices[mesh.faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    face_n = cross / (2 * area[:, None] + 1e-12)
    parts = np.array(mesh.part)
    plane = face_planes(mesh)
    n_planes = plane.max() + 1 if len(plane) else 0
    plane_mult = np.exp(rng.normal(0, cfg.plane_density_sigma, n_planes))
    droppable = np.zeros(n_planes, dtype=bool)
    np.logical_or.at(droppable, plane, np.isin(parts, list(DROPPABLE)))
    plane_area = np.bincount(plane, weights=area, minlength=n_planes)
    drop = droppable & (rng.random(n_planes) < cfg.plane_drop_prob) & (plane_area > 2.0)
    # never drop more than ~60 % of the droppable area
    order = np.flatnonzero(drop)
    rng.shuffle(order)
    budget = 0.6 * plane_area[droppable].sum()
    keep_drop = np.zeros(n_planes, dtype=bool)
    acc = 0.0
    for p in order:
        if acc + plane_area[p] <= budget:
            keep_drop[p] = True
            acc += plane_area[p]
    plane_mult[keep_drop] = 0.0
    dens = np.array([PART_DENSITY.get(p, 0.7) for p in parts]) * plane_mult[plane]
    weights = area * dens
    n_house = rng.poisson(weights.sum() * rng.uniform(*cfg.house_density) * density_scale)
    pts_h, f_h = _sample_triangles(rng, tri, weights, int(n_house))
    # spherical holes
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    for _ in range(rng.integers(cfg.region_drops[0], cfg.region_drops[1] + 1)):
        if len(pts_h) == 0:
            break
        c = pts_h[rng.integers(len(pts_h))]
        keep = np.linalg.norm(pts_h - c, axis=1) > rng.uniform(*cfg.region_drop_radius)
        pts_h, f_h = pts_h[keep], f_h[keep]

    # per-scene material colours
    pal = {m: np.array(v[rng.integers(len(v))], dtype=np.float64) for m, v in MATERIAL_COLOURS.items()}
    col_h = np.array([pal[_material(p)] for p in parts])[f_h] if len(f_h) else np.zeros((0, 3))

    # ground points in a disc around the house
    centre = (lo + hi) / 2
    g_area = np.pi * cfg.ground_radius ** 2
    n_g = rng.poisson(g_area * rng.uniform(*cfg.ground_density))
    rr = cfg.ground_radius * np.sqrt(rng.random(n_g))
    th = rng.uniform(0, 2 * np.pi, n_g)
    pts_g = np.column_stack([centre[0] + rr * np.cos(th), centre[1] + rr * np.sin(th), np.zeros(n_g)])
    outside = ~((pts_g[:, 0] > lo[0]) & (pts_g[:, 0] < hi[0]) & (pts_g[:, 1] > lo[1]) & (pts_g[:, 1] < hi[1]))
    pts_g = pts_g[outside]
    glab = ground_label(pts_g[:, 0], pts_g[:, 1], env)
    col_g = np.array([GROUND_COLOURS.get(int(g), GROUND_COLOURS[GRASS]) for g in glab], dtype=np.float64).reshape(-1, 3)

    # tree crowns (ellipsoid surfaces) and car boxes
    pts_t = []
    for x, y, zc, r, hc, _ in env.trees:
        dist = np.hypot(x - centre[0], y - centre[1])
        area_t = 4 * np.pi * r * max(r, hc)
        falloff = min(1.0, (cfg.tree_points_radius / max(dist, 1e-6)) ** 2)
        n_t = rng.poisson(area_t * rng.uniform(*cfg.tree_density) * falloff)
        u = rng.normal(size=(n_t, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True) + 1e-12
        pts_t.append(np.array([x, y, zc]) + u * np.array([r, r, hc]) * rng.uniform(0.85, 1.0, (n_t, 1)))
    pts_t = np.concatenate(pts_t) if pts_t else np.zeros((0, 3))
    pts_c = []
    for x, y, yaw, length, width, height in env.cars:
        n_c = rng.poisson(40)
        loc = (rng.random((n_c, 3)) - 0.5) * np.array([length, width, 0.0])
        loc[:, 2] = rng.uniform(0.3, 1.0, n_c) * height
        c_, s_ = np.cos(yaw), np.sin(yaw)
        pts_c.append(np.column_stack([x + c_ * loc[:, 0] - s_ * loc[:, 1], y + s_ * loc[:, 0] + c_ * loc[:, 1], loc[:, 2]]))
    pts_c = np.concatenate(pts_c) if pts_c else np.zeros((0, 3))

    pts = np.concatenate([pts_h, pts_g, pts_t, pts_c])
    normals = np.full(pts.shape, np.nan)
    normals[:len(pts_h)] = face_n[f_h]
    # ground texture (grass, gravel) is matched even at grazing angles: no angle effect
    col = np.concatenate([col_h, col_g, np.tile(TREE_COLOUR, (len(pts_t), 1)), np.tile(CAR_COLOUR, (len(pts_c), 1))])
    src = np.concatenate([np.zeros(len(pts_h)), np.ones(len(pts_g)), np.full(len(pts_t), 2), np.full(len(pts_c), 3)]).astype(np.int8)

    # visibility in the true cameras, missing observations, track length >= 2
    vis, cos = _visibility(true_cams, bufs, pts, normals)
    # features are matched less often at grazing angles (roofs and ground seen from the street)
    c0, c1 = np.cos(np.radians(cfg.grazing_deg))
    p_obs = (1.0 - cfg.obs_drop_prob) * np.clip((cos - c0) / (c1 - c0), 0.0, 1.0)
    vis &= rng.random(vis.shape) < p_obs
    n_obs = vis.sum(1)
    keep = (n_obs >= 2) & (rng.random(len(pts)) < 1.0 - 0.5 ** np.maximum(n_obs - 1, 0))
    pts, col, src, vis = pts[keep], col[keep], src[keep], vis[keep]
    if len(pts) > cfg.max_points:
        sel = np.sort(rng.choice(len(pts), cfg.max_points, replace=False))
        pts, col, src, vis = pts[sel], col[sel], src[sel], vis[sel]

    # noise: Gaussian with a heavier tail
    sigma = rng.uniform(*cfg.point_noise)
    scale = np.where(rng.random(len(pts)) < 0.05, 3.0, 1.0)[:, None]
    pts = pts + rng.normal(0, sigma, pts.shape) * scale
    # outliers: copies of real points pushed along a viewing ray or scattered in the box
    n_out = int(round(len(pts) * rng.uniform(*cfg.outlier_frac)))
    if n_out and len(pts):
        base = rng.integers(len(pts), size=n_out)
        o_pts = pts[base].copy()
        o_vis = vis[base].copy()
        for k in range(n_out):
            views = np.flatnonzero(o_vis[k])
            cam = true_cams[views[rng.integers(len(views))]]
            ray = o_pts[k] - cam.center
            ray /= np.linalg.norm(ray)
            o_pts[k] = o_pts[k] + ray * rng.normal(0, 2.0) + rng.normal(0, 0.3, 3)
        o_col = np.clip(col[base] + rng.normal(0, 30, (n_out, 3)), 0, 255)
        pts = np.concatenate([pts, o_pts])
        col = np.concatenate([col, o_col])
        src = np.concatenate([src, np.full(n_out, 4, dtype=np.int8)])
        vis = np.concatenate([vis, o_vis])
    rgb = np.clip(col + rng.normal(0, 12, col.shape), 0, 255).astype(np.uint8)

    # observations through the estimated cameras
    obs_p, obs_i, obs_uv = [], [], []
    for j, cam in enumerate(est_cams):
        idx = np.flatnonzero(vis[:, j])
        uv, z = cam.project(pts[idx])
        uv = uv + rng.normal(0, cfg.pixel_noise, uv.shape)
        ok = (z > NEAR) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height - 1)
        obs_p.append(idx[ok])
        obs_i.append(np.full(ok.sum(), j))
        obs_uv.append(uv[ok])
    obs_p = np.concatenate(obs_p).astype(np.int64)
    obs_i = np.concatenate(obs_i).astype(np.int64)
    obs_uv = np.concatenate(obs_uv)
    # drop points left with fewer than two observations and renumber
    cnt = np.bincount(obs_p, minlength=len(pts))
    good = cnt >= 2
    new_id = np.cumsum(good) - 1
    sel = good[obs_p]
    obs_p, obs_i, obs_uv = new_id[obs_p[sel]], obs_i[sel], obs_uv[sel]
    pts, rgb, src = pts[good], rgb[good], src[good]
    err = np.abs(rng.normal(cfg.pixel_noise, 0.3 * cfg.pixel_noise, len(pts)))
    return Cloud(pts, rgb, err, obs_p, obs_i, obs_uv, src, int(keep_drop.sum()))
