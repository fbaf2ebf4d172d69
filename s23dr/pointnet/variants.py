"""The named variants of the PointNet pipeline, one table (``VARIANTS``), registered as methods.

The paper's ablation rows (its Table I):

- ``pointnet-noclass``: "our method": candidate centres as vertices, edges by Gestalt support
  (the proposals whose score reaches ``noclass_min_score``), no network;
- ``pointnet-vertexclass``: "+ vertex classification": VertexNet filters and refines, edges by
  Gestalt support;
- ``pointnet``: "+ edge classification": both networks, at the paper's 0.59 / 0.65.

Not in the paper, over the ``colmap`` route:

- ``pointnet-tta``: ``pointnet`` with VertexNet's outputs averaged over ``TTA_ROTATIONS`` turns about
  the up axis (val offset error 0.337 m with 1 turn, 0.324 m with 4, 0.323 m with 8);
- ``pointnet-mv``: adds the multi-view refinement (``multiview.py``: the refined vertices
  triangulated from the Gestalt vertex dots);
- ``pointnet-tuned``: ``pointnet-mv`` at the weights folder's tuned thresholds (``pointnet_tuned.json``,
  written by ``python -m s23dr.evaluate --sweep --sweep-method pointnet-mv --hold joint
  --save-thresholds`` on a split other than the one it is measured on), with the sparse-scene
  fallback: where fewer than two edges survive (a cloud too sparse for Stage 1) it returns
  ``SPARSE_FALLBACK``'s wireframe, which lifts the Gestalt vertices with the depth maps instead.

The fused variants (``pointnet-fused``, ``-fused-mv``, ``-fused-tuned``: the shipped entry) run over
the Stage-1 route the weights folder's ``entry.json`` names (the one its nets were trained on;
``FUSED_ROUTE`` where it names none), with ``FUSED_TTA_ROTATIONS`` turns, and merge by
triangulation views and drop weak untriangulated vertices (``FUSED_MERGE``).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..entry import ENTRY_JSON, THRESHOLDS_JSON, EntryError, read_entry, weights_file
from ..methods import register
from .multiview import MultiViewConfig
from .predict import PointNetPipeline, pipeline
from .stage1 import ROUTES

#: test-time rotations of ``pointnet-tta`` / ``-mv`` / ``-tuned``
TTA_ROTATIONS = 4
#: test-time rotations of the fused variants: on the 120 tune scenes 4 -> 2 turns costs 0.0018 mean HSS
#: and halves the VertexNet's time (benchmarks/tta_hss.py)
FUSED_TTA_ROTATIONS = 2
#: the multi-view refinement of the ``-mv`` / ``-tuned`` variants
MULTIVIEW = MultiViewConfig()
#: the fused variants' refinement: a dot belongs to the kept vertex estimate whose projection lies nearest it
#: and to the estimates within 1.5 m of that one (``MultiViewConfig.ownership``). Chosen among 1.0 / 1.5 / 2.0 m
#: on the 60 + 60 tune scenes (2025 / 2026 mean HSS +0.013 / +0.009 over no ownership there, the best of the three
#: on both); on the validation splits +0.014 / +0.015
FUSED_MULTIVIEW = replace(MULTIVIEW, ownership=1.5)
#: the tuned variants' fallback for scenes with fewer than two kept edges
SPARSE_FALLBACK = "baseline-tuned"
#: the Stage-1 route of the fused variants where ``entry.json`` names none: the shipped entry's
FUSED_ROUTE = "fused-3d"
#: the fused variants' merge and keep: refined vertices within 0.8 m merged, weighted by probability *
#: (1 + triangulation views) ** 2, an untriangulated vertex kept at probability 0.7 or more. Half of the
#: entry's kept vertices 0.5-1.5 m from a GT vertex were duplicates of a nearer one, most of the rest
#: untriangulated; chosen on the 120 tune scenes (0.5881 -> 0.5997 mean HSS there)
FUSED_MERGE = {"merge_distance": 0.8, "merge_view_weight": 2.0, "untriangulated_threshold": 0.7}


@dataclass(frozen=True)
class Variant:
    """A named pipeline: ``PipelineConfig`` overrides, over the entry's route (``fused``) or ``colmap``,
    at the tuned thresholds or the config's."""

    overrides: dict[str, Any]
    fused: bool = False
    tuned: bool = False


_MV = {"tta_rotations": TTA_ROTATIONS, "multiview": MULTIVIEW}
_FUSED_MV = {"tta_rotations": FUSED_TTA_ROTATIONS, "multiview": FUSED_MULTIVIEW, **FUSED_MERGE}

VARIANTS: dict[str, Variant] = {
    "pointnet-noclass": Variant({"use_vertex_classifier": False, "use_edge_classifier": False}),
    "pointnet-vertexclass": Variant({"use_edge_classifier": False}),
    "pointnet": Variant({}),
    "pointnet-tta": Variant({"tta_rotations": TTA_ROTATIONS}),
    "pointnet-mv": Variant(_MV),
    "pointnet-tuned": Variant({**_MV, "fallback": SPARSE_FALLBACK}, tuned=True),
    "pointnet-fused": Variant({}, fused=True),
    "pointnet-fused-mv": Variant(_FUSED_MV, fused=True),
    "pointnet-fused-tuned": Variant({**_FUSED_MV, "fallback": SPARSE_FALLBACK}, fused=True, tuned=True),
}


def load_thresholds(path: str | Path | None = None) -> dict[str, float]:
    """``vertex_threshold`` and ``edge_threshold`` from a ``--save-thresholds`` JSON (default: the weights folder's)."""
    path = Path(path) if path is not None else weights_file(THRESHOLDS_JSON)
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: make it with `python -m s23dr.evaluate --data DIR --sweep "
                                f"--sweep-method pointnet-mv --hold joint --save-thresholds {path}` "
                                f"on a split you will not report")
    data = json.loads(path.read_text())
    return {k: float(data[k]) for k in ("vertex_threshold", "edge_threshold")}


def fused_route() -> str:
    """The Stage-1 route of the fused variants: the weights folder's ``entry.json`` ``stage1``, else ``FUSED_ROUTE``;
    ``EntryError`` for a route that is not in ``stage1.ROUTES``."""
    name = read_entry().stage1 or FUSED_ROUTE
    if name not in ROUTES:
        raise EntryError(f"{weights_file(ENTRY_JSON)} names the Stage-1 route {name!r}; known: {', '.join(ROUTES)}")
    return name


def build(name: str) -> PointNetPipeline:
    """The pipeline of the variant ``name`` (reading the weights folder's entry and thresholds now)."""
    v = VARIANTS[name]
    overrides = dict(v.overrides)
    if v.fused:
        overrides["stage1"] = ROUTES[fused_route()]
    if v.tuned:
        overrides.update(load_thresholds())
    return pipeline(name, **overrides)


for _name in VARIANTS:
    register(_name)(lambda _name=_name: build(_name))
