"""Lifting 2D vertices of one view to 3D.

A vertex takes the depth of the nearest projected COLMAP point observed by the view
(within ``colmap_search_px``), else of the nearest pixel of the sparse depth map within a
``depth_search_radius`` window, else of the monocular depth scaled to the sparse depth by
the median ratio over the ADE house mask. It is then unprojected with the same camera.
Pixel coordinates of points are rounded as the official baseline does.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s23dr.colors import ADE, ADE_HOUSE_CLASSES
from s23dr.geometry import Camera
from s23dr.sample import Points, View

from .detect import Memo, cached, color_mask
from .params import Params


@dataclass(frozen=True)
class SparseDepth:
    """COLMAP points of a view projected with its camera (integer pixels, z) and the monocular depth scale."""

    uv: np.ndarray  # (M, 2) int64 pixel of each projected point, in projection order
    z: np.ndarray  # (M,) float32 depth of each
    scale: float  # median ratio sparse / monocular depth on the house mask (1 when undefined)


def view_camera(view: View, params: Params) -> Camera:
    """The camera used for lifting: BPO when asked for and available, else COLMAP."""
    return view.bpo if params.camera == "bpo" and view.bpo is not None else view.colmap


def house_mask(ade: np.ndarray) -> np.ndarray:
    """The official house mask (wall, house, building, door, window), matched as the official does."""
    mask = np.zeros(ade.shape[:2], dtype=bool)
    for cls in ADE_HOUSE_CLASSES:
        mask |= color_mask(ade, ADE[cls]) > 0
    return mask


def sparse_depth(view: View, points: Points, cam: Camera, depth_cap: float) -> SparseDepth:
    """Project the view's observed points and fit the scale of its monocular depth."""
    h, w = view.depth.shape
    uv, z = cam.project(points.xyz[view.point_idx])
    front = z > 0
    pix = np.rint(uv[front]).astype(np.int64)
    z = z[front]
    inside = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
    pix, z = pix[inside], z[inside].astype(np.float32)

    sparse = np.zeros((h, w), dtype=np.float32)
    sparse[pix[:, 1], pix[:, 0]] = z  # later points overwrite earlier ones, as in the official
    depth = view.depth.astype(np.float64)
    ok = (sparse > 0) & house_mask(view.ade) & (depth < depth_cap) & (sparse < depth_cap) & (depth > 0)
    scale = float(np.median(sparse[ok] / depth[ok])) if ok.any() else 1.0
    return SparseDepth(pix, z, scale)


def vertex_depths(xy: np.ndarray, sd: SparseDepth, mono: np.ndarray, params: Params) -> np.ndarray:
    """(N,) float32 depth of each vertex by the three-level priority of the official."""
    h, w = mono.shape
    px_scale = params.px_scale(w)
    px = np.rint(xy.astype(np.float32)).astype(np.int64)
    px[:, 0] = np.clip(px[:, 0], 0, w - 1)
    px[:, 1] = np.clip(px[:, 1], 0, h - 1)
    depth = np.zeros(len(xy), dtype=np.float32)
    todo = np.ones(len(xy), dtype=bool)
    if len(sd.z):
        d2 = ((px[:, None, :] - sd.uv[None, :, :]) ** 2).sum(axis=2)
        nearest = d2.argmin(axis=1)
        found = d2[np.arange(len(xy)), nearest] <= (params.colmap_search_px * px_scale) ** 2
        depth[found] = sd.z[nearest[found]]
        todo = ~found
    if todo.any() and len(sd.z):
        # The sparse map holds one (the last written) depth per pixel; scan a square window.
        flat = sd.uv[:, 1] * w + sd.uv[:, 0]
        rev_first = np.unique(flat[::-1], return_index=True)[1]
        last = len(flat) - 1 - rev_first  # index of the last point written to each pixel, row-major
        cells, cz = sd.uv[last], sd.z[last]
        q = px[todo]
        r = round(params.depth_search_radius * px_scale)
        inwin = (np.abs(cells[None, :, 0] - q[:, None, 0]) <= r) & (np.abs(cells[None, :, 1] - q[:, None, 1]) <= r)
        d2 = np.where(inwin, ((cells[None] - q[:, None]) ** 2).sum(axis=2), np.iinfo(np.int64).max)
        best = d2.argmin(axis=1)
        hit = inwin[np.arange(len(q)), best]
        idx = np.flatnonzero(todo)
        depth[idx[hit]] = cz[best[hit]]
        todo[idx[hit]] = False
    depth[todo] = sd.scale * mono[px[todo, 1], px[todo, 0]].astype(np.float64)
    return depth


def lift_view(view: View, points: Points, xy: np.ndarray, params: Params, memo: Memo | None = None) -> np.ndarray:
    """(N, 3) world positions of the 2D vertices ``xy`` (N, 2) of ``view``."""
    cam = view_camera(view, params)
    sd: SparseDepth = cached(memo, ("sparse", params.camera, params.depth_cap), sparse_depth, view, points, cam,
                            params.depth_cap)
    depth = vertex_depths(xy, sd, view.depth, params)
    return cam.unproject(xy.astype(np.float32), depth)
