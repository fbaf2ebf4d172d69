"""Write a sparse COLMAP model as the zipped bytes a HoHo row carries.

The model is first written as COLMAP's text format (``cameras.txt``, ``images.txt``,
``points3D.txt``), read back with pycolmap, and written by pycolmap as binary (2025 rows,
``colmap_binary``) or text (2026 rows, ``colmap``). Only the three classic files go into
the ZIP, as in the real data.
"""
from __future__ import annotations

import io
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import Camera


@dataclass(frozen=True)
class SparseModel:
    """What a COLMAP model holds, as arrays.

    ``cameras[i]`` is the estimated camera of image ``names[i]``; ``camera_of[i]`` is the
    index of the intrinsics it shares (2025 data has one shared COLMAP camera).
    Observation ``k`` says point ``obs_point[k]`` is seen by image ``obs_image[k]`` at
    pixel ``obs_uv[k]``.
    """

    names: list[str]
    cameras: list[Camera]
    camera_of: np.ndarray
    xyz: np.ndarray
    rgb: np.ndarray
    error: np.ndarray
    obs_point: np.ndarray
    obs_image: np.ndarray
    obs_uv: np.ndarray


def model_zip(model: SparseModel, binary: bool) -> bytes:
    """The ZIP bytes of ``model``: ``.bin`` files when ``binary`` else ``.txt`` files."""
    import pycolmap

    with tempfile.TemporaryDirectory() as tmp:
        txt, out = Path(tmp, "txt"), Path(tmp, "out")
        txt.mkdir()
        out.mkdir()
        _write_text(model, txt)
        rec = pycolmap.Reconstruction(str(txt))
        if binary:
            rec.write_binary(str(out))
        else:
            rec.write_text(str(out))
        ext = "bin" if binary else "txt"
        buf = io.BytesIO()
        # Fixed timestamps keep the bytes deterministic.
        with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name in ("cameras", "images", "points3D"):
                info = zipfile.ZipInfo(f"{name}.{ext}", date_time=(2025, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, Path(out, f"{name}.{ext}").read_bytes())
        return buf.getvalue()


def _write_text(m: SparseModel, folder: Path) -> None:
    n_img = len(m.names)
    # cameras.txt: one PINHOLE camera per distinct intrinsics index
    cam_lines = ["# Camera list with one line of data per camera:\n"]
    for cid in np.unique(m.camera_of):
        cam = m.cameras[int(np.flatnonzero(m.camera_of == cid)[0])]
        K = cam.K
        cam_lines.append(
            f"{int(cid) + 1} PINHOLE {cam.width} {cam.height} "
            f"{K[0, 0]:.6f} {K[1, 1]:.6f} {K[0, 2]:.6f} {K[1, 2]:.6f}\n"
        )
    Path(folder, "cameras.txt").write_text("".join(cam_lines))

    # observations grouped by image, in a stable order; point2D index = rank within image
    order = np.lexsort((m.obs_point, m.obs_image))
    obs_img, obs_pt, obs_uv = m.obs_image[order], m.obs_point[order], m.obs_uv[order]
    starts = np.searchsorted(obs_img, np.arange(n_img + 1))
    p2d_idx = np.arange(len(obs_img)) - starts[obs_img]

    img_lines = ["# Image list with two lines of data per image:\n"]
    for i, (name, cam) in enumerate(zip(m.names, m.cameras)):
        qx, qy, qz, qw = Rotation.from_matrix(cam.R).as_quat()
        tx, ty, tz = cam.t
        img_lines.append(
            f"{i + 1} {qw:.12f} {qx:.12f} {qy:.12f} {qz:.12f} {tx:.9f} {ty:.9f} {tz:.9f} "
            f"{int(m.camera_of[i]) + 1} {name}\n"
        )
        a, b = starts[i], starts[i + 1]
        uv, pid = obs_uv[a:b], obs_pt[a:b] + 1
        img_lines.append(" ".join(f"{u:.3f} {v:.3f} {p}" for (u, v), p in zip(uv.tolist(), pid.tolist())) + "\n")
    Path(folder, "images.txt").write_text("".join(img_lines))

    # points3D.txt: tracks as (image id, point2D idx) pairs, sorted by point
    by_pt = np.argsort(obs_pt, kind="stable")
    tr_pt, tr_img, tr_idx = obs_pt[by_pt], obs_img[by_pt] + 1, p2d_idx[by_pt]
    bounds = np.searchsorted(tr_pt, np.arange(len(m.xyz) + 1))
    pairs = [f"{a} {b}" for a, b in zip(tr_img.tolist(), tr_idx.tolist())]
    pt_lines = ["# 3D point list with one line of data per point:\n"]
    xyz, rgb, err = m.xyz.tolist(), m.rgb.astype(int).tolist(), m.error.tolist()
    for p in range(len(xyz)):
        a, b = bounds[p], bounds[p + 1]
        if a == b:
            continue  # COLMAP drops points without observations
        (x, y, z), (r, g, bl) = xyz[p], rgb[p]
        pt_lines.append(f"{p + 1} {x:.6f} {y:.6f} {z:.6f} {r} {g} {bl} {err[p]:.4f} {' '.join(pairs[a:b])}\n")
    Path(folder, "points3D.txt").write_text("".join(pt_lines))
