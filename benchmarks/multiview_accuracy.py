"""How much the multi-view triangulation (``s23dr/pointnet/multiview.py``) moves vertices towards the GT.

    python benchmarks/multiview_accuracy.py --data data/tune25 --data data/tune26 --scenes 60

Each scene is scored once by the pipeline without triangulation (VertexNet at
``--vertex-threshold``, ``--tta`` rotations); the kept candidates are then triangulated with
``MultiViewConfig()``. Printed: the distance of each kept vertex to its nearest GT vertex
(those within 1 m: the true ones) before and after, the share of them triangulated, and the
mean HSS of the full pipeline (``--edge-threshold``) both ways on the same scenes.
"""
from __future__ import annotations

import argparse
import logging
import sys
from itertools import chain, islice
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.data import add_members_arg, iter_rows  # noqa: E402
from s23dr.metric import hss  # noqa: E402
from s23dr.pointnet.multiview import MultiViewConfig, scene_dots, triangulate  # noqa: E402
from s23dr.pointnet.predict import ScoredScene, pipeline  # noqa: E402
from s23dr.sample import Scene  # noqa: E402


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True, help="a source with GT (repeatable)")
    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=30, help="first N scenes of each --data")
    ap.add_argument("--vertex-weights", default="vertex_net")
    ap.add_argument("--edge-weights", default="edge_net")
    ap.add_argument("--vertex-threshold", type=float, default=0.4)
    ap.add_argument("--edge-threshold", type=float, default=0.35)
    ap.add_argument("--tta", type=int, default=4)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    mv = MultiViewConfig()
    pipe = pipeline("pointnet-tta", vertex_weights=args.vertex_weights, edge_weights=args.edge_weights,
                    tta_rotations=args.tta)
    err = {"before": [], "after": []}
    used: list[bool] = []
    scores = {"before": [], "after": []}
    for row in chain.from_iterable(islice(iter_rows(src), args.scenes) for src in args.data):
        scene = Scene.from_row(row)
        gt = scene.gt
        scored = pipe.score(scene)
        keep = scored.prob >= args.vertex_threshold
        xyz, n_used = triangulate(scene, scored.xyz, mv, scene_dots(scene, mv, depth=False))
        for name, pts in (("before", scored.xyz), ("after", xyz)):
            if keep.any():
                err[name].append(cKDTree(gt.vertices).query(pts[keep])[0])
            fresh = ScoredScene(scored.ctx, scored.cands, pts, scored.prob, scored.times)
            wf = pipe.assemble(fresh, args.vertex_threshold, args.edge_threshold)
            scores[name].append(hss(wf.vertices, wf.edges, gt.vertices, gt.edges))
        if keep.any():
            true = cKDTree(gt.vertices).query(scored.xyz[keep])[0] < 1.0
            used += list(n_used[keep][true] > 0)
    d0, d1 = np.concatenate(err["before"]), np.concatenate(err["after"])
    true = d0 < 1.0
    print(f"{len(scores['before'])} scenes, {int(true.sum())} kept vertices within 1 m of a GT vertex, "
          f"{np.mean(used):.0%} of them triangulated")
    for name, d in (("VertexNet only", d0[true]), ("+ triangulation", d1[true])):
        print(f"  {name:<16} distance to GT median {np.median(d):.3f} m, mean {np.mean(d):.3f} m, "
              f"within 0.5 m {np.mean(d < 0.5):.1%}")
    for name, label in (("before", "VertexNet only"), ("after", "+ triangulation")):
        r = np.asarray(scores[name])
        print(f"  {label:<16} HSS {r[:, 0].mean():.4f}  F1 {r[:, 1].mean():.4f}  IoU {r[:, 2].mean():.4f}")


if __name__ == "__main__":
    main()
