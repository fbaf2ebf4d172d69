"""Calibrate the generator's realism against the official baseline and the real scenes.

    python -m s23dr.synth.calibrate --scenes 50 --variant 2025 [--seed 0] [--image-size W H]

Runs the OFFICIAL ``hoho2025.example_solutions.predict_wireframe(row)`` unmodified on
synthetic rows, scores each with the official ``hoho2025.metric_helper.hss`` and prints
per-scene score statistics beside scene statistics, with the real numbers
(``docs/hoho_format.md`` §1, ``docs/anchors.md``) in the last column. The target is a mean
per-scene HSS inside 0.10-0.40 (real: 0.148 on the paper's validation split, 0.264 on
the 2025 leaderboard, 0.391 on 2026; 0.359 / 0.551 on the two published scenes).
Images default to the real resolution of the variant, because the baseline works in pixels.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import multiprocessing as mp
import time
from collections import Counter
from functools import partial
from pathlib import Path

import numpy as np

from ..colors import EDGE_CLASS_NAMES
from .config import SynthConfig
from .scene import VARIANTS, make_scene

log = logging.getLogger("s23dr.synth.calibrate")

#: real scene statistics (hoho_format.md §1 and anchors.md)
REAL: dict[str, dict[str, str]] = {
    "2025": {"hss": "0.148 val / 0.264 LB / 0.359 sample", "f1": "0.384 LB / 0.476 sample",
             "iou": "0.210 LB / 0.288 sample", "views": "8", "points": "15842", "gt_vertices": "43",
             "gt_edges": "50", "extent": "19.4 x 4.8 x 15.0", "edge_len": "0.03 / 1.79 / 16.2",
             "cam_dist": "14-30", "classes": "step_flashing 13, rake 11, eave 9, flashing 9, ridge 4, valley 4"},
    "2026": {"hss": "0.391 LB / 0.551 sample", "f1": "-", "iou": "-", "views": "8 (5 pose-only)",
             "points": "40333", "gt_vertices": "14", "gt_edges": "17", "extent": "6.6 x 2.5 x 5.1",
             "edge_len": "0.38 / 2.02 / 6.46", "cam_dist": "10-15", "classes": "rake 12, ridge 3, eave 2"},
}


def evaluate_scene(seed: int, variant: str, image_size: tuple[int, int] | None, cfg: SynthConfig) -> dict:
    """Generate one scene, run the official baseline on it, score it; returns a record."""
    from hoho2025.example_solutions import predict_wireframe
    from hoho2025.metric_helper import hss

    t0 = time.perf_counter()
    s = make_scene(seed, variant, image_size, cfg)
    t1 = time.perf_counter()
    row = s.row
    with contextlib.redirect_stdout(io.StringIO()):  # the baseline prints warnings
        pv, pe = predict_wireframe(row)
    t2 = time.perf_counter()
    gv, ge = np.asarray(row["wf_vertices"], dtype=np.float64), np.asarray(row["wf_edges"], dtype=np.int64)
    score = hss(np.asarray(pv, dtype=np.float64), np.asarray(pe, dtype=np.int64).reshape(-1, 2), gv, ge)
    gv_local = (gv - s.offset) @ s.world_from_local  # back to the Z-up house frame
    lengths = np.linalg.norm(gv[ge[:, 0]] - gv[ge[:, 1]], axis=1)
    ext = gv_local.max(0) - gv_local.min(0)
    return {
        "seed": seed, "hss": float(score.hss), "f1": float(score.f1), "iou": float(score.iou),
        "pred_vertices": int(len(pv)), "views": s.stats["views"], "points": s.stats["points"],
        "pose_only": int(sum(row.get("pose_only_in_colmap", []))),
        "gt_vertices": int(len(gv)), "gt_edges": int(len(ge)),
        "extent": [float(ext[0]), float(ext[2]), float(ext[1])],  # x, height, y as in the real table
        "edge_len": [float(lengths.min()), float(np.median(lengths)), float(lengths.max())],
        "cam_dist": [float(np.min(s.stats["cam_dist"])), float(np.max(s.stats["cam_dist"]))],
        "classes": [int(c) for c in row["wf_classifications"]], "kind": s.stats["kind"],
        "dropped_planes": s.dropped_planes, "t_gen": t1 - t0, "t_pred": t2 - t1,
    }


def _fmt_range(values: list[float], digits: int = 1) -> str:
    v = np.asarray(values, dtype=np.float64)
    return f"{np.median(v):.{digits}f} [{np.percentile(v, 10):.{digits}f}-{np.percentile(v, 90):.{digits}f}]"


def table(records: list[dict], variant: str) -> str:
    """The calibration table: synthetic (median [p10-p90] or mean/median) beside real."""
    real = REAL[variant]
    col = lambda k: [r[k] for r in records]
    h, f, i = (np.array(col(k)) for k in ("hss", "f1", "iou"))
    cls = Counter(c for r in records for c in r["classes"])
    total = sum(cls.values()) or 1
    mix = ", ".join(f"{EDGE_CLASS_NAMES[c]} {100 * n / total:.0f}%" for c, n in cls.most_common(6))
    kinds = Counter(r["kind"] for r in records)
    rows = [
        ("scenes", f"{len(records)}", ""),
        ("HSS mean / median", f"{h.mean():.3f} / {np.median(h):.3f}", real["hss"]),
        ("HSS q5/q25/q75/q95", " / ".join(f"{np.percentile(h, q):.2f}" for q in (5, 25, 75, 95)), ""),
        ("F1 mean / median", f"{f.mean():.3f} / {np.median(f):.3f}", real["f1"]),
        ("IoU mean / median", f"{i.mean():.3f} / {np.median(i):.3f}", real["iou"]),
        ("empty predictions", f"{sum(r['pred_vertices'] <= 2 for r in records)}", ""),
        ("views", _fmt_range(col("views"), 0), real["views"]),
        ("pose-only views", _fmt_range(col("pose_only"), 0), ""),
        ("COLMAP points", _fmt_range(col("points"), 0), real["points"]),
        ("GT vertices", _fmt_range(col("gt_vertices"), 0), real["gt_vertices"]),
        ("GT edges", _fmt_range(col("gt_edges"), 0), real["gt_edges"]),
        ("extent x (m)", _fmt_range([r["extent"][0] for r in records]), real["extent"]),
        ("extent height (m)", _fmt_range([r["extent"][1] for r in records]), ""),
        ("extent y (m)", _fmt_range([r["extent"][2] for r in records]), ""),
        ("edge length min (m)", _fmt_range([r["edge_len"][0] for r in records], 2), real["edge_len"]),
        ("edge length median (m)", _fmt_range([r["edge_len"][1] for r in records], 2), ""),
        ("edge length max (m)", _fmt_range([r["edge_len"][2] for r in records], 2), ""),
        ("camera distance min (m)", _fmt_range([r["cam_dist"][0] for r in records]), real["cam_dist"]),
        ("camera distance max (m)", _fmt_range([r["cam_dist"][1] for r in records]), ""),
        ("dropped planes", _fmt_range(col("dropped_planes"), 0), ""),
        ("edge class mix", mix, real["classes"]),
        ("house kinds (top 5)", ", ".join(f"{k} {n}" for k, n in kinds.most_common(5)), ""),
        ("s/scene generate | baseline", f"{np.mean(col('t_gen')):.2f} | {np.mean(col('t_pred')):.2f}", ""),
    ]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    lines = [f"variant {variant}: synthetic (median [p10-p90]) vs real", f"{'':{w0}}  {'synthetic':{w1}}  real"]
    lines += [f"{a:{w0}}  {b:{w1}}  {c}" for a, b, c in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m s23dr.synth.calibrate", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=int, default=50)
    p.add_argument("--variant", choices=VARIANTS, default="2025")
    p.add_argument("--seed", type=int, default=0, help="run seed (scene k uses seed*1_000_003 + k)")
    p.add_argument("--image-size", type=int, nargs=2, metavar=("W", "H"), default=None,
                   help="default: the real size of the variant (1024 765 / 768 576)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--json", type=Path, default=None, help="also write the per-scene records here")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        import hoho2025  # noqa: F401
    except ImportError as exc:
        raise SystemExit(f"the official hoho2025 package is needed: {exc}")
    from tqdm import tqdm

    from . import scene_seed

    cfg = SynthConfig()
    size = tuple(args.image_size) if args.image_size else (
        cfg.native_size_2025 if args.variant == "2025" else cfg.native_size_2026)
    seeds = [scene_seed(args.seed, k) for k in range(args.scenes)]
    fn = partial(evaluate_scene, variant=args.variant, image_size=size, cfg=cfg)
    if args.workers > 1:
        with mp.get_context("fork").Pool(args.workers) as pool:
            records = list(tqdm(pool.imap(fn, seeds), total=len(seeds), desc="calibrate"))
    else:
        records = [fn(s) for s in tqdm(seeds, desc="calibrate")]
    if args.json:
        args.json.write_text(json.dumps(records, indent=1))
    print(f"image size {size[0]}x{size[1]}")
    print(table(records, args.variant))


if __name__ == "__main__":
    main()
