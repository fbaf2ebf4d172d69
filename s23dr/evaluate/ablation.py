"""The paper's Table I (§IV) on any data: ``ABLATION``'s methods side by side, and the HSS ratios.

Rows: baseline, baseline-tuned, pointnet-noclass, pointnet-vertexclass, pointnet, then the
shipped entry's additions one at a time (pointnet-tta, pointnet-mv, pointnet-tuned); columns
mean HSS, F1, IoU, edge precision, edge recall, seconds per scene; then the ratios full
pipeline / tuned baseline and full pipeline / baseline beside the paper's. A method that is not
registered, or that fails its first scenes with one and the same reason (missing weights), is an
``n/a (reason)`` row.
"""
from __future__ import annotations

from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .records import evaluate_methods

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
    from ..methods import available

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
