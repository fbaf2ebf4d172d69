"""The one place for pinhole projection, unprojection and frames.

Conventions (as in HoHo rows): metres, world->camera ``x_cam = R @ x_world + t``,
pixel ``(u, v)`` with ``u`` to the right and ``v`` down, camera looking along ``+z``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: intrinsics ``K`` (3x3, pixels), pose ``R``, ``t`` (world->camera)."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates (``-R^T t``)."""
        return -self.R.T @ self.t

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return self.width, self.height

    def resized(self, width: int, height: int) -> "Camera":
        """The same camera for an image resized to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        return Camera(K, self.R, self.t, int(width), int(height))

    def project(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points (N, 3) -> pixel coordinates (N, 2) and depths (N,)."""
        return project(xyz, self.K, self.R, self.t)

    def unproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Lift pixels (N, 2) with z-depths (N,) to world points (N, 3)."""
        return unproject(uv, depth, self.K, self.R, self.t)

    def in_image(self, uv: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
        """Mask of pixels inside the image (and in front of the camera when ``z`` given)."""
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)
        if z is not None:
            ok &= z > 1e-6
        return ok


def project(xyz: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3) to pixels (N, 2); also returns camera z (N,).

    Points behind the camera get non-finite or meaningless pixels: mask them with ``z > 0``.
    """
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    cam = xyz @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(1, 3)
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = cam @ np.asarray(K, dtype=np.float64).T
        uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, z


def unproject(uv: np.ndarray, depth: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Lift pixels (N, 2) at z-depth (N,) to world points (N, 3)."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    depth = np.asarray(depth, dtype=np.float64).reshape(-1)
    pix = np.column_stack([uv, np.ones(len(uv))])
    rays = pix @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T
    cam = rays * depth[:, None]
    R = np.asarray(R, dtype=np.float64)
    return (cam - np.asarray(t, dtype=np.float64).reshape(1, 3)) @ R


def up_from_cameras(rotations: np.ndarray, snap_deg: float = 20.0) -> np.ndarray:
    """World up direction estimated from camera rotations (K, 3, 3).

    Ground-level cameras have image ``v`` (camera ``+y``) pointing roughly down, so
    up is the mean of ``-R^T e_y``; it is snapped to the nearest signed axis when within
    ``snap_deg``. Works for Y-down (2025) and Y-up (2026) frames alike.
    """
    R = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    up = -R[:, 1, :].mean(axis=0)  # rows of R are the camera axes in world coordinates
    up /= np.linalg.norm(up) + 1e-12
    axis = int(np.argmax(np.abs(up)))
    snapped = np.zeros(3)
    snapped[axis] = np.sign(up[axis])
    if np.degrees(np.arccos(np.clip(up @ snapped, -1, 1))) <= snap_deg:
        return snapped
    return up


def look_at(center: np.ndarray, target: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World->camera ``(R, t)`` of a camera at ``center`` looking at ``target`` with world ``up``."""
    center = np.asarray(center, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - center
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))  # image right
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # image down
    R = np.stack([x, y, z])
    return R, -R @ center


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix about a unit ``axis`` by ``angle`` radians."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)
