"""Per-scene records of methods (or of a submission file) on data with GT, and their summary table.

``evaluate_methods(rows, methods)`` runs each method through ``s23dr.run.runner`` (parallel, one
result per row, failures scored as the empty solution) and returns ``{"records", "summary",
"unavailable"}``. A record is one scene of one method: ``method, order_id, index, hss, f1,
iou, seconds, used, reason, failed``, the edge counts ``EDGE_FIELDS`` (with GT) plus the extra
numbers the method set in ``last_metrics``. ``score_submission(rows, path)`` scores a
submission file against the GT of ``rows`` by ``order_id`` (missing rows score 0).
``summarize(records)`` and ``format_table(summary)`` turn any list of records into the table.
"""
from __future__ import annotations

import logging
import time
from itertools import islice
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from ..edge_metrics import edge_fields

log = logging.getLogger("s23dr.evaluate")

QUANTILES: tuple[int, ...] = (5, 25, 50, 75, 95)
SUBMISSION_PREFIX = "submission:"


# --------------------------------------------------------------------------- records

def _record(method: str, result, gt=None) -> dict[str, Any]:
    """One per-scene record of a ``runner.Result`` (with edge precision/recall when ``gt`` is given)."""
    s = result.score
    rec = {
        "method": method, "order_id": result.order_id, "index": result.index,
        "hss": s.hss if s else None, "f1": s.f1 if s else None, "iou": s.iou if s else None,
        "seconds": result.seconds, "used": result.method, "reason": result.reason, "failed": result.failed,
    }
    if gt is not None and s is not None:
        rec.update(edge_fields(result.wireframe, gt))
    for k, v in result.extras.items():
        rec.setdefault(k, v)
    return rec


def _safe_gt(row: Any):
    """The GT wireframe of a row, or None (no GT, or GT that does not parse)."""
    try:
        return _gt_of(row) if isinstance(row, Mapping) else None
    except Exception:
        return None


def _capture_gt(rows: Iterable[Any], gts: dict[int, Any]) -> Iterator[Any]:
    """Pass the rows through, keeping each one's GT under its index (the runner's ``Result.index``)."""
    for index, row in enumerate(rows):
        gts[index] = _safe_gt(row)
        yield row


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
    skip_unavailable: bool = False,
    net_server: bool | None = None,
) -> dict[str, Any]:
    """Run each method over the rows; per-scene records and a summary per method.

    ``rows`` must be re-iterable (a list, a ``datasets`` dataset); a one-shot iterator is
    materialised. ``fallback=None`` scores each method alone. With ``keep_wireframes`` the
    result also holds ``"wireframes": {method: {order_id: Wireframe}}`` (not JSON). With
    ``skip_unavailable`` a method that fails its first ``PROBE_SCENES`` scenes (or, with
    fewer scenes, all of them) for one reason is stopped and left out of records and
    summary; ``"unavailable": {method: reason}`` says why (always present, maybe empty).
    """
    from ..run.passes import Probe, Unavailable
    from ..run.runner import predict_rows

    rows = _rows_for_passes(rows, limit)
    records: list[dict[str, Any]] = []
    wireframes: dict[str, dict[str, Any]] = {}
    unavailable: dict[str, str] = {}
    for name in methods:
        kept: dict[str, Any] = {}
        mine: list[dict[str, Any]] = []
        gts: dict[int, Any] = {}
        probe = Probe(name)

        def on_result(r, name=name, kept=kept, mine=mine, gts=gts, probe=probe) -> None:
            mine.append(_record(name, r, gts.pop(r.index, None)))
            if keep_wireframes:
                kept[r.order_id] = r.wireframe
            if skip_unavailable:
                probe.add(r.failed, r.reason)

        t0 = time.monotonic()
        try:
            predict_rows(_capture_gt(_limited(rows, limit), gts), name, workers=workers, fallback=fallback,
                         on_result=on_result, progress=progress, total=total, net_server=net_server)
            verdict = probe.verdict() if skip_unavailable else None
        except Unavailable as exc:
            verdict = exc.reason
        if verdict is not None:
            log.warning("%s is unavailable: %s", name, verdict)
            unavailable[name] = verdict
            continue
        log.info("%s: %.1f s", name, time.monotonic() - t0)
        records.extend(mine)
        if keep_wireframes:
            wireframes[name] = kept
    out: dict[str, Any] = {"records": records, "summary": summarize(records), "unavailable": unavailable}
    if keep_wireframes:
        out["wireframes"] = wireframes
    return out


# --------------------------------------------------------------------------- submissions

def _gt_of(row: Mapping[str, Any]):
    from ..submission import wireframe_of

    if row.get("wf_vertices") is None or row.get("wf_edges") is None:
        return None
    return wireframe_of(row)


def _score_pair(item: tuple[str, Any, Any]) -> tuple[str, Any]:
    from ..metric import hss

    order_id, pred, gt = item
    r = hss(pred.vertices, pred.edges, gt.vertices, gt.edges)
    return order_id, r, edge_fields(pred, gt)


def _gt_pairs(rows: Iterable[Any], preds: Mapping[str, Any], stats: dict[str, int]):
    """``(order_id, pred, gt)`` per data row with GT, in data order; counts missing rows."""
    from ..sample import Wireframe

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
    from ..workers import parallel_map
    from ..submission import read_submission

    preds = read_submission(path)
    name = SUBMISSION_PREFIX + Path(path).name
    stats: dict[str, Any] = {"no_gt": 0, "missing": set(), "seen": set()}
    pairs = _gt_pairs(_limited(rows, limit), preds, stats)
    records: list[dict[str, Any]] = []
    for index, (oid, r, edges) in enumerate(parallel_map(_score_pair, pairs, workers)):
        is_missing = oid in stats["missing"]
        records.append({
            "method": name, "order_id": oid, "index": index, "hss": 0.0 if is_missing else float(r.hss),
            "f1": 0.0 if is_missing else float(r.f1), "iou": 0.0 if is_missing else float(r.iou),
            "seconds": None, "used": "missing" if is_missing else "submission",
            "reason": "missing from the submission" if is_missing else None, "failed": is_missing,
            **edges,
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


# --------------------------------------------------------------------------- summaries

def summarize(records: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per method: mean HSS/F1/IoU, HSS quantiles, seconds per scene (median, mean), counts."""
    from ..metric import HSSResult, aggregate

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
            **_edge_summary(scored),
            "n_rows": len(mine),
            "n_failed": sum(bool(r["failed"]) for r in mine),
            "n_no_gt": len(mine) - len(scored),
            "sec_median": float(np.median(secs)) if len(secs) else float("nan"),
            "sec_mean": float(secs.mean()) if len(secs) else float("nan"),
            "used": used,
        }
    return out


def _edge_summary(records: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Per-scene means and pooled values of edge precision/recall (NaN without edge fields)."""
    from ..edge_metrics import EdgePR, pooled

    have = [r for r in records if r.get("edge_precision") is not None]
    if not have:
        return {k: float("nan") for k in ("edge_precision", "edge_recall", "edge_precision_pooled",
                                          "edge_recall_pooled")}
    total = pooled(EdgePR(r["edge_tp"], r["edge_n_pred"], r["edge_n_gt"], 0.0, 0.0) for r in have)
    return {
        "edge_precision": float(np.mean([r["edge_precision"] for r in have])),
        "edge_recall": float(np.mean([r["edge_recall"] for r in have])),
        "edge_precision_pooled": total.precision,
        "edge_recall_pooled": total.recall,
    }


def format_table(summary: Mapping[str, Mapping[str, Any]]) -> str:
    """The summary as a fixed-width text table, one line per method."""
    w = max([6, *map(len, summary)])

    def num(x: float, fmt: str, width: int) -> str:
        return f"{x:>{width}{fmt}}" if np.isfinite(x) else f"{'-':>{width}}"

    qs = " ".join(f"{'q' + str(q):>6}" for q in QUANTILES)
    head = (f"{'method':<{w}} {'n':>5} {'HSS':>7} {'F1':>7} {'IoU':>7} {'edgeP':>6} {'edgeR':>6} {qs} "
            f"{'s med':>7} {'s mean':>7} {'failed':>6}")
    lines = [head, "-" * len(head)]
    for method, s in summary.items():
        qv = " ".join(num(s[f"q{q}"], ".3f", 6) for q in QUANTILES)
        ep, er = s.get("edge_precision", float("nan")), s.get("edge_recall", float("nan"))
        lines.append(
            f"{method:<{w}} {s['n']:>5} {num(s['hss'], '.4f', 7)} {num(s['f1'], '.4f', 7)} {num(s['iou'], '.4f', 7)} "
            f"{num(ep, '.3f', 6)} {num(er, '.3f', 6)} "
            f"{qv} {num(s['sec_median'], '.2f', 7)} {num(s['sec_mean'], '.2f', 7)} {s['n_failed']:>6}"
        )
    return "\n".join(lines)
