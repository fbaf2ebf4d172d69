"""Tiny, fast canonical HoHo rows for unit tests (both variants, malformed-row edits).

``tiny_row(variant)`` builds one gable-roof house, a few cameras around it, a few hundred
COLMAP points on its faces and ray-cast gestalt/ade/depth rasters of a few dozen pixels,
in exactly the decoded hub schema (``docs/hoho_format.md`` §1):

- ``"2025"``: Y-down world, ``colmap_binary`` (binary ZIP), COLMAP image name = image id,
  a BPO camera (K/R/t float32) for every view.
- ``"2026"``: Y-up world, ``colmap`` (text ZIP), image names ``<id>.jpg``,
  ``pose_only_in_colmap`` with all-zero K/R/t on the pose-only views.

``raster_sizes`` saves a modality at another size than the COLMAP camera (as real rows can).
Rows are deterministic in ``seed``. The full synthetic generator is ``s23dr.synth``.
"""
from __future__ import annotations

import io
import zipfile
from typing import Any, Iterable, Mapping

import numpy as np
from PIL import Image

from s23dr.colors import ADE, GESTALT
from s23dr.geometry import Camera, look_at, project, rotation_about
from s23dr.synth.colmap_model import SparseModel, model_zip

#: GT wireframe of the house in local (x, height, z) metres and its edge classes.
HOUSE_VERTICES = np.array(
    [[-4, 3, -3], [4, 3, -3], [4, 3, 3], [-4, 3, 3], [-4, 5, 0], [4, 5, 0]], dtype=np.float64
)
HOUSE_EDGES = np.array([[0, 1], [2, 3], [0, 4], [3, 4], [1, 5], [2, 5], [4, 5]])
HOUSE_CLASSES = np.array([2, 2, 5, 5, 5, 5, 6])  # eave, rake, ridge
_EDGE_GESTALT = {2: "eave", 5: "rake", 6: "ridge"}
_VERTEX_GESTALT = {0: "eave_end_point", 1: "eave_end_point", 2: "eave_end_point",
                   3: "eave_end_point", 4: "apex", 5: "apex"}


def _faces() -> list[tuple[np.ndarray, str]]:
    """House triangles (local coords) with their gestalt class."""
    g = np.array([[-4, 0, -3], [4, 0, -3], [4, 0, 3], [-4, 0, 3]], dtype=np.float64)
    e, r = HOUSE_VERTICES[:4], HOUSE_VERTICES[4:]
    quads = [
        ((e[0], e[1], r[1], r[0]), "roof"), ((e[3], e[2], r[1], r[0]), "roof"),
        ((g[0], g[1], e[1], e[0]), "horizontal_siding"), ((g[3], g[2], e[2], e[3]), "horizontal_siding"),
        ((g[0], g[3], e[3], e[0]), "brick"), ((g[1], g[2], e[2], e[1]), "brick"),
    ]
    tris = [((e[0], e[3], r[0]), "brick"), ((e[1], e[2], r[1]), "brick")]
    for (a, b, c, d), cls in quads:
        tris += [((a, b, c), cls), ((a, c, d), cls)]
    return [(np.array(t), cls) for t, cls in tris]


def _frame(variant: str) -> np.ndarray:
    """Local (x, height, z) -> world matrix: Y-down for 2025, Y-up for 2026."""
    return np.diag([1.0, -1.0, 1.0]) if variant == "2025" else np.eye(3)


def _raycast(cam: Camera, tris: list[tuple[np.ndarray, str]], up: np.ndarray):
    """Per pixel: hit face index (-1 none, -2 ground), camera z-depth (m)."""
    W, H = cam.size
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(W * H)], axis=1)
    dirs = (pix @ np.linalg.inv(cam.K).T) @ cam.R  # world ray per pixel, camera z = 1
    origin = cam.center
    best = np.full(W * H, np.inf)
    label = np.full(W * H, -1)
    for k, (t, _) in enumerate(tris):
        e1, e2 = t[1] - t[0], t[2] - t[0]
        p = np.cross(dirs, e2)
        det = p @ e1
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = origin - t[0]
            a = (p @ s) * inv
            q = np.cross(s, e1)
            b = (dirs @ q) * inv
            z = (q @ e2) * inv
        hit = (np.abs(det) > 1e-12) & (a >= 0) & (b >= 0) & (a + b <= 1) & (z > 0) & (z < best)
        best[hit], label[hit] = z[hit], k
    with np.errstate(divide="ignore", invalid="ignore"):
        zg = -(origin @ up) / (dirs @ up)  # ground plane: x . up = 0
    ground = (label < 0) & (zg > 0) & np.isfinite(zg)
    best[ground], label[ground] = zg[ground], -2
    best[label == -1] = 0.0
    return label.reshape(H, W), best.reshape(H, W)


def _rasters(cam: Camera, tris, up, world_v: np.ndarray):
    """Gestalt, ADE (uint8 RGB) and depth (uint16 mm) images seen by ``cam``."""
    import cv2

    label, z = _raycast(cam, tris, up)
    H, W = label.shape
    gestalt = np.empty((H, W, 3), np.uint8)
    gestalt[:] = GESTALT["unclassified"]
    ade = np.empty((H, W, 3), np.uint8)
    ade[:] = ADE["sky"]
    ade[label == -2] = ADE["grass"]
    for k, (_, cls) in enumerate(tris):
        gestalt[label == k] = GESTALT[cls]
        ade[label == k] = ADE["house"]
    uv, zc = cam.project(world_v)
    if np.all(zc > 0):
        pts = np.round(uv).astype(int)
        for (i, j), c in zip(HOUSE_EDGES, HOUSE_CLASSES):
            cv2.line(gestalt, tuple(pts[i]), tuple(pts[j]), GESTALT[_EDGE_GESTALT[int(c)]], 1)
        for i, p in enumerate(pts):
            cv2.circle(gestalt, tuple(p), 1, GESTALT[_VERTEX_GESTALT[i]], -1)
    depth = np.clip(np.round(z * 1000.0), 0, 65535).astype(np.uint16)
    return gestalt, ade, depth


def _sample_points(tris, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    areas = np.array([np.linalg.norm(np.cross(t[1] - t[0], t[2] - t[0])) / 2 for t, _ in tris])
    k = rng.choice(len(tris), size=n, p=areas / areas.sum())
    a, b = rng.random(n), rng.random(n)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    T = np.stack([t for t, _ in tris])[k]
    xyz = T[:, 0] + a[:, None] * (T[:, 1] - T[:, 0]) + b[:, None] * (T[:, 2] - T[:, 0])
    rgb = np.array([GESTALT[cls] for _, cls in tris], dtype=np.uint8)[k]
    return xyz + rng.normal(0, 0.01, xyz.shape), rgb


def _png(arr: np.ndarray) -> Image.Image:
    """A decoded PIL image like the hub gives (loaded from PNG bytes)."""
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", compress_level=1)
    img = Image.open(io.BytesIO(buf.getvalue()))
    img.load()
    return img


def tiny_row(
    variant: str = "2025",
    *,
    n_views: int = 3,
    size: tuple[int, int] = (64, 48),
    n_points: int = 300,
    raster_sizes: Mapping[str, tuple[int, int]] | Iterable[tuple[str, tuple[int, int]]] | None = None,
    pose_only: tuple[int, ...] | None = None,
    seed: int = 0,
    order_id: str | None = None,
) -> dict[str, Any]:
    """One canonical row of the given ``variant`` ("2025" or "2026").

    ``raster_sizes`` maps "gestalt"/"ade"/"depth" to a saved ``(W, H)`` (resized nearest; a
    dict or ``(name, size)`` pairs);
    ``pose_only`` lists the pose-only view indices of a 2026 row (default: view 0).
    """
    if variant not in ("2025", "2026"):
        raise ValueError(f"variant must be '2025' or '2026', not {variant!r}")
    rng = np.random.default_rng(seed)
    M = _frame(variant)
    up = M @ np.array([0.0, 1.0, 0.0])
    world_v = HOUSE_VERTICES @ M.T
    tris = [(t @ M.T, cls) for t, cls in _faces()]
    W, H = size
    f = 0.9 * W
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]])
    target = up * 2.5

    ids = sorted(f"{int(x):011x}" for x in rng.integers(0, 16**11, size=n_views))
    bpo, colmap = [], []
    for i in range(n_views):
        ang = 2 * np.pi * i / n_views + rng.uniform(-0.2, 0.2) + 0.4
        horiz = np.array([np.cos(ang), 0.0, np.sin(ang)]) @ M.T * rng.uniform(13, 16)
        center = horiz + up * 1.6
        R, t = look_at(center, target, up)
        bpo.append(Camera(K, R, t, W, H))
        dR = rotation_about(rng.normal(size=3), np.radians(0.5))
        c2 = center + rng.normal(0, 0.1, 3)
        R2 = dR @ R
        colmap.append(Camera(K, R2, -R2 @ c2, W, H))

    xyz, rgb = _sample_points(tris, n_points, rng)
    obs_p, obs_i, obs_uv = [], [], []
    for i, cam in enumerate(colmap):
        uv, z = project(xyz, cam.K, cam.R, cam.t)
        ok = np.flatnonzero(cam.in_image(uv, z))
        obs_p.append(ok)
        obs_i.append(np.full(len(ok), i))
        obs_uv.append(uv[ok])
    names = list(ids) if variant == "2025" else [f"{i}.jpg" for i in ids]
    model = SparseModel(
        names=names, cameras=colmap, camera_of=np.zeros(n_views, dtype=int), xyz=xyz, rgb=rgb,
        error=np.full(len(xyz), 0.5), obs_point=np.concatenate(obs_p), obs_image=np.concatenate(obs_i),
        obs_uv=np.concatenate(obs_uv),
    )
    blob = model_zip(model, binary=variant == "2025")

    if variant == "2026":
        pose_only = (0,) if pose_only is None else pose_only
    only = [i in (pose_only or ()) for i in range(n_views)]
    row: dict[str, Any] = {"order_id": order_id or f"tiny{variant}_{seed:04d}", "image_ids": ids}
    sizes = dict(raster_sizes or {})
    import cv2

    for name in ("gestalt", "ade", "depth"):
        row[name] = []
    for i in range(n_views):
        cam = colmap[i] if only[i] else bpo[i]
        for name, arr in zip(("gestalt", "ade", "depth"), _rasters(cam, tris, up, world_v)):
            if name in sizes and tuple(sizes[name]) != (W, H):
                arr = cv2.resize(arr, tuple(sizes[name]), interpolation=cv2.INTER_NEAREST)
            row[name].append(_png(arr))
    zeros33 = np.zeros((3, 3), np.float32)
    row["K"] = [(zeros33 if only[i] else bpo[i].K.astype(np.float32)).tolist() for i in range(n_views)]
    row["R"] = [(zeros33 if only[i] else bpo[i].R.astype(np.float32)).tolist() for i in range(n_views)]
    row["t"] = [np.zeros((3, 1), np.float32).tolist() if only[i] else bpo[i].t.astype(np.float32).reshape(3, 1).tolist()
                for i in range(n_views)]
    row["wf_vertices"] = world_v.astype(np.float32).tolist()
    row["wf_edges"] = HOUSE_EDGES.tolist()
    row["wf_classifications"] = HOUSE_CLASSES.tolist()
    if variant == "2025":
        row["colmap_binary"] = blob
    else:
        row["colmap"] = blob
        row["pose_only_in_colmap"] = only
    return row


def corrupt_zip(blob: bytes) -> bytes:
    """The ZIP bytes with its central directory cut off (unreadable as a ZIP)."""
    return blob[: len(blob) // 2]


def zip_without(blob: bytes, member_prefix: str) -> bytes:
    """The ZIP with members starting with ``member_prefix`` removed."""
    src = zipfile.ZipFile(io.BytesIO(blob))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as dst:
        for info in src.infolist():
            if not info.filename.startswith(member_prefix):
                dst.writestr(info, src.read(info))
    return buf.getvalue()
