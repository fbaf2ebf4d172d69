"""Pictures people look at: modality sheets, 3D scenes, GT-vs-prediction wireframes.

- ``draw_sheet(scene, path)``: one row per view, columns ade | depth | gestalt (as the
  official notebooks show them, ``docs/reference/real_modalities_2025.png``).
- ``draw_scene3d(scene, pred, path)``: COLMAP points in their colours, GT edges coloured by
  class, COLMAP cameras (black) and BPO cameras (blue), a prediction in red.
- ``draw_wireframes(scene, pred, path)``: GT blue vertices / green edges, prediction red (the
  paper's qualitative figure), for the evaluator.

3D plots put the scene's up axis (``Scene.up``) up and use equal axis scaling.
Command line::

    python -m s23dr.viz sheet   --data SRC --index I --out sheet.png
    python -m s23dr.viz scene3d --data SRC --index I --out scene.png [--pred submission.parquet]
    python -m s23dr.viz wireframes --data SRC --index I --out wf.png --pred submission.parquet
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..colors import EDGE_CLASS_NAMES  # noqa: E402
from ..geometry import Camera  # noqa: E402
from ..sample import Scene, Wireframe  # noqa: E402

log = logging.getLogger(__name__)

DEPTH_CMAP = "rainbow"  # 0 (invalid / sky in the real data) is purple, far is red
MAX_POINTS = 20000
#: GT edge colour per HoHo class id: tab10, with red (kept for predictions) and blue (BPO
#: cameras) replaced
EDGE_CLASS_COLORS: tuple = tuple(
    {0: "darkslategray", 3: "gold"}.get(i, matplotlib.colormaps["tab10"](i)) for i in range(10)
)


# --------------------------------------------------------------------------- 2D

def depth_rgb(depth_m: np.ndarray) -> np.ndarray:
    """Colour-mapped depth (H, W, 3) uint8: rainbow from 0 m (purple; invalid and sky are 0)
    to ``min(p99, 2.5 x median)`` of the valid depths (red, and beyond)."""
    valid = depth_m[depth_m > 0]
    vmax = float(min(np.percentile(valid, 99), 2.5 * np.median(valid))) if valid.size else 1.0
    norm = np.clip(depth_m / max(vmax, 1e-6), 0.0, 1.0)
    rgba = matplotlib.colormaps[DEPTH_CMAP](norm)
    return (rgba[..., :3] * 255).astype(np.uint8)


def draw_sheet(scene: Scene, path: str | Path, cell_width: float = 2.6) -> Path:
    """Save the ade | depth | gestalt sheet of every view of ``scene`` to ``path``."""
    n = len(scene.views)
    w, h = scene.views[0].size
    fig, axes = plt.subplots(n, 3, figsize=(3 * cell_width, n * cell_width * h / w + 0.6), squeeze=False)
    for r, view in enumerate(scene.views):
        for c, img in enumerate((view.ade, depth_rgb(view.depth), view.gestalt)):
            ax = axes[r, c]
            ax.imshow(img, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            for s in ax.spines.values():
                s.set_visible(False)
        label = view.image_id + ("\n(pose only)" if view.bpo is None else "")
        axes[r, 0].set_ylabel(label, fontsize=7)
    for c, title in enumerate(("ade", "depth", "gestalt")):
        axes[0, c].set_title(title, fontsize=10)
    height = fig.get_figheight()
    fig.suptitle(f"{scene.order_id} ({scene.variant})", fontsize=9, y=1 - 0.08 / height, va="top")
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.01, top=1 - 0.55 / height, wspace=0.04, hspace=0.04)
    return save_figure(fig, path)


# --------------------------------------------------------------------------- 3D

def plot_basis(up: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Rows (a, b, up) of a right-handed world->plot rotation with ``up`` as plot z, and axis labels."""
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    a = np.eye(3)[int(np.argmin(np.abs(up)))]
    a = a - (a @ up) * up
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    basis = np.stack([a, b, up])
    return basis, [_axis_name(v) for v in basis]


def _axis_name(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) > 0.999:
        return ("" if v[k] > 0 else "-") + "xyz"[k]
    return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"


def _frustum(cam: Camera, depth: float) -> np.ndarray:
    """Line segments (8, 2, 3) of a camera pyramid ``depth`` metres deep."""
    w, h = cam.size
    corners = cam.unproject(np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64), np.full(4, depth))
    c = cam.center
    segs = [(c, p) for p in corners] + [(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    return np.array(segs)


def _lines(ax, segs: np.ndarray, basis: np.ndarray, **kw) -> None:
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    if len(segs):
        ax.add_collection3d(Line3DCollection(segs @ basis.T, **kw))


def _wire_segments(wf: Wireframe) -> np.ndarray:
    ok = (wf.edges >= 0).all(axis=1) & (wf.edges < len(wf.vertices)).all(axis=1)
    return wf.vertices[wf.edges[ok]]


def _new_3d(scene: Scene, title: str, figsize: tuple[float, float] = (8, 7)):
    fig = plt.figure(figsize=figsize)
    ax = fig.add_subplot(projection="3d")
    basis, names = plot_basis(scene.up)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_zlabel(names[2] + " (up)")
    ax.set_title(title, fontsize=10)
    return fig, ax, basis


def _equal_axes(ax, exact: np.ndarray, robust: np.ndarray | None = None) -> None:
    """Equal scaling: a box around all of ``exact`` and the 1-99 % extent of ``robust``."""
    parts = [exact[np.isfinite(exact).all(axis=1)]]
    if robust is not None and len(robust):
        robust = robust[np.isfinite(robust).all(axis=1)]
        parts.append(np.percentile(robust, [1, 99], axis=0))
    pts = np.concatenate(parts)
    if not len(pts):
        return
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = np.maximum(hi - lo, 0.15 * max(float(np.max(hi - lo)), 1e-3)) * 1.1  # no flat boxes
    mid = (lo + hi) / 2
    ax.set_xlim(mid[0] - span[0] / 2, mid[0] + span[0] / 2)
    ax.set_ylim(mid[1] - span[1] / 2, mid[1] + span[1] / 2)
    ax.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
    ax.set_box_aspect(tuple(span / span.max()))  # one metre is as long on every axis


def draw_scene3d(scene: Scene, pred: Wireframe | None = None, path: str | Path = "scene3d.png",
                 points: bool = True, cameras: bool = True, elev: float = 25.0, azim: float = -60.0) -> Path:
    """Save a 3D view of points, GT wireframe by class, COLMAP/BPO cameras and ``pred`` (red)."""
    fig, ax, basis = _new_3d(scene, f"{scene.order_id} ({scene.variant})")
    ax.computed_zorder = False  # fixed layers: points < cameras < GT < prediction
    extent = [np.zeros((0, 3))]  # plot coordinates that must be in view
    cloud = None
    if points and len(scene.points):
        keep = np.random.default_rng(0).permutation(len(scene.points))[:MAX_POINTS]
        xyz = scene.points.xyz[keep] @ basis.T
        ax.scatter(*xyz.T, c=scene.points.rgb[keep] / 255.0, s=1.5, depthshade=False, linewidths=0, zorder=1)
        cloud = xyz
    handles = []
    if scene.gt is not None and len(scene.gt.edges):
        gt = scene.gt
        classes = gt.classes if gt.classes is not None else np.full(len(gt.edges), -1)
        for c in np.unique(classes):
            sel = classes == c
            known = 0 <= c < len(EDGE_CLASS_NAMES)
            name, color = (EDGE_CLASS_NAMES[c], EDGE_CLASS_COLORS[c]) if known else (f"class {c}", "green")
            _lines(ax, _wire_segments(Wireframe(gt.vertices, gt.edges[sel])), basis, colors=[color],
                   linewidths=2.5, zorder=3)
            handles.append(plt.Line2D([], [], color=color, lw=2, label=name))
        extent.append(gt.vertices @ basis.T)
    if pred is not None and len(pred.edges):
        extent.append(pred.vertices @ basis.T)
        _lines(ax, _wire_segments(pred), basis, colors=["red"], linewidths=1.5, zorder=4)
        ax.scatter(*(pred.vertices @ basis.T).T, c="red", s=8, depthshade=False, zorder=4)
        handles.append(plt.Line2D([], [], color="red", lw=1.5, label="prediction"))
    if cameras:
        centers = np.array([v.colmap.center for v in scene.views])
        scale = np.concatenate([centers @ basis.T] + extent + ([cloud] if cloud is not None else []))
        size = 0.06 * max(float(np.ptp(scale, axis=0).max()), 1.0)
        for view in scene.views:
            _lines(ax, _frustum(view.colmap, size), basis, colors=["black"], linewidths=0.8, zorder=2)
            if view.bpo is not None:
                _lines(ax, _frustum(view.bpo, size), basis, colors=["tab:blue"], linewidths=0.8, zorder=2)
        bpo = np.array([v.bpo.center for v in scene.views if v.bpo is not None]).reshape(-1, 3)
        ax.scatter(*(centers @ basis.T).T, c="black", s=10, marker="^", depthshade=False, zorder=2)
        if len(bpo):
            ax.scatter(*(bpo @ basis.T).T, c="tab:blue", s=10, marker="^", depthshade=False, zorder=2)
        handles += [plt.Line2D([], [], color="black", marker="^", lw=0.8, label="COLMAP cameras"),
                    plt.Line2D([], [], color="tab:blue", marker="^", lw=0.8, label="BPO cameras")]
        extent.append(centers @ basis.T)
    _equal_axes(ax, np.concatenate(extent), cloud)
    ax.view_init(elev=elev, azim=azim)
    if handles:
        ax.legend(handles=handles, loc="upper left", fontsize=7)
    return save_figure(fig, path)


def draw_wireframes(scene: Scene, pred: Wireframe | None, path: str | Path,
                    views: Sequence[tuple[float, float]] = ((25.0, -60.0), (89.0, -90.0))) -> Path:
    """Save GT (blue vertices, green edges) against ``pred`` (red), from each ``(elev, azim)``."""
    basis, names = plot_basis(scene.up)
    fig = plt.figure(figsize=(5 * len(views), 5))
    wires = [w for w in (scene.gt, pred) if w is not None]
    allv = np.concatenate([w.vertices for w in wires]) @ basis.T if wires else np.zeros((0, 3))
    for k, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), k + 1, projection="3d")
        for wf, vcol, ecol in ((scene.gt, "blue", "green"), (pred, "red", "red")):
            if wf is None:
                continue
            _lines(ax, _wire_segments(wf), basis, colors=[ecol], linewidths=1.5)
            ax.scatter(*(wf.vertices @ basis.T).T, c=vcol, s=12, depthshade=False)
        _equal_axes(ax, allv)
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        if elev > 80:  # seen from above: the up axis is edge-on
            ax.set_zticks([])
            ax.set_title("top view", fontsize=9)
        else:
            ax.set_zlabel(names[2] + " (up)")
    handles = [plt.Line2D([], [], color="green", marker="o", mfc="blue", mec="blue", label="ground truth"),
               plt.Line2D([], [], color="red", marker="o", label="prediction")]
    fig.legend(handles=handles, loc="upper right", fontsize=8)
    fig.suptitle(scene.order_id, fontsize=10)
    return save_figure(fig, path)


def save_figure(fig, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` (its folder made; 110 dpi, tight box) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    log.info("wrote %s", path)
    return path


# --------------------------------------------------------------------------- CLI
