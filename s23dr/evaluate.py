"""Methods x data -> per-scene scores, a table per method, the paper's ablation, JSON and figures.

::

    python -m s23dr.evaluate --data DIR --methods baseline,baseline-tuned [--limit N] [--workers J]
                             [--json FILE] [--figures DIR] [--submission FILE]
    python -m s23dr.evaluate --data DIR --ablation [--no-sweep] [--limit N] [--workers J]
                             [--json FILE] [--figures DIR]
    python -m s23dr.evaluate --data DIR --sweep [--sweep-method pointnet] [--hold best|paper|joint]
                             [--vertex-grid 0.05:0.95:0.05] [--edge-grid 0.4,0.5,0.65] ...
    python -m s23dr.evaluate --data SRC --methods M --num-shards K --shard-index I --json part-I.json
    python -m s23dr.evaluate --merge part-*.json [--json all.json]     # one table from the K parts

Every method runs through ``s23dr.runner`` (parallel, one result per row, failures scored
as the empty solution). ``--submission FILE`` scores an existing submission against the GT
of the data, matching by ``order_id``; rows missing from it score 0 and are counted.

Besides HSS/F1/IoU every scored record has edge precision/recall (``s23dr.edge_metrics``:
a predicted edge is correct when a GT edge has both endpoints within 0.5 m, one-to-one
Hungarian matching); summaries hold their per-scene means and pooled (micro) values.

``--ablation`` prints the paper's Table I (§IV) on our data: rows ``ABLATION`` (baseline,
baseline-tuned, pointnet-noclass, pointnet-vertexclass, pointnet, then the shipped entry's
additions one at a time: pointnet-tta, pointnet-mv, pointnet-tuned (thresholds tuned elsewhere
and the sparse-scene fallback)), columns mean HSS, F1,
IoU, edge precision, edge recall, seconds per scene, then the HSS ratios full pipeline /
tuned baseline and full pipeline / baseline beside the paper's. A method that is not
registered, or that fails on the first scenes (and then every scene) with one and the same
reason (missing weights), is an ``n/a (reason)`` row. Then, unless ``--no-sweep``, the
threshold sweeps of the paper's Figs. 3-4.

Threshold sweeps (``sweep_thresholds``) need a method that follows ``ThresholdPipeline``:
``score(scene)`` runs the threshold-independent work once, ``assemble(scored, v, e)`` makes
the wireframe for thresholds ``v``/``e`` cheaply. The vertex sweep holds the edge threshold
at the paper's 0.65; the edge sweep holds the vertex threshold at the vertex sweep's best
(``--hold best``, default) or at the paper's 0.59 (``--hold paper``); ``--hold joint`` scores
every (vertex, edge) pair of the grids, takes the best pair and holds its vertex threshold
(``joint_threshold.png``: the HSS map). Both curves (mean HSS,
F1, IoU, edge precision/recall per threshold) go to ``--figures`` as
``vertex_threshold.png``, ``edge_threshold.png`` and ``threshold_sweep.json`` (and into
``--json``); the best thresholds are printed.

For other tools, ``evaluate_methods(rows, methods, ...)`` returns
``{"records": [...], "summary": {method: {...}}}``. A record is one scene of one method:
``method, order_id, index, hss, f1, iou, seconds, used, reason, failed``, the edge counts
``edge_tp, edge_n_pred, edge_n_gt, edge_precision, edge_recall`` (with GT) plus the extra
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
from dataclasses import dataclass
from typing import Any, Iterable, Iterator, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

log = logging.getLogger(__name__)

QUANTILES: tuple[int, ...] = (5, 25, 50, 75, 95)
SUBMISSION_PREFIX = "submission:"
EDGE_FIELDS: tuple[str, ...] = ("edge_tp", "edge_n_pred", "edge_n_gt", "edge_precision", "edge_recall")
#: a method whose first this many scenes all fail with the same reason is reported unavailable
PROBE_SCENES = 3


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


def edge_fields(pred, gt) -> dict[str, Any]:
    """The record fields ``EDGE_FIELDS`` of one predicted wireframe against the GT wireframe."""
    from .edge_metrics import edge_precision_recall

    r = edge_precision_recall(pred.vertices, pred.edges, gt.vertices, gt.edges)
    return dict(zip(EDGE_FIELDS, (r.tp, r.n_pred, r.n_gt, r.precision, r.recall)))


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


class _Unavailable(Exception):
    """A method that cannot run at all (unregistered, cannot be built, no weights)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class _Probe:
    """Spots a method that fails every scene for one reason (e.g. missing weights).

    ``add`` raises ``_Unavailable`` once the first ``n`` scenes the method ran on all failed
    with the same reason; ``verdict`` says the same for a run that ended sooner. Only the
    method's own failures count (reasons that start with ``"METHOD: "``, as the runner
    writes them); rows that could not be decoded never reached the method and are ignored.
    """

    def __init__(self, method: str, n: int = PROBE_SCENES):
        self.prefix = f"{method}: "
        self.n = n
        self.ok = 0
        self.reasons: list[str] = []

    def add(self, failed: bool, reason: str | None) -> None:
        if failed and reason and not reason.startswith(self.prefix):
            return  # a row the method never saw
        if failed and reason:
            self.reasons.append(reason)
        else:
            self.ok += 1
        if self.ok == 0 and len(self.reasons) >= self.n:
            verdict = self.verdict()
            if verdict is not None:
                raise _Unavailable(verdict)

    def verdict(self) -> str | None:
        if self.ok == 0 and self.reasons and len(set(self.reasons)) == 1:
            return self.reasons[0]
        return None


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
    from .runner import predict_rows

    rows = _rows_for_passes(rows, limit)
    records: list[dict[str, Any]] = []
    wireframes: dict[str, dict[str, Any]] = {}
    unavailable: dict[str, str] = {}
    for name in methods:
        kept: dict[str, Any] = {}
        mine: list[dict[str, Any]] = []
        gts: dict[int, Any] = {}
        probe = _Probe(name)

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
        except _Unavailable as exc:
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
    from .submission import wireframe_of

    if row.get("wf_vertices") is None or row.get("wf_edges") is None:
        return None
    return wireframe_of(row)


def _score_pair(item: tuple[str, Any, Any]) -> tuple[str, Any]:
    from .metric import hss

    order_id, pred, gt = item
    r = hss(pred.vertices, pred.edges, gt.vertices, gt.edges)
    return order_id, r, edge_fields(pred, gt)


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
    for index, (oid, r, edges) in enumerate(_map(_score_pair, pairs, workers)):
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


def _map(fn, items: Iterable[Any], workers: int, chunk: int = 64, initializer=None):
    """``map(fn, items)`` in order, over ``workers`` processes, a bounded chunk at a time."""
    if workers <= 1:
        yield from map(fn, items)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from .runner import default_start_method

    start = default_start_method()  # spawn where the workers may use CUDA, as the runner's
    it = iter(items)
    with ProcessPoolExecutor(workers, initializer=initializer,
                             mp_context=mp.get_context(start) if start else None) as ex:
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
    from .edge_metrics import EdgePR, pooled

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


# --------------------------------------------------------------------------- the paper's Table I

#: the rows of the paper's Table I: (label, method)
ABLATION: tuple[tuple[str, str], ...] = (
    ("Baseline", "baseline"),
    ("+ tuned parameters", "baseline-tuned"),
    ("Our method", "pointnet-noclass"),
    ("+ vertex classification", "pointnet-vertexclass"),
    ("+ edge classification", "pointnet"),
    # not in the paper: the shipped entry's additions, one at a time
    ("+ test-time rotations", "pointnet-tta"),
    ("+ multi-view triangulation", "pointnet-mv"),
    ("+ tuned thresholds, sparse fallback", "pointnet-tuned"),
)
#: the paper's Table I (its validation split; compare within a table only)
PAPER_TABLE_I: dict[str, dict[str, float]] = {
    "baseline": {"hss": 0.148, "f1": 0.220, "iou": 0.122},
    "baseline-tuned": {"hss": 0.233, "f1": 0.304, "iou": 0.200},
    "pointnet-noclass": {"hss": 0.257, "f1": 0.345, "iou": 0.217},
    "pointnet-vertexclass": {"hss": 0.260, "f1": 0.387, "iou": 0.207},
    "pointnet": {"hss": 0.286, "f1": 0.387, "iou": 0.239},
}
#: (numerator, denominator) methods of the printed ratios
RATIOS: tuple[tuple[str, str], ...] = (("pointnet", "baseline-tuned"), ("pointnet", "baseline"),
                                       ("pointnet-tuned", "baseline-tuned"), ("pointnet-tuned", "baseline"))
TABLE_COLUMNS: tuple[str, ...] = ("hss", "f1", "iou", "edge_precision", "edge_recall", "sec_mean")


def ablation(
    rows: Iterable[Any],
    *,
    workers: int = 1,
    limit: int | None = None,
    progress: bool = True,
    methods: Sequence[tuple[str, str]] = ABLATION,
    keep_wireframes: bool = False,
    net_server: bool | None = None,
) -> dict[str, Any]:
    """The paper's Table I on ``rows``: one entry per ``(label, method)``, n/a when unavailable.

    Returns ``{"table": [entry...], "ratios": [...], "records", "summary", "unavailable"}``;
    an entry is ``{"label", "method", "status": "ok" | "n/a", "reason", "n", "n_failed",
    "hss", "f1", "iou", "edge_precision", "edge_recall", "edge_precision_pooled",
    "edge_recall_pooled", "sec_mean", "paper": {...}}``. Methods run alone (no fallback).
    """
    from .methods import available

    registered = set(available())
    runnable = [m for _, m in methods if m in registered]
    report = evaluate_methods(rows, runnable, workers=workers, limit=limit, fallback=None, progress=progress,
                              keep_wireframes=keep_wireframes, skip_unavailable=True, net_server=net_server)
    table: list[dict[str, Any]] = []
    for label, method in methods:
        entry: dict[str, Any] = {"label": label, "method": method, "paper": PAPER_TABLE_I.get(method)}
        if method not in registered:
            entry.update(status="n/a", reason="not registered")
        elif method in report["unavailable"]:
            entry.update(status="n/a", reason=_short_reason(method, report["unavailable"][method]))
        else:
            s = report["summary"].get(method, {})
            entry.update(status="ok", reason=None, n=s.get("n", 0), n_failed=s.get("n_failed", 0),
                         **{k: s.get(k, float("nan")) for k in (*TABLE_COLUMNS, "edge_precision_pooled",
                                                                "edge_recall_pooled")})
        table.append(entry)
    report["table"] = table
    report["ratios"] = ablation_ratios(table)
    return report


def _short_reason(method: str, reason: str) -> str:
    """The runner's reason without its ``"METHOD: RuntimeError: cannot create method 'METHOD': "`` prefix."""
    for prefix in (f"{method}: ", f"RuntimeError: cannot create method {method!r}: "):
        if reason.startswith(prefix):
            reason = reason[len(prefix):]
    return reason


def ablation_ratios(table: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """``RATIOS`` of mean HSS/F1/IoU (None where a side is n/a or zero), beside the paper's."""
    by = {e["method"]: e for e in table}
    out = []
    for num, den in RATIOS:
        a, b = by.get(num), by.get(den)
        entry: dict[str, Any] = {"numerator": num, "denominator": den}
        for k in ("hss", "f1", "iou"):
            ok = a is not None and b is not None and a["status"] == "ok" and b["status"] == "ok"
            x, y = (a.get(k), b.get(k)) if ok else (None, None)
            entry[k] = float(x / y) if ok and x is not None and y and np.isfinite(x) and np.isfinite(y) else None
            pa, pb = PAPER_TABLE_I.get(num, {}).get(k), PAPER_TABLE_I.get(den, {}).get(k)
            entry[f"paper_{k}"] = pa / pb if pa and pb else None
        out.append(entry)
    return out


def format_ablation(report: Mapping[str, Any], title: str = "Table I (paper §IV) on this data") -> str:
    """The ablation table, then the ratios; n/a rows give their reason."""
    table = report["table"]
    lw = max(len(e["label"]) for e in table)
    mw = max(len(e["method"]) for e in table)
    n = max((e.get("n", 0) for e in table if e["status"] == "ok"), default=0)

    def num(x: Any, fmt: str = ".4f", width: int = 7) -> str:
        return f"{x:>{width}{fmt}}" if isinstance(x, (int, float)) and np.isfinite(x) else f"{'-':>{width}}"

    head = (f"{'':<{lw}} {'method':<{mw}} {'HSS':>7} {'F1':>7} {'IoU':>7} {'edge P':>7} {'edge R':>7} "
            f"{'s/scene':>7} {'failed':>6}   paper HSS / F1 / IoU")
    lines = [f"{title} ({n} scenes)", head, "-" * len(head)]
    for e in table:
        paper = e.get("paper")
        ref = f"{paper['hss']:.3f} / {paper['f1']:.3f} / {paper['iou']:.3f}" if paper else ""
        if e["status"] != "ok":
            reason = str(e["reason"])
            reason = reason if len(reason) <= 120 else reason[:117] + "..."
            lines.append(f"{e['label']:<{lw}} {e['method']:<{mw}} n/a ({reason})")
            continue
        lines.append(
            f"{e['label']:<{lw}} {e['method']:<{mw}} {num(e['hss'])} {num(e['f1'])} {num(e['iou'])} "
            f"{num(e['edge_precision'], '.3f')} {num(e['edge_recall'], '.3f')} {num(e['sec_mean'], '.2f')} "
            f"{e['n_failed']:>6}   {ref}")
    lines.append("edge P/R: per-scene means (a predicted edge is correct when both endpoints are within 0.5 m "
                 "of a GT edge's, one-to-one)")
    for r in report["ratios"]:
        ours = "n/a" if r["hss"] is None else f"{r['hss']:.3f}"
        paper = "" if r["paper_hss"] is None else f" (paper {r['paper_hss']:.3f})"
        lines.append(f"HSS ratio {r['numerator']} / {r['denominator']}: {ours}{paper}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- threshold sweeps

#: the paper's best thresholds (§IV): the values a sweep holds the other threshold at
PAPER_THRESHOLDS: dict[str, float] = {"vertex": 0.59, "edge": 0.65}
DEFAULT_GRID: tuple[float, ...] = tuple(float(x) for x in np.round(np.arange(0.05, 0.951, 0.05), 2))
SWEEP_METRICS: tuple[str, ...] = ("hss", "f1", "iou", "edge_tp", "edge_n_pred", "edge_n_gt",
                                  "edge_precision", "edge_recall")


@runtime_checkable
class ThresholdPipeline(Protocol):
    """What a method must provide for threshold sweeps (Figs. 3-4 of the paper).

    - ``score(scene) -> ScoredScene``: everything that does not depend on the two thresholds,
      done once per scene (candidates, VertexNet outputs of every candidate). The result is
      opaque to the evaluator and stays in the worker process (it need not pickle).
    - ``assemble(scored, vertex_threshold, edge_threshold) -> Wireframe``: the wireframe those
      thresholds give; must equal ``predict(scene)`` of the same pipeline configured with those
      thresholds. It is called for every (vertex, edge) pair of the grids with the same
      ``scored`` (vertex thresholds in the outer loop), so work that depends only on the
      vertex threshold (merging, pair proposals, EdgeNet probabilities of the proposals)
      should be cached in ``scored`` per distinct vertex set; re-thresholding edges must be
      cheap. ``assemble`` must not change what later calls return.
    """

    def score(self, scene: Any) -> Any: ...

    def assemble(self, scored: Any, vertex_threshold: float, edge_threshold: float) -> Any: ...


def supports_sweep(method: Any) -> bool:
    """The method follows ``ThresholdPipeline``."""
    return callable(getattr(method, "score", None)) and callable(getattr(method, "assemble", None))


@dataclass(frozen=True)
class _SweepTask:
    index: int
    order_id: str
    row: Any
    method: str
    v_grid: tuple[float, ...]
    e_grid: tuple[float, ...]
    j_hold: int  # column of the vertex sweep (edge threshold held)
    i_hold: int | None  # row of the edge sweep when it is known up front (hold="paper")


def _metrics(pred, gt, cache=None) -> tuple[float, ...]:
    """HSS, F1, IoU and the edge fields of ``pred``; ``cache``: the ``metric.GTCache`` of ``gt``."""
    from .metric import hss

    r = cache.hss(pred.vertices, pred.edges) if cache is not None else hss(pred.vertices, pred.edges,
                                                                           gt.vertices, gt.edges)
    e = edge_fields(pred, gt)
    return (float(r.hss), float(r.f1), float(r.iou), *(e[k] for k in EDGE_FIELDS))


class _SceneGrid:
    """Unique wireframes of one scene over the threshold grid, their metrics computed on demand
    (against one ``metric.GTCache`` of the scene's GT: its side of the HSS is computed once)."""

    def __init__(self, gt, shape: tuple[int, int]):
        self.gt = gt
        self.index = np.zeros(shape, dtype=np.int64)
        self.wireframes: list[Any] = []
        self.metrics: dict[int, tuple[float, ...]] = {}
        self._seen: dict[tuple[bytes, bytes, int], int] = {}
        self._cache = None

    def __getstate__(self) -> dict[str, Any]:  # the lookup table and GT cache do not travel between processes
        return {**self.__dict__, "_seen": {}, "_cache": None}

    def _gt_cache(self):
        if self._cache is None:
            from .metric import GTCache

            self._cache = GTCache(self.gt.vertices, self.gt.edges)
        return self._cache

    def put(self, i: int, j: int, wf) -> None:
        key = (wf.vertices.tobytes(), wf.edges.tobytes(), len(wf.vertices))
        k = self._seen.get(key)
        if k is None:
            k = self._seen[key] = len(self.wireframes)
            self.wireframes.append(wf)
        self.index[i, j] = k

    def metric(self, i: int, j: int) -> tuple[float, ...]:
        k = int(self.index[i, j])
        if k not in self.metrics:
            self.metrics[k] = _metrics(self.wireframes[k], self.gt, self._gt_cache())
        return self.metrics[k]

    def column(self, j: int) -> list[tuple[float, ...]]:
        return [self.metric(i, j) for i in range(self.index.shape[0])]

    def row(self, i: int) -> list[tuple[float, ...]]:
        return [self.metric(i, j) for j in range(self.index.shape[1])]


def _sweep_scene(task: _SweepTask) -> dict[str, Any]:
    """Score one scene once, assemble it over the grid, compute the vertex (and edge) curve."""
    from .runner import _checked, _method, _row_gt
    from .sample import Scene, Wireframe

    out: dict[str, Any] = {"index": task.index, "order_id": task.order_id, "failed": False, "reason": None,
                           "seconds": 0.0}
    shape = (len(task.v_grid), len(task.e_grid))
    try:
        scene = Scene.from_row(task.row)
        gt = scene.gt
    except Exception as exc:
        scene, gt = None, _row_gt(task.row)
        out.update(failed=True, reason=f"{type(exc).__name__}: {exc}")
    if gt is None:
        out["no_gt"] = True
        return out
    grid = _SceneGrid(gt, shape)
    if scene is not None:
        try:
            method = _method(task.method)
            if not supports_sweep(method):
                raise TypeError(f"{type(method).__name__} has no score()/assemble() (s23dr.evaluate.ThresholdPipeline)")
            t0 = time.perf_counter()
            scored = method.score(scene)
            for i, v in enumerate(task.v_grid):
                for j, e in enumerate(task.e_grid):
                    grid.put(i, j, _checked(method.assemble(scored, float(v), float(e))))
            out["seconds"] = time.perf_counter() - t0
        except Exception as exc:
            out.update(failed=True, reason=f"{task.method}: {type(exc).__name__}: {exc}")
    if out["failed"]:  # the empty solution at every threshold, as the runner would write
        grid = _SceneGrid(gt, shape)
        grid.wireframes = [Wireframe.empty()]
    out["vertex"] = grid.column(task.j_hold)
    if task.i_hold is not None:
        out["edge"] = grid.row(task.i_hold)
    else:
        out["grid"] = grid  # the edge curve needs the vertex sweep's best row: computed later
    out["n_wireframes"] = len(grid.wireframes)
    return out


def _edge_row(item: tuple[Any, int]) -> list[tuple[float, ...]]:
    grid, i = item
    return grid.row(i)


def _grid_metrics(grid: _SceneGrid) -> np.ndarray:
    """Metrics of every grid point of one scene: (n_vertex, n_edge, len(SWEEP_METRICS))."""
    n_v, n_e = grid.index.shape
    return np.asarray([[grid.metric(i, j) for j in range(n_e)] for i in range(n_v)], dtype=float)


def _best(thresholds: Sequence[float], values: Sequence[float], prefer: float) -> int:
    """Index of the highest value; ties go to the threshold nearest ``prefer``."""
    v = np.asarray(values, dtype=float)
    top = np.flatnonzero(v >= np.nanmax(v) - 1e-12)
    return int(top[np.argmin(np.abs(np.asarray(thresholds, dtype=float)[top] - prefer))])


def _curve(thresholds: Sequence[float], per_scene: Sequence[Sequence[tuple[float, ...]]], held: dict[str, Any],
           prefer: float) -> dict[str, Any]:
    """Means over scenes per threshold (and pooled edge P/R), the best threshold by mean HSS."""
    arr = np.asarray(per_scene, dtype=float).reshape(len(per_scene), len(thresholds), len(SWEEP_METRICS))
    col = {k: arr[:, :, n] for n, k in enumerate(SWEEP_METRICS)}
    out: dict[str, Any] = {"thresholds": [float(t) for t in thresholds], **held}
    for k in ("hss", "f1", "iou", "edge_precision", "edge_recall"):
        out[k] = col[k].mean(axis=0).tolist()
    tp, npred, ngt = (col[k].sum(axis=0) for k in ("edge_tp", "edge_n_pred", "edge_n_gt"))
    out["edge_precision_pooled"] = np.where(npred > 0, tp / np.maximum(npred, 1), 0.0).tolist()
    out["edge_recall_pooled"] = np.where(ngt > 0, tp / np.maximum(ngt, 1), 1.0).tolist()
    b = _best(thresholds, out["hss"], prefer)
    out["best"] = float(thresholds[b])
    out["best_hss"] = out["hss"][b]
    out["best_f1"], out["best_iou"] = out["f1"][b], out["iou"][b]
    return out


def parse_grid(text: str | None, must: float | None = None) -> tuple[float, ...]:
    """``"a:b:step"`` (inclusive) or ``"x,y,z"`` -> sorted thresholds; ``must`` is added."""
    if not text:
        values = list(DEFAULT_GRID)
    elif ":" in text:
        a, b, step = (float(x) for x in text.split(":"))
        values = list(np.arange(a, b + step / 2, step))
    else:
        values = [float(x) for x in text.split(",") if x.strip()]
    if must is not None:
        values.append(must)
    values = sorted({round(float(v), 6) for v in values})
    if not values or any(not 0.0 <= v <= 1.0 for v in values):
        raise ValueError(f"thresholds must lie in [0, 1]: {text!r}")
    return tuple(values)


def sweep_thresholds(
    rows: Iterable[Any],
    method: str = "pointnet",
    *,
    workers: int = 1,
    limit: int | None = None,
    vertex_grid: Sequence[float] | None = None,
    edge_grid: Sequence[float] | None = None,
    hold: str = "best",
    progress: bool = True,
) -> dict[str, Any]:
    """HSS, F1, IoU, edge P/R vs the vertex threshold and vs the edge threshold (Figs. 3-4).

    Each scene is scored once (``ThresholdPipeline.score``) and assembled for every grid
    point in a worker process. The vertex curve holds the edge threshold at the paper's
    value; the edge curve holds the vertex threshold at the vertex curve's best
    (``hold="best"``) or the paper's (``hold="paper"``), or the vertex threshold of the best
    pair of the full grid (``hold="joint"``, which adds ``"joint"``: the mean HSS map
    ``hss[i][j]`` over ``vertex_thresholds`` x ``edge_thresholds`` and ``best_vertex``,
    ``best_edge``, ``best_hss``). A scene that fails scores the empty
    solution at every threshold. Returns ``{"status": "ok", "method", "n", "n_failed",
    "vertex": curve, "edge": curve, "paper": PAPER_THRESHOLDS, "seconds_per_scene"}``
    (a curve: ``thresholds``, per-threshold ``hss``/``f1``/``iou``/``edge_precision``/
    ``edge_recall`` means and pooled edge P/R, ``best``, ``best_hss``, the held threshold), or
    ``{"status": "n/a", "reason"}`` when the method is not registered, lacks the protocol or
    fails its first scenes for one reason.
    """
    from tqdm import tqdm

    from .methods import available

    if hold not in ("best", "paper", "joint"):
        raise ValueError(f"hold must be 'best', 'paper' or 'joint', not {hold!r}")
    pv, pe = PAPER_THRESHOLDS["vertex"], PAPER_THRESHOLDS["edge"]
    v_grid = parse_grid(None if vertex_grid is None else ",".join(map(str, vertex_grid)), pv)
    e_grid = parse_grid(None if edge_grid is None else ",".join(map(str, edge_grid)), pe)
    if method not in available():
        return {"status": "n/a", "method": method, "reason": "not registered"}
    j_hold = e_grid.index(pe)
    i_hold = v_grid.index(pv) if hold == "paper" else None

    def tasks() -> Iterator[_SweepTask]:
        for index, row in enumerate(_limited(rows, limit)):
            oid = row.get("order_id") if isinstance(row, Mapping) else None
            yield _SweepTask(index, str(oid) if oid is not None else f"<row {index}>", row, method,
                             v_grid, e_grid, j_hold, i_hold)

    from .runner import _init_worker, _ThreadLimit

    t0 = time.monotonic()
    results: list[dict[str, Any]] = []
    probe = _Probe(method)
    bar = tqdm(disable=not progress, file=sys.stderr, unit="scene", desc=f"sweep {method}")
    threads = _ThreadLimit()  # as the runner: one cv2/torch thread per worker process
    if workers > 1:
        threads.apply()
    try:
        for r in _map(_sweep_scene, tasks(), workers, chunk=2, initializer=_init_worker):
            bar.update(1)
            probe.add(r["failed"], r["reason"])
            if not r.get("no_gt"):
                results.append(r)
    except _Unavailable as exc:
        return {"status": "n/a", "method": method, "reason": exc.reason}
    finally:
        bar.close()
        threads.restore()
    verdict = probe.verdict()
    if verdict is not None:
        return {"status": "n/a", "method": method, "reason": verdict}
    if not results:
        return {"status": "n/a", "method": method, "reason": "no scene with GT"}
    vertex = _curve(v_grid, [r["vertex"] for r in results], {"edge_threshold": pe}, prefer=pv)
    v_held = pv if hold == "paper" else vertex["best"]
    joint = None
    if hold == "paper":
        edge_rows = [r["edge"] for r in results]
    elif hold == "joint":
        full = np.stack(list(_map(_grid_metrics, (r.pop("grid") for r in results), workers)))  # (S, V, E, M)
        hss_map = full[..., 0].mean(axis=0)
        flat = np.flatnonzero(hss_map >= hss_map.max() - 1e-12)  # ties: nearest the paper's pair
        dist = [abs(v_grid[k // len(e_grid)] - pv) + abs(e_grid[k % len(e_grid)] - pe) for k in flat]
        i, j = divmod(int(flat[int(np.argmin(dist))]), len(e_grid))
        v_held = v_grid[i]
        edge_rows = [list(map(tuple, f[i])) for f in full]
        joint = {"vertex_thresholds": list(v_grid), "edge_thresholds": list(e_grid), "hss": hss_map.tolist(),
                 "best_vertex": float(v_grid[i]), "best_edge": float(e_grid[j]), "best_hss": float(hss_map[i, j])}
    else:
        i = v_grid.index(v_held)
        edge_rows = list(_map(_edge_row, ((r.pop("grid"), i) for r in results), workers))
    edge = _curve(e_grid, edge_rows, {"vertex_threshold": v_held}, prefer=pe)
    if joint is not None:  # the edge curve's best is the joint best's edge threshold (up to ties)
        edge["best"], edge["best_hss"] = joint["best_edge"], joint["best_hss"]
    secs = [r["seconds"] for r in results if not r["failed"]]
    return {
        "status": "ok", "method": method, "hold": hold, "n": len(results),
        "n_failed": sum(r["failed"] for r in results), "paper": dict(PAPER_THRESHOLDS),
        "vertex": vertex, "edge": edge, **({"joint": joint} if joint is not None else {}),
        "seconds_per_scene": float(np.mean(secs)) if secs else None,
        "wall_seconds": time.monotonic() - t0,
        "failures": [{"order_id": r["order_id"], "reason": r["reason"]} for r in results if r["failed"]][:50],
    }


def best_thresholds(sweep: Mapping[str, Any], source: str) -> dict[str, Any]:
    """The sweep's best vertex and edge thresholds (what ``pointnet-tuned`` reads), with their provenance.

    The joint grid's best pair when the sweep has one, else the vertex curve's best and the
    edge curve's best at the vertex threshold it held.
    """
    v, e = sweep["vertex"], sweep["edge"]
    vertex = sweep["joint"]["best_vertex"] if sweep.get("joint") else v["best"]
    return {"vertex_threshold": vertex, "edge_threshold": e["best"], "method": sweep.get("method"),
            "hss": e["best_hss"], "n_scenes": sweep.get("n"), "source": source, "hold": sweep.get("hold"),
            "note": "chosen by python -m s23dr.evaluate --sweep on this source; report on another split"}


def format_sweep(sweep: Mapping[str, Any]) -> str:
    """Both curves as text and the best thresholds."""
    if sweep.get("status") != "ok":
        return f"threshold sweep of {sweep.get('method')}: n/a ({sweep.get('reason')})"
    lines = [f"threshold sweep of {sweep['method']} ({sweep['n']} scenes, {sweep['n_failed']} failed)"]
    for kind, held_key, held_name in (("vertex", "edge_threshold", "edge"), ("edge", "vertex_threshold", "vertex")):
        c = sweep[kind]
        lines.append(f"{kind} threshold ({held_name} threshold held at {c[held_key]:.2f}):")
        lines.append(f"  {'thr':>5} {'HSS':>7} {'F1':>7} {'IoU':>7} {'edge P':>7} {'edge R':>7}")
        for n, t in enumerate(c["thresholds"]):
            mark = " <- best" if t == c["best"] else ""
            lines.append(f"  {t:>5.2f} {c['hss'][n]:>7.4f} {c['f1'][n]:>7.4f} {c['iou'][n]:>7.4f} "
                         f"{c['edge_precision'][n]:>7.3f} {c['edge_recall'][n]:>7.3f}{mark}")
    v, e, paper = sweep["vertex"], sweep["edge"], sweep["paper"]
    if sweep.get("joint"):
        jt = sweep["joint"]
        lines.append(f"joint grid ({len(jt['vertex_thresholds'])} x {len(jt['edge_thresholds'])}): best vertex "
                     f"{jt['best_vertex']:.2f}, edge {jt['best_edge']:.2f} (HSS {jt['best_hss']:.4f})")
    lines.append(f"best vertex threshold {v['best']:.2f} (HSS {v['best_hss']:.4f}; paper {paper['vertex']:.2f})")
    lines.append(f"best edge threshold {e['best']:.2f} (HSS {e['best_hss']:.4f} at vertex threshold "
                 f"{e['vertex_threshold']:.2f}; paper {paper['edge']:.2f})")
    return "\n".join(lines)


def sweep_figures(sweep: Mapping[str, Any], folder: str | Path) -> list[Path]:
    """``vertex_threshold.png`` and ``edge_threshold.png`` (HSS, F1, IoU; edge P/R dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for kind, held_key, held_name in (("vertex", "edge_threshold", "edge"), ("edge", "vertex_threshold", "vertex")):
        c = sweep[kind]
        fig, ax = plt.subplots(figsize=(6, 3.6))
        t = c["thresholds"]
        for key, label, style in (("hss", "HSS", "-"), ("f1", "F1", "-"), ("iou", "IoU", "-"),
                                  ("edge_precision", "edge precision", "--"), ("edge_recall", "edge recall", "--")):
            ax.plot(t, c[key], style, marker="o" if style == "-" else None, ms=3, lw=1.6 if style == "-" else 1.0,
                    label=label)
        ax.axvline(c["best"], color="k", lw=1, alpha=0.6, label=f"best {c['best']:.2f}")
        ax.axvline(sweep["paper"][kind], color="tab:red", lw=1, ls=":", label=f"paper {sweep['paper'][kind]:.2f}")
        ax.set_xlabel(f"{kind} classifier threshold")
        ax.set_ylabel("mean per scene")
        ax.set_ylim(0, 1)
        ax.set_title(f"{sweep['method']}: {kind} threshold ({held_name} threshold {c[held_key]:.2f}, "
                     f"n={sweep['n']})", fontsize=9)
        ax.legend(fontsize=7, ncol=2, loc="best")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = folder / f"{kind}_threshold.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)
    if sweep.get("joint"):
        paths.append(_joint_figure(sweep, folder / "joint_threshold.png"))
    return paths


def _joint_figure(sweep: Mapping[str, Any], path: Path) -> Path:
    """Mean HSS over the (vertex, edge) threshold grid, the best pair and the paper's marked."""
    import matplotlib.pyplot as plt

    jt = sweep["joint"]
    v, e, h = np.asarray(jt["vertex_thresholds"]), np.asarray(jt["edge_thresholds"]), np.asarray(jt["hss"])
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    im = ax.pcolormesh(e, v, h, shading="nearest", cmap="viridis")
    fig.colorbar(im, ax=ax, label="mean HSS")
    ax.plot(jt["best_edge"], jt["best_vertex"], "w*", ms=12, label=f"best {jt['best_hss']:.3f}")
    ax.plot(sweep["paper"]["edge"], sweep["paper"]["vertex"], "rx", ms=9, label="paper")
    ax.set_xlabel("edge classifier threshold")
    ax.set_ylabel("vertex classifier threshold")
    ax.set_title(f"{sweep['method']}: HSS over both thresholds (n={sweep['n']})", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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
    from .viz import draw_wireframes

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
                draw_wireframes(scene, preds[oid], p)
                paths.append(p)
        if not wanted:
            break
    return paths


def _safe(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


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
    from .data import add_source_args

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
    from .data import part_of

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
        from .methods import weights_folder

        with weights_folder(args.weights):
            return _main(args)
    return _main(args)


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname).1s %(name)s: %(message)s", datefmt="%H:%M:%S")
    from .data import DataError, load, source_options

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
            for p in draw_scenes(_limited(rows, args.limit), wireframes, picks, args.figures):
                log.info("figures: %s", p)
        if "sweep" in report:
            _write_json(args.figures / "threshold_sweep.json", report["sweep"])
            if report["sweep"].get("status") == "ok":
                for p in sweep_figures(report["sweep"], args.figures):
                    log.info("figures: %s", p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
