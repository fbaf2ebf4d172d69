"""Stage 1 as routes: the paper's candidates, and the ways past its COLMAP-only limit, each a named route.

A ``Route`` says what Stage 1 runs: the paper's clusters (``clusters.py``, with its settings), over the
COLMAP cloud alone or over the cloud with aligned depth fused into its holes (``fusion.py``), followed by
the further *sources* named in ``extra``, in order, each adding candidates away from the ones before it.
A source is one module (``SOURCES``: name -> module, imported when a route names it) with

    EXTRA_CLASSES: int                                    class-vote columns it adds (after the vertex classes)
    candidates(scene, existing, n_classes) -> Candidates  its candidates away from ``existing``

so a new route is one module and one line of ``ROUTES``, and the shipped entry imports only its own
route's sources. ``ROUTES`` names the settings the ablation measures (``benchmarks/candidate_recall.py``):

- ``paper``: the paper's Stage 1 (COLMAP clusters under the Gestalt dots, dilation, 0.5 m regrouping,
  overlap merging);
- ``colmap``: the paper's plus the depth fallback (``clusters.RECOMMENDED``) on the COLMAP cloud: the
  route of the COLMAP-only entry (``weights/ablation``) and of the non-fused methods;
- ``fused``: ``colmap`` over the cloud fused with depth aligned by a robust scale and shift;
- ``fused-scale`` / ``fused-plane``: the same with the scale-only (median ratio) fit, or with a
  low-order (plane over the image) correction on top of scale and shift;
- ``paper-fused``: the paper's Stage 1 over the fused cloud, without the depth fallback;
- ``fused-3d``: ``fused`` plus the ends and crossings of the Gestalt edge strokes lifted to 3D and merged
  across views (``lines3d.py``): the shipped entry's route;
- ``fused-vote`` / ``fused-3d-vote``: ``fused`` / ``fused-3d`` plus the learned vote candidates, a
  research source (``s23dr/research/vote``, its net in ``weights/research/vote``); in no entry.

``run_stage1(scene, route)`` returns the scene the later stages read (fused or not) and its candidates.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType

from ...sample import Scene
from ..fusion import FusionConfig, fuse
from .candidates import Candidates, concat_candidates
from .clusters import RECOMMENDED, CandidateConfig, find_candidates as find_clusters

#: the sources a route may name in ``extra``, by name -> the module implementing it
SOURCES: dict[str, str] = {
    "lines3d": "s23dr.pointnet.stage1.lines3d",
    "vote": "s23dr.research.vote.source",
}


@dataclass(frozen=True)
class Route:
    """What Stage 1 runs: the paper's clusters (``clusters``), over the cloud fused with depth (``fusion``; None:
    COLMAP alone, as the paper), then the sources ``extra`` (keys of ``SOURCES``) in order."""

    clusters: CandidateConfig = RECOMMENDED
    fusion: FusionConfig | None = None
    extra: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = [s for s in self.extra if s not in SOURCES]
        if unknown:
            raise ValueError(f"unknown Stage-1 sources {unknown}; known: {', '.join(SOURCES)}")

    @property
    def n_classes(self) -> int:
        """Columns of the candidates' ``class_votes``: the vertex classes, then the sources' own."""
        return len(self.clusters.vertex_classes) + sum(source(s).EXTRA_CLASSES for s in self.extra)


ROUTES: dict[str, Route] = {
    "paper": Route(CandidateConfig()),
    "colmap": Route(RECOMMENDED),
    "fused": Route(RECOMMENDED, FusionConfig()),
    "fused-scale": Route(RECOMMENDED, FusionConfig(fit="scale")),
    "fused-plane": Route(RECOMMENDED, FusionConfig(fit="plane")),
    "paper-fused": Route(CandidateConfig(), FusionConfig()),
    "fused-3d": Route(RECOMMENDED, FusionConfig(), ("lines3d",)),
    "fused-vote": Route(RECOMMENDED, FusionConfig(), ("vote",)),
    "fused-3d-vote": Route(RECOMMENDED, FusionConfig(), ("lines3d", "vote")),
}


def route(name: str) -> Route:
    """``ROUTES[name]``; a ``KeyError`` naming the known routes otherwise."""
    if name not in ROUTES:
        raise KeyError(f"unknown Stage-1 route {name!r}; known: {', '.join(ROUTES)}")
    return ROUTES[name]


def source(name: str) -> ModuleType:
    """The module of the source ``name`` (imported on first use)."""
    return importlib.import_module(SOURCES[name])


def stage_scene(scene: Scene, fusion: FusionConfig | None) -> Scene:
    """The scene Stage 1 and the patches read: ``scene`` fused with its depth points, or itself."""
    return fuse(scene, fusion) if fusion is not None else scene


def find_candidates(scene: Scene, route: Route = Route()) -> Candidates:
    """The candidates of ``route`` on ``scene`` (already fused where the route fuses: ``stage_scene``)."""
    n_classes = route.n_classes
    cands = find_clusters(scene, route.clusters, n_classes)
    for name in route.extra:
        cands = concat_candidates(cands, source(name).candidates(scene, cands, n_classes))
    return cands


def run_stage1(scene: Scene, route: Route = Route()) -> tuple[Scene, Candidates]:
    """The (fused) scene and its Stage-1 candidates."""
    s = stage_scene(scene, route.fusion)
    return s, find_candidates(s, route)

