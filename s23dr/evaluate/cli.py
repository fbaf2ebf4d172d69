"""``python -m s23dr.evaluate``: the command line over records, the ablation, the sweep and figures
(see the package docstring for its forms)."""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from itertools import islice
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..run.sweep import (
    best_thresholds,
    format_sweep,
    parse_grid,
    sweep_figures,
    sweep_thresholds,
)
from .ablation import ablation, format_ablation
from .figures import draw_scenes, hss_histograms, pick_scenes
from .records import evaluate_methods, format_table, score_submission, summarize

log = logging.getLogger("s23dr.evaluate")


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _jsonable_floats(obj: Any) -> Any:
    """NaN -> None so the JSON is standard."""
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _jsonable_floats(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_jsonable_floats(v) for v in obj]
    return obj


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from ..data import add_source_args

    p = argparse.ArgumentParser(prog="python -m s23dr.evaluate", description=__doc__.split("\n\n")[0])
    add_source_args(p, required=False, help="source with GT (shard folder/glob, hub id); not with --merge")
    p.add_argument("--methods", help="comma-separated method names (default: baseline, "
                                     "or none when --submission, --ablation or --sweep is given)")
    p.add_argument("--submission", type=Path, help="score this submission file against the data's GT")
    p.add_argument("--ablation", action="store_true",
                   help="the paper's Table I (baseline .. pointnet), then the threshold sweeps")
    p.add_argument("--no-sweep", action="store_true", help="with --ablation: skip the threshold sweeps")
    p.add_argument("--sweep", action="store_true", help="threshold sweeps (Figs. 3-4) of --sweep-method")
    p.add_argument("--sweep-method", default="pointnet", help="method swept (default pointnet)")
    p.add_argument("--vertex-grid", help="vertex thresholds: a:b:step or x,y,...  (default 0.05:0.95:0.05, "
                                         "plus the paper's 0.59)")
    p.add_argument("--edge-grid", help="edge thresholds, as --vertex-grid (plus the paper's 0.65)")
    p.add_argument("--hold", choices=("best", "paper", "joint"), default="best",
                   help="vertex threshold the edge sweep holds: the vertex sweep's best (default), 0.59, or "
                        "that of the best pair of the full grid (joint; --save-thresholds then saves that pair)")
    p.add_argument("--save-thresholds", type=Path,
                   help="write the sweep's best thresholds here (e.g. weights/pointnet_tuned.json for pointnet-tuned)")
    p.add_argument("--limit", type=int, help="first N rows only")
    p.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    p.add_argument("--fallback", help="fallback method for failing scenes (default: none)")
    p.add_argument("--net-server", action=argparse.BooleanOptionalAction, default=None,
                   help="run the nets once in this process, batched across the workers' scenes "
                        "(default: on where CUDA is available and there are several workers)")
    p.add_argument("--json", type=Path, help="write records and summary (and ablation, sweeps) here")
    p.add_argument("--figures", type=Path, help="folder for the HSS histograms, scene drawings and sweep plots")
    p.add_argument("--draw", type=int, default=3, help="scenes to draw per method with --figures (default 3)")
    p.add_argument("--weights", type=Path, help="weights folder the methods read (vertex_net.*, edge_net.*, "
                                                "*_tuned.json; default: weights/)")
    p.add_argument("--num-shards", type=int, help="split the rows into this many parts (default: torchrun's "
                                                   "WORLD_SIZE, else 1); this process scores one, see --merge")
    p.add_argument("--shard-index", type=int, help="the part this process scores (default: RANK, else 0)")
    p.add_argument("--merge", type=Path, nargs="+", metavar="JSON",
                   help="instead of scoring: merge the --json files of the parts into one table (and --json)")
    args = p.parse_args(argv)
    if args.merge and args.data:
        p.error("--merge reads the parts' --json files: leave out --data")
    if not args.merge and not args.data:
        p.error("--data is required (or --merge the parts' JSON files)")
    from ..data import part_of

    try:
        args.part = part_of(args.num_shards, args.shard_index)
    except ValueError as exc:
        p.error(str(exc))
    if args.part[1] > 1 and (args.ablation or args.sweep or args.figures or not args.json):
        p.error("a part of the rows (--num-shards > 1) is scored with --methods / --submission and written "
                "with --json, then merged with --merge (no --ablation, --sweep or --figures)")
    if args.ablation and args.methods:
        p.error("--ablation runs its own methods: leave out --methods")
    if args.weights is not None and not args.weights.is_dir():
        p.error(f"--weights {args.weights} is not a folder")
    if args.save_thresholds and not (args.sweep or args.ablation) or (args.save_thresholds and args.no_sweep):
        p.error("--save-thresholds needs a sweep (--sweep, or --ablation without --no-sweep)")
    return args


def merge_parts(paths: Sequence[Path], out: Path | None = None) -> int:
    """One table from the ``--json`` reports of disjoint parts (``--num-shards``); 1 if they overlap."""
    records: list[dict[str, Any]] = []
    for path in paths:
        records += json.loads(Path(path).read_text())["records"]
    from collections import Counter

    repeated = [k for k, n in Counter((r["method"], r["order_id"]) for r in records).items() if n > 1]
    if repeated:
        log.error("the parts overlap: %d (method, order_id) pairs appear more than once, e.g. %s",
                  len(repeated), repeated[0])
        return 1
    report = {"records": records, "summary": summarize(records), "parts": [str(p) for p in paths]}
    print(format_table(report["summary"]))
    if out:
        _write_json(out, report)
    return 0


def _write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_jsonable_floats(obj), indent=1, default=_json_default))
    log.info("wrote %s", path)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.weights is not None:  # the methods read their weights from there, in this call only
        from ..entry import weights_folder

        with weights_folder(args.weights):
            return _main(args)
    return _main(args)


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname).1s %(name)s: %(message)s", datefmt="%H:%M:%S")
    from ..data import DataError, load, source_options

    workers = args.workers or len(os.sched_getaffinity(0))
    default = "" if (args.submission or args.ablation or args.sweep) else "baseline"
    names = [m for m in (args.methods or default).split(",") if m]
    if args.merge:
        return merge_parts(args.merge, args.json)
    try:
        rows = load(args.data, **source_options(args), encoded=True)  # images decoded in the workers
    except DataError as exc:  # a source that cannot be read: one line, no traceback
        log.error("cannot read %s: %s", args.data, exc)
        return 2
    index, parts = args.part
    if parts > 1:  # disjoint parts: whole data files where they divide evenly, else every parts-th row
        from datasets.distributed import split_dataset_by_node

        rows = split_dataset_by_node(rows, rank=index, world_size=parts)
        log.info("scoring part %d of %d of %s", index + 1, parts, args.data)
    report: dict[str, Any] = {"records": [], "summary": {}}
    if names:
        report = evaluate_methods(rows, names, workers=workers, limit=args.limit, fallback=args.fallback,
                                  keep_wireframes=args.figures is not None, net_server=args.net_server)
    if args.ablation:
        abl = ablation(rows, workers=workers, limit=args.limit, net_server=args.net_server)
        report["records"] += abl["records"]
        report["summary"].update(abl["summary"])
        report["ablation"] = {"table": abl["table"], "ratios": abl["ratios"]}
    if args.submission:
        sub = score_submission(rows, args.submission, workers=workers, limit=args.limit)
        report["records"] += sub["records"]
        report["summary"].update(sub["summary"])
        report["missing"], report["extra"] = sub["missing"], sub["extra"]
    if args.sweep or (args.ablation and not args.no_sweep):
        report["sweep"] = sweep_thresholds(
            rows, args.sweep_method, workers=workers, limit=args.limit, hold=args.hold,
            vertex_grid=parse_grid(args.vertex_grid) if args.vertex_grid else None,
            edge_grid=parse_grid(args.edge_grid) if args.edge_grid else None)
    if args.save_thresholds and report.get("sweep", {}).get("status") == "ok":
        _write_json(args.save_thresholds, best_thresholds(report["sweep"], str(args.data)))
    wireframes = report.pop("wireframes", None)
    if report["summary"]:
        print(format_table(report["summary"]))
    if "ablation" in report:
        print()
        print(format_ablation(report["ablation"]))
    if "sweep" in report:
        print()
        print(format_sweep(report["sweep"]))
    if args.json:
        _write_json(args.json, report)
    if args.figures:
        if report["records"]:
            log.info("figures: %s", hss_histograms(report["records"], args.figures / "hss_hist.png"))
        if wireframes and names:
            picks = pick_scenes(report["records"], names[0], args.draw)
            for p in draw_scenes(islice(rows, args.limit) if args.limit is not None else rows, wireframes, picks, args.figures):
                log.info("figures: %s", p)
        if "sweep" in report:
            _write_json(args.figures / "threshold_sweep.json", report["sweep"])
            if report["sweep"].get("status") == "ok":
                for p in sweep_figures(report["sweep"], args.figures):
                    log.info("figures: %s", p)
    return 0
