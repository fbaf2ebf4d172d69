"""Upper bounds of the 3D pipeline's HSS: what perfect Stage-2/3 decisions would score on the same scenes.

    python benchmarks/oracle_bounds.py --data data/val25 --scenes 100
    python benchmarks/oracle_bounds.py --data data/val25 --method pointnet-tuned --weights weights/ablation
    python benchmarks/oracle_bounds.py --data data/val25 --data data/val26 --json B.json --figure B.png
    python benchmarks/oracle_bounds.py --from-json B.json --figure B.png     # the figure again, no scoring

Per scene the shipped entry (``--method``, default ``pointnet-fused-tuned``, without its sparse-scene
fallback; ``--weights``: another weights folder) is run
once, and its intermediate results are re-assembled with GT-labelled decisions:

- *oracle edges among proposals*: the entry's vertices, and every proposed pair whose two
  ends lie within ``--radius`` of the two ends of one GT edge (a perfect EdgeNet);
- *oracle edges, all pairs*: the same over all pairs of the entry's vertices (perfect
  proposals too);
- *entry, perfect offsets*: the entry's wireframe with every vertex within ``--snap`` (the
  VertexNet's label radius, 1 m) of a GT vertex moved onto the nearest one: what a perfect
  offset head would add to the entry's own decisions;
- *perfect placement, vertices triangulated from 0 / 1-2 / 3+ views*: the same snap for only
  the entry's vertices whose most-viewed merged candidate was triangulated from that many views'
  Gestalt dots (``multiview.triangulate``; 0: placed by the VertexNet's offset alone): which of
  them hold the placement error the metric counts (printed with their count and the median distance
  to GT of those within ``--snap``);
- *Stage-1 bound*: of all refined candidates, the nearest one to each GT vertex within
  ``--radius`` (a perfect vertex classifier), joined exactly by the GT edges (a perfect
  Stage 3): the best any Stage 2/3 can do with these candidates;
- *Stage-1 bound, unrefined*: the same over the candidates' centres (no offsets), so the gap
  between the two is what the offset head gives at the bound.

It also prints how far the entry's vertices lie from the nearest GT vertex (the shares in
0-0.25, 0.25-0.5, 0.5-0.75, 0.75-1, 1-2 m and beyond): those between ``--radius`` and
``--snap`` are what perfect offsets rescue.

``baseline`` (the official default) runs on the same rows, so every line also prints its
ratio to it. ``--json`` writes the numbers of every ``--data`` source,
``--figure`` a bar chart of each row's mean HSS per source.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import replace
from itertools import islice
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.data import add_members_arg, iter_rows  # noqa: E402
from s23dr.entry import use_weights  # noqa: E402
from s23dr.methods import get_method  # noqa: E402
from s23dr.metric import hss  # noqa: E402
from s23dr.sample import Scene, Wireframe  # noqa: E402


def gt_matches(xyz: np.ndarray, gt: Wireframe, radius: float) -> np.ndarray:
    """Per point, the index of the GT vertex within ``radius`` (nearest), else -1."""
    if not len(xyz):
        return np.zeros(0, np.int64)
    d, j = cKDTree(gt.vertices).query(xyz)
    return np.where(d <= radius, j, -1)


def gt_edge_mask(pairs: np.ndarray, match: np.ndarray, gt: Wireframe) -> np.ndarray:
    """Which ``pairs`` (P, 2) join the two ends of one GT edge."""
    if not len(pairs):
        return np.zeros(0, bool)
    n = len(gt.vertices)
    key = lambda a, b: np.minimum(a, b) * n + np.maximum(a, b)  # noqa: E731
    ends = match[pairs]
    ok = (ends >= 0).all(axis=1) & (ends[:, 0] != ends[:, 1])
    return ok & np.isin(key(ends[:, 0], ends[:, 1]), key(gt.edges[:, 0], gt.edges[:, 1]))


def snap_to_gt(wf: Wireframe, gt: Wireframe, radius: float, only: np.ndarray | None = None) -> Wireframe:
    """``wf`` with each vertex within ``radius`` of a GT vertex moved onto the nearest one (edges kept);
    with ``only`` (a mask over ``wf``'s vertices), just those."""
    match = gt_matches(wf.vertices, gt, radius)
    move = match >= 0 if only is None else (match >= 0) & only
    return Wireframe(np.where(move[:, None], gt.vertices[np.maximum(match, 0)], wf.vertices), wf.edges)


def vertex_views(views: np.ndarray, group: np.ndarray, n: int) -> np.ndarray:
    """Per merged vertex (n,), the most triangulation views among the kept candidates ``group`` maps to it."""
    out = np.zeros(n, np.int64)
    np.maximum.at(out, group, views)
    return out


#: the placement rows: name and the triangulation views of the vertices they snap, [lo, hi)
VIEW_CLASSES = (("perfect placement, 0 views", 0, 1), ("perfect placement, 1-2 views", 1, 3),
                ("perfect placement, 3+ views", 3, 1 << 30))


def stage1_bound(xyz: np.ndarray, gt: Wireframe, radius: float) -> Wireframe:
    """The nearest candidate to each GT vertex (within ``radius``), joined by the GT edges among them."""
    match = gt_matches(xyz, gt, radius)
    if not (match >= 0).any():
        return Wireframe.empty()
    d = np.linalg.norm(xyz - gt.vertices[np.maximum(match, 0)], axis=1)
    order = np.lexsort((d, match))  # by GT vertex, nearest first
    first = order[np.r_[True, match[order][1:] != match[order][:-1]]]
    first = first[match[first] >= 0]
    slot = np.full(len(gt.vertices), -1)
    slot[match[first]] = np.arange(len(first))
    edges = slot[gt.edges]
    return Wireframe(xyz[first], edges[(edges >= 0).all(axis=1)])


ROWS = ("baseline", "entry (no fallback)", "oracle edges among proposals", "oracle edges, all pairs",
        "entry, perfect offsets", *(c[0] for c in VIEW_CLASSES), "Stage-1 bound", "Stage-1 bound, unrefined")


def measure(src: str, args: argparse.Namespace, entry, baseline) -> dict:
    """Every row's per-scene (HSS, F1, IoU) on the first ``args.scenes`` of ``src``, the placement rows' vertex
    distances to GT and the entry's vertex distances (JSON-ready)."""
    scores: dict[str, list] = {k: [] for k in ROWS}
    distances: list[np.ndarray] = []  # per entry vertex, to the nearest GT vertex
    near: dict[str, list] = {c[0]: [] for c in VIEW_CLASSES}  # per placement row, its vertices' distances to GT

    def add(name: str, wf: Wireframe, gt: Wireframe) -> None:
        if wf.is_empty or len(wf.vertices) < 2:
            wf = Wireframe.empty()
        scores[name].append(list(hss(wf.vertices, wf.edges, gt.vertices, gt.edges)))

    for row in tqdm(islice(iter_rows(src), args.scenes), total=args.scenes, desc=src, unit="scene"):
        scene = Scene.from_row(row)
        gt = scene.gt
        add("baseline", baseline.predict(scene), gt)
        scored = entry.score(scene)
        cfg = entry.cfg
        wf = entry.assemble(scored, cfg.vertex_threshold, cfg.edge_threshold)
        add("entry (no fallback)", wf, gt)
        if not wf.is_empty:
            distances.append(cKDTree(gt.vertices).query(wf.vertices)[0])
        keep = entry.kept(scored.prob, cfg.vertex_threshold, scored.views)
        vertices, props, _eprob, _t = scored.by_vertex_set[keep.tobytes()]
        match = gt_matches(vertices, gt, args.radius)
        add("oracle edges among proposals", Wireframe(vertices, props.pairs[gt_edge_mask(props.pairs, match, gt)]), gt)
        n = len(vertices)
        every = np.column_stack(np.triu_indices(n, 1)) if n > 1 else np.zeros((0, 2), np.int64)
        add("oracle edges, all pairs", Wireframe(vertices, every[gt_edge_mask(every, match, gt)]), gt)
        add("entry, perfect offsets", snap_to_gt(wf, gt, args.snap), gt)
        views = np.zeros(len(scored.prob), np.int64) if scored.views is None else scored.views
        group = entry.merge_groups(scored.xyz, scored.prob, scored.cands, keep, scored.views)[1]
        v_views = vertex_views(views[keep], group, n)
        if len(wf.vertices) != n:  # an empty wireframe (fewer than two vertices)
            v_views = np.full(len(wf.vertices), -1)
        for name, lo, hi in VIEW_CLASSES:
            sel = (v_views >= lo) & (v_views < hi)
            add(name, snap_to_gt(wf, gt, args.snap, sel), gt)
            near[name].append(cKDTree(gt.vertices).query(wf.vertices[sel])[0] if sel.any() else np.zeros(0))
        add("Stage-1 bound", stage1_bound(scored.xyz, gt, args.radius), gt)
        add("Stage-1 bound, unrefined", stage1_bound(scored.cands.centers, gt, args.radius), gt)
    flat = lambda parts: np.concatenate(parts).tolist() if parts else []  # noqa: E731
    return {"data": src, "method": args.method, "radius": args.radius, "snap": args.snap, "scores": scores,
            "placement_distances": {k: flat(v) for k, v in near.items()}, "distances": flat(distances)}


def report(res: dict) -> str:
    """The printed table of one source."""
    scores = {k: np.asarray(v, dtype=np.float64).reshape(-1, 3) for k, v in res["scores"].items()}
    base = scores["baseline"][:, 0].mean()
    lines = [f"{res['data']}: {len(scores['baseline'])} scenes, match radius {res['radius']} m"]
    for name in ROWS:
        r = scores[name]
        extra = ""
        if name in res["placement_distances"]:
            d = np.asarray(res["placement_distances"][name])
            within = d[d <= res["snap"]]
            extra = (f"  ({len(d)} vertices; those within {res['snap']:g} m: median "
                     f"{np.median(within) if len(within) else np.nan:.3f} m)")
        lines.append(f"  {name:<30} HSS {r[:, 0].mean():.4f}  F1 {r[:, 1].mean():.4f}  IoU {r[:, 2].mean():.4f}  "
                     f"x baseline {r[:, 0].mean() / base:.2f}{extra}")
    d = np.asarray(res["distances"])
    bins = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 2.0, np.inf])
    shares = np.histogram(d, bins)[0] / max(len(d), 1)
    lines.append(f"  entry vertices ({len(d)}) by distance (m) to the nearest GT vertex: "
                 + ", ".join(f"{a:g}-{b:g} {x:.3f}" for a, b, x in zip(bins[:-1], bins[1:], shares)))
    return "\n".join(lines)


def figure(results: list[dict], path: Path) -> None:
    """Horizontal bars: each row's mean HSS, one bar per source, the entry's as a dashed line."""
    from s23dr.viz import save_figure  # first: it puts matplotlib on the Agg backend

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.5, 0.45 * len(ROWS) * max(1, len(results)) ** 0.5 + 1.2))
    height = 0.8 / len(results)
    y = np.arange(len(ROWS))[::-1]
    for i, res in enumerate(results):
        means = np.array([np.asarray(res["scores"][k], dtype=np.float64).reshape(-1, 3)[:, 0].mean() for k in ROWS])
        bars = ax.barh(y + 0.4 - height * (i + 0.5), means, height, label=f"{res['data']} ({res['method']})")
        ax.bar_label(bars, fmt="%.3f", fontsize=7, padding=2)
        ax.axvline(means[ROWS.index("entry (no fallback)")], color=bars.patches[0].get_facecolor(), ls="--", lw=0.8)
    ax.set_yticks(y, ROWS)
    ax.set_xlabel("mean HSS")
    ax.set_xlim(0, 1)
    ax.set_title("the entry and what perfect Stage-2/3 decisions would score (GT-labelled)")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", default=[], help="a source with GT (repeatable)")
    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=100, help="first N scenes")
    ap.add_argument("--radius", type=float, default=0.5, help="m: a vertex this close to a GT vertex is it")
    ap.add_argument("--snap", type=float, default=1.0, help="m: perfect offsets move a vertex this close onto GT")
    ap.add_argument("--method", default="pointnet-fused-tuned", help="the entry's method (a pointnet pipeline)")
    ap.add_argument("--weights", help="weights folder (default: weights/)")
    ap.add_argument("--json", type=Path, help="the numbers as JSON")
    ap.add_argument("--figure", type=Path, help="bar chart PNG of every row's mean HSS")
    ap.add_argument("--from-json", type=Path, help="read the numbers from an earlier --json instead of measuring")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.from_json:
        results = json.loads(args.from_json.read_text())
    else:
        if not args.data:
            ap.error("give --data (or --from-json)")
        if args.weights:
            use_weights(args.weights)
        entry = get_method(args.method)
        entry.cfg = replace(entry.cfg, fallback=None)
        baseline = get_method("baseline")
        results = []
        for src in args.data:
            results.append(measure(src, args, entry, baseline))
            print(report(results[-1]), flush=True)
        if args.json:
            args.json.write_text(json.dumps(results))
    if args.from_json:
        for res in results:
            print(report(res))
    if args.figure:
        figure(results, args.figure)


if __name__ == "__main__":
    main()
