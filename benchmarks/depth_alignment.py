"""How well each depth fit of ``fusion.py`` aligns the monocular depth maps to the COLMAP cloud.

    python benchmarks/depth_alignment.py --data data/val25 --data data/val26 --scenes 100

Per view and fit (``scale``: the median ratio that the depth fallback uses; ``scale_shift``;
``plane``; ``none``: the map as it is), two numbers:

- *held-out error*: the fit made on a random half of the COLMAP points the view observes,
  the |camera depth - aligned map depth| of the other half (median and p90, metres, and
  relative to the depth), both halves in turn;
- *vertex error*: for each GT vertex the view shows as a Gestalt vertex dot (one within 16 px
  at 1024 px width of its projection), the distance from the vertex to its pixel lifted with the
  25th percentile of the aligned map's valid depths within 3 px (the depth fallback's rule;
  vertices lie on depth edges, where the map often holds the background).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from itertools import islice
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.data import iter_rows  # noqa: E402
from s23dr.pointnet.fusion import FITS, DepthFit, FusionConfig, _normalised, fit_depth  # noqa: E402
from s23dr.pointnet.multiview import MultiViewConfig, scene_dots  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402
from s23dr.sample import Scene  # noqa: E402


def _map_depth(view, px: np.ndarray, fit: DepthFit) -> np.ndarray:
    d = view.depth[px[:, 1], px[:, 0]].astype(np.float64)
    u, v = _normalised(px + 0.5, view.colmap.width, view.colmap.height)
    return np.where(d > 0, fit.apply(d, u, v), np.nan)


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True)
    ap.add_argument("--scenes", type=int, default=100)
    args = ap.parse_args()
    fits = ("none", *FITS)
    rng = np.random.default_rng(0)
    for src in args.data:
        held = {f: [] for f in fits}
        rel = {f: [] for f in fits}
        vert = {f: [] for f in fits}
        for row in islice(iter_rows(src), args.scenes):
            scene = Scene.from_row(row)
            xyz = scene.points.xyz
            dots = scene_dots(scene, MultiViewConfig(), depth=False)
            for vi, view in enumerate(scene.views):
                obs = np.asarray(view.point_idx, np.int64)
                if len(obs) < 40:
                    continue
                half = rng.random(len(obs)) < 0.5
                cam = view.colmap
                uv, z = cam.project(scene.gt.vertices)
                inside = cam.in_image(uv, z) & np.isfinite(uv).all(axis=1)
                sel = dots.view == vi
                if sel.any() and inside.any():
                    seen = cKDTree(dots.uv[sel]).query(uv[inside])[0] <= 16 * cam.width / 1024
                    inside[np.flatnonzero(inside)[~seen]] = False
                else:
                    inside[:] = False
                gpx = np.floor(uv[inside]).astype(np.int64)
                win = np.zeros(len(gpx))
                for k, (x, y) in enumerate(gpx):
                    w = view.depth[max(y - 3, 0): y + 4, max(x - 3, 0): x + 4]
                    w = w[w > 0]
                    win[k] = np.percentile(w, 25) if len(w) else 0.0
                for f in fits:
                    for a, b in ((half, ~half), (~half, half)):
                        if f == "none":
                            fit = DepthFit(1.0)
                        else:
                            fit = fit_depth(dataclasses.replace(view, point_idx=obs[a]), xyz, FusionConfig(fit=f))
                        if fit is None:
                            continue
                        puv, pz = cam.project(xyz[obs[b]])
                        ok = cam.in_image(puv, pz)
                        ppx = np.floor(puv[ok]).astype(np.int64)
                        err = _map_depth(view, ppx, fit) - pz[ok]
                        held[f].append(np.abs(err))
                        rel[f].append(np.abs(err) / pz[ok])
                    fit = DepthFit(1.0) if f == "none" else fit_depth(view, xyz, FusionConfig(fit=f))
                    if fit is None or not len(gpx):
                        continue
                    u, v = _normalised(gpx + 0.5, cam.width, cam.height)
                    zz = np.where(win > 0, fit.apply(win, u, v), np.nan)
                    good = np.isfinite(zz) & (zz > 0)
                    if good.any():
                        lifted = cam.unproject(gpx[good] + 0.5, zz[good])
                        vert[f].append(np.linalg.norm(lifted - scene.gt.vertices[inside][good], axis=1))
        print(f"{src} ({args.scenes} scenes)")
        print(f"  {'fit':<12} {'held-out |dz| median / p90 (m)':>31} {'relative median':>16} {'vertex error p25 / median (m)':>30}")
        for f in fits:
            h, r, v = (np.concatenate(x) if x else np.zeros(0) for x in (held[f], rel[f], vert[f]))
            h, r = h[np.isfinite(h)], r[np.isfinite(r)]
            print(f"  {f:<12} {np.median(h):>19.3f} / {np.percentile(h, 90):.3f} {np.median(r):>16.3f} "
                  f"{np.percentile(v, 25):>19.2f} / {np.median(v):.2f}")


if __name__ == "__main__":
    main()
