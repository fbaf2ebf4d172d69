"""How much of Stage 1's recall the views allow: GT vertices by the views that show them (generator-side).

    python benchmarks/vertex_visibility.py --seed 9001 --variant 2025 --scenes 100 \
        --seed 9002 --variant 2026 --scenes 100 --routes colmap,fused-3d [--json out.json] \
        [--figure docs/figures/stage1/visibility.png]
    python benchmarks/vertex_visibility.py --from-json out.json --figure out.png   # redraw only

Regenerates the synthetic scenes of ``python -m s23dr.synth --seed S --variant V`` (scene ``k`` of
seed ``S``: ``s23dr.synth.scene_seed``) and reads what only the generator knows: per GT vertex, the
views that show it (inside the image and not hidden by the house itself, where the Gestalt image may
draw its dot; ``render.vertex_visibility``) and those of them where no tree, shrub or car hides it
either. Each ``--routes`` Stage 1 runs on the scene's row (as ``Scene.from_row`` reads it), and the
script prints, per visibility class (shown by 0, 1, 2, 3+ views), the share of GT vertices and each
route's recall within ``--radius``, and the recall a route would have if it found every vertex shown by
at least one view (``ceiling, 1+ views``) or two (``2+``), with the others as found as they are now.
For the vertices exactly one view shows, it also prints how many have a Gestalt vertex dot within
``--gate-px`` of their projection in some view (``multiview.dot_view_counts``), each route's recall among
those with and without one, and how far the nearest blob centre lifted by a view's scale-fitted depth map
(the depth fallback's, ``candidates.scene_clusters``) lies from those with a dot.

A vertex shown by no view has no dot and no depth of its own: only the strokes of its edges where they
show, another vertex's candidate within the radius, or priors over roof shapes reach it.
The figure draws, per source, the share of GT vertices in each class and each route's recall there.
The numbers are of our generator, not of real data.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.pointnet.stage1.clusters import RECOMMENDED, scene_clusters
from s23dr.pointnet.stage1.depth_fallback import Lifted  # noqa: E402
from s23dr.pointnet.multiview import dot_view_counts  # noqa: E402
from s23dr.pointnet.stage1 import ROUTES, run_stage1  # noqa: E402
from s23dr.sample import Scene  # noqa: E402
from s23dr.synth import scene_seed  # noqa: E402
from s23dr.synth.scene import make_scene  # noqa: E402

CLASSES = ("0", "1", "2", "3+")


def view_class(n: np.ndarray) -> np.ndarray:
    """Per vertex the index into ``CLASSES`` of its number of views."""
    return np.minimum(np.asarray(n, dtype=np.int64), 3)


def measure(seed: int, variant: str, scenes: int, routes: list[str], radius: float,
            image_size: tuple[int, int] | None, gate_px: float = 16.0) -> dict:
    """Per visibility class: GT vertex counts (shown / shown and clear) and each route's found counts; for the
    vertices one view shows, those with a dot (``single["dot"]``), found with / without one, and the lifted-blob
    distances of those with one."""
    shown_n, clear_n = np.zeros(4, np.int64), np.zeros(4, np.int64)
    found = {r: np.zeros(4, np.int64) for r in routes}
    found_clear = {r: np.zeros(4, np.int64) for r in routes}
    single = {"n": 0, "dot": 0, "found_dot": {r: 0 for r in routes}, "found_no_dot": {r: 0 for r in routes},
              "lift_m": []}
    for k in tqdm(range(scenes), desc=f"{variant} seed {seed}", unit="scene"):
        synth = make_scene(scene_seed(seed, k), variant, image_size)
        scene = Scene.from_row(synth.row)
        gv = scene.gt.vertices
        cs = view_class(synth.stats["gt_vertex_views"])
        cc = view_class(synth.stats["gt_vertex_views_clear"])
        shown_n += np.bincount(cs, minlength=4)
        clear_n += np.bincount(cc, minlength=4)
        one = cs == 1
        dot = one & (dot_view_counts(scene, gv, gate_px) > 0)
        single["n"] += int(one.sum())
        single["dot"] += int(dot.sum())
        lifted: list[Lifted] = []
        scene_clusters(scene, RECOMMENDED, lifted)
        blobs = Lifted.concat(lifted).xyz
        if dot.any():
            single["lift_m"] += (cKDTree(blobs).query(gv[dot])[0] if len(blobs) else np.full(int(dot.sum()), np.inf)).tolist()
        for r in routes:
            _, cands = run_stage1(scene, ROUTES[r])
            hit = (cKDTree(cands.centers).query(gv)[0] <= radius) if len(cands) else np.zeros(len(gv), bool)
            found[r] += np.bincount(cs[hit], minlength=4)
            found_clear[r] += np.bincount(cc[hit], minlength=4)
            single["found_dot"][r] += int((hit & dot).sum())
            single["found_no_dot"][r] += int((hit & one & ~dot).sum())
    return {"seed": seed, "variant": variant, "scenes": scenes, "radius": radius,
            "shown": shown_n.tolist(), "clear": clear_n.tolist(),
            "found": {r: v.tolist() for r, v in found.items()},
            "found_clear": {r: v.tolist() for r, v in found_clear.items()}, "gate_px": gate_px, "single": single}


def report(res: dict) -> str:
    """The table of one ``measure`` result."""
    shown, clear = np.array(res["shown"]), np.array(res["clear"])
    total = max(int(shown.sum()), 1)
    lines = [f"{res['variant']} seed {res['seed']}: {res['scenes']} scenes, {int(shown.sum())} GT vertices, "
             f"recall within {res['radius']:g} m"]
    lines.append("views showing the vertex   " + "".join(f"{c:>14}" for c in CLASSES) + f"{'all':>10}")
    lines.append("share (not hidden by house)" + "".join(f"{n / total:>14.3f}" for n in shown) + f"{1.0:>10.3f}")
    lines.append("share (nothing hides it)   " + "".join(f"{n / total:>14.3f}" for n in clear) + f"{1.0:>10.3f}")
    for r, f in res["found"].items():
        f = np.array(f)
        per = [f"{a / b:.3f}" if b else "n/a" for a, b in zip(f, shown)]
        lines.append(f"recall {r:<20}" + "".join(f"{p:>14}" for p in per) + f"{f.sum() / total:>10.3f}")
        c1 = (f.sum() + (shown[1:] - f[1:]).sum()) / total
        c2 = (f.sum() + (shown[2:] - f[2:]).sum()) / total
        lines.append(f"  ceiling if every vertex shown by 1+ views were found: {c1:.3f}; by 2+ views: {c2:.3f}")
    one = res.get("single")
    if one and one["n"]:
        n, d = one["n"], one["dot"]
        lift = np.asarray(one["lift_m"], dtype=np.float64)
        lines.append(f"shown by one view: {n}; with a vertex dot within {res['gate_px']:g} px in a view: {d} ({d / n:.0%})")
        for r in one["found_dot"]:
            fd, fn = one["found_dot"][r], one["found_no_dot"][r]
            lines.append(f"  recall {r}: with a dot {fd / d if d else float('nan'):.3f}, "
                         f"without {fn / (n - d) if n > d else float('nan'):.3f}")
        if len(lift):
            q = np.percentile(lift, [25, 50, 75])
            lines.append(f"  nearest lifted blob to those with a dot: p25/median/p75 {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} m, "
                         f"within 1 m {np.mean(lift <= 1.0):.0%}")
    return "\n".join(lines)


def figure(results: list[dict], path: Path) -> None:
    """Per source: bars of the GT vertices' share per visibility class, and each route's recall in it."""
    from s23dr.viz import save_figure  # first: it puts matplotlib on the Agg backend

    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.8 * len(results), 4.2), squeeze=False)
    for ax, res in zip(axes[0], results):
        shown = np.array(res["shown"], dtype=np.float64)
        routes = list(res["found"])
        width = 0.8 / (1 + len(routes))
        x = np.arange(len(CLASSES))
        ax.bar(x - 0.4 + width / 2, shown / max(shown.sum(), 1), width, color="0.6", label="share of GT vertices")
        for i, r in enumerate(routes):
            f = np.array(res["found"][r], dtype=np.float64)
            ax.bar(x - 0.4 + width * (i + 1.5), np.divide(f, shown, out=np.zeros(4), where=shown > 0), width,
                   label=f"recall, {r} ({f.sum() / max(shown.sum(), 1):.3f} overall)")
        ax.set_xticks(x, CLASSES)
        ax.set_ylim(0, 1.05)
        ax.set_xlabel("views that show the GT vertex (generator's z-buffer)")
        ax.set_title(f"{res['variant']} seed {res['seed']}, {res['scenes']} scenes: recall within {res['radius']:g} m")
        ax.legend(fontsize=8, loc="upper left")
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, action="append", default=[], help="a synth run's seed (repeatable)")
    ap.add_argument("--variant", action="append", default=[], help="its variant, 2025 or 2026 (one per --seed)")
    ap.add_argument("--scenes", type=int, action="append", default=[], help="its first N scenes (one per --seed)")
    ap.add_argument("--image-size", type=int, nargs=2, metavar=("W", "H"), help="as the synth run's (default its)")
    ap.add_argument("--routes", default="colmap,fused-3d", help=f"comma-separated, of {', '.join(ROUTES)}")
    ap.add_argument("--radius", type=float, default=1.0, help="m: a candidate this close finds the vertex")
    ap.add_argument("--gate-px", type=float, default=16.0, help="px at 1024 width: a dot this close shows the vertex")
    ap.add_argument("--json", type=Path, help="the numbers as JSON")
    ap.add_argument("--figure", type=Path, help="bar chart PNG of the numbers")
    ap.add_argument("--from-json", type=Path, help="read the numbers from an earlier --json instead of measuring")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.from_json:
        results = json.loads(args.from_json.read_text())
        for res in results:
            print(report(res))
        if args.figure:
            figure(results, args.figure)
        return
    if not args.seed or not len(args.seed) == len(args.variant) == len(args.scenes):
        ap.error("give --seed, and one --variant and one --scenes per --seed")
    routes = [r.strip() for r in args.routes.split(",") if r.strip()]
    unknown = [r for r in routes if r not in ROUTES]
    if unknown:
        ap.error(f"unknown routes {unknown}; choose from {sorted(ROUTES)}")
    results = []
    for seed, variant, n in zip(args.seed, args.variant, args.scenes):
        res = measure(seed, variant, n, routes, args.radius, tuple(args.image_size) if args.image_size else None,
                      args.gate_px)
        results.append(res)
        print(report(res), flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    if args.figure:
        figure(results, args.figure)


if __name__ == "__main__":
    main()
