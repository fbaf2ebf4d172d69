"""Cameras of a synthetic scene: true views, their COLMAP estimate and the BPO cameras.

All functions work in the house's local frame (metres, Z up, ground z = 0). The true
camera renders the images; COLMAP holds a slightly wrong estimate of it; the BPO camera
(the row's K/R/t) equals COLMAP's for some views and is offset for the others.
"""
from __future__ import annotations

import numpy as np

from ..geometry import Camera, look_at, rotation_about
from .config import SynthConfig

UP_LOCAL = np.array([0.0, 0.0, 1.0])


def intrinsics(f: float, width: int, height: int) -> np.ndarray:
    """Pinhole K with square pixels and the principal point at the image centre."""
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def true_cameras(
    rng: np.random.Generator,
    lo: np.ndarray,
    hi: np.ndarray,
    Ks: list[np.ndarray],
    size: tuple[int, int],
    cfg: SynthConfig,
) -> list[Camera]:
    """Ground-level views around the house box ``lo``..``hi`` (local frame), one per K."""
    w, h = size
    n = len(Ks)
    centre = (lo + hi) / 2.0
    half = (hi - lo) / 2.0
    r_foot = float(np.hypot(half[0], half[1]))
    arc = np.radians(rng.uniform(*cfg.cam_arc_deg))
    start = rng.uniform(0, 2 * np.pi)
    full = arc >= 2 * np.pi - 1e-6
    steps = n if full else max(n - 1, 1)
    base = start + arc * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / steps
    cams = []
    for i in range(n):
        f = Ks[i][0, 0]
        fov = 2 * np.arctan(w / (2 * f))
        # distance at which the house roughly fills the image, then randomised
        d_fit = (2 * r_foot) / (2 * np.tan(fov / 2))
        d = np.clip(d_fit * rng.uniform(*cfg.cam_fill), *cfg.cam_distance)
        d = max(d, r_foot + cfg.cam_margin)
        ang = base[i]
        c = np.array([centre[0] + d * np.cos(ang), centre[1] + d * np.sin(ang), rng.uniform(*cfg.cam_height)])
        if rng.random() < cfg.crop_prob:
            target = lo + rng.uniform(0.1, 0.9, 3) * (hi - lo)
        else:
            target = centre + rng.uniform(-1, 1, 3) * half * cfg.look_jitter
            target[2] = rng.uniform(0.3, 0.6) * hi[2]
        R, _ = look_at(c, target, UP_LOCAL)
        roll = rotation_about(np.array([0.0, 0.0, 1.0]), np.radians(rng.normal(0, cfg.roll_deg)))
        R = roll @ R
        cams.append(Camera(Ks[i], R, -R @ c, w, h))
    return cams


def _small_rotation(rng: np.random.Generator, angle_rad: float) -> np.ndarray:
    axis = rng.normal(size=3)
    return rotation_about(axis / np.linalg.norm(axis), angle_rad)


def colmap_estimates(rng: np.random.Generator, cams: list[Camera], shared: bool, cfg: SynthConfig) -> list[Camera]:
    """COLMAP's estimate of each true camera: centre off by a few cm, < 0.5 deg, focal ~1 %."""
    out = []
    shared_scale = 1.0 + rng.normal(0, cfg.colmap_focal_sigma)
    for cam in cams:
        scale = shared_scale if shared else 1.0 + rng.normal(0, cfg.colmap_focal_sigma)
        K = cam.K.copy()
        K[0, 0] *= scale
        K[1, 1] *= scale
        ang = np.radians(np.clip(rng.normal(0, cfg.colmap_rot_sigma_deg, 3), -cfg.colmap_rot_max_deg, cfg.colmap_rot_max_deg))
        dR = rotation_about(ang / (np.linalg.norm(ang) + 1e-12), float(np.linalg.norm(ang))) if np.any(ang) else np.eye(3)
        R = dR @ cam.R
        c = cam.center + rng.normal(0, cfg.colmap_pos_sigma, 3)
        out.append(Camera(K, R, -R @ c, cam.width, cam.height))
    return out


def bpo_cameras(rng: np.random.Generator, est: list[Camera], cfg: SynthConfig) -> tuple[list[Camera], np.ndarray]:
    """BPO cameras: equal to COLMAP's with ``bpo_aligned_prob``, else offset 0.1-0.8 m and 1-3 deg.

    Returns the cameras and the boolean ``aligned`` mask. At least one view is aligned and
    at least one is offset when there are two views or more.
    """
    n = len(est)
    aligned = rng.random(n) < cfg.bpo_aligned_prob
    if n >= 2 and aligned.all():
        aligned[rng.integers(n)] = False
    if n >= 2 and not aligned.any():
        aligned[rng.integers(n)] = True
    out = []
    for cam, ok in zip(est, aligned):
        if ok:
            out.append(cam)
            continue
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        c = cam.center + direction * rng.uniform(*cfg.bpo_offset_m)
        R = _small_rotation(rng, np.radians(rng.uniform(*cfg.bpo_rot_deg))) @ cam.R
        out.append(Camera(cam.K.copy(), R, -R @ c, cam.width, cam.height))
    return out, aligned


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle of the relative rotation ``Ra Rb^T`` in degrees."""
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
