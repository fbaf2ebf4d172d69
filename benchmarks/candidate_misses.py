"""Why Stage 1 misses GT vertices: the COLMAP cloud, the Gestalt dots and the depth maps around them.

    python benchmarks/candidate_misses.py --data data/tune25 --data data/tune26 --scenes 15

A GT vertex is *missed* when no Stage-1 candidate (``--route``, a key of ``stage1.ROUTES``;
default ``colmap``: the paper's clusters plus the depth fallback) lies within ``--radius`` of
it. COLMAP points are the cloud's own, not fused depth points. For the missed ones the script
prints how many COLMAP points lie within 0.5 m (clusters need points), in how many views a
Gestalt vertex dot lies within ``--gate-px`` (at 1024 px width) of the vertex's projection
(triangulation needs two), and, per vertex, how far the blob centres lifted with each view's
scale-fitted depth map are from it (the depth fallback groups lifted blobs within 1 m).
"""
from __future__ import annotations

import argparse
import logging
import sys
from collections import Counter
from itertools import chain, islice
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.data import add_members_arg, iter_rows  # noqa: E402
from s23dr.pointnet.stage1.clusters import RECOMMENDED, scene_clusters
from s23dr.pointnet.stage1.depth_fallback import Lifted  # noqa: E402
from s23dr.pointnet.stage1 import ROUTES, run_stage1  # noqa: E402
from s23dr.pointnet.multiview import dot_view_counts  # noqa: E402
from s23dr.sample import Scene  # noqa: E402


def lifted_errors(lifted: Lifted, xyz: np.ndarray) -> np.ndarray:
    """Per point (N, 2): distance to the nearest and to the second-nearest view's nearest lifted blob."""
    out = np.full((len(xyz), 2), np.inf)
    for vi in np.unique(lifted.view):
        d = cKDTree(lifted.xyz[lifted.view == vi]).query(xyz)[0]
        both = np.sort(np.column_stack([out, d]), axis=1)
        out = both[:, :2]
    return out


def quartiles(a: np.ndarray) -> str:
    """``p25 / median / p75`` of the finite values of ``a`` (``n/a`` if none)."""
    a = a[np.isfinite(a)]
    return " / ".join(f"{x:.2f}" for x in np.percentile(a, [25, 50, 75])) if len(a) else "n/a"


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True, help="a source with GT (repeatable)")
    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=15, help="first N scenes of each --data")
    ap.add_argument("--radius", type=float, default=1.0, help="m: a GT vertex with no candidate this close is missed")
    ap.add_argument("--gate-px", type=float, default=16.0, help="px at 1024 width: a dot this close sees the vertex")
    ap.add_argument("--route", default="colmap", choices=sorted(ROUTES), help="the Stage-1 route")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    counts: Counter[str] = Counter()
    views_hist: Counter[int] = Counter()
    err_missed, err_found = [], []
    for row in chain.from_iterable(islice(iter_rows(src), args.scenes) for src in args.data):
        scene = Scene.from_row(row)
        gv = scene.gt.vertices
        _, cands = run_stage1(scene, ROUTES[args.route])
        miss = (cKDTree(cands.centers).query(gv)[0] > args.radius) if len(cands) else np.ones(len(gv), bool)
        near = (cKDTree(scene.points.xyz).query(gv)[0] <= 0.5) if len(scene.points) else np.zeros(len(gv), bool)
        n_dots = dot_view_counts(scene, gv, args.gate_px)
        lifted: list[Lifted] = []
        scene_clusters(scene, RECOMMENDED, lifted)
        errs = lifted_errors(Lifted.concat(lifted), gv)
        counts["scenes"] += 1
        counts["gt"] += len(gv)
        counts["missed"] += int(miss.sum())
        counts["missed, a COLMAP point within 0.5 m"] += int((miss & near).sum())
        counts["found, a COLMAP point within 0.5 m"] += int((~miss & near).sum())
        views_hist.update(np.minimum(n_dots[miss], 4).tolist())
        err_missed.append(errs[miss & (n_dots >= 2)])
        err_found.append(errs[~miss & (n_dots >= 2)])
    print(", ".join(f"{k} {v}" for k, v in counts.items()))
    total = max(counts["missed"], 1)
    print("missed GT vertices by views that see them as a dot: "
          + ", ".join(f"{'4+' if k == 4 else k}: {v} ({v / total:.0%})" for k, v in sorted(views_hist.items())))
    for name, e in (("missed", np.concatenate(err_missed)), ("found", np.concatenate(err_found))):
        if not len(e):
            continue
        print(f"{name} vertices seen as a dot in 2+ views ({len(e)}): lifted-blob error, nearest view "
              f"p25/median/p75 {quartiles(e[:, 0])} m, second view {quartiles(e[:, 1])} m; "
              f"both within 1 m {np.mean((e < 1.0).all(axis=1)):.0%}")


if __name__ == "__main__":
    main()
