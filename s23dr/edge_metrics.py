"""Edge precision and recall of a predicted wireframe against the GT (not part of HSS).

A predicted edge is *correct* when a GT edge has both endpoints within ``thresh`` (0.5 m,
the metric's vertex threshold) of the predicted edge's endpoints, in either orientation.
Matching is one-to-one: a Hungarian assignment on the sum of the two endpoint distances
(the better orientation), where pairs that are not within the threshold cost more than any
set of valid pairs, so the number of matches is the largest possible and, among those, the
total distance the smallest. A duplicated predicted edge is therefore a false positive.

``precision = correct / predicted``, ``recall = matched GT / GT`` (the two counts are equal:
``tp``). Conventions for empty sides: no predicted edges gives precision 1 when the GT has
none either, else 0; an empty GT gives recall 1. Edges whose indices are out of range are
ignored (as the official metric skips them); the empty solution (one edge at the origin)
counts as one predicted edge.

``pooled(results)`` sums the counts over scenes (micro average); the per-scene mean of
``precision``/``recall`` is the macro average the evaluator reports beside it.
"""
from __future__ import annotations

from typing import Any, Iterable, NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["EDGE_FIELDS", "EdgePR", "edge_fields", "edge_precision_recall", "pooled", "THRESH"]

THRESH = 0.5  #: metres, per endpoint
#: the fields of an evaluator's record (and a sweep's grid point) that ``edge_fields`` fills
EDGE_FIELDS: tuple[str, ...] = ("edge_tp", "edge_n_pred", "edge_n_gt", "edge_precision", "edge_recall")


class EdgePR(NamedTuple):
    """Edge matching counts and rates of one scene (or pooled over scenes)."""

    tp: int
    n_pred: int
    n_gt: int
    precision: float
    recall: float


def _endpoints(vertices: Any, edges: Any) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    ok = (e >= 0).all(axis=1) & (e < len(v)).all(axis=1)
    e = e[ok]
    return v[e[:, 0]], v[e[:, 1]]


def _rates(tp: int, n_pred: int, n_gt: int) -> EdgePR:
    precision = tp / n_pred if n_pred else (1.0 if n_gt == 0 else 0.0)
    recall = tp / n_gt if n_gt else 1.0
    return EdgePR(int(tp), int(n_pred), int(n_gt), float(precision), float(recall))


def edge_precision_recall(pred_vertices: Any, pred_edges: Any, gt_vertices: Any, gt_edges: Any,
                          thresh: float = THRESH) -> EdgePR:
    """Edge precision/recall of one scene (see the module docstring)."""
    pa, pb = _endpoints(pred_vertices, pred_edges)
    ga, gb = _endpoints(gt_vertices, gt_edges)
    n_pred, n_gt = len(pa), len(ga)
    if n_pred == 0 or n_gt == 0:
        return _rates(0, n_pred, n_gt)

    def dist(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.linalg.norm(x[:, None, :] - y[None, :, :], axis=-1)

    d_aa, d_bb, d_ab, d_ba = dist(pa, ga), dist(pb, gb), dist(pa, gb), dist(pb, ga)
    big = np.inf
    same = np.where((d_aa <= thresh) & (d_bb <= thresh), d_aa + d_bb, big)
    flip = np.where((d_ab <= thresh) & (d_ba <= thresh), d_ab + d_ba, big)
    cost = np.minimum(same, flip)
    valid = np.isfinite(cost)
    if not valid.any():
        return _rates(0, n_pred, n_gt)
    # any invalid pair costs more than all valid pairs together: maximum matching first
    penalty = 2.0 * thresh * min(n_pred, n_gt) + 1.0
    rows, cols = linear_sum_assignment(np.where(valid, cost, penalty))
    tp = int(valid[rows, cols].sum())
    return _rates(tp, n_pred, n_gt)


def pooled(results: Iterable[EdgePR]) -> EdgePR:
    """Counts summed over scenes, rates of the sums (micro average)."""
    tp = n_pred = n_gt = 0
    for r in results:
        tp, n_pred, n_gt = tp + r.tp, n_pred + r.n_pred, n_gt + r.n_gt
    return _rates(tp, n_pred, n_gt)


def edge_fields(pred: Any, gt: Any) -> dict[str, Any]:
    """The record fields ``EDGE_FIELDS`` of one predicted wireframe against the GT wireframe."""
    r = edge_precision_recall(pred.vertices, pred.edges, gt.vertices, gt.edges)
    return dict(zip(EDGE_FIELDS, (r.tp, r.n_pred, r.n_gt, r.precision, r.recall)))
