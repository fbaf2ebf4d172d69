"""All thresholds and switches of the handcrafted baseline in one frozen dataclass.

The defaults reproduce the organisers' ``hoho2025.example_solutions.predict_wireframe``
exactly (``edge_th=10`` as it passes, 0.5 m merge, 4.0 m SfM pruning, ...). Every other
field is a tunable improvement whose default switches it off.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

CAMERAS = ("colmap", "bpo")
MERGE_MODES = ("official", "components")


@dataclass(frozen=True)
class Params:
    """Parameters of detect -> lift -> merge -> prune; defaults = the official baseline."""

    # --- 2D detection (detect.py)
    vertex_classes: tuple[str, ...] = ("apex", "eave_end_point")
    edge_classes: tuple[str, ...] = ("eave", "ridge", "rake", "valley")
    close_kernel: int = 5  # square kernel of the morphological close of edge strokes (px)
    edge_th: float = 10.0  # max distance (px) of a vertex blob from a stroke's fitted segment
    min_blob_px: int = 0  # vertex blobs smaller than this (px) are ignored (0: keep all)
    min_stroke_px: int = 2  # stroke components with fewer pixels are ignored
    background_classes: tuple[str, ...] = ("grass",)  # ADE classes on which vertices are dropped
    # --- lifting (lift.py)
    camera: str = "colmap"  # "colmap" or "bpo" (BPO where the view has one, else COLMAP)
    colmap_search_px: float = 50.0  # nearest projected COLMAP point accepted within this (px)
    depth_search_radius: int = 10  # sparse-depth window half size (px), the second fallback
    depth_cap: float = 50.0  # metres; depths beyond are ignored by the scale fit
    # --- merging across views (merge.py)
    merge_th: float = 0.5  # metres
    merge_mode: str = "official"  # "official" (greedy 2-hop groups) or "components" (transitive)
    merge_same_type: bool = True  # only merge apex with apex and non-apex with non-apex
    min_vertex_views: int = 1  # drop merged vertices seen in fewer views
    min_edge_views: int = 1  # drop merged edges drawn in fewer views
    # --- pruning (merge.py)
    prune_dist: float = 4.0  # metres to the nearest SfM point
    keep_largest: bool = False  # keep only the largest connected component
    snap_th: float = 0.0  # metres; heights along ``up`` closer than this are snapped (0: off)
    # --- resolution
    px_ref_width: float = 0.0  # >0: pixel thresholds are given at this image width and scaled per view

    def __post_init__(self) -> None:
        for name in ("vertex_classes", "edge_classes", "background_classes"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.camera not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {self.camera!r}")
        if self.merge_mode not in MERGE_MODES:
            raise ValueError(f"merge_mode must be one of {MERGE_MODES}, got {self.merge_mode!r}")
        if self.close_kernel < 0 or self.min_vertex_views < 1 or self.min_edge_views < 1:
            raise ValueError("close_kernel must be >= 0 and min_*_views >= 1")

    def px_scale(self, width: int) -> float:
        """Factor from the thresholds' pixels to a view of ``width`` px (1 unless ``px_ref_width``)."""
        return width / self.px_ref_width if self.px_ref_width > 0 else 1.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready field values (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "Params":
        """Params from a mapping; unknown keys are an error, missing keys take the defaults."""
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown Params fields: {sorted(unknown)}")
        return cls(**values)

    def replace(self, **changes: Any) -> "Params":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def load_params(path: str | Path) -> Params:
    """Read ``{"params": {...}, "meta": {...}}`` (as written by ``tune.py``) or a bare dict."""
    data = json.loads(Path(path).read_text())
    return Params.from_dict(data.get("params", data))


def save_params(path: str | Path, params: Params, meta: Mapping[str, Any] | None = None) -> None:
    """Write params (and metadata) as JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"params": params.to_dict(), "meta": dict(meta or {})}, indent=2) + "\n")
