"""Figures of an evaluation: per-method HSS histograms and drawings of chosen scenes."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

log = logging.getLogger("s23dr.evaluate")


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
    from ..sample import Scene
    from ..viz import draw_wireframes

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
