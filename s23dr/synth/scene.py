"""Assemble one synthetic HoHo scene into a canonical row (``docs/hoho_format.md`` §1).

house (``houses.random_house``, local Z-up frame) -> true cameras -> surroundings (trees,
shrubs, cars, ground classes) -> per-view z-buffers -> Gestalt / ADE20K / depth from the
TRUE cameras -> COLMAP estimate of the cameras -> sparse cloud with tracks -> BPO cameras
-> everything moved into the world frame (random yaw and offset; Y-down for 2025, Y-up for
2026) -> row. Every random draw comes from one ``np.random.Generator`` seeded by
``(seed, variant)`` (split with ``spawn`` into one child stream per stage, so that tuning
one stage leaves the draws of the others unchanged), so the same arguments give the same
bytes. ``make_scene`` also returns what only the generator knows (true cameras, depth
scale errors, which BPO cameras are aligned, where each point came from), for tests and
calibration.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator

import numpy as np
from PIL import Image

from ..geometry import Camera
from . import cameras as camlib
from .colmap_model import SparseModel, model_zip
from .config import Corruption, SynthConfig
from .corrupt import SceneParts, corrupt_parts
from .pointcloud import Cloud, make_cloud
from .render import (EARTH, GRASS, HOUSE, Buffers, Environment, Mesh, ade_image, depth_image, gestalt_image,
                     render_buffers, vertex_visibility)

log = logging.getLogger(__name__)

VARIANTS: tuple[str, ...] = ("2025", "2026")
#: local Z-up house frame -> world axes: Y-down (2025), Y-up (2026); both proper rotations
AXES: dict[str, np.ndarray] = {
    "2025": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),
    "2026": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),
}
#: parts that sit on a wall and must win the depth test against it
INSET_PARTS = {"window", "door", "garage", "shutter", "trim"}


def _houses_module() -> tuple[Callable[..., Any], tuple[str, ...]]:
    from . import houses

    return houses.random_house, tuple(houses.PARTS)


#: ``rng -> (house, part names)``; tests may replace it with a stand-in house
house_source: Callable[[np.random.Generator], tuple[Any, tuple[str, ...]]] = (
    lambda rng: (_houses_module()[0](rng), _houses_module()[1]))


@dataclass(frozen=True)
class SynthScene:
    """A generated row and what is known only to the generator (local frame = house frame)."""

    row: dict
    world_from_local: np.ndarray  # (3,3) rotation A: x_world = A x_local + offset
    offset: np.ndarray  # (3,)
    true_cams: list[Camera]  # world frame, in row view order
    colmap_cams: list[Camera]
    bpo_aligned: np.ndarray  # (V,) bool
    depth_scale: np.ndarray  # (V,) global scale factor of each depth map
    cloud_source: np.ndarray  # (N,) 0 house 1 ground 2 tree 3 car 4 outlier
    dropped_planes: int
    stats: dict = field(default_factory=dict)


def scene_rng(seed: int, variant: str) -> np.random.Generator:
    """The one generator of a scene, seeded by ``(seed, variant)``."""
    return np.random.default_rng([int(seed), int(variant)])


def order_id_of(seed: int, variant: str) -> str:
    """Deterministic order id of a synthetic scene."""
    return f"synth{variant}_{int(seed):010d}"


# --------------------------------------------------------------------------- pieces

def house_mesh(house: Any, parts: tuple[str, ...]) -> Mesh:
    """The render mesh of a house (local frame)."""
    part = tuple(parts[int(p)] for p in np.asarray(house.face_part).reshape(-1))
    bias = np.array([0.04 if p in INSET_PARTS else 0.0 for p in part])
    return Mesh(np.asarray(house.vertices, dtype=np.float64), np.asarray(house.faces, dtype=np.int64), part, bias)


def _clear_of(p: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float) -> bool:
    return not (lo[0] - margin < p[0] < hi[0] + margin and lo[1] - margin < p[1] < hi[1] + margin)


def environment(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, cams: list[Camera],
                cfg: SynthConfig) -> Environment:
    """Trees (some between a camera and the house), shrubs at the walls, cars, ground classes."""
    centre = (lo + hi) / 2
    r_foot = float(np.hypot(*(hi - lo)[:2] / 2))
    forest = rng.random() < cfg.forest_prob
    ground = EARTH if forest else GRASS
    n_trees = rng.integers(cfg.n_trees[0], cfg.n_trees[1] + 1) + (rng.integers(6, 14) if forest else 0)
    centres = np.array([c.center for c in cams])
    trees = []
    for _ in range(n_trees * 4):
        if len(trees) >= n_trees:
            break
        height = rng.uniform(*cfg.tree_height)
        r = min(rng.uniform(*cfg.tree_crown_radius), 0.45 * height)
        hc = rng.uniform(0.3, 0.45) * height
        if rng.random() < cfg.occluder_tree_prob and len(cams):
            c = centres[rng.integers(len(centres))]
            p = c + rng.uniform(0.35, 0.75) * (centre - c) + np.append(rng.normal(0, 2.0, 2), 0)
        else:
            ang, dist = rng.uniform(0, 2 * np.pi), rng.uniform(r_foot + 2, r_foot + 25)
            p = centre + dist * np.array([np.cos(ang), np.sin(ang), 0])
        if not _clear_of(p, lo, hi, r + 0.5):
            continue
        if np.min(np.hypot(*(centres[:, :2] - p[:2]).T)) < r + 1.5:
            continue
        trees.append([p[0], p[1], height - hc, r, hc, rng.uniform(0.12, 0.35)])
    # a backdrop of distant trees, so that the horizon is not empty (depth stays moderate)
    for _ in range(int(rng.integers(*cfg.n_backdrop_trees))):
        ang, dist = rng.uniform(0, 2 * np.pi), r_foot + rng.uniform(*cfg.backdrop_distance)
        p = centre + dist * np.array([np.cos(ang), np.sin(ang), 0])
        if np.min(np.hypot(*(centres[:, :2] - p[:2]).T)) < 8:
            continue
        height = rng.uniform(8, 20)
        hc = rng.uniform(0.3, 0.45) * height
        trees.append([p[0], p[1], height - hc, rng.uniform(2.5, 6.0), hc, rng.uniform(0.2, 0.5)])
    shrubs = []
    for _ in range(rng.integers(0, 7)):
        side = rng.integers(4)
        t = rng.uniform(0, 1)
        x = lo[0] + t * (hi[0] - lo[0]) if side < 2 else (lo[0] - 0.8 if side == 2 else hi[0] + 0.8)
        y = lo[1] + t * (hi[1] - lo[1]) if side >= 2 else (lo[1] - 0.8 if side == 0 else hi[1] + 0.8)
        shrubs.append([x, y, rng.uniform(0.4, 1.0), rng.uniform(0.35, 0.8)])
    driveway = None
    cars = []
    if rng.random() < cfg.driveway_prob:
        ang = rng.uniform(0, 2 * np.pi)
        d = np.array([np.cos(ang), np.sin(ang)])
        start = centre[:2] + d * (r_foot * 0.6)
        driveway = (start[0], start[1], d[0], d[1], rng.uniform(8, 16), rng.uniform(3, 5.5))
        for _ in range(rng.integers(cfg.n_cars[0], cfg.n_cars[1] + 1)):
            pos = start + d * rng.uniform(r_foot * 0.5 + 3, r_foot * 0.5 + 10) + rng.normal(0, 0.7, 2)
            if np.min(np.hypot(*(centres[:, :2] - pos).T)) < 4 or not _clear_of(np.append(pos, 0), lo, hi, 3):
                continue
            cars.append([pos[0], pos[1], ang + rng.normal(0, 0.1), rng.uniform(4.2, 5.3), rng.uniform(1.8, 2.0),
                         rng.uniform(1.4, 1.9)])
    ang = rng.uniform(0, 2 * np.pi)
    n = np.array([np.cos(ang), np.sin(ang)])
    street = (n[0], n[1], float(centre[:2] @ n + r_foot + rng.uniform(8, 20)), rng.uniform(6, 9))
    patches = (rng.uniform(0.1, 0.4), rng.uniform(0.1, 0.4), rng.uniform(0, 6.3), rng.uniform(0, 6.3))
    as_arr = lambda a, k: np.asarray(a, dtype=np.float64).reshape(-1, k)
    return Environment(as_arr(trees, 6), as_arr(shrubs, 4), as_arr(cars, 6), ground, driveway, street, patches)


def _to_world(cam: Camera, A: np.ndarray, o: np.ndarray) -> Camera:
    R = cam.R @ A.T
    return Camera(cam.K, R, cam.t - R @ o, cam.width, cam.height)


def _image_ids(rng: np.random.Generator, n: int) -> list[str]:
    ids: set[str] = set()
    while len(ids) < n:
        ids.add(f"{int(rng.integers(0, 16 ** 11)):011x}")
    return sorted(ids)


def _hidden_vertices(cams: list[Camera], bufs: list[Buffers], house: Any, cfg: SynthConfig
                     ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per view, the pixels and dot classes of the GT vertices inside the image that the house hides."""
    V = np.asarray(house.wf_vertices, dtype=np.float64).reshape(-1, 3)
    kinds = np.asarray(house.wf_vertex_kind).reshape(-1)
    out = []
    for cam, buf in zip(cams, bufs):
        uv, z = cam.project(V)
        shown, _occl = vertex_visibility(cam, buf, V, cfg)
        m = cam.in_image(uv, z) & np.isfinite(uv).all(axis=1) & ~shown
        out.append((uv[m], kinds[m]))
    return out


# --------------------------------------------------------------------------- assembly

@dataclass(frozen=True)
class _Drawn:
    """A scene's parts before the corruptions and the world frame (local frame)."""

    seed: int
    variant: str
    cfg: SynthConfig
    house: Any
    mesh: Mesh
    true: list[Camera]
    bufs: list[Buffers]
    gestalt: list[np.ndarray]
    ade: list[np.ndarray]
    depth: list[np.ndarray]
    scales: list[float]
    est: list[Camera]
    bpo: list[Camera]
    aligned: np.ndarray
    cloud: Cloud
    env: Environment


def make_scene(seed: int, variant: str = "2025", image_size: tuple[int, int] | None = None,
               cfg: SynthConfig = SynthConfig()) -> SynthScene:
    """Generate one scene: the canonical row plus generator-side ground truth."""
    return _assemble(_draw(seed, variant, image_size, cfg), cfg.corrupt)


def make_scenes(seed: int, variant: str, image_size: tuple[int, int] | None, cfg: SynthConfig,
                corruptions: list[Corruption]) -> list[SynthScene]:
    """``make_scene(seed, variant, image_size, replace(cfg, corrupt=c))`` for each ``c``, the scene drawn once."""
    return list(iter_scenes(seed, variant, image_size, cfg, corruptions))


def iter_scenes(seed: int, variant: str, image_size: tuple[int, int] | None, cfg: SynthConfig,
                corruptions: Iterable[Corruption]) -> Iterator[SynthScene]:
    """``make_scenes`` one row at a time (the scene drawn once, on the first row asked for)."""
    drawn: _Drawn | None = None
    for c in corruptions:
        drawn = drawn or _draw(seed, variant, image_size, cfg)
        yield _assemble(drawn, c)


def _draw(seed: int, variant: str, image_size: tuple[int, int] | None, cfg: SynthConfig) -> _Drawn:
    """Every draw of a scene up to its COLMAP cloud (local frame)."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, not {variant!r}")
    # one generator per scene; independent child streams per stage, so that changing one
    # stage's settings (e.g. segmentation noise) leaves the other stages' draws unchanged
    r_house, r_cam, r_env, r_img, r_est, r_cloud, r_world = scene_rng(seed, variant).spawn(7)
    w, h = (int(image_size[0]), int(image_size[1])) if image_size is not None else cfg.default_image_size
    house, parts = house_source(r_house)
    mesh = house_mesh(house, parts)
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)

    rng = r_cam
    n = int(rng.integers(cfg.n_views[0], cfg.n_views[1] + 1))
    f_range = cfg.focal_over_width_2025 if variant == "2025" else cfg.focal_over_width_2026
    f = rng.uniform(*f_range) * w
    if variant == "2025":  # one phone, one shared camera
        Ks = [camlib.intrinsics(f, w, h)] * n
    else:
        Ks = [camlib.intrinsics(f * rng.uniform(0.97, 1.03), w, h) for _ in range(n)]
    true = camlib.true_cameras(rng, lo, hi, Ks, (w, h), cfg)
    true = [true[i] for i in rng.permutation(n)]  # row order (sorted ids) is not angular order
    env = environment(r_env, lo, hi, true, cfg)

    bufs: list[Buffers] = [render_buffers(cam, mesh, env) for cam in true]
    r_gest, r_ade, r_depth = r_img.spawn(3)
    windows = r_ade.random() < cfg.ade_window_prob
    doors = r_ade.random() < cfg.ade_door_prob
    gestalt, ade, depth, scales = [], [], [], []
    for cam, buf in zip(true, bufs):
        gestalt.append(gestalt_image(r_gest, cam, buf, mesh, house, cfg))
        u = r_ade.random()
        house_class = ("building;edifice" if u < cfg.ade_building_prob else
                       "wall" if u < cfg.ade_building_prob + cfg.ade_wall_prob else "house")
        ade.append(ade_image(r_ade, buf, mesh, house_class, windows, doors, cfg))
        mm, s = depth_image(r_depth, buf, cfg)
        depth.append(mm)
        scales.append(s)

    est = camlib.colmap_estimates(r_est, true, shared=(variant == "2025"), cfg=cfg)
    bpo, aligned = camlib.bpo_cameras(r_est, est, cfg)
    cloud: Cloud = make_cloud(r_cloud, mesh, env, true, est, bufs, cfg,
                              density_scale=cfg.density_scale_2026 if variant == "2026" else 1.0)
    return _Drawn(seed, variant, cfg, house, mesh, true, bufs, gestalt, ade, depth, scales, est, bpo, aligned,
                  cloud, env)


def _assemble(d: _Drawn, corrupt: Corruption) -> SynthScene:
    """The row of a drawn scene with the corruptions ``corrupt`` applied (``corrupt.py``), in the world frame."""
    seed, variant, cfg, house, mesh, env = d.seed, d.variant, d.cfg, d.house, d.mesh, d.env
    true, bufs, gestalt, ade, depth, scales = d.true, d.bufs, d.gestalt, d.ade, d.depth, d.scales
    est, bpo, aligned, cloud = d.est, d.bpo, d.aligned, d.cloud
    n = n_drawn = len(true)
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    r_world = scene_rng(seed, variant).spawn(7)[6]
    sel = np.arange(n)
    if not corrupt.is_clean():  # its own stream (a ninth child): the clean scene's draws stay as they were
        parts = corrupt_parts(scene_rng(seed, variant).spawn(8)[7],
                              SceneParts(gestalt, ade, depth, est, bpo, cloud, _hidden_vertices(true, bufs, house, cfg),
                                         sel), corrupt, ade_house=[b.label == HOUSE for b in bufs])
        gestalt, ade, depth, est, bpo, cloud, sel = (parts.gestalt, parts.ade, parts.depth, parts.colmap,
                                                     parts.row_cams, parts.cloud, parts.views)
        true, bufs, aligned, scales, n = [true[i] for i in sel], [bufs[i] for i in sel], aligned[sel], \
            [scales[i] for i in sel], len(sel)
    rng = r_world

    # world frame: axis convention, random yaw about up, random offset
    yaw = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    A = AXES[variant] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    o = AXES[variant] @ np.array([rng.uniform(*cfg.world_offset_xy), rng.uniform(*cfg.world_offset_xy),
                                  rng.uniform(*cfg.world_offset_up)])
    to_w = lambda x: np.asarray(x, dtype=np.float64).reshape(-1, 3) @ A.T + o
    true_w = [_to_world(cam, A, o) for cam in true]
    est_w = [_to_world(cam, A, o) for cam in est]
    bpo_w = [_to_world(cam, A, o) for cam in bpo]

    ids = _image_ids(rng, n_drawn)  # sorted; view k gets ids[k]
    pose_only = np.zeros(n_drawn, dtype=bool)
    if variant == "2026":
        pose_only = rng.random(n_drawn) < rng.uniform(*cfg.pose_only_prob)
        if pose_only.all():
            pose_only[rng.integers(n_drawn)] = False
    ids, pose_only = [ids[i] for i in sel], pose_only[sel]  # the views a corruption kept
    if variant == "2026" and pose_only.all():
        pose_only[0] = False
    names = ids if variant == "2025" else [f"{i}.jpg" for i in ids]
    model = SparseModel(
        names=list(names), cameras=est_w, camera_of=np.zeros(n, dtype=np.int64) if variant == "2025" else np.arange(n),
        xyz=to_w(cloud.xyz), rgb=cloud.rgb, error=cloud.error, obs_point=cloud.obs_point,
        obs_image=cloud.obs_image, obs_uv=cloud.obs_uv,
    )
    blob = model_zip(model, binary=(variant == "2025"))

    zero3, zero31 = np.zeros((3, 3), np.float32), np.zeros((3, 1), np.float32)
    row: dict[str, Any] = {
        "order_id": order_id_of(seed, variant),
        "image_ids": ids,
        "gestalt": [Image.fromarray(g) for g in gestalt],
        "ade": [Image.fromarray(a) for a in ade],
        "depth": [Image.fromarray(d_) for d_ in depth],
        "K": [zero3.copy() if p else cam.K.astype(np.float32) for cam, p in zip(bpo_w, pose_only)],
        "R": [zero3.copy() if p else cam.R.astype(np.float32) for cam, p in zip(bpo_w, pose_only)],
        "t": [zero31.copy() if p else cam.t.reshape(3, 1).astype(np.float32) for cam, p in zip(bpo_w, pose_only)],
        "wf_vertices": to_w(house.wf_vertices).tolist(),
        "wf_edges": np.asarray(house.wf_edges, dtype=np.int64).reshape(-1, 2).tolist(),
        "wf_classifications": [int(x) for x in np.asarray(house.wf_classes).reshape(-1)],
    }
    if variant == "2025":
        row["colmap_binary"] = blob
    else:
        row["colmap"] = blob
        row["pose_only_in_colmap"] = [bool(p) for p in pose_only]
    stats = {"views": n, "points": len(cloud.xyz), "kind": getattr(house, "kind", ""),
             "trees": len(env.trees), "cars": len(env.cars), "dropped_planes": cloud.dropped_planes,
             "cam_dist": [float(np.linalg.norm((cam.center - (lo + hi) / 2)[:2])) for cam in true]}
    seen = [vertex_visibility(cam, buf, house.wf_vertices, cfg) for cam, buf in zip(true, bufs)]
    stats["gt_vertex_views"] = np.sum([s_ for s_, _ in seen], axis=0).astype(np.int64).reshape(-1)
    stats["gt_vertex_views_clear"] = np.sum([s_ & ~o for s_, o in seen], axis=0).astype(np.int64).reshape(-1)
    return SynthScene(row, A, o, true_w, est_w, aligned, np.array(scales), cloud.source, cloud.dropped_planes, stats)


def make_row(seed: int, variant: str = "2025", image_size: tuple[int, int] | None = None,
             cfg: SynthConfig = SynthConfig()) -> dict:
    """One canonical row, exactly as a decoded hub row; ``image_size`` = (W, H), default ``cfg.default_image_size``."""
    return make_scene(seed, variant, image_size, cfg).row
