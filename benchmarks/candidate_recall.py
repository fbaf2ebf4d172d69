"""Stage-1 candidate recall of each route (``stage1.ROUTES``), side by side on the same scenes.

    python benchmarks/candidate_recall.py --data data/val25 --data data/val26 --scenes 100 \
        --routes paper,colmap,fused --figure docs/figures/stage1/recall.png --json recall.json

Per route and source: the share of GT vertices with a candidate within 1 m and within 0.5 m
(pooled over the GT vertices of all scenes; the per-scene mean in brackets, as the patch
summaries of ``dataset_gen`` print it), candidates per scene (from depth: the depth fallback's),
points added by the fusion per scene, and Stage-1 seconds per scene (fusion included, decoding
not). The figure shows the recall against the radius, one curve per route and source.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from itertools import islice
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.data import iter_rows  # noqa: E402
from s23dr.pointnet.stage1 import ROUTES, run_stage1  # noqa: E402
from s23dr.sample import Scene  # noqa: E402

RADII = np.linspace(0.0, 2.0, 41)


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True, help="a source with GT (repeatable)")
    ap.add_argument("--scenes", type=int, default=100, help="first N scenes of each --data")
    ap.add_argument("--routes", default=",".join(ROUTES), help=f"comma-separated, of {', '.join(ROUTES)}")
    ap.add_argument("--figure", type=Path, help="recall-vs-radius PNG")
    ap.add_argument("--json", type=Path, help="the numbers as JSON")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    routes = [r.strip() for r in args.routes.split(",") if r.strip()]
    unknown = [r for r in routes if r not in ROUTES]
    if unknown:
        ap.error(f"unknown routes {unknown}; choose from {sorted(ROUTES)}")
    result: dict[str, dict[str, dict]] = {}
    for src in args.data:
        acc = {r: {"d": [], "recall_1m": [], "n": [], "n_depth": [], "n_added": [], "t": []} for r in routes}
        rows = list(islice(iter_rows(src), args.scenes))
        for row in tqdm(rows, desc=src, unit="scene"):
            scene = Scene.from_row(row)
            gv = scene.gt.vertices
            for r in routes:
                t0 = time.perf_counter()
                s, cands = run_stage1(scene, ROUTES[r])
                a = acc[r]
                a["t"].append(time.perf_counter() - t0)
                d = cKDTree(cands.centers).query(gv)[0] if len(cands) else np.full(len(gv), np.inf)
                a["d"].append(d)
                a["recall_1m"].append(float((d <= 1.0).mean()))
                a["n"].append(len(cands))
                a["n_depth"].append(int(cands.from_depth.sum()))
                a["n_added"].append(len(s.points) - len(scene.points))
        result[src] = {}
        for r in routes:
            a = acc[r]
            d = np.concatenate(a["d"])
            result[src][r] = {
                "scenes": len(rows), "gt_vertices": len(d),
                "recall_1m": float((d <= 1.0).mean()), "recall_05m": float((d <= 0.5).mean()),
                "recall_1m_scene_mean": float(np.mean(a["recall_1m"])),
                "candidates_per_scene": float(np.mean(a["n"])), "from_depth_per_scene": float(np.mean(a["n_depth"])),
                "fused_points_per_scene": float(np.mean(a["n_added"])), "seconds_per_scene": float(np.mean(a["t"])),
                "curve": [float((d <= x).mean()) for x in RADII],
            }
    for src, by_route in result.items():
        base = by_route[routes[0]]["candidates_per_scene"]
        print(f"{src} ({next(iter(by_route.values()))['scenes']} scenes, "
              f"{next(iter(by_route.values()))['gt_vertices']} GT vertices)")
        print(f"  {'route':<14} {'recall@1m':>14} {'recall@0.5m':>11} {'cands/scene':>11} {'x ' + routes[0]:>9} "
              f"{'depth':>6} {'fused pts':>9} {'s/scene':>8}")
        for r, m in by_route.items():
            print(f"  {r:<14} {m['recall_1m']:>7.3f} ({m['recall_1m_scene_mean']:.3f}) {m['recall_05m']:>11.3f} "
                  f"{m['candidates_per_scene']:>11.1f} {m['candidates_per_scene'] / max(base, 1e-9):>8.2f}x "
                  f"{m['from_depth_per_scene']:>6.1f} {m['fused_points_per_scene']:>9.0f} {m['seconds_per_scene']:>8.3f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"radii": RADII.tolist(), "result": result}, indent=1))
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(result), figsize=(5.5 * len(result), 4.2), squeeze=False)
        for ax, (src, by_route) in zip(axes[0], result.items()):
            for r, m in by_route.items():
                ax.plot(RADII, m["curve"], label=f"{r} ({m['candidates_per_scene']:.0f}/scene)")
            ax.axvline(1.0, color="grey", lw=0.8, ls=":")
            ax.axhline(0.9, color="grey", lw=0.8, ls=":")
            ax.set(title=f"{src}: Stage-1 candidate recall", xlabel="radius (m)", ylabel="GT vertices with a candidate",
                   ylim=(0, 1), xlim=(0, RADII[-1]))
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="lower right")
        fig.tight_layout()
        args.figure.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.figure, dpi=110)
        print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
