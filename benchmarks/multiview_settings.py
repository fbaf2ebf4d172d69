"""Triangulation settings of a PointNet method compared paired, scene by scene (``MultiViewConfig`` fields).

    python benchmarks/multiview_settings.py --data data/val26 --scenes 100 \\
        '{"ownership": 0}' '{"ownership": 1.5}' '{"ownership": 1.5, "owners": "all"}' '{"rejection": "worst"}'

Each scene is scored once without triangulation (Stage 1 and the VertexNet: ``PointNetPipeline.score``); each
setting then triangulates those refined vertices (``multiview.triangulate``, the dots' owners being the
candidates the vertex threshold keeps, as ``refine`` does, or every candidate with ``"owners": "all"``), and
merges, proposes and runs the EdgeNet as ``assemble`` does: the same wireframes as ``predict`` with the
setting configured. Prints each setting's mean HSS and its paired change against the first (mean, SE, scenes
up / down); ``--json`` keeps the per-scene scores.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from itertools import islice
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s23dr.data import add_members_arg, iter_rows  # noqa: E402
from s23dr.methods import method_spec  # noqa: E402
from s23dr.metric import hss  # noqa: E402
from s23dr.pointnet.multiview import triangulate  # noqa: E402
from s23dr.pointnet.predict import ScoredScene  # noqa: E402
from s23dr.sample import Scene  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("settings", nargs="+", help="JSON objects of MultiViewConfig fields (+ \"owners\": \"all\")")
    ap.add_argument("--data", required=True)
    add_members_arg(ap)
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--method", default="pointnet-fused-tuned", help="NAME or NAME@WEIGHTS_FOLDER")
    ap.add_argument("--json", default="")
    args = ap.parse_args(argv)
    settings = [json.loads(s) for s in args.settings]
    pipe = method_spec(args.method)
    base = pipe.cfg
    if base.multiview is None:
        ap.error(f"{args.method} does not triangulate")
    rows = []
    for row in islice(iter_rows(args.data), args.scenes):
        scene = Scene.from_row(row)
        gv, ge = np.asarray(row["wf_vertices"], np.float64), np.asarray(row["wf_edges"], np.int64).reshape(-1, 2)
        pipe.cfg = replace(base, multiview=None)
        s0 = pipe.score(scene)
        out = []
        for st in settings:
            st = dict(st)
            every = st.pop("owners", "kept") == "all"
            mv = replace(base.multiview, **st)
            pipe.cfg = replace(base, multiview=mv)
            owners = None if every else s0.prob >= base.vertex_threshold
            xyz, views = triangulate(s0.ctx.scene, s0.xyz, mv, owners=owners)
            wf = pipe.assemble(ScoredScene(s0.ctx, s0.cands, xyz, s0.prob, dict(s0.times), views=views),
                               base.vertex_threshold, base.edge_threshold)
            out.append(hss(wf.vertices, wf.edges, gv, ge).hss)
        rows.append(out)
    pipe.cfg = base
    a = np.array(rows)
    for i, st in enumerate(settings):
        line = f"{json.dumps(st)}: mean HSS {a[:, i].mean():.4f}"
        if i:
            d = a[:, i] - a[:, 0]
            line += (f"; paired change {d.mean():+.4f} +- {d.std(ddof=1) / np.sqrt(len(d)):.4f} "
                     f"({int((d > 1e-9).sum())} up, {int((d < -1e-9).sum())} down of {len(d)})")
        print(line)
    if args.json:
        Path(args.json).write_text(json.dumps({"settings": settings, "hss": a.tolist()}))


if __name__ == "__main__":
    main()
