"""The retrain recipes: every setting of every step of the entry's training, as frozen dataclasses.

A ``Recipe`` (hloc ``confs`` style) names one setting per step: the patch steps' ``GenConfig`` fields,
the trainings' epochs and features, the threshold sweep, the Stage-1 route and the entry's method.
``RECIPES`` holds the named ones (``retrain.py`` runs them):

- ``colmap``: the COLMAP-only entry (``weights/ablation``: the paper's Stage 1 and the depth fallback);
- ``fused-3d``: the shipped entry (``weights/``);
- ``fused-3d-vote``: ``fused-3d`` with the research vote source (in no entry);
- ``smoke``: the whole recipe on a few scenes in minutes.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class VertexPatchStep:
    """``dataset_gen vertex``: the ``GenConfig`` fields it reads besides the points per patch."""

    seed: int = 0


@dataclass(frozen=True)
class EdgePatchStep:
    """``dataset_gen edge``: the ``GenConfig`` fields it reads besides the points per patch."""

    edge_vertices: str = "pipeline"  # the trained VertexNet's own kept vertices
    vertex_threshold: float = 0.5  # the entry's tuned vertex threshold when the shipped EdgeNet was made
    tta_rotations: int = 4  # = variants.TTA_ROTATIONS, as pointnet-tuned
    multiview: bool = True  # triangulate the vertices, as pointnet-tuned
    edge_features: str = "xyz_rgb_gestalt"
    label_radius: float = 1.0
    seed: int = 0
    #: merge the kept vertices as the fused entry does (``variants.FUSED_MERGE``: 0.8 m, by triangulation views, weak
    #: untriangulated vertices dropped) rather than by the paper's merge, so the EdgeNet learns on the vertex sets
    #: the entry pairs up. Off in every recipe: it measured lower than the paper's merge (0.5913 / 0.6035 mean HSS
    #: on the two validation splits, against 0.5951 / 0.6056)
    entry_merge: bool = False


@dataclass(frozen=True)
class TrainStep:
    """A ``train.train`` run: its epochs, validation tail and (``None``: the config's) batch size."""

    epochs: int = 20
    val_fraction: float = 0.1
    batch_size: int | None = None
    edge_features: str | None = None  # EdgeNet only: the patch features it reads
    w_offset: float | None = None  # VertexNet only: the offset loss's weight (None: the config's, 1)


@dataclass(frozen=True)
class TuneStep:
    """The threshold sweep that picks ``pointnet-tuned``'s thresholds (``sweep.sweep_thresholds``)."""

    method: str = "pointnet-mv"
    hold: str = "joint"
    vertex_grid: str = "0.1:0.9:0.1"
    edge_grid: str = "0.05:0.95:0.05"


@dataclass(frozen=True)
class Recipe:
    """Every setting of the entry's training, step by step (defaults: the COLMAP-only entry's, ``colmap``)."""

    name: str = "colmap"
    config: str = "cpu"  # train.py preset (CONFIGS); the command line picks paper on a GPU
    #: points written per patch: at least this many, and at least the net's ``n_points``
    patch_points: int = 256
    vertex_patches: VertexPatchStep = VertexPatchStep()
    vertex_train: TrainStep = TrainStep()
    edge_patches: EdgePatchStep = EdgePatchStep()
    edge_train: TrainStep = TrainStep(edge_features="xyz_rgb_gestalt")
    tune: TuneStep = TuneStep()
    entry_method: str = "pointnet-tuned"
    #: the Stage-1 route of both patch steps (a key of ``stage1.ROUTES``)
    stage1: str = "colmap"
    #: the point-source flag as a VertexNet channel (the EdgeNet's: ``edge_features`` ``..._source``)
    source_flag: bool = False


RECIPES: dict[str, Recipe] = {
    "colmap": Recipe(),
    #: the whole recipe on a few scenes in minutes (README): one epoch, small batches, the edge
    #: patches over every candidate (a VertexNet of one epoch on a few scenes keeps none at 0.5),
    #: a coarse threshold grid. Its entry runs; it is not meant to score.
    "smoke": Recipe(name="smoke", vertex_train=TrainStep(epochs=1, batch_size=16),
                    edge_patches=EdgePatchStep(vertex_threshold=0.0),
                    edge_train=TrainStep(epochs=1, batch_size=16, edge_features="xyz_rgb_gestalt"),
                    tune=TuneStep(vertex_grid="0.1:0.9:0.2", edge_grid="0.1:0.9:0.2")),
}
# Stage 1 and both nets' patches over the cloud fused with aligned depth, the Gestalt lines lifted to 3D and merged
# across views beside the dots (route fused-3d), the point-source flag a feature of both nets; the package step
# writes the route into entry.json, which the fused methods read. Its VertexNet weighs the offset loss 5x (held-out
# offset error 0.376 m against 0.409 m at weight 1, and a higher HSS on every validation set)
RECIPES["fused-3d"] = Recipe(name="fused-3d", stage1="fused-3d", source_flag=True,
                             vertex_train=TrainStep(w_offset=5.0),
                             edge_patches=EdgePatchStep(edge_features="xyz_rgb_gestalt_source"),
                             edge_train=TrainStep(edge_features="xyz_rgb_gestalt_source"),
                             tune=TuneStep(method="pointnet-fused-mv"), entry_method="pointnet-fused-tuned")
# the same with the learned vote candidates beside them, a research source (s23dr/research/vote): its patch steps
# read the vote net found by name (weights/research/vote/vote_net unless the working folder holds one), and the
# package step ships it in the entry's vote/; in no shipped entry
RECIPES["fused-3d-vote"] = dataclasses.replace(RECIPES["fused-3d"], name="fused-3d-vote", stage1="fused-3d-vote")

#: the recipe of the shipped ``weights/`` (what ``--recipe`` defaults to)
DEFAULT_RECIPE = "fused-3d"
