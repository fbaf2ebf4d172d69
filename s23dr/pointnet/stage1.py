"""Stage 1 as routes: the paper's candidates, and the ways past its COLMAP-only limit, each one config.

A ``Stage1Config`` is the candidate generator (``candidates.CandidateConfig``) and what it runs
on: the COLMAP cloud alone (the paper), or the cloud with aligned depth points fused into its
holes (``fusion.FusionConfig``). ``ROUTES`` names the settings the ablation measures
(``benchmarks/candidate_recall.py``, docs/RESULTS.md §9):

- ``paper``: the paper's Stage 1 (COLMAP clusters under the Gestalt dots, dilation, 0.5 m
  regrouping, overlap merging);
- ``colmap``: the paper's plus the depth fallback (``candidates.RECOMMENDED``) on the COLMAP cloud: the
  route of the COLMAP-only entry (``weights/colmap``; called ``shipped`` until that entry was replaced);
- ``fused``: ``colmap`` over the cloud fused with depth aligned by a robust scale and shift;
- ``fused-scale`` / ``fused-plane``: the same with the scale-only (median ratio) fit, or with a
  low-order (plane over the image) correction on top of scale and shift;
- ``paper-fused``: the paper's Stage 1 over the fused cloud, without the depth fallback;
- ``fused-lines``: ``fused`` with the line-end blobs (``lines.py``) beside the dots: the route
  of the ``fused`` retrain recipe and the ``pointnet-fused*`` methods: the shipped entry's;
- ``fused-3d``: ``fused`` plus the ends and crossings of the Gestalt edge strokes lifted to 3D
  and merged across views (``lines3d.py``; at most 15 per scene);
- ``fused-lines3d``: ``fused-lines`` plus the same, at most 5 per scene;
- ``fused-vote`` / ``fused-lines-vote`` / ``fused-3d-vote``: ``fused`` / ``fused-lines`` / ``fused-3d``
  plus the learned vote candidates (``vote/``, ``weights/vote/vote_net``; docs/notes_vote.md). In
  no entry.

``run_stage1(scene, cfg)`` returns the scene the later stages read (fused or not) and its
candidates.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from ..sample import Scene
from .candidates import RECOMMENDED, CandidateConfig, Candidates, find_candidates
from .fusion import FusionConfig, fuse
from .lines import LineEndConfig
from .lines3d import Lines3DConfig
from .vote.config import VoteConfig

#: the vote candidates of the vote routes (thresholds chosen on held-out training scenes, docs/notes_vote.md)
VOTE = VoteConfig()


@dataclass(frozen=True)
class Stage1Config:
    """The candidate generator and the cloud it runs on (``fusion=None``: COLMAP alone, as the paper)."""

    candidates: CandidateConfig = CandidateConfig()
    fusion: FusionConfig | None = None


ROUTES: dict[str, Stage1Config] = {
    "paper": Stage1Config(),
    "colmap": Stage1Config(RECOMMENDED),
    "fused": Stage1Config(RECOMMENDED, FusionConfig()),
    "fused-scale": Stage1Config(RECOMMENDED, FusionConfig(fit="scale")),
    "fused-plane": Stage1Config(RECOMMENDED, FusionConfig(fit="plane")),
    "paper-fused": Stage1Config(CandidateConfig(), FusionConfig()),
    "fused-lines": Stage1Config(replace(RECOMMENDED, line_ends=LineEndConfig()), FusionConfig()),
    "fused-3d": Stage1Config(replace(RECOMMENDED, lines3d=Lines3DConfig()), FusionConfig()),
    "fused-lines3d": Stage1Config(replace(RECOMMENDED, line_ends=LineEndConfig(),
                                          lines3d=Lines3DConfig(max_new=5, confirm_px=10.0)), FusionConfig()),
    "fused-vote": Stage1Config(replace(RECOMMENDED, vote=VOTE), FusionConfig()),
    "fused-lines-vote": Stage1Config(replace(RECOMMENDED, line_ends=LineEndConfig(), vote=VOTE), FusionConfig()),
    "fused-3d-vote": Stage1Config(replace(RECOMMENDED, lines3d=Lines3DConfig(), vote=VOTE), FusionConfig()),
}


def stage_scene(scene: Scene, fusion: FusionConfig | None) -> Scene:
    """The scene Stage 1 and the patches read: ``scene`` fused with its depth points, or itself."""
    return fuse(scene, fusion) if fusion is not None else scene


def run_stage1(scene: Scene, cfg: Stage1Config = Stage1Config()) -> tuple[Scene, Candidates]:
    """The (fused) scene and its Stage-1 candidates."""
    s = stage_scene(scene, cfg.fusion)
    return s, find_candidates(s, cfg.candidates)
