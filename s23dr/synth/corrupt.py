"""Corruptions of a generated scene: what a real row gets wrong, each a generator setting (0 = off).

``config.Corruption`` holds one severity per kind; ``SynthConfig.corrupt`` carries it, so the same settings serve
the robustness benchmark (``benchmarks/robustness.py``) and train-time augmentation. ``corrupt_parts`` applies
them to a scene's parts in the local frame, before the row is assembled (``scene.make_scene``), each kind
drawing from its own child stream of the scene's corruption stream: a kind at a new severity changes only
what that kind touches, and a clean setting (all 0) leaves every byte of the row as it was.

Pixel sizes are at a 1024-px-wide image and scaled to the rendered width.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import cv2
import numpy as np
from scipy import ndimage

from ..colors import ADE, GESTALT, VERTEX_CLASSES
from ..geometry import Camera
from .config import Corruption
from .pointcloud import Cloud
from .render import smooth_field

_DOT_COLOURS = np.array([GESTALT[n] for n in VERTEX_CLASSES], dtype=np.uint8)
_ADE_HOUSE = np.array([ADE[n] for n in ("house", "building;edifice", "wall")], dtype=np.uint8)
_ADE_TREE = np.array(ADE["tree"], dtype=np.uint8)
_ADE_NOT_HOUSE = np.array([ADE[n] for n in ("tree", "sky", "road;route")], dtype=np.uint8)
#: Gestalt colours a false dot may sit on (the house's faces)
_HOUSE_GESTALT = np.array([GESTALT[n] for n in ("roof", "horizontal_siding", "vertical_siding", "brick",
                                                "other_wall", "fascia", "soffit", "window", "door")],
                          dtype=np.uint8)


@dataclass(frozen=True)
class SceneParts:
    """What ``corrupt_parts`` may change, in the local frame: per view the Gestalt (H, W, 3), ADE (H, W, 3)
    and depth (H, W uint16 mm) images, the COLMAP and the row's (BPO) cameras; the COLMAP cloud; and per view
    the pixels (K, 2) and class indices (K,) of the GT vertices the house itself hides in that view."""

    gestalt: list[np.ndarray]
    ade: list[np.ndarray]
    depth: list[np.ndarray]
    colmap: list[Camera]
    row_cams: list[Camera]
    cloud: Cloud
    hidden: list[tuple[np.ndarray, np.ndarray]]
    views: np.ndarray  # (V,) indices of the original views kept


#: the order of the kinds' child streams (a new kind goes at the end, so the others' draws stay)
KINDS: tuple[str, ...] = tuple(f.name for f in fields(Corruption))


def _streams(rng: np.random.Generator) -> dict[str, np.random.Generator]:
    return dict(zip(KINDS, rng.spawn(len(KINDS))))


# --------------------------------------------------------------------------- Gestalt

def _dot_mask(img: np.ndarray) -> np.ndarray:
    """Pixels of any vertex-dot colour."""
    return (img[:, :, None, :] == _DOT_COLOURS[None, None]).all(-1).any(-1)


def _fill_from_neighbours(img: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """``img`` with the ``hole`` pixels given the colour of their nearest pixel outside every dot."""
    if not hole.any():
        return img
    _d, (iy, ix) = ndimage.distance_transform_edt(_dot_mask(img), return_indices=True)
    out = img.copy()
    out[hole] = img[iy[hole], ix[hole]]
    return out


def drop_dots(rng: np.random.Generator, img: np.ndarray, share: float) -> np.ndarray:
    """Paint over a ``share`` of the vertex-dot blobs (8-connected) of one Gestalt image."""
    n, lab = cv2.connectedComponents(_dot_mask(img).astype(np.uint8), connectivity=8)
    if n <= 1:
        return img
    drop = np.concatenate([[False], rng.random(n - 1) < share])
    return _fill_from_neighbours(img, drop[lab])


def _dot_radius(w: int) -> int:
    return max(2, int(round(8.0 * w / 1024.0)))


def draw_dots(img: np.ndarray, uv: np.ndarray, cls: np.ndarray) -> np.ndarray:
    """``img`` with a filled dot of class ``VERTEX_CLASSES[cls]`` at each pixel ``uv``."""
    out = img.copy()
    r = _dot_radius(img.shape[1])
    for (x, y), c in zip(np.round(uv).astype(int), cls):
        cv2.circle(out, (int(x), int(y)), r, tuple(int(v) for v in _DOT_COLOURS[c]), -1, cv2.LINE_8)
    return out


def false_dots(rng: np.random.Generator, img: np.ndarray, rate: float) -> np.ndarray:
    """A Poisson(``rate``) number of false vertex dots on the house faces of one Gestalt image."""
    house = (img[:, :, None, :] == _HOUSE_GESTALT[None, None]).all(-1).any(-1)
    ys, xs = np.nonzero(house)
    k = rng.poisson(rate)
    if not len(xs) or not k:
        return img
    pick = rng.integers(len(xs), size=k)
    return draw_dots(img, np.column_stack([xs[pick], ys[pick]]), rng.integers(len(VERTEX_CLASSES), size=k))


def occluded_dots(rng: np.random.Generator, img: np.ndarray, uv: np.ndarray, cls: np.ndarray, prob: float
                  ) -> np.ndarray:
    """Dots drawn, each with ``prob``, for the vertices the house hides (pixels ``uv``, classes ``cls``)."""
    m = (rng.random(len(uv)) < prob) & (cls >= 0) & (cls < len(VERTEX_CLASSES))
    return draw_dots(img, uv[m], cls[m]) if m.any() else img


def _remap(img: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(img, gx + dx.astype(np.float32), gy + dy.astype(np.float32), interpolation=cv2.INTER_NEAREST,
                     borderMode=cv2.BORDER_REPLICATE)


def shift(rng: np.random.Generator, img: np.ndarray, px: float) -> np.ndarray:
    """The image moved by 0.4-1x ``px`` (at 1024 px width) in a random direction (border replicated)."""
    h, w = img.shape[:2]
    r = rng.uniform(0.4, 1.0) * px * w / 1024.0
    a = rng.uniform(0, 2 * np.pi)
    m = np.float32([[1, 0, r * np.cos(a)], [0, 1, r * np.sin(a)]])
    return cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)


def warp(rng: np.random.Generator, img: np.ndarray, px: float, cells: int = 12) -> np.ndarray:
    """The image warped by a smooth random displacement of about ``px`` (at 1024 px width)."""
    h, w = img.shape[:2]
    amp = px * w / 1024.0
    return _remap(img, smooth_field(rng, h, w, cells) * amp, smooth_field(rng, h, w, cells) * amp)


# --------------------------------------------------------------------------- ADE

def ade_mistakes(rng: np.random.Generator, img: np.ndarray, share: float) -> np.ndarray:
    """Smooth patches covering ``share`` of the house-class pixels relabelled tree, and as many pixels of
    other classes (tree, sky, road) relabelled house."""
    h, w = img.shape[:2]
    house = (img[:, :, None, :] == _ADE_HOUSE[None, None]).all(-1).any(-1)
    other = (img[:, :, None, :] == _ADE_NOT_HOUSE[None, None]).all(-1).any(-1)
    if not house.any():
        return img
    field = smooth_field(rng, h, w, 8)
    out = img.copy()
    cut = np.quantile(field[house], 1.0 - share)
    lose = house & (field >= cut)
    out[lose] = _ADE_TREE
    n = int(lose.sum())
    if other.any() and n:
        field2 = np.where(other, smooth_field(rng, h, w, 8), -np.inf)
        gain = np.argsort(-field2, axis=None)[:min(n, int(other.sum()))]
        out.reshape(-1, 3)[gain] = ADE["house"]
    return out


# --------------------------------------------------------------------------- depth

def depth_piecewise(rng: np.random.Generator, mm: np.ndarray, step: float) -> np.ndarray:
    """One side of a random line through the image scaled by ``1 + step`` (random sign): a break that no one
    scale-and-shift fit of the whole map absorbs."""
    h, w = mm.shape
    a = rng.uniform(0, np.pi)
    p = np.array([rng.uniform(0.3, 0.7) * w, rng.uniform(0.3, 0.7) * h])
    gy, gx = np.mgrid[0:h, 0:w]
    side = (gx - p[0]) * np.cos(a) + (gy - p[1]) * np.sin(a) > 0
    s = 1.0 + rng.choice([-1.0, 1.0]) * step
    z = mm.astype(np.float64)
    z = np.where(side & (mm > 0), z * s, z)
    return np.clip(np.round(z), 0, 65535).astype(np.uint16)


def depth_far_flatten(mm: np.ndarray, house: np.ndarray, share: float) -> np.ndarray:
    """Depth beyond the median depth of the ``house`` pixels brought ``share`` of the way to it."""
    valid = mm > 0
    ref = house & valid
    if not ref.any():
        return mm
    z0 = float(np.median(mm[ref]))
    z = mm.astype(np.float64)
    far = valid & (z > z0)
    z[far] = z0 + (z[far] - z0) * (1.0 - share)
    return np.clip(np.round(z), 0, 65535).astype(np.uint16)


# --------------------------------------------------------------------------- cameras

def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    return cv2.Rodrigues((axis / max(np.linalg.norm(axis), 1e-12) * angle).reshape(3, 1))[0]


def move_camera(rng: np.random.Generator, cam: Camera, rot_deg: float, pos_m: float) -> Camera:
    """``cam`` turned ``rot_deg`` about a random axis and its centre moved ``pos_m`` in a random direction."""
    R = _rotation(rng.normal(size=3), np.radians(rot_deg)) @ cam.R
    d = rng.normal(size=3)
    c = cam.center + pos_m * d / max(np.linalg.norm(d), 1e-12)
    return Camera(cam.K.copy(), R, -R @ c, cam.width, cam.height)


# --------------------------------------------------------------------------- cloud

def _subset_cloud(cloud: Cloud, keep: np.ndarray) -> Cloud:
    """The points where ``keep``, with their observations (point indices renumbered)."""
    new = np.cumsum(keep) - 1
    ob = keep[cloud.obs_point]
    return Cloud(cloud.xyz[keep], cloud.rgb[keep], cloud.error[keep], new[cloud.obs_point[ob]],
                 cloud.obs_image[ob], cloud.obs_uv[ob], cloud.source[keep], cloud.dropped_planes)


def _observe(xyz: np.ndarray, cams: list[Camera], first: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observations (point index from ``first``, image, uv) of ``xyz`` in every camera it projects into."""
    pts, ims, uvs = [], [], []
    for i, cam in enumerate(cams):
        uv, z = cam.project(xyz)
        ok = cam.in_image(uv, z) & np.isfinite(uv).all(axis=1)
        pts.append(np.flatnonzero(ok) + first)
        ims.append(np.full(int(ok.sum()), i, np.int64))
        uvs.append(uv[ok])
    return np.concatenate(pts), np.concatenate(ims), np.concatenate(uvs).reshape(-1, 2)


def add_points(cloud: Cloud, xyz: np.ndarray, cams: list[Camera], source: int, rng: np.random.Generator) -> Cloud:
    """``cloud`` with the points ``xyz`` (grey-ish colours, 1-2 px error) observed by every camera they project
    into; points no camera sees are not added."""
    p, im, uv = _observe(xyz, cams, 0)
    seen = np.unique(p)
    if not len(seen):
        return cloud
    renum = np.full(len(xyz), -1, np.int64)
    renum[seen] = np.arange(len(seen)) + len(cloud.xyz)
    rgb = rng.integers(90, 200, size=(len(seen), 3)).astype(np.uint8)
    return Cloud(np.concatenate([cloud.xyz, xyz[seen]]), np.concatenate([cloud.rgb, rgb]),
                 np.concatenate([cloud.error, rng.uniform(1.0, 2.0, len(seen))]),
                 np.concatenate([cloud.obs_point, renum[p]]), np.concatenate([cloud.obs_image, im]),
                 np.concatenate([cloud.obs_uv, uv]), np.concatenate([cloud.source, np.full(len(seen), source)]),
                 cloud.dropped_planes)


def outliers(rng: np.random.Generator, cloud: Cloud, cams: list[Camera], share: float) -> Cloud:
    """``share`` * N points uniform in the cloud's bounding box grown by 20 % (source 4, an outlier)."""
    n = int(round(share * len(cloud.xyz)))
    if not n or not len(cloud.xyz):
        return cloud
    lo, hi = cloud.xyz.min(0), cloud.xyz.max(0)
    pad = 0.2 * (hi - lo)
    return add_points(cloud, rng.uniform(lo - pad, hi + pad, size=(n, 3)), cams, 4, rng)


def sky_points(rng: np.random.Generator, cloud: Cloud, cams: list[Camera], share: float) -> Cloud:
    """``share`` * N far points (source 2: background) 40-90 m from the cameras' mean centre, 2-25 degrees
    above its horizon (local frame: Z up)."""
    n = int(round(share * len(cloud.xyz)))
    if not n or not cams:
        return cloud
    c = np.mean([cam.center for cam in cams], axis=0)
    az, el = rng.uniform(0, 2 * np.pi, n), np.radians(rng.uniform(2, 25, n))
    d = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return add_points(cloud, c + d * rng.uniform(40, 90, n)[:, None], cams, 2, rng)


def keep_views(parts: SceneParts, n: int) -> SceneParts:
    """Only the first ``n`` views (their observations too; points no kept view sees are dropped)."""
    if n <= 0 or n >= len(parts.gestalt):
        return parts
    cl = parts.cloud
    ob = cl.obs_image < n
    cl = Cloud(cl.xyz, cl.rgb, cl.error, cl.obs_point[ob], cl.obs_image[ob], cl.obs_uv[ob], cl.source,
               cl.dropped_planes)
    seen = np.zeros(len(cl.xyz), bool)
    seen[cl.obs_point] = True
    return replace(parts, gestalt=parts.gestalt[:n], ade=parts.ade[:n], depth=parts.depth[:n],
                   colmap=parts.colmap[:n], row_cams=parts.row_cams[:n], hidden=parts.hidden[:n],
                   cloud=_subset_cloud(cl, seen), views=parts.views[:n])


# --------------------------------------------------------------------------- all together

def corrupt_parts(rng: np.random.Generator, parts: SceneParts, c: Corruption,
                  ade_house: list[np.ndarray] | None = None) -> SceneParts:
    """``parts`` with every corruption of ``c`` applied (see ``Corruption``); ``ade_house``: per view the
    house pixels, for ``depth_far_flatten`` (default: the ADE house classes)."""
    if c.is_clean():
        return parts
    r = _streams(rng)
    p = keep_views(parts, c.max_views)
    g = list(p.gestalt)
    if c.occluded_dots:
        g = [occluded_dots(r["occluded_dots"], im, *hid, c.occluded_dots) for im, hid in zip(g, p.hidden)]
    if c.dot_drop:
        g = [drop_dots(r["dot_drop"], im, c.dot_drop) for im in g]
    if c.false_dots:
        g = [false_dots(r["false_dots"], im, c.false_dots) for im in g]
    if c.gestalt_warp_px:
        g = [warp(r["gestalt_warp_px"], im, c.gestalt_warp_px) for im in g]
    if c.gestalt_shift_px:
        g = [shift(r["gestalt_shift_px"], im, c.gestalt_shift_px) for im in g]
    ade = list(p.ade)
    houses = ade_house if ade_house is not None else [
        (im[:, :, None, :] == _ADE_HOUSE[None, None]).all(-1).any(-1) for im in ade]
    if c.ade_mistakes:
        ade = [ade_mistakes(r["ade_mistakes"], im, c.ade_mistakes) for im in ade]
    depth = list(p.depth)
    if c.depth_piecewise:
        depth = [depth_piecewise(r["depth_piecewise"], d, c.depth_piecewise) for d in depth]
    if c.depth_far_flatten:
        depth = [depth_far_flatten(d, hm[:d.shape[0], :d.shape[1]], c.depth_far_flatten)
                 for d, hm in zip(depth, houses)]
    colmap = list(p.colmap)
    if c.pose_rot_deg or c.pose_pos_m:
        colmap = [move_camera(r["pose_rot_deg"], cam, c.pose_rot_deg, c.pose_pos_m) for cam in colmap]
    row_cams = list(p.row_cams)
    if c.camera_rot_deg or c.camera_pos_m:
        row_cams = [move_camera(r["camera_rot_deg"], cam, c.camera_rot_deg, c.camera_pos_m) for cam in row_cams]
    cloud = p.cloud
    if c.cloud_thin and len(cloud.xyz):
        cloud = _subset_cloud(cloud, r["cloud_thin"].random(len(cloud.xyz)) >= c.cloud_thin)
    if c.outliers:
        cloud = outliers(r["outliers"], cloud, colmap, c.outliers)
    if c.sky_points:
        cloud = sky_points(r["sky_points"], cloud, colmap, c.sky_points)
    return replace(p, gestalt=g, ade=ade, depth=depth, colmap=colmap, row_cams=row_cams, cloud=cloud)


#: the benchmark's corruptions: name -> settings at severity 1, 2, 3 (the middle one is the "typical" real error)
PRESETS: dict[str, tuple[Corruption, ...]] = {
    "dot dropout": tuple(Corruption(dot_drop=s) for s in (0.2, 0.4, 0.6)),
    "false dots": tuple(Corruption(false_dots=s) for s in (1.0, 3.0, 6.0)),
    "occluded dots": tuple(Corruption(occluded_dots=s) for s in (0.3, 0.6, 1.0)),
    "gestalt shift": tuple(Corruption(gestalt_shift_px=s) for s in (3.0, 6.0, 12.0)),
    "gestalt warp": tuple(Corruption(gestalt_warp_px=s) for s in (3.0, 6.0, 12.0)),
    "ade mistakes": tuple(Corruption(ade_mistakes=s) for s in (0.1, 0.25, 0.4)),
    "cloud thinning": tuple(Corruption(cloud_thin=s) for s in (0.3, 0.65, 0.85)),
    "outliers": tuple(Corruption(outliers=s) for s in (0.05, 0.15, 0.3)),
    "sky points": tuple(Corruption(sky_points=s) for s in (0.05, 0.15, 0.3)),
    "colmap pose error": tuple(Corruption(pose_rot_deg=a, pose_pos_m=b) for a, b in
                               ((0.3, 0.05), (0.7, 0.15), (1.5, 0.3))),
    "row cameras off": tuple(Corruption(camera_rot_deg=a, camera_pos_m=b) for a, b in
                             ((1.0, 0.2), (3.0, 0.5), (6.0, 1.0))),
    "fewer views": tuple(Corruption(max_views=n) for n in (5, 3, 2)),
    "depth piecewise": tuple(Corruption(depth_piecewise=s) for s in (0.1, 0.2, 0.35)),
    "depth far flattened": tuple(Corruption(depth_far_flatten=s) for s in (0.3, 0.6, 0.85)),
}
