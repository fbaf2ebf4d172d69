"""Rendering of one synthetic view: z-buffers, then Gestalt, ADE20K and depth images.

Everything is in the house's local frame (metres, Z up, ground z = 0). The house mesh is
rasterised triangle by triangle (numpy over each triangle's bounding box, perspective-
correct depth); the ground plane, trees (ellipsoid crown + cylinder trunk), shrubs and cars
(yawed boxes) are ray-cast analytically over the pixels their bounding boxes cover.

Two buffers come out of ``render_buffers``: the house alone (``house_z``/``house_face``,
what Gestalt sees: it looks through trees and cars) and the full scene (``z``/``label``,
what ADE20K and the depth map see).

Depth maps are camera z-depth in millimetres (uint16) with a per-view global scale error,
a smooth low-frequency error field, pixel noise and slightly blurred discontinuities.
Sky pixels get ``SynthConfig.sky_depth_m`` (default 0 = invalid): in the reference
visualisations of real rows (``docs/reference/real_modalities_*.png``, colormap from
near = violet to far = red) sky has the lowest colour, below the nearest ground, so the
real maps hold 0 (or a tiny value) there, not a large one. Ground and objects farther
than ``depth_max_m`` saturate at it.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable

import cv2
import numpy as np

from ..colors import ADE, GESTALT, VERTEX_CLASSES
from ..geometry import Camera
from .config import SynthConfig

NEAR = 0.05
FAR = 1e6

# scene labels of the full-scene buffer
SKY, GRASS, EARTH, ROAD, SIDEWALK, HOUSE, TREE, CAR, PLANT = range(9)
SCENE_ADE: dict[int, str] = {
    SKY: "sky", GRASS: "grass", EARTH: "earth;ground", ROAD: "road;route", SIDEWALK: "sidewalk;pavement",
    TREE: "tree", CAR: "car;auto;automobile;machine;motorcar", PLANT: "plant;flora;plant;life",
}

GESTALT_NAMES: tuple[str, ...] = tuple(GESTALT)
GESTALT_LUT = np.array([GESTALT[n] for n in GESTALT_NAMES], dtype=np.uint8)
G_INDEX = {n: i for i, n in enumerate(GESTALT_NAMES)}

#: HoHo edge class id -> Gestalt stroke class (classes without a stroke colour are not drawn)
EDGE_STROKE: dict[int, str] = {2: "eave", 3: "flashing", 4: "hip", 5: "rake", 6: "ridge", 7: "step_flashing",
                               8: "transition_line", 9: "valley"}


@dataclass(frozen=True)
class Mesh:
    """Triangle mesh of the house: vertices (V,3), faces (F,3), part name per face, depth bias per face."""

    vertices: np.ndarray
    faces: np.ndarray
    part: tuple[str, ...]  # Gestalt class name of each face
    bias: np.ndarray  # subtracted from the depth test (windows/doors win over the coplanar wall)


@dataclass(frozen=True)
class Environment:
    """What surrounds the house (local frame).

    ``trees`` (T,6): x, y, crown centre z, crown radius, crown half-height, trunk radius.
    ``shrubs`` (S,4): x, y, radius, half-height (ellipsoids resting on the ground).
    ``cars`` (C,6): x, y, yaw, length, width, height.
    ``ground``: base class (GRASS or EARTH); driveway (x0, y0, dx, dy, length, width) or None;
    street (nx, ny, offset, width): the band |p.n - offset| < width / 2 is road.
    """

    trees: np.ndarray
    shrubs: np.ndarray
    cars: np.ndarray
    ground: int
    driveway: tuple[float, ...] | None
    street: tuple[float, float, float, float]
    earth_patches: tuple[float, float, float, float]  # frequencies and phases of the earth mask


@dataclass
class Buffers:
    """Per-view render buffers (H, W)."""

    house_z: np.ndarray  # float32, FAR where no house
    house_face: np.ndarray  # int32, -1 where no house
    z: np.ndarray  # float32 camera z-depth of the full scene, FAR for sky
    label: np.ndarray  # uint8 scene label
    house_pix: np.ndarray  # uint8 mask: house visible in the full scene


# --------------------------------------------------------------------------- rasteriser

def _clip_near(tri: np.ndarray) -> list[np.ndarray]:
    """Clip one camera-space triangle (3,3) against z = NEAR; returns 0-2 triangles."""
    poly = []
    for k in range(3):
        a, b = tri[k], tri[(k + 1) % 3]
        ina, inb = a[2] > NEAR, b[2] > NEAR
        if ina:
            poly.append(a)
        if ina != inb:
            s = (NEAR - a[2]) / (b[2] - a[2])
            poly.append(a + s * (b - a))
    return [np.stack([poly[0], poly[i], poly[i + 1]]) for i in range(1, len(poly) - 1)]


def rasterize(cam: Camera, vertices: np.ndarray, faces: np.ndarray, bias: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer of a triangle mesh: (H,W) float32 depth (FAR = empty) and (H,W) int32 face id."""
    w, h = cam.width, cam.height
    zbuf = np.full((h, w), FAR, dtype=np.float32)
    fid = np.full((h, w), -1, dtype=np.int32)
    if len(faces) == 0:
        return zbuf, fid
    vc = vertices @ cam.R.T + cam.t.reshape(1, 3)
    tri = vc[faces]  # (F,3,3)
    zin = tri[..., 2] > NEAR
    front = zin.all(1)
    tris, ids = [tri[front]], [np.flatnonzero(front)]
    for f in np.flatnonzero(zin.any(1) & ~front):
        parts = _clip_near(tri[f])
        tris += [p[None] for p in parts]
        ids += [np.full(len(parts), f)]
    tri, ids = np.concatenate(tris), np.concatenate(ids)
    if len(tri) == 0:
        return zbuf, fid
    K = cam.K
    u = K[0, 0] * tri[..., 0] / tri[..., 2] + K[0, 2]
    v = K[1, 1] * tri[..., 1] / tri[..., 2] + K[1, 2]
    iz = 1.0 / tri[..., 2]
    b = np.zeros(len(tri)) if bias is None else np.asarray(bias, dtype=np.float64)[ids]
    area = (u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0]) - (u[:, 2] - u[:, 0]) * (v[:, 1] - v[:, 0])
    x0 = np.clip(np.floor(u.min(1)), 0, w).astype(int)
    x1 = np.clip(np.ceil(u.max(1)) + 1, 0, w).astype(int)
    y0 = np.clip(np.floor(v.min(1)), 0, h).astype(int)
    y1 = np.clip(np.ceil(v.max(1)) + 1, 0, h).astype(int)
    ok = (np.abs(area) > 1e-9) & (x1 > x0) & (y1 > y0)
    for k in np.flatnonzero(ok):
        xs = np.arange(x0[k], x1[k], dtype=np.float64)[None, :]
        ys = np.arange(y0[k], y1[k], dtype=np.float64)[:, None]
        uk, vk = u[k], v[k]
        inv = 1.0 / area[k]
        w0 = ((uk[1] - xs) * (vk[2] - ys) - (uk[2] - xs) * (vk[1] - ys)) * inv
        w1 = ((uk[2] - xs) * (vk[0] - ys) - (uk[0] - xs) * (vk[2] - ys)) * inv
        w2 = 1.0 - w0 - w1
        inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
        if not inside.any():
            continue
        z = 1.0 / (w0 * iz[k, 0] + w1 * iz[k, 1] + w2 * iz[k, 2])
        zb = zbuf[y0[k]:y1[k], x0[k]:x1[k]]
        win = inside & (z - b[k] < zb)
        if win.any():
            zb[win] = z[win]
            fid[y0[k]:y1[k], x0[k]:x1[k]][win] = ids[k]
    return zbuf, fid


# --------------------------------------------------------------------------- analytic ray casting

Rays = tuple[np.ndarray, np.ndarray, np.ndarray]


def _rays(cam: Camera) -> Rays:
    """Local-frame ray directions of every pixel as three (H, W) float32 arrays, scaled so that camera z = 1."""
    K = cam.K
    xs = ((np.arange(cam.width) - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :]
    ys = ((np.arange(cam.height) - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None]
    R = cam.R.astype(np.float32)  # world dir = R^T r, r = (x, y, 1)
    return tuple(R[0, k] * xs + R[1, k] * ys + R[2, k] for k in range(3))


def _window(cam: Camera, lo: np.ndarray, hi: np.ndarray) -> tuple[int, int, int, int] | None:
    """Pixel window covering the box lo..hi (local frame), or None when it is off-screen."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    uv, z = cam.project(corners)
    if (z <= NEAR).all():
        return None
    if (z <= NEAR).any():
        return 0, cam.height, 0, cam.width
    x0, y0 = np.floor(uv.min(0)).astype(int)
    x1, y1 = np.ceil(uv.max(0)).astype(int) + 1
    x0, x1 = max(x0, 0), min(x1, cam.width)
    y0, y1 = max(y0, 0), min(y1, cam.height)
    if x1 <= x0 or y1 <= y0:
        return None
    return y0, y1, x0, x1


def _entry(a: np.ndarray, b: np.ndarray, c: float) -> np.ndarray:
    """Smaller root of a s^2 + b s + c = 0 where it is real and > NEAR, else FAR."""
    disc = b * b - 4.0 * a * c
    s = (-b - np.sqrt(np.maximum(disc, 0))) / (2.0 * a)
    return np.where((disc >= 0) & (s > NEAR), s, np.float32(FAR))


def _ellipsoid_hit(o: np.ndarray, d: Rays, c: np.ndarray, ax: np.ndarray) -> np.ndarray:
    """Entry ray parameter of an axis-aligned ellipsoid seen from outside (FAR if missed)."""
    dx, dy, dz = d
    w = (1.0 / ax ** 2).astype(np.float32)
    oc = (o - c).astype(np.float32)
    a = w[0] * dx * dx + w[1] * dy * dy + w[2] * dz * dz
    b = 2.0 * (w[0] * oc[0] * dx + w[1] * oc[1] * dy + w[2] * oc[2] * dz)
    return _entry(a, b, float((w * oc * oc).sum() - 1.0))


def _cylinder_hit(o: np.ndarray, d: Rays, x: float, y: float, r: float, z1: float) -> np.ndarray:
    """Entry ray parameter of a vertical cylinder (axis at x,y, radius r, from z=0 to z1)."""
    dx, dy, dz = d
    ox, oy = np.float32(o[0] - x), np.float32(o[1] - y)
    a = np.maximum(dx * dx + dy * dy, np.float32(1e-12))
    s = _entry(a, 2.0 * (dx * ox + dy * oy), float(ox * ox + oy * oy - r * r))
    zz = np.float32(o[2]) + s * dz
    return np.where((zz >= 0) & (zz <= z1), s, np.float32(FAR))


def _box_hit(o: np.ndarray, d: Rays, car: np.ndarray) -> np.ndarray:
    """Entry ray parameter of a yawed box resting on the ground (slab method)."""
    x, y, yaw, length, width, height = car
    c, s_ = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, s_, 0], [-s_, c, 0], [0, 0, 1.0]])  # world -> car
    oc = rot @ (o - np.array([x, y, height / 2]))
    half = np.array([length / 2, width / 2, height / 2])
    tmin = np.full(d[0].shape, -np.inf, dtype=np.float32)
    tmax = np.full(d[0].shape, np.inf, dtype=np.float32)
    for k in range(3):
        dk = rot[k, 0] * d[0] + rot[k, 1] * d[1] + rot[k, 2] * d[2]
        dk = np.where(np.abs(dk) < 1e-9, np.float32(1e-9), dk)
        t1 = (-half[k] - oc[k]) / dk
        t2 = (half[k] - oc[k]) / dk
        tmin = np.maximum(tmin, np.minimum(t1, t2))
        tmax = np.minimum(tmax, np.maximum(t1, t2))
    return np.where((tmax >= tmin) & (tmin > NEAR), tmin, np.float32(FAR))


def ground_label(x: np.ndarray, y: np.ndarray, env: Environment) -> np.ndarray:
    """Scene label of ground points (x, y): base class, patches, street, sidewalk, driveway."""
    lab = np.full(x.shape, env.ground, dtype=np.uint8)
    fx, fy, px, py = env.earth_patches
    patches = np.sin(fx * x + px) * np.sin(fy * y + py) > 0.75
    lab[patches] = EARTH if env.ground == GRASS else GRASS
    nx, ny, off, width = env.street
    dist = x * nx + y * ny - off
    lab[np.abs(dist) < width / 2 + 1.5] = SIDEWALK
    lab[np.abs(dist) < width / 2] = ROAD
    if env.driveway is not None:
        x0, y0, dx, dy, length, dw = env.driveway
        a = (x - x0) * dx + (y - y0) * dy
        b = -(x - x0) * dy + (y - y0) * dx
        lab[(a >= 0) & (a <= length) & (np.abs(b) <= dw / 2)] = ROAD
    return lab


def render_buffers(cam: Camera, mesh: Mesh, env: Environment) -> Buffers:
    """House-only and full-scene z-buffers of one true camera."""
    h, w = cam.height, cam.width
    house_z, house_face = rasterize(cam, mesh.vertices, mesh.faces, mesh.bias)
    o = cam.center
    d = _rays(cam)
    # ground plane z = 0
    dz = d[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(dz < -1e-9, np.float32(-o[2]) / dz, np.float32(FAR)).astype(np.float32)
    label = np.zeros((h, w), dtype=np.uint8)
    g = z < FAR
    label[g] = ground_label(o[0] + z[g] * d[0][g], o[1] + z[g] * d[1][g], env)
    # objects: tree crowns and trunks, shrubs, cars; each ray-cast over its own pixel window
    objects: list[tuple[int, np.ndarray, np.ndarray, Callable]] = []
    for x, y, zc, r, hc, rt in env.trees:
        objects.append((TREE, np.array([x - r, y - r, zc - hc]), np.array([x + r, y + r, zc + hc]),
                        partial(_ellipsoid_hit, c=np.array([x, y, zc]), ax=np.array([r, r, hc]))))
        objects.append((TREE, np.array([x - rt, y - rt, 0.0]), np.array([x + rt, y + rt, zc]),
                        partial(_cylinder_hit, x=x, y=y, r=rt, z1=zc)))
    for x, y, r, hh in env.shrubs:
        objects.append((PLANT, np.array([x - r, y - r, 0.0]), np.array([x + r, y + r, 1.8 * hh]),
                        partial(_ellipsoid_hit, c=np.array([x, y, 0.8 * hh]), ax=np.array([r, r, hh]))))
    for car in env.cars:
        ext = 0.5 * np.hypot(car[3], car[4])
        objects.append((CAR, np.array([car[0] - ext, car[1] - ext, 0.0]), np.array([car[0] + ext, car[1] + ext, car[5]]),
                        partial(_box_hit, car=car)))
    for lab, lo, hi, hit in objects:
        win = _window(cam, lo, hi)
        if win is None:
            continue
        y0, y1, x0, x1 = win
        sw = hit(o, tuple(c[y0:y1, x0:x1] for c in d))
        zw = z[y0:y1, x0:x1]
        closer = sw < zw
        zw[closer] = sw[closer]
        label[y0:y1, x0:x1][closer] = lab
    house_vis = house_z < z
    z[house_vis] = house_z[house_vis]
    label[house_vis] = HOUSE
    return Buffers(house_z, house_face, z, label, house_vis.astype(np.uint8))


# --------------------------------------------------------------------------- noise helpers

def smooth_field(rng: np.random.Generator, h: int, w: int, cells: int) -> np.ndarray:
    """A smooth random field in [-1, 1]-ish: a coarse grid of normals, bicubically upsampled."""
    gh, gw = max(2, int(round(cells * h / max(w, 1)))), max(2, cells)
    grid = rng.normal(size=(gh, gw)).astype(np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)


def jitter_labels(rng: np.random.Generator, labels: np.ndarray, amp_px: float, cells: int) -> np.ndarray:
    """Warp a label map by a smooth random displacement of about ``amp_px`` pixels."""
    if amp_px <= 0:
        return labels
    h, w = labels.shape
    dx = smooth_field(rng, h, w, cells) * amp_px
    dy = smooth_field(rng, h, w, cells) * amp_px
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(labels, gx + dx, gy + dy, interpolation=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)


# --------------------------------------------------------------------------- gestalt

def _visible(cam: Camera, pts: np.ndarray, zmax: np.ndarray, tol: float, scene_z: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (N,2) of local points, whether each is unoccluded by the house (off-image: True)
    and whether a tree, shrub or car of the full scene hides it (needs ``scene_z``)."""
    uv, z = cam.project(pts)
    vis = z > NEAR
    ui = np.round(np.nan_to_num(uv[:, 0], nan=-1)).astype(np.int64)
    vi = np.round(np.nan_to_num(uv[:, 1], nan=-1)).astype(np.int64)
    inside = vis & (ui >= 0) & (ui < cam.width) & (vi >= 0) & (vi < cam.height)
    zb = np.full(len(pts), FAR, dtype=np.float64)
    zb[inside] = zmax[vi[inside], ui[inside]]
    margin = tol + 0.03 * z
    vis &= z <= zb + margin
    occl = np.zeros(len(pts), dtype=bool)
    if scene_z is not None:
        occl[inside] = scene_z[vi[inside], ui[inside]] < z[inside] - margin[inside]
        occl &= vis
    return uv, vis, occl


def _stroke_runs(cam: Camera, a: np.ndarray, b: np.ndarray, zmax: np.ndarray, tol: float,
                 scene_z: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Visible pieces (pixel endpoints) of the 3D segment a-b; with ``scene_z`` also the
    pieces hidden by trees/cars are left out."""
    uv, z = cam.project(np.stack([a, b]))
    if (z <= NEAR).all():
        return []
    length = np.linalg.norm(uv[1] - uv[0]) if (z > NEAR).all() else 400.0
    n = int(np.clip(length / 2.0, 2, 400))
    s = np.linspace(0, 1, n)
    pts = a[None] + s[:, None] * (b - a)[None]
    uv, vis, occl = _visible(cam, pts, zmax, tol, scene_z)
    vis &= ~occl
    runs = []
    k = 0
    while k < n:
        if not vis[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and vis[j + 1]:
            j += 1
        runs.append((uv[k], uv[j]))
        k = j + 1
    return runs


def _house_zmax(buf: Buffers) -> np.ndarray:
    """The house z-buffer dilated by one pixel: what a feature on the house's edges must lie in front of."""
    return cv2.dilate(np.minimum(buf.house_z, FAR).astype(np.float32), np.ones((3, 3), np.uint8))


def vertex_visibility(cam: Camera, buf: Buffers, vertices: np.ndarray, cfg: SynthConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per local-frame vertex (N,): whether the view shows it (in the image, not hidden by the house itself:
    where ``gestalt_image`` may draw its dot), and whether a tree, shrub or car hides it there."""
    uv, vis, occl = _visible(cam, np.asarray(vertices, dtype=np.float64).reshape(-1, 3), _house_zmax(buf),
                             cfg.vis_tol_m, buf.z)
    shown = vis & cam.in_image(uv)
    return shown, occl & shown


def gestalt_image(rng: np.random.Generator, cam: Camera, buf: Buffers, mesh: Mesh, house, cfg: SynthConfig
                  ) -> np.ndarray:
    """The Gestalt segmentation (H,W,3 uint8) of one view."""
    h, w = buf.house_z.shape
    px = w / 1024.0
    face_lab = np.array([G_INDEX[p] for p in mesh.part] + [G_INDEX["unclassified"]], dtype=np.uint8)
    lab = face_lab[buf.house_face]  # -1 -> last entry = unclassified
    # faces get a boundary warp (and sometimes a 1-px erosion) before the strokes are drawn
    lab = jitter_labels(rng, lab, rng.uniform(*cfg.gestalt_jitter_px) * px, cells=24)
    if rng.random() < cfg.gestalt_erode_prob:
        bg = lab == G_INDEX["unclassified"]
        grown = cv2.dilate(bg.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        lab[grown] = G_INDEX["unclassified"]
    zmax = _house_zmax(buf)
    tol = cfg.vis_tol_m
    thick = max(1, int(round(rng.uniform(*cfg.stroke_px) * px)))
    radius = max(2, int(round(rng.uniform(*cfg.dot_radius_px) * px)))
    jit = cfg.dot_jitter_px * px
    sjit = cfg.stroke_jitter_px * px

    def line(p, q, cls):
        p = np.round(p + rng.normal(0, sjit, 2)).astype(int)
        q = np.round(q + rng.normal(0, sjit, 2)).astype(int)
        cv2.line(lab, tuple(int(c) for c in p), tuple(int(c) for c in q), int(G_INDEX[cls]), thick, cv2.LINE_8)

    if rng.random() < cfg.foundation_prob:  # a concrete band at the foot of the walls
        hf = rng.uniform(*cfg.foundation_m)
        for a, b in np.asarray(house.ground_lines, dtype=np.float64).reshape(-1, 2, 3):
            mid = (a + b) / 2
            zc = (cam.R @ mid + cam.t)[2]
            if zc <= NEAR:
                continue
            band = max(1, int(round(cam.K[1, 1] * hf / zc)))
            up = np.array([0.0, 0.0, hf / 2])
            for p, q in _stroke_runs(cam, a + up, b + up, zmax, tol):
                cv2.line(lab, tuple(int(c) for c in np.round(p)), tuple(int(c) for c in np.round(q)),
                         int(G_INDEX["concrete"]), band, cv2.LINE_8)
    for seg, cls in [(house.ground_lines, "ground_line"), (house.posts, "post")]:
        for a, b in np.asarray(seg, dtype=np.float64).reshape(-1, 2, 3):
            if rng.random() < cfg.miss_stroke_prob:
                continue
            for p, q in _stroke_runs(cam, a, b, zmax, tol):
                line(p, q, cls)
    V = np.asarray(house.wf_vertices, dtype=np.float64)
    for (i, j), c in zip(np.asarray(house.wf_edges).reshape(-1, 2), np.asarray(house.wf_classes).reshape(-1)):
        cls = EDGE_STROKE.get(int(c))
        if cls is None or rng.random() < cfg.miss_stroke_prob:
            continue
        # behind a tree or car the segmentation network guesses: often the hidden part is lost
        hide = buf.z if rng.random() < cfg.occluded_miss_prob else None
        for p, q in _stroke_runs(cam, V[i], V[j], zmax, tol, hide):
            line(p, q, cls)
    uv, vis, occl = _visible(cam, V, zmax, tol, buf.z)
    inside = vis & cam.in_image(uv)
    kinds = np.asarray(house.wf_vertex_kind).reshape(-1)
    for k in np.flatnonzero(inside):
        miss = cfg.occluded_miss_prob if occl[k] else cfg.miss_dot_prob
        if not 0 <= kinds[k] < len(VERTEX_CLASSES) or rng.random() < miss:
            continue
        r = max(2, int(round(radius * rng.uniform(0.8, 1.2))))
        c = np.round(uv[k] + rng.normal(0, cfg.occluded_jitter_px * px if occl[k] else jit, 2)).astype(int)
        cv2.circle(lab, (int(c[0]), int(c[1])), r, int(G_INDEX[VERTEX_CLASSES[kinds[k]]]), -1, cv2.LINE_8)
    # spurious small blobs near the house
    ys, xs = np.nonzero(buf.house_face >= 0)
    if len(xs):
        for _ in range(rng.poisson(cfg.spurious_blob_rate)):
            k = rng.integers(len(xs))
            cls = rng.choice(["apex", "eave_end_point", "apex", "eave_end_point", "window", "roof", "flashing",
                              "trim", "unknown"])
            ax = (int(rng.uniform(2, 10) * px) + 1, int(rng.uniform(2, 8) * px) + 1)
            cv2.ellipse(lab, (int(xs[k] + rng.normal(0, 20 * px)), int(ys[k] + rng.normal(0, 20 * px))), ax,
                        float(rng.uniform(0, 180)), 0, 360, int(G_INDEX[cls]), -1)
    return GESTALT_LUT[lab]


# --------------------------------------------------------------------------- ADE20K

def ade_image(rng: np.random.Generator, buf: Buffers, mesh: Mesh, house_class: str, windows: bool, doors: bool,
              cfg: SynthConfig) -> np.ndarray:
    """The ADE20K segmentation (H,W,3 uint8) of one view."""
    h, w = buf.label.shape
    names = list(SCENE_ADE.values()) + [house_class, "windowpane;window", "door;double;door"]
    lut = np.array([ADE[n] for n in names], dtype=np.uint8)
    idx_of = {SKY: 0, GRASS: 1, EARTH: 2, ROAD: 3, SIDEWALK: 4, TREE: 5, CAR: 6, PLANT: 7}
    remap = np.zeros(9, dtype=np.uint8)
    for lab, k in idx_of.items():
        remap[lab] = k
    remap[HOUSE] = 8
    out = remap[buf.label]
    house = buf.label == HOUSE
    if windows:
        is_win = np.array([p == "window" for p in mesh.part] + [False])
        out[house & is_win[buf.house_face]] = 9
    if doors:
        is_door = np.array([p in ("door", "garage") for p in mesh.part] + [False])
        out[house & is_door[buf.house_face]] = 10
    out = jitter_labels(rng, out, rng.uniform(*cfg.ade_jitter_px) * w / 1024.0, cells=16)
    return lut[out]


# --------------------------------------------------------------------------- depth

def depth_image(rng: np.random.Generator, buf: Buffers, cfg: SynthConfig) -> tuple[np.ndarray, float]:
    """Monocular-like depth (H,W uint16 millimetres) and the global scale factor applied."""
    h, w = buf.z.shape
    z = buf.z.astype(np.float64)
    sky = z >= FAR / 2
    scale = 1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(*cfg.depth_scale_err)
    z = np.where(sky, cfg.depth_max_m, z)
    z = np.minimum(z, cfg.depth_max_m)
    # monocular networks blur depth discontinuities a little
    z = cv2.GaussianBlur(z, (0, 0), sigmaX=max(0.6, 1.2 * w / 1024.0))
    field = 1.0 + cfg.depth_lowfreq * smooth_field(rng, h, w, cells=4).astype(np.float64)
    z = z * scale * field * (1.0 + cfg.depth_pixel_noise * rng.normal(size=(h, w)))
    z = np.where(sky, cfg.sky_depth_m, z)
    mm = np.clip(np.round(z * 1000.0), 0, 65535).astype(np.uint16)
    return mm, scale
