"""Upper bounds of the 3D pipeline's HSS: what perfect Stage-2/3 decisions would score on the same scenes.

    python benchmarks/oracle_bounds.py --data data/val25 --scenes 100
    python benchmarks/oracle_bounds.py --data data/val25 --method pointnet-tuned --weights weights/colmap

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
- *Stage-1 bound*: of all refined candidates, the nearest one to each GT vertex within
  ``--radius`` (a perfect vertex classifier), joined exactly by the GT edges (a perfect
  Stage 3): the best any Stage 2/3 can do with these candidates;
- *Stage-1 bound, unrefined*: the same over the candidates' centres (no offsets), so the gap
  between the two is what the offset head gives at the bound.

It also prints how far the entry's vertices lie from the nearest GT vertex (the shares in
0-0.25, 0.25-0.5, 0.5-0.75, 0.75-1, 1-2 m and beyond): those between ``--radius`` and
``--snap`` are what perfect offsets rescue.

``baseline`` (the official default) runs on the same rows, so every line also prints its
ratio to it (issue 4's target: 1.8x).
"""
from __future__ import annotations

import argparse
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
from s23dr.methods import get_method, use_weights  # noqa: E402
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


def snap_to_gt(wf: Wireframe, gt: Wireframe, radius: float) -> Wireframe:
    """``wf`` with each vertex within ``radius`` of a GT vertex moved onto the nearest one (edges kept)."""
    match = gt_matches(wf.vertices, gt, radius)
    return Wireframe(np.where((match >= 0)[:, None], gt.vertices[np.maximum(match, 0)], wf.vertices), wf.edges)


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


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="a source with GT")
    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=100, help="first N scenes")
    ap.add_argument("--radius", type=float, default=0.5, help="m: a vertex this close to a GT vertex is it")
    ap.add_argument("--snap", type=float, default=1.0, help="m: perfect offsets move a vertex this close onto GT")
    ap.add_argument("--method", default="pointnet-fused-tuned", help="the entry's method (a pointnet pipeline)")
    ap.add_argument("--weights", help="weights folder (default: weights/)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.weights:
        use_weights(args.weights)
    entry = get_method(args.method)
    entry.cfg = replace(entry.cfg, fallback=None)
    baseline = get_method("baseline")
    names = ("baseline", "entry (no fallback)", "oracle edges among proposals", "oracle edges, all pairs",
             "entry, perfect offsets", "Stage-1 bound", "Stage-1 bound, unrefined")
    scores: dict[str, list] = {k: [] for k in names}
    distances: list[np.ndarray] = []  # per entry vertex, to the nearest GT vertex

    def add(name: str, wf: Wireframe, gt: Wireframe) -> None:
        if wf.is_empty or len(wf.vertices) < 2:
            wf = Wireframe.empty()
        scores[name].append(hss(wf.vertices, wf.edges, gt.vertices, gt.edges))

    for row in tqdm(islice(iter_rows(args.data), args.scenes), total=args.scenes, desc="scenes", unit="scene"):
        scene = Scene.from_row(row)
        gt = scene.gt
        add("baseline", baseline.predict(scene), gt)
        scored = entry.score(scene)
        cfg = entry.cfg
        wf = entry.assemble(scored, cfg.vertex_threshold, cfg.edge_threshold)
        add("entry (no fallback)", wf, gt)
        if not wf.is_empty:
            distances.append(cKDTree(gt.vertices).query(wf.vertices)[0])
        vertices, props, _eprob, _t = scored.by_vertex_set[entry.kept(scored.prob, cfg.vertex_threshold, scored.views).tobytes()]
        match = gt_matches(vertices, gt, args.radius)
        add("oracle edges among proposals", Wireframe(vertices, props.pairs[gt_edge_mask(props.pairs, match, gt)]), gt)
        n = len(vertices)
        every = np.column_stack(np.triu_indices(n, 1)) if n > 1 else np.zeros((0, 2), np.int64)
        add("oracle edges, all pairs", Wireframe(vertices, every[gt_edge_mask(every, match, gt)]), gt)
        add("entry, perfect offsets", snap_to_gt(wf, gt, args.snap), gt)
        add("Stage-1 bound", stage1_bound(scored.xyz, gt, args.radius), gt)
        add("Stage-1 bound, unrefined", stage1_bound(scored.cands.centers, gt, args.radius), gt)
    base = np.mean([r.hss for r in scores["baseline"]])
    print(f"{args.data}: {len(scores['baseline'])} scenes, match radius {args.radius} m")
    for name in names:
        r = np.asarray(scores[name])
        print(f"  {name:<30} HSS {r[:, 0].mean():.4f}  F1 {r[:, 1].mean():.4f}  IoU {r[:, 2].mean():.4f}  "
              f"x baseline {r[:, 0].mean() / base:.2f}")
    d = np.concatenate(distances) if distances else np.zeros(0)
    bins = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 2.0, np.inf])
    shares = np.histogram(d, bins)[0] / max(len(d), 1)
    print(f"  entry vertices ({len(d)}) by distance (m) to the nearest GT vertex: "
          + ", ".join(f"{a:g}-{b:g} {x:.3f}" for a, b, x in zip(bins[:-1], bins[1:], shares)))


if __name__ == "__main__":
    main()
