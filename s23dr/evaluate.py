"""Methods x data -> per-scene scores, a table per method, JSON and figures.

::

    python -m s23dr.evaluate --data DIR --methods baseline,baseline-tuned [--limit N] [--workers J]
                             [--json FILE] [--figures DIR] [--submission FILE]

Every method runs through ``s23dr.runner`` (parallel, one result per row, failures scored
as the empty solution). ``--submission FILE`` scores an existing submission against the GT
of the data, matching by ``order_id``; rows missing from it score 0 and are counted.

For other tools (an ablation, a sweep), ``evaluate_methods(rows, methods, ...)`` returns
``{"records": [...], "summary": {method: {...}}}``. A record is one scene of one method:
``method, order_id, index, hss, f1, iou, seconds, used, reason, failed`` plus the extra
numbers the method set in ``last_metrics``; ``hss``/``f1``/``iou`` are None without GT.
``summarize(records)`` and ``format_table(summary)`` turn any list of records into the table.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from itertools import islice
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

log = logging.getLogger(__name__)

QUANTILES: tuple[int, ...] = (5, 25, 50, 75, 95)
SUBMISSION_PREFIX = "submission:"


# --------------------------------------------------------------------------- records

def _record(method: str, result) -> dict[str, Any]:
    """One per-scene record of a ``runner.Result``."""
    s = result.score
    rec = {
        "method": method, "order_id": result.order_id, "index": result.index,
        "hss": s.hss if s else None, "f1": s.f1 if s else None, "iou": s.iou if s else None,
        "seconds": result.seconds, "used": result.method, "reason": result.reason, "failed": result.failed,
    }
    for k, v in result.extras.items():
        rec.setdefault(k, v)
    return rec


def _rows_for_passes(rows: Iterable[Any], limit: int | None):
    """A re-iterable view of ``rows`` (materialised when it is a one-shot iterator)."""
    if iter(rows) is rows:  # a generator or iterator: keep its rows for the next passes
        rows = list(islice(rows, limit)) if limit is not None else list(rows)
        return rows
    return rows


def _limited(rows: Iterable[Any], limit: int | None) -> Iterable[Any]:
    return islice(rows, limit) if limit is not None else rows


def evaluate_methods(
    rows: Iterable[Any],
    methods: Sequence[str],
    *,
    workers: int = 1,
    limit: int | None = None,
    fallback: str | None = None,
    progress: bool = True,
    keep_wireframes: bool = False,
    total: int | None = None,
) -> dict[str, Any]:
    """Run each method over the rows; per-scene records and a summary per method.

    ``rows`` must be re-iterable (a list, a ``datasets`` dataset); a one-shot iterator is
    materialised. ``fallback=None`` scores each method alone. With ``keep_wireframes`` the
    result also holds ``"wireframes": {method: {order_id: Wireframe}}`` (not JSON).
    """
    from .runner import predict_rows

    rows = _rows_for_passes(rows, limit)
    records: list[dict[str, Any]] = []
    wireframes: dict[str, dict[str, Any]] = {}
    for name in methods:
        kept = wireframes.setdefault(name, {})

        def on_result(r, name=name, kept=kept) -> None:
            records.append(_record(name, r))
            if keep_wireframes:
                kept[r.order_id] = r.wireframe

        t0 = time.monotonic()
        predict_rows(_limited(rows, limit), name, workers=workers, fallback=fallback,
                     on_result=on_result, progress=progress, total=total)
        log.info("%s: %.1f s", name, time.monotonic() - t0)
    out: dict[str, Any] = {"records": records, "summary": summarize(records)}
    if keep_wireframes:
        out["wireframes"] = wireframes
    return out


# --------------------------------------------------------------------------- submissions

def _gt_of(row: Mapping[str, Any]):
    from .submission import wireframe_of

    if row.get("wf_vertices") is None or row.get("wf_edges") is None:
        return None
    return wireframe_of(row)


def _score_pair(item: tuple[str, Any, Any]) -> tuple[str, Any]:
    from .metric import hss

    order_id, pred, gt = item
    r = hss(pred.vertices, pred.edges, gt.vertices, gt.edges)
    return order_id, r


def _gt_pairs(rows: Iterable[Any], preds: Mapping[str, Any], stats: dict[str, int]):
    """``(order_id, pred, gt)`` per data row with GT, in data order; counts missing rows."""
    from .sample import Wireframe

    for row in rows:
        oid = str(row.get("order_id"))
        gt = _gt_of(row)
        if gt is None:
            stats["no_gt"] += 1
            continue
        pred = preds.get(oid)
        stats["seen"].add(oid)
        if pred is None:
            stats["missing"].add(oid)
            pred = Wireframe.empty()
        yield oid, pred, gt


def score_submission(
    rows: Iterable[Any], path: str | Path, *, workers: int = 1, limit: int | None = None
) -> dict[str, Any]:
    """Score a submission file against the GT of ``rows`` (by order_id); missing rows score 0.

    Returns ``{"records", "summary", "missing", "extra"}``; the records' method is
    ``"submission:<file name>"``.
    """
    from .submission import read_submission

    preds = read_submission(path)
    name = SUBMISSION_PREFIX + Path(path).name
    stats: dict[str, Any] = {"no_gt": 0, "missing": set(), "seen": set()}
    pairs = _gt_pairs(_limited(rows, limit), preds, stats)
    records: list[dict[str, Any]] = []
    for index, (oid, r) in enumerate(_map(_score_pair, pairs, workers)):
        is_missing = oid in stats["missing"]
        records.append({
            "method": name, "order_id": oid, "index": index, "hss": 0.0 if is_missing else float(r.hss),
            "f1": 0.0 if is_missing else float(r.f1), "iou": 0.0 if is_missing else float(r.iou),
            "seconds": None, "used": "missing" if is_missing else "submission",
            "reason": "missing from the submission" if is_missing else None, "failed": is_missing,
        })
    extra = sorted(set(preds) - stats["seen"])
    missing = stats["missing"]
    if stats["no_gt"]:
        log.warning("%d rows of the data have no GT (not scored)", stats["no_gt"])
    if missing:
        log.warning("%s: %d scenes of the data are missing (scored 0)", path, len(missing))
    if extra:
        log.warning("%s: %d rows are not in the data (ignored)", path, len(extra))
    summary = summarize(records)
    if name in summary:
        summary[name]["n_missing"] = len(missing)
        summary[name]["n_extra"] = len(extra)
    return {"records": records, "summary": summary, "missing": sorted(missing), "extra": extra}


def _map(fn, items: Iterable[Any], workers: int, chunk: int = 64):
    """``map(fn, items)`` in order, over ``workers`` processes, a bounded chunk at a time."""
    if workers <= 1:
        yield from map(fn, items)
        return
    from concurrent.futures import ProcessPoolExecutor

    it = iter(items)
    with ProcessPoolExecutor(workers) as ex:
        while batch := list(islice(it, chunk * workers)):
            yield from ex.map(fn, batch, chunksize=max(1, len(batch) // (4 * workers)))


# --------------------------------------------------------------------------- summaries

def summarize(records: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per method: mean HSS/F1/IoU, HSS quantiles, seconds per scene (median, mean), counts."""
    from .metric import HSSResult, aggregate

    out: dict[str, dict[str, Any]] = {}
    for method in dict.fromkeys(r["method"] for r in records):
        mine = [r for r in records if r["method"] == method]
        scored = [r for r in mine if r["hss"] is not None]
        agg = aggregate([HSSResult(r["hss"], r["f1"], r["iou"]) for r in scored])
        secs = np.array([r["seconds"] for r in mine if r.get("seconds") is not None], dtype=float)
        used: dict[str, int] = {}
        for r in mine:
            used[r["used"]] = used.get(r["used"], 0) + 1
        out[method] = {
            **agg,
            "n_rows": len(mine),
            "n_failed": sum(bool(r["failed"]) for r in mine),
            "n_no_gt": len(mine) - len(scored),
            "sec_median": float(np.median(secs)) if len(secs) else float("nan"),
            "sec_mean": float(secs.mean()) if len(secs) else float("nan"),
            "used": used,
        }
    return out


def format_table(summary: Mapping[str, Mapping[str, Any]]) -> str:
    """The summary as a fixed-width text table, one line per method."""
    qs = " ".join(f"{'q' + str(q):>6}" for q in QUANTILES)
    head = f"{'method':<24} {'n':>5} {'HSS':>7} {'F1':>7} {'IoU':>7} {qs} {'s med':>7} {'s mean':>7} {'failed':>6}"
    lines = [head, "-" * len(head)]
    for method, s in summary.items():
        qv = " ".join(f"{s[f'q{q}']:>6.3f}" for q in QUANTILES)
        lines.append(
            f"{method:<24} {s['n']:>5} {s['hss']:>7.4f} {s['f1']:>7.4f} {s['iou']:>7.4f} {qv} "
            f"{s['sec_median']:>7.2f} {s['sec_mean']:>7.2f} {s['n_failed']:>6}"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------- figures

def hss_histograms(records: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Per-scene HSS histograms, one panel per method (shared axes), mean marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(dict.fromkeys(r["method"] for r in records))
    fig, axes = plt.subplots(len(methods), 1, figsize=(6, 1.8 * len(methods) + 0.6), sharex=True,
                             squeeze=False)
    bins = np.linspace(0, 1, 21)
    for ax, method in zip(axes[:, 0], methods):
        h = np.array([r["hss"] for r in records if r["method"] == method and r["hss"] is not None])
        ax.hist(h, bins=bins, color="tab:blue", alpha=0.8)
        if len(h):
            ax.axvline(h.mean(), color="tab:red", lw=1.5, label=f"mean {h.mean():.3f}")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_ylabel("scenes")
        ax.set_title(f"{method} (n={len(h)})", fontsize=9)
    axes[-1, 0].set_xlabel("per-scene HSS")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def pick_scenes(records: Sequence[Mapping[str, Any]], method: str, n: int = 3) -> list[str]:
    """Order ids of the worst, median and best scored scenes of ``method`` (up to ``n``)."""
    scored = sorted((r for r in records if r["method"] == method and r["hss"] is not None),
                    key=lambda r: (r["hss"], r["index"]))
    if not scored:
        return []
    picks = [scored[round(i * (len(scored) - 1) / max(n - 1, 1))]["order_id"] for i in range(n)]
    return list(dict.fromkeys(picks))


def draw_scenes(rows: Iterable[Any], wireframes: Mapping[str, Mapping[str, Any]], order_ids: Sequence[str],
                folder: str | Path) -> list[Path]:
    """Draw each method's prediction over the GT for the chosen scenes (PNG per scene and method)."""
    from .sample import Scene

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    wanted = set(order_ids)
    paths: list[Path] = []
    for row in rows:
        oid = str(row.get("order_id"))
        if oid not in wanted:
            continue
        wanted.discard(oid)
        try:
            scene = Scene.from_row(row)
        except Exception as exc:
            log.warning("cannot draw scene %s: %s", oid, exc)
            continue
        for method, preds in wireframes.items():
            if oid in preds:
                p = folder / f"scene_{_safe(oid)}_{_safe(method)}.png"
                _draw(scene, preds[oid], p, title=f"{oid} - {method}")
                paths.append(p)
        if not wanted:
            break
    return paths


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


def _draw(scene, pred, path: Path, title: str) -> None:
    try:
        from .viz import draw_wireframes
    except ImportError:
        _draw_3d(scene, pred, path, title)
        return
    draw_wireframes(scene, pred, path)


def _draw_3d(scene, pred, path: Path, title: str) -> None:
    """Stand-in until ``s23dr.viz`` exists: 3D lines, prediction (red) over GT (black)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(5, 5))
    ax = fig.add_subplot(projection="3d")
    for wf, color, label in ((scene.gt, "black", "GT"), (pred, "tab:red", "prediction")):
        if wf is None:
            continue
        for k, (i, j) in enumerate(wf.edges):
            seg = wf.vertices[[i, j]]
            ax.plot(*seg.T, color=color, lw=1.2, label=label if k == 0 else None)
        ax.scatter(*wf.vertices.T, color=color, s=6)
    pts = [wf.vertices for wf in (scene.gt, pred) if wf is not None and len(wf.vertices)]
    if pts:
        allv = np.concatenate(pts)
        ax.set_box_aspect(np.maximum(np.ptp(allv, axis=0), 1e-3))
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- command line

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
    p = argparse.ArgumentParser(prog="python -m s23dr.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="source with GT (shard folder/glob, hub id)")
    p.add_argument("--methods", help="comma-separated method names (default: baseline, "
                                     "or none when --submission is given)")
    p.add_argument("--submission", type=Path, help="score this submission file against the data's GT")
    p.add_argument("--limit", type=int, help="first N rows only")
    p.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    p.add_argument("--fallback", help="fallback method for failing scenes (default: none)")
    p.add_argument("--json", type=Path, help="write records and summary here")
    p.add_argument("--figures", type=Path, help="folder for the HSS histograms and scene drawings")
    p.add_argument("--draw", type=int, default=3, help="scenes to draw per method with --figures (default 3)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname).1s %(name)s: %(message)s", datefmt="%H:%M:%S")
    from .data import load

    workers = args.workers or len(os.sched_getaffinity(0))
    names = [m for m in (args.methods or ("" if args.submission else "baseline")).split(",") if m]
    rows = load(args.data)
    report: dict[str, Any] = {"records": [], "summary": {}}
    if names:
        report = evaluate_methods(rows, names, workers=workers, limit=args.limit, fallback=args.fallback,
                                  keep_wireframes=args.figures is not None)
    if args.submission:
        sub = score_submission(rows, args.submission, workers=workers, limit=args.limit)
        report["records"] += sub["records"]
        report["summary"].update(sub["summary"])
        report["missing"], report["extra"] = sub["missing"], sub["extra"]
    wireframes = report.pop("wireframes", None)
    print(format_table(report["summary"]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_jsonable_floats(report), indent=1, default=_json_default))
        log.info("wrote %s", args.json)
    if args.figures:
        log.info("figures: %s", hss_histograms(report["records"], args.figures / "hss_hist.png"))
        if wireframes and names:
            picks = pick_scenes(report["records"], names[0], args.draw)
            for p in draw_scenes(_limited(rows, args.limit), wireframes, picks, args.figures):
                log.info("figures: %s", p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
