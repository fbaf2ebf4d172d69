"""Mean HSS of several EdgeNet weight files on the same scenes, over an edge-threshold grid.

    python benchmarks/compare_edge_nets.py --data data/val25 --data data/val26 --scenes 30 \\
        --vertex-weights runs/vertex/vertex runs/edge_a/edge runs/edge_b/edge

Every scene is scored once by the VertexNet (``--vertex-weights``, at ``--vertex-threshold``);
each EdgeNet then classifies the same proposals. The first line is the pipeline without an
EdgeNet (edges by Gestalt support, ``pointnet-vertexclass``) at that vertex threshold. The
thresholds are picked on these scenes, so use scenes you do not report elsewhere.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.data import add_members_arg, iter_rows  # noqa: E402
from s23dr.metric import hss  # noqa: E402
from s23dr.pointnet.multiview import MultiViewConfig  # noqa: E402
from s23dr.pointnet.predict import ScoredScene, pipeline  # noqa: E402
from s23dr.sample import Scene  # noqa: E402


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("edge_weights", nargs="+", help="EdgeNet stems or weights/ names")
    ap.add_argument("--data", action="append", required=True, help="a source with GT (repeatable)")
    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=30, help="first N scenes of each --data")
    ap.add_argument("--vertex-weights", default="vertex_net")
    ap.add_argument("--vertex-threshold", type=float, default=0.59)
    ap.add_argument("--tta", type=int, default=1, help="VertexNet test-time rotations (PipelineConfig.tta_rotations)")
    ap.add_argument("--multiview", action="store_true", help="triangulate the vertices (PipelineConfig.multiview)")
    ap.add_argument("--dot-candidates", action="store_true", help="with --multiview: add candidates from dots")
    ap.add_argument("--grid", default="0.05:0.95:0.05", help="edge thresholds a:b:step")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    a, b, step = (float(x) for x in args.grid.split(":"))
    grid = np.round(np.arange(a, b + step / 2, step), 4)
    mv = MultiViewConfig(candidates=args.dot_candidates) if args.multiview else None
    base = pipeline("pointnet-vertexclass", use_edge_classifier=False, vertex_weights=args.vertex_weights,
                    tta_rotations=args.tta, multiview=mv)
    nets = {w: pipeline("pointnet", vertex_weights=args.vertex_weights, edge_weights=w) for w in args.edge_weights}
    no_net: list[float] = []
    scores = {w: np.zeros((0, len(grid))) for w in nets}
    for src in args.data:
        for k, row in enumerate(iter_rows(src)):
            if k >= args.scenes:
                break
            scene = Scene.from_row(row)
            gt = scene.gt
            scored = base.score(scene)
            wf = base.assemble(scored, args.vertex_threshold, 0.0)
            no_net.append(hss(wf.vertices, wf.edges, gt.vertices, gt.edges).hss)
            for w, pipe in nets.items():
                fresh = ScoredScene(scored.ctx, scored.cands, scored.xyz, scored.prob, scored.times)
                wfs = (pipe.assemble(fresh, args.vertex_threshold, t) for t in grid)
                row_scores = [hss(w_.vertices, w_.edges, gt.vertices, gt.edges).hss for w_ in wfs]
                scores[w] = np.vstack([scores[w], row_scores])
    print(f"{len(no_net)} scenes, vertex net {args.vertex_weights} at {args.vertex_threshold}, {args.tta} rotation(s)")
    print(f"{'no EdgeNet (Gestalt support)':<44} HSS {np.mean(no_net):.4f}")
    for w, s in scores.items():
        mean = s.mean(axis=0)
        best = int(np.argmax(mean))
        at = {t: mean[int(np.argmin(np.abs(grid - t)))] for t in (0.5, 0.65)}
        print(f"{w:<44} best {grid[best]:.2f}: HSS {mean[best]:.4f}   at 0.50: {at[0.5]:.4f}   at 0.65: {at[0.65]:.4f}")


if __name__ == "__main__":
    main()
