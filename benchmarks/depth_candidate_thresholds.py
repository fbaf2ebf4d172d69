"""Single-view depth candidates with a vertex threshold of their own: do they pay?

    python benchmarks/depth_candidate_thresholds.py --data data/tune25 --data data/tune26 --scenes 60 --workers 2

Stage 1's depth fallback lifts Gestalt blobs with the depth maps; ``RECOMMENDED`` makes a
candidate only of blobs seen from two views (``lift_min_views=2``). Here every scene runs
``pointnet-mv`` (no sparse-scene fallback) with ``lift_min_views=1``, and the candidates seen
by a single view are kept at their own threshold (``--single-grid``; above 1 = never, which is
``RECOMMENDED`` exactly), all others at ``--vertex-grid``; every pair is assembled at every
``--edge-grid`` threshold. Printed: the mean HSS / F1 / IoU of the best settings, and the best
per single-view threshold. Run it from a folder holding the ``vertex_net.*`` / ``edge_net.*``
to test (bare weight names resolve there first).
"""
from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import sys
from dataclasses import replace
from itertools import chain, islice, product
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.data import add_members_arg, iter_rows  # noqa: E402
from s23dr.metric import hss  # noqa: E402
from s23dr.pointnet.stage1.clusters import RECOMMENDED  # noqa: E402
from s23dr.methods import get_method  # noqa: E402
from s23dr.sample import Scene  # noqa: E402

_GRIDS: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]] = ((), (), ())


def _init(grids) -> None:
    global _GRIDS
    _GRIDS = grids
    logging.basicConfig(level=logging.WARNING)


def _scene(row) -> dict[tuple[float, float, float], tuple[float, float, float]]:
    """HSS / F1 / IoU of one scene at every (vertex, single-view, edge) threshold triple."""
    pipe = get_method("pointnet-mv")
    pipe.cfg = replace(pipe.cfg, fallback=None, stage1=replace(pipe.cfg.stage1, clusters=replace(RECOMMENDED, lift_min_views=1)))
    scene = Scene.from_row(row)
    gt = scene.gt
    scored = pipe.score(scene)
    single = scored.cands.from_depth & (scored.cands.n_views == 1)
    out = {}
    for tv, ts in product(*_GRIDS[:2]):
        pipe.kept = lambda prob, _thr, tv=tv, ts=ts: np.where(single, prob >= ts, prob >= tv)
        for te in _GRIDS[2]:
            wf = pipe.assemble(scored, tv, te)
            out[(tv, ts, te)] = tuple(hss(wf.vertices, wf.edges, gt.vertices, gt.edges))
    return out


def main() -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True, help="a source with GT (repeatable)")
    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=60, help="first N scenes of each --data")
    ap.add_argument("--vertex-grid", default="0.4", help="thresholds of the other candidates")
    ap.add_argument("--single-grid", default="0.5,0.7,0.8,0.9,0.95,1.01", help="thresholds of the single-view ones")
    ap.add_argument("--edge-grid", default="0.35,0.4,0.45", help="comma-separated, as the other two")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    grids = tuple(tuple(float(x) for x in g.split(",")) for g in (args.vertex_grid, args.single_grid, args.edge_grid))
    rows = list(chain.from_iterable(islice(iter_rows(src), args.scenes) for src in args.data))
    with mp.get_context("spawn").Pool(args.workers, initializer=_init, initargs=(grids,)) as pool:
        per_scene = list(tqdm(pool.imap(_scene, rows), total=len(rows), desc="scenes", unit="scene"))
        pool.close()  # let the workers exit on their own (terminating them makes pycolmap print stack traces)
        pool.join()
    mean = {k: np.mean([s[k] for s in per_scene], axis=0) for k in per_scene[0]}
    fmt = lambda k: f"vertex {k[0]:.2f} single-view {k[1]:.2f} edge {k[2]:.2f}: " + \
        "HSS {:.4f}  F1 {:.4f}  IoU {:.4f}".format(*mean[k])  # noqa: E731
    print(f"{len(rows)} scenes; best settings:")
    for k in sorted(mean, key=lambda k: -mean[k][0])[:5]:
        print("  " + fmt(k))
    print("best per single-view threshold:")
    for ts in grids[1]:
        print("  " + fmt(max((k for k in mean if k[1] == ts), key=lambda k: mean[k][0])))


if __name__ == "__main__":
    main()
