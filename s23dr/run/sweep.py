"""The threshold sweep (the paper's Figs. 3-4) and the tuner's choice: a room both the evaluator
(``python -m s23dr.evaluate --sweep``) and the retrain recipe's ``tune`` step use.

``sweep_thresholds(rows, method)`` needs a method that follows ``ThresholdPipeline``:
``score(scene)`` runs the threshold-independent work once, ``assemble(scored, v, e)`` makes the
wireframe for thresholds ``v``/``e`` cheaply. The vertex sweep holds the edge threshold at the
paper's 0.65; the edge sweep holds the vertex threshold at the vertex sweep's best
(``hold="best"``, default) or at the paper's 0.59 (``hold="paper"``); ``hold="joint"`` scores
every (vertex, edge) pair of the grids, takes the best pair and holds its vertex threshold.
Each scene is scored and assembled in a worker process (``workers.parallel_map``); the unique
wireframes of a scene over the grid are scored once against a ``metric.GTCache`` of its GT.
``best_thresholds`` turns a sweep into what ``pointnet-tuned`` reads (``pointnet_tuned.json``),
``format_sweep`` into text, ``sweep_figures`` into ``vertex_threshold.png``,
``edge_threshold.png`` and ``joint_threshold.png``.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import (
    Any,
    Iterable,
    Iterator,
    Mapping,
    Protocol,
    Sequence,
    runtime_checkable,
)

import numpy as np

from ..edge_metrics import EDGE_FIELDS, edge_fields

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
    from ..metric import hss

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
            from ..metric import GTCache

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
    from ..sample import Scene, Wireframe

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
                raise TypeError(f"{type(method).__name__} has no score()/assemble() (s23dr.run.sweep.ThresholdPipeline)")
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

    from ..methods import available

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
        for index, row in enumerate(islice(rows, limit) if limit is not None else rows):
            oid = row.get("order_id") if isinstance(row, Mapping) else None
            yield _SweepTask(index, str(oid) if oid is not None else f"<row {index}>", row, method,
                             v_grid, e_grid, j_hold, i_hold)

    from .passes import Probe, Unavailable
    from ..workers import parallel_map

    t0 = time.monotonic()
    results: list[dict[str, Any]] = []
    probe = Probe(method)
    bar = tqdm(disable=not progress, file=sys.stderr, unit="scene", desc=f"sweep {method}")
    try:
        for r in parallel_map(_sweep_scene, tasks(), workers, chunk=2):
            bar.update(1)
            probe.add(r["failed"], r["reason"])
            if not r.get("no_gt"):
                results.append(r)
    except Unavailable as exc:
        return {"status": "n/a", "method": method, "reason": exc.reason}
    finally:
        bar.close()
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
        full = np.stack(list(parallel_map(_grid_metrics, (r.pop("grid") for r in results), workers)))  # (S, V, E, M)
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
        edge_rows = list(parallel_map(_edge_row, ((r.pop("grid"), i) for r in results), workers))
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
