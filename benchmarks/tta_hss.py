"""Test-time turns of the VertexNet: mean HSS and VertexNet seconds per scene, per turn count, on the same scenes.

    python benchmarks/tta_hss.py --data data/tune25 --data data/tune26 --scenes 30 \\
        --method pointnet-fused-tuned --rotations 1 2 4

For each scene, Stage 1 and the patches run once; the VertexNet then runs over them with each
``--rotations`` count (``PointNetPipeline.vertex_outputs``, the code inference uses), and the
wireframe is assembled at the method's own thresholds. Prints per count the mean HSS, F1 and
IoU (``s23dr.metric.hss``), the VertexNet's median seconds per scene, and how often the
kept/dropped decision at the vertex threshold agrees with the largest count's. Choose the
count on a tune split, never on the split you report.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import replace
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.data import add_members_arg, iter_rows  # noqa: E402
from s23dr.methods import method_spec  # noqa: E402
from s23dr.metric import hss  # noqa: E402
from s23dr.sample import Scene  # noqa: E402


def measure(rows: list, method: Any, counts: list[int]) -> dict[int, dict[str, Any]]:
    """Per turn count: per-scene (HSS, F1, IoU), VertexNet seconds and kept-decision agreement with
    the largest count, for ``method`` (a ``PointNetPipeline``) at its own thresholds."""
    counts = sorted(set(counts))
    out: dict[int, dict[str, Any]] = {n: {"scores": [], "seconds": [], "agree": []} for n in counts}
    base = method.cfg
    try:
        for row in tqdm(rows, desc="scenes", unit="scene"):
            scene = Scene.from_row(row)
            method.cfg = replace(base, tta_rotations=1)
            ref = method.score(scene)  # Stage 1, patches and one VertexNet pass: the shared part
            kept: dict[int, np.ndarray] = {}
            for n in counts:
                method.cfg = replace(base, tta_rotations=n)
                t0 = time.perf_counter()
                xyz, prob, views = method.refine(ref.ctx, ref.cands, np.random.default_rng(base.seed))
                out[n]["seconds"].append(time.perf_counter() - t0)
                scored = replace(ref, xyz=xyz, prob=prob, views=views, by_vertex_set={}, fallback=None)
                wf = method.assemble(scored, base.vertex_threshold, base.edge_threshold)
                r = hss(wf.vertices, wf.edges, scene.gt.vertices, scene.gt.edges)
                out[n]["scores"].append((r.hss, r.f1, r.iou))
                kept[n] = prob >= base.vertex_threshold
            for n in counts:
                out[n]["agree"].append(float(np.mean(kept[n] == kept[counts[-1]])) if len(kept[n]) else 1.0)
    finally:
        method.cfg = base
    return out


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True, help="a source with GT (repeatable)")
    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=30, help="first N scenes of each --data")
    ap.add_argument("--method", default="pointnet-fused-tuned", help="NAME or NAME@WEIGHTS_DIR")
    ap.add_argument("--rotations", type=int, nargs="+", default=[1, 2, 4])
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    method = method_spec(args.method)
    rows = [row for src in args.data for row in islice(iter_rows(src), args.scenes)]
    res = measure(rows, method, args.rotations)
    cfg = method.cfg
    print(f"{len(rows)} scenes from {', '.join(args.data)}; {args.method} at vertex {cfg.vertex_threshold} / "
          f"edge {cfg.edge_threshold}")
    print(f"{'turns':>5} {'HSS':>7} {'F1':>7} {'IoU':>7} {'VertexNet s/scene':>18} {'kept agree':>11}")
    for n, r in res.items():
        h, f, i = np.mean(r["scores"], axis=0)
        print(f"{n:>5} {h:7.4f} {f:7.4f} {i:7.4f} {np.median(r['seconds']):18.4f} {np.mean(r['agree']):11.3f}")


if __name__ == "__main__":
    main()
