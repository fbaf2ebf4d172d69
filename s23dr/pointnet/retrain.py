"""Retrain the shipped entry in one resumable command: patches -> VertexNet -> patches -> EdgeNet -> thresholds.

    python -m s23dr.pointnet.retrain --data SRC --split train --tune-split validation --out runs/NAME
    python -m s23dr.pointnet.retrain --data SRC --split train --tune-data SRC2 --tune-split validation \\
        --out runs/NAME --config cpu --epochs 1 --limit 8          # a smoke run
    torchrun --nproc_per_node 4 -m s23dr.pointnet.retrain ...      # DDP training, patch work split by rank
    python -m s23dr.pointnet.retrain ... --from edge_patches       # redo from one step on
    python script.py --weights runs/NAME/weights                   # run the result as the entry

A recipe (``RECIPES``, hloc ``confs`` style) is a frozen ``Recipe``: every setting of every
step. ``fused-3d`` (the default, ``DEFAULT_RECIPE``) made today's ``weights/``: ``colmap``'s steps over
the Stage-1 route ``fused-3d`` (depth fused into the cloud's holes, the Gestalt edge strokes lifted to 3D
lines merged across views, their ends and crossings beside the dots; issue 19, docs/RESULTS.md §9), the
point-source flag a feature of both nets, the VertexNet's offset loss weighed 5x, the sweep over
``pointnet-fused-mv``, the entry ``pointnet-fused-tuned``; the package step writes the route into
``entry.json``. ``fused`` is the same over ``fused-lines`` (the 2D stroke ends; the entry before it,
``weights/fused-lines``), and ``colmap`` holds the commands that made the COLMAP-only entry
(``weights/colmap``, docs/RESULTS.md §4):

0. ``vote``:           only for a route with learned vote candidates (``fused-3d-vote``): the vote net
   (``vote/train.py``) on the training rows, its epoch chosen on the tune rows; the patch steps use it and
   ``package`` ships it in ``weights/vote/`` (for the other routes the step is empty);
1. ``vertex_patches``: ``dataset_gen vertex``: patches around every Stage-1 candidate;
2. ``vertex_train``:   ``train vertex``, 20 epochs, the last 10 % of the patches for validation;
3. ``edge_patches``:   ``dataset_gen edge`` over *that* VertexNet's kept vertices, as the entry
   pairs them up: ``--edge-vertices pipeline --vertex-threshold 0.5 --tta-rotations 4
   --multiview --edge-features xyz_rgb_gestalt`` (labels within 1 m), the kept vertices merged by the paper's
   merge, or with ``--entry-merge`` (``EdgePatchStep.entry_merge``) by the fused entry's (``predict.FUSED_MERGE``);
4. ``edge_train``:     ``train edge --edge-features xyz_rgb_gestalt``, 20 epochs, 10 % validation;
5. ``package``:        ``OUT/weights/``: ``vertex_net.*``, ``edge_net.*``, ``entry.json`` (the
   method ``pointnet-tuned``) and the sparse-scene fallback's ``baseline_tuned.json`` (copied
   from the shipped ``weights/``; the baseline is not retrained);
6. ``tune``:           the joint sweep of both thresholds of ``pointnet-mv`` on the tune split
   (``evaluate --sweep --hold joint --save-thresholds``) -> ``OUT/weights/pointnet_tuned.json``.

Each step calls the stage's own functions in this process and writes its output and a marker,
``OUT/steps/STEP.json``, holding the settings it was made with, its time and its headline
numbers (logged as one line). A re-run skips the steps with a marker (a step whose settings
changed since is an error naming the ``--from`` to use), resumes patch generation shard by
shard and an interrupted training from its last checkpoint; ``--from STEP`` removes that step's
and the later steps' outputs and redoes them. ``OUT/weights/recipe.json`` holds every setting,
the sources with their splits and sample counts, the code version and the timings per step.

Under ``torchrun`` (``WORLD_SIZE`` > 1) every rank makes its share of the patches (disjoint
input shards, ``dataset_gen --num-shards/--shard-index``) and trains under DDP; rank 0 alone
packages and tunes while the others wait at a barrier. ``--out`` must be one folder all ranks
see (a shared file system across machines).

Why one module of about 650 lines: the recipe's settings (the frozen ``Recipe`` dataclasses and
``RECIPES``), its steps (each a short call of the stage's own code) and the resumable runner (the
markers, ``--from``, the ranks' barriers, ``recipe.json``) are one contract: a step's marker holds
the very settings the runner compares, so they are read together.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import multiprocessing as mp
import os
import shutil
import sys
import time
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any, Callable

from ..provenance import code_version, library_versions

log = logging.getLogger("s23dr.pointnet.retrain")

MARKERS = "steps"
#: how long ranks wait at a barrier while rank 0 packages and tunes alone (the sweep's time grows
#: with the tune split; the process group's default, 10 min for nccl, would cut a long one off)
BARRIER_TIMEOUT = timedelta(hours=12)


# --------------------------------------------------------------------------- recipes


@dataclass(frozen=True)
class VertexPatchStep:
    """``dataset_gen vertex``: the ``GenConfig`` fields it reads besides the points per patch."""

    seed: int = 0


@dataclass(frozen=True)
class EdgePatchStep:
    """``dataset_gen edge``: the ``GenConfig`` fields it reads besides the points per patch."""

    edge_vertices: str = "pipeline"  # the trained VertexNet's own kept vertices
    vertex_threshold: float = 0.5  # the entry's tuned vertex threshold when the shipped EdgeNet was made
    tta_rotations: int = 4  # = predict.TTA_ROTATIONS, as pointnet-tuned
    multiview: bool = True  # triangulate the vertices, as pointnet-tuned
    edge_features: str = "xyz_rgb_gestalt"
    label_radius: float = 1.0
    seed: int = 0
    #: merge the kept vertices as the fused entry does (``predict.FUSED_MERGE``: 0.8 m, by triangulation views, weak
    #: untriangulated vertices dropped) rather than by the paper's merge, so the EdgeNet learns on the vertex sets
    #: the entry pairs up. Off in every recipe: measured lower than the paper's merge (docs/RESULTS.md §9, eighth
    #: session: 0.5913 / 0.6035 against 0.5951 / 0.6056)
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
class VoteStep:
    """The learned Stage 1's net (``vote/train.py``), trained first when the recipe's route votes: its inputs cached
    for the training rows and, for choosing the epoch, the tune rows; the candidate thresholds are the route's
    ``VoteConfig`` (chosen on held-out scenes, docs/notes_vote.md), not re-tuned here."""

    epochs: int = 18  # as the shipped vote net (weights/vote), whose held-out loss was still falling at 8
    max_points: int = 5000
    width: int = 32
    seed: int = 0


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
    #: the Stage-1 route of both patch steps (a key of ``stage1.ROUTES``; issue 19)
    stage1: str = "colmap"
    #: the point-source flag as a VertexNet channel (the EdgeNet's: ``edge_features`` ``..._source``)
    source_flag: bool = False
    #: the vote net's training, read only when the route votes (``stage1.ROUTES[stage1].candidates.vote``)
    vote: VoteStep = VoteStep()

    @property
    def votes(self) -> bool:
        """Whether the Stage-1 route has learned vote candidates (then the recipe trains their net first)."""
        from .stage1 import ROUTES

        return ROUTES[self.stage1].candidates.vote is not None


RECIPES: dict[str, Recipe] = {
    "colmap": Recipe(),
    #: the whole recipe on a few scenes in minutes (README): one epoch, small batches, the edge
    #: patches over every candidate (a VertexNet of one epoch on a few scenes keeps none at 0.5),
    #: a coarse threshold grid. Its entry runs; it is not meant to score.
    "smoke": Recipe(name="smoke", vertex_train=TrainStep(epochs=1, batch_size=16),
                    edge_patches=EdgePatchStep(vertex_threshold=0.0),
                    edge_train=TrainStep(epochs=1, batch_size=16, edge_features="xyz_rgb_gestalt"),
                    tune=TuneStep(vertex_grid="0.1:0.9:0.2", edge_grid="0.1:0.9:0.2")),
    # Stage 1 (with line ends) and both nets' patches over the cloud fused with aligned depth, the point-source flag
    # as a feature of both nets (issue 19, docs/RESULTS.md §9)
    "fused": Recipe(name="fused", stage1="fused-lines", source_flag=True,
                    edge_patches=EdgePatchStep(edge_features="xyz_rgb_gestalt_source"),
                    edge_train=TrainStep(edge_features="xyz_rgb_gestalt_source"),
                    tune=TuneStep(method="pointnet-fused-mv"), entry_method="pointnet-fused-tuned"),
}
# the same over the route with the Gestalt lines lifted to 3D and merged across views (lines3d.py): its corners
# join the line-end candidates; the package step writes the route into entry.json, which the fused methods read.
# Its VertexNet weighs the offset loss 5x (held-out offset error 0.376 m against 0.409 m at weight 1, and a higher
# HSS on every validation set: RESULTS section 9, fifth session)
RECIPES["fused-3d"] = dataclasses.replace(RECIPES["fused"], name="fused-3d", stage1="fused-3d",
                                          vertex_train=TrainStep(w_offset=5.0))
# and with the learned vote candidates beside them (vote/, docs/notes_vote.md): the vote net is trained first, on
# the same rows, and ships in the entry's weights/vote/; in no shipped entry (Stage 1 over the 2x-colmap candidate
# bound and the 0.5 s budget, RESULTS section 9)
RECIPES["fused-3d-vote"] = dataclasses.replace(RECIPES["fused-3d"], name="fused-3d-vote", stage1="fused-3d-vote")

#: the recipe of the shipped ``weights/`` (what ``--recipe`` defaults to)
DEFAULT_RECIPE = "fused-3d"


class StepError(RuntimeError):
    """A step that cannot do its work (no data for it): one line says why, no traceback."""


@dataclass(frozen=True)
class Sources:
    """Where the training and tuning rows come from; ``limit``: samples per split (smoke runs)."""

    data: str
    split: str | None = None
    tune_data: str | None = None  # default: ``data``
    tune_split: str | None = None
    limit: int | None = None

    @property
    def tune(self) -> tuple[str, str | None]:
        """(source, split) of the tune rows."""
        return self.tune_data or self.data, self.tune_split

    def check(self) -> None:
        """The tune rows must not be the training rows: another source, or two different splits of one."""
        from ..data import canonical_split

        if self.tune[0] != self.data:
            return
        if self.split is None or self.tune_split is None or canonical_split(self.split) == canonical_split(self.tune_split):
            raise ValueError(f"the thresholds would be tuned on the training rows ({self.data}, split {self.split}, "
                             f"tune split {self.tune_split}): give --split and another --tune-split, or --tune-data")


@dataclass(frozen=True)
class Settings:
    """One run: the recipe (overrides applied) and the sources."""

    recipe: Recipe
    sources: Sources


# --------------------------------------------------------------------------- run context


@dataclass
class Run:
    """What the steps share: settings, output folder, who this process is."""

    settings: Settings
    out: Path
    workers: int = 1
    device: str | None = None
    rank: int = 0
    world: int = 1
    progress: bool = True

    @property
    def main(self) -> bool:
        """Rank 0: the one that writes markers and does the single-process steps."""
        return self.rank == 0

    @property
    def weights(self) -> Path:
        """The entry folder this run makes."""
        return self.out / "weights"

    def barrier(self) -> None:
        """Wait for every rank (no-op on one process)."""
        if self.world > 1:
            import torch.distributed as dist

            dist.barrier()


def _preset(run: Run):
    from .config import get_preset

    return get_preset(run.settings.recipe.config)


def _patch_points(run: Run, kind: str) -> int:
    return max(run.settings.recipe.patch_points, getattr(_preset(run), kind).n_points)


def _gen_config(run: Run, kind: str, vertex_threshold: float | None = None):
    from .dataset_gen import GenConfig
    from .multiview import MultiViewConfig
    from .patches import EdgePatchConfig, VertexPatchConfig
    from .stage1 import ROUTES

    recipe = run.settings.recipe
    step = getattr(recipe, f"{kind}_patches")
    route = ROUTES[recipe.stage1]
    candidates = route.candidates
    if candidates.vote is not None:  # this run's vote net, not the shipped one
        candidates = dataclasses.replace(candidates, vote=dataclasses.replace(candidates.vote, weights=str(_vote_stem(run))))
    common = {"candidates": candidates, "fusion": route.fusion,
              "vertex_patch": VertexPatchConfig(source_flag=recipe.source_flag)}
    if kind == "vertex":
        return GenConfig(n_points=_patch_points(run, kind), seed=step.seed, **common)
    threshold = step.vertex_threshold if vertex_threshold is None else vertex_threshold
    if step.entry_merge:
        from .predict import FUSED_MERGE

        common.update(FUSED_MERGE)
    return GenConfig(n_points=_patch_points(run, kind), edge_vertices=step.edge_vertices, **common,
                     vertex_weights=str(run.out / "vertex" / "vertex"), vertex_threshold=threshold,
                     tta_rotations=step.tta_rotations, multiview=MultiViewConfig() if step.multiview else None,
                     label_radius=step.label_radius, seed=step.seed,
                     edge_patch=EdgePatchConfig(features=step.edge_features))


# --------------------------------------------------------------------------- steps


def _patches(run: Run, kind: str) -> dict[str, Any]:
    from .dataset_gen import generate, summarize_folder

    src = run.settings.sources
    out = run.out / "patches" / kind

    def make(vertex_threshold: float | None = None) -> dict[str, Any]:
        generate(src.data, out, (kind,), _gen_config(run, kind, vertex_threshold), workers=run.workers,
                 progress=run.progress and run.main, split=src.split, limit=src.limit, part=(run.rank, run.world))
        run.barrier()  # every part written before anyone totals them
        return summarize_folder(out)

    summary = make()
    extra: dict[str, Any] = {}
    threshold = run.settings.recipe.edge_patches.vertex_threshold
    if not summary["n_patches"] and kind == "edge" and threshold > 0:
        # a VertexNet trained on too little keeps nothing: pair every candidate, as the entry's
        # EdgeNet would then see them, rather than stop
        log.warning("edge_patches: the VertexNet keeps no vertex at %.2f on %s: making the edge patches over "
                    "every candidate instead (vertex threshold 0)", threshold, src.data)
        run.barrier()
        if run.main:
            shutil.rmtree(out, ignore_errors=True)
        run.barrier()
        summary = make(0.0)
        extra["vertex_threshold_used"] = 0.0
    if not summary["n_patches"]:
        why = ("the scenes give no candidate vertex (no COLMAP points or Gestalt vertex blobs?)" if kind == "vertex"
               else "the kept vertices give no candidate edge")
        raise StepError(f"{kind}_patches: no patches from {src.data} (split {src.split}, "
                        f"{summary.get('scenes', 0)} scenes): {why}")
    keys = (("n_patches", "n_shards", "scenes", "n_candidates_per_scene", "n_vertex_pos_per_scene", "cand_recall_1m")
            if kind == "vertex" else
            ("n_patches", "n_shards", "scenes", "n_proposals_per_scene", "n_edge_pos_per_scene", "proposal_recall"))
    return {**{k: summary[k] for k in keys if k in summary}, **extra}


def _train(run: Run, kind: str) -> dict[str, Any]:
    from .config import EDGE_FEATURES
    from .train import train
    from .weights import load_header

    step: TrainStep = getattr(run.settings.recipe, f"{kind}_train")
    out = run.out / kind
    model_overrides = {}
    if kind == "vertex" and run.settings.recipe.source_flag:
        from .patches import VERTEX_CHANNELS

        model_overrides = {"in_channels": VERTEX_CHANNELS + 1}
    if step.edge_features:
        model_overrides = {"features": step.edge_features, "in_channels": EDGE_FEATURES[step.edge_features]}
    resume = (out / "checkpoints" / "last.json").exists()
    if resume:
        log.info("%s_train: resuming from %s", kind, out / "checkpoints")
    overrides: dict[str, Any] = {"val_fraction": step.val_fraction}
    if step.batch_size is not None:
        overrides["batch_size"] = step.batch_size
    if step.w_offset is not None:
        overrides["w_offset"] = step.w_offset
    final = train(kind, run.out / "patches" / kind, out, run.settings.recipe.config, epochs=step.epochs,
                  resume=resume, overrides=overrides, model_overrides=model_overrides, device=run.device)
    meta = load_header(final)["meta"]
    best = next((h for h in meta["history"] if h["epoch"] == meta["best_epoch"]), meta["history"][-1])
    keys = ("val_f1", "val_precision", "val_recall", "val_offset_err", "val_loss")
    return {"epochs": meta["epoch"], "best_epoch": meta["best_epoch"], "n_params": meta["n_params"],
            **{k: best[k] for k in keys if best.get(k) is not None}}


def _vote_stem(run: Run) -> Path:
    return run.out / "vote" / "vote_net"


def step_vote(run: Run) -> dict[str, Any]:
    """The vote net of a voting route: inputs cached per training and tune row (resumable), then trained, the epoch
    of the lowest tune-row loss kept (a rerun trains again from the cache); nothing for other routes."""
    recipe = run.settings.recipe
    if not recipe.votes:
        return {"votes": False}
    from .dataset_gen import source_rows
    from .vote.config import VoteNetConfig, VoteTrainConfig
    from .vote.features import N_CHANNELS
    from .vote.train import cache_rows, load_cache, train

    step, src = recipe.vote, run.settings.sources
    net = VoteNetConfig(in_channels=N_CHANNELS, width=step.width)
    caches = {}
    for role, (data, split) in (("train", (src.data, src.split)), ("tune", src.tune)):
        folder = run.out / "vote" / "cache" / role
        n = cache_rows(source_rows(data, split, src.limit), folder, net.voxel, about={"data": data, "split": split},
                       progress=run.progress)
        if not n:
            raise StepError(f"vote: no {role} rows with GT vertices in {data} (split {split})")
        caches[role] = load_cache(folder)
    tc = dataclasses.replace(VoteTrainConfig(), epochs=step.epochs, max_points=step.max_points, seed=step.seed)
    res = train(caches["train"], caches["tune"], _vote_stem(run), net, tc)
    best = min(res["history"], key=lambda h: h.get("val_loss", h["train_loss"]))
    return {"votes": True, "train_scenes": len(caches["train"]), "tune_scenes": len(caches["tune"]),
            "best_epoch": best["epoch"], "val_loss": best.get("val_loss"), "train_seconds": res["seconds"]}


def step_vertex_patches(run: Run) -> dict[str, Any]:
    """Vertex patches around every Stage-1 candidate of the training rows."""
    return _patches(run, "vertex")


def step_vertex_train(run: Run) -> dict[str, Any]:
    """VertexNet on those patches."""
    return _train(run, "vertex")


def step_edge_patches(run: Run) -> dict[str, Any]:
    """Edge patches over the pair proposals of the trained VertexNet's kept (triangulated) vertices."""
    return _patches(run, "edge")


def step_edge_train(run: Run) -> dict[str, Any]:
    """EdgeNet on those patches."""
    return _train(run, "edge")


def step_package(run: Run) -> dict[str, Any]:
    """The entry folder: both nets, ``entry.json`` and the fallback's parameters."""
    from ..methods import DEFAULT_WEIGHTS

    folder = run.weights
    folder.mkdir(parents=True, exist_ok=True)
    for kind, name in (("vertex", "vertex_net"), ("edge", "edge_net")):
        for suffix in (".safetensors", ".json"):
            shutil.copyfile((run.out / kind / kind).with_suffix(suffix), (folder / name).with_suffix(suffix))
    files = ["vertex_net.safetensors", "vertex_net.json", "edge_net.safetensors", "edge_net.json"]
    fallback = DEFAULT_WEIGHTS / "baseline_tuned.json"
    if fallback.is_file():
        shutil.copyfile(fallback, folder / fallback.name)
        files.append(fallback.name)
    else:
        log.warning("package: %s is missing: pointnet-tuned's sparse-scene fallback will fail", fallback)
    recipe = run.settings.recipe
    if recipe.votes:  # where the route's VoteConfig.weights ("vote/vote_net") finds it, under the entry's folder
        from .vote.config import DEFAULT_WEIGHTS as VOTE_WEIGHTS

        (folder / VOTE_WEIGHTS).parent.mkdir(parents=True, exist_ok=True)
        for suffix in (".safetensors", ".json"):
            shutil.copyfile(_vote_stem(run).with_suffix(suffix), (folder / VOTE_WEIGHTS).with_suffix(suffix))
            files.append(VOTE_WEIGHTS + suffix)
    entry = {"method": recipe.entry_method,
             "why": f"retrained by python -m s23dr.pointnet.retrain (recipe {recipe.name}, config {recipe.config}) "
                    f"on {run.settings.sources.data} (split {run.settings.sources.split}); see recipe.json"}
    if recipe.stage1 != Recipe.stage1:  # the route the nets were trained on (predict.fused_route reads it)
        entry["stage1"] = recipe.stage1
    (folder / "entry.json").write_text(json.dumps(entry, indent=2))
    files.append("entry.json")
    return {"files": len(files), "fallback_copied": fallback.is_file()}


def step_tune(run: Run) -> dict[str, Any]:
    """Both thresholds at once on the tune rows -> ``weights/pointnet_tuned.json``."""
    from ..sweep import best_thresholds, parse_grid, sweep_figures, sweep_thresholds
    from ..methods import weights_folder
    from .dataset_gen import source_rows

    tune = run.settings.recipe.tune
    data, split = run.settings.sources.tune
    rows = source_rows(data, split, run.settings.sources.limit)
    with weights_folder(run.weights):
        sweep = sweep_thresholds(rows, tune.method, workers=run.workers, hold=tune.hold,
                                 vertex_grid=parse_grid(tune.vertex_grid), edge_grid=parse_grid(tune.edge_grid),
                                 progress=run.progress)
    if sweep.get("status") != "ok":
        raise StepError(f"tune: the threshold sweep of {tune.method} failed: {sweep.get('reason')}")
    best = best_thresholds(sweep, f"{data} (split {split})")
    (run.weights / "pointnet_tuned.json").write_text(json.dumps(best, indent=1))
    folder = run.out / "tune"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "threshold_sweep.json").write_text(json.dumps(sweep, indent=1, default=str))
    try:
        sweep_figures(sweep, folder)
    except Exception as exc:  # figures are a convenience; the thresholds are written
        log.warning("tune: no sweep figures: %s: %s", type(exc).__name__, exc)
    return {"scenes": sweep["n"], "failed": sweep["n_failed"], "vertex_threshold": best["vertex_threshold"],
            "edge_threshold": best["edge_threshold"], "tune_hss": best["hss"]}


@dataclass(frozen=True)
class Step:
    """One step: its function, whether every rank runs it, what it writes, which settings it reads."""

    name: str
    fn: Callable[[Run], dict[str, Any]]
    all_ranks: bool
    outputs: tuple[str, ...]  # paths under OUT, removed by --from
    uses: Callable[[Settings], dict[str, Any]]


def _src(s: Settings) -> dict[str, Any]:
    out = {"data": s.sources.data, "split": s.sources.split, "limit": s.sources.limit, "config": s.recipe.config,
           "patch_points": s.recipe.patch_points}
    if s.recipe.stage1 != Recipe.stage1 or s.recipe.source_flag:  # (so that earlier runs' markers still match)
        out.update(stage1=s.recipe.stage1, source_flag=s.recipe.source_flag)
    return out


def _training(step: TrainStep) -> dict[str, Any]:
    """A training step's settings, without ``w_offset`` where it is unset (so that earlier runs' markers still match)."""
    out = dataclasses.asdict(step)
    if out["w_offset"] is None:
        del out["w_offset"]
    return out


def _edge_patching(step: EdgePatchStep) -> dict[str, Any]:
    """The edge-patch step's settings, without ``entry_merge`` where it is off (so that earlier runs' markers still
    match)."""
    out = dataclasses.asdict(step)
    if not out["entry_merge"]:
        del out["entry_merge"]
    return out


STEPS: tuple[Step, ...] = (
    Step("vote", step_vote, False, ("vote",),
         lambda s: {**_src(s), "tune_data": s.sources.tune[0], "tune_split": s.sources.tune[1],
                    "vote": dataclasses.asdict(s.recipe.vote)} if s.recipe.votes else {}),
    Step("vertex_patches", step_vertex_patches, True, ("patches/vertex",),
         lambda s: {**_src(s), "vertex_patches": dataclasses.asdict(s.recipe.vertex_patches)}),
    Step("vertex_train", step_vertex_train, True, ("vertex",),
         lambda s: {"vertex_train": _training(s.recipe.vertex_train)}),
    Step("edge_patches", step_edge_patches, True, ("patches/edge",),
         lambda s: {"edge_patches": _edge_patching(s.recipe.edge_patches)}),
    Step("edge_train", step_edge_train, True, ("edge",),
         lambda s: {"edge_train": _training(s.recipe.edge_train)}),
    Step("package", step_package, False, ("weights",), lambda s: {"entry_method": s.recipe.entry_method}),
    Step("tune", step_tune, False, ("tune", "weights/pointnet_tuned.json"),
         lambda s: {"tune_data": s.sources.tune[0], "tune_split": s.sources.tune[1], "tune_limit": s.sources.limit,
                    "tune": dataclasses.asdict(s.recipe.tune)}),
)
STEP_NAMES = tuple(s.name for s in STEPS)


def step_inputs(settings: Settings, upto: int) -> dict[str, Any]:
    """The settings steps ``0..upto`` read (a step depends on everything before it)."""
    out: dict[str, Any] = {}
    for step in STEPS[: upto + 1]:
        out.update(step.uses(settings))
    return json.loads(json.dumps(out))  # tuples as lists, as read back from a marker


# --------------------------------------------------------------------------- driver


def _marker(run: Run, step: Step) -> Path:
    return run.out / MARKERS / f"{step.name}.json"


def _remove(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()


def redo_from(run: Run, name: str) -> None:
    """Remove the markers and outputs of step ``name`` and every later step (rank 0)."""
    first = STEP_NAMES.index(name)
    for step in STEPS[first:]:
        _remove(_marker(run, step))
        for rel in step.outputs:
            _remove(run.out / rel)
    log.info("--from %s: removed the outputs of %s", name, ", ".join(STEP_NAMES[first:]))


def _finished(run: Run, k: int) -> dict[str, Any] | None:
    """The marker of step ``k`` when it is done with these settings; raises when it was done with others."""
    step = STEPS[k]
    path = _marker(run, step)
    if not path.exists():
        return None
    marker = json.loads(path.read_text())
    now = step_inputs(run.settings, k)
    if marker.get("inputs") != now:
        changed = sorted(key for key in set(now) | set(marker.get("inputs", {}))
                         if now.get(key) != marker.get("inputs", {}).get(key))
        first = next((i for i in range(k + 1) if any(c in STEPS[i].uses(run.settings) for c in changed)), k)
        raise SystemExit(f"step {step.name} was done with other settings ({', '.join(changed)} differ): "
                         f"rerun with --from {STEP_NAMES[first]}, or use another --out")
    return marker


def run_steps(run: Run, start: str | None = None) -> dict[str, str]:
    """Do every step not yet done (all of them from ``start`` on); returns step -> "done" | "skipped"."""
    if start is not None and run.main:
        redo_from(run, start)
    run.barrier()
    # every rank decides which steps are done before any step runs: a marker that rank 0 writes
    # while a slower rank is still looking would make that rank skip a step, and its barrier
    done = [_finished(run, k) for k in range(len(STEPS))]
    run.barrier()
    status: dict[str, str] = {}
    for k, step in enumerate(STEPS):
        marker = done[k]
        if marker is not None:
            log.info("step %s: done before (%.1f s), skipped", step.name, marker["seconds"])
            status[step.name] = "skipped"
            continue
        t0 = time.monotonic()
        headline: dict[str, Any] = {}
        if step.all_ranks or run.main:
            log.info("step %s ...", step.name)
            headline = step.fn(run)
        seconds = time.monotonic() - t0
        if run.main:
            path = _marker(run, step)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps({"step": step.name, "seconds": seconds, "headline": headline,
                                       "inputs": step_inputs(run.settings, k), "world_size": run.world,
                                       "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}, indent=1, default=str))
            os.replace(tmp, path)
            log.info("step %s done in %.1f s: %s", step.name, seconds,
                     " ".join(f"{key}={_fmt(v)}" for key, v in headline.items()))
        status[step.name] = "done"
        run.barrier()  # the marker is there before anyone looks for the next one
    if run.main:
        write_recipe(run)
    run.barrier()
    return status


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def write_recipe(run: Run) -> Path:
    """``weights/recipe.json``: every setting, the sources with splits and sample counts, code version, timings."""
    import torch

    markers = {s.name: json.loads(_marker(run, s).read_text()) for s in STEPS if _marker(run, s).exists()}
    src = run.settings.sources
    head = lambda name: markers.get(name, {}).get("headline", {})  # noqa: E731
    doc = {
        "recipe": run.settings.recipe.name,
        "settings": dataclasses.asdict(run.settings),
        "preset": dataclasses.asdict(_preset(run)),
        "sources": [
            {"role": "train", "data": src.data, "split": src.split, "limit": src.limit,
             "samples": head("vertex_patches").get("scenes"), "vertex_patches": head("vertex_patches").get("n_patches"),
             "edge_patches": head("edge_patches").get("n_patches")},
            {"role": "tune", "data": src.tune[0], "split": src.tune[1], "limit": src.limit,
             "samples": head("tune").get("scenes")},
        ],
        "code_version": code_version(),
        "libraries": library_versions(),
        "steps": {name: {k: m[k] for k in ("seconds", "headline", "world_size", "finished")} for name, m in markers.items()},
        "environment": {"python": sys.version.split()[0], "torch": torch.__version__, "world_size": run.world,
                        "device": run.device or ("cuda" if torch.cuda.is_available() else "cpu")},
    }
    run.weights.mkdir(parents=True, exist_ok=True)
    path = run.weights / "recipe.json"
    path.write_text(json.dumps(doc, indent=1, default=str))
    return path


def settings_from(recipe: Recipe, sources: Sources, config: str | None = None, epochs: int | None = None,
                  batch_size: int | None = None, w_offset: float | None = None,
                  entry_merge: bool | None = None) -> Settings:
    """The recipe with the command line's overrides (``config``; ``epochs`` of every training, ``batch_size`` of
    both nets', ``w_offset`` of the VertexNet's, ``entry_merge`` of the edge patches)."""
    if config is not None:
        recipe = dataclasses.replace(recipe, config=config)
    if entry_merge is not None:
        recipe = dataclasses.replace(recipe, edge_patches=dataclasses.replace(recipe.edge_patches,
                                                                              entry_merge=entry_merge))
    if w_offset is not None:
        recipe = dataclasses.replace(recipe, vertex_train=dataclasses.replace(recipe.vertex_train, w_offset=w_offset))
    changes = {k: v for k, v in {"epochs": epochs, "batch_size": batch_size}.items() if v is not None}
    if changes:
        recipe = dataclasses.replace(recipe, vertex_train=dataclasses.replace(recipe.vertex_train, **changes),
                                     edge_train=dataclasses.replace(recipe.edge_train, **changes))
    if epochs is not None and recipe.votes:  # the vote net's too (one scene a step: no batch size)
        recipe = dataclasses.replace(recipe, vote=dataclasses.replace(recipe.vote, epochs=epochs))
    sources.check()
    return Settings(recipe, sources)


def retrain(settings: Settings, out: str | os.PathLike, *, start: str | None = None, workers: int = 1,
            device: str | None = None, progress: bool = True) -> dict[str, str]:
    """Run the recipe into ``out`` (see the module docstring); under torchrun on every rank."""
    import torch

    from .train import setup_distributed, worker_start_method

    dev = device or ("cuda" if torch.cuda.is_available() else "cpu")
    method = worker_start_method(dev)
    if method is not None and mp.get_start_method(allow_none=True) != method:
        mp.set_start_method(method, force=True)  # the sweep's and the data workers: never fork a CUDA process
    d = setup_distributed(dev, timeout=BARRIER_TIMEOUT)
    run = Run(settings, Path(out), workers=workers, device=dev, rank=d.rank, world=d.world, progress=progress)
    try:
        return run_steps(run, start)
    finally:
        if d.owns_group:
            import torch.distributed as dist

            dist.destroy_process_group()


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    import torch

    from .config import CONFIGS

    ap = argparse.ArgumentParser(prog="python -m s23dr.pointnet.retrain", description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="training source: shard folder/glob, hub id, or synth:N[:VARIANT[:WxH]]")
    from ..data import add_members_arg

    add_members_arg(ap)
    ap.add_argument("--split", help="split of --data to train on (e.g. train)")
    ap.add_argument("--tune-data", help="source of the tune rows (default: --data)")
    ap.add_argument("--tune-split", help="split to tune the thresholds on (e.g. validation)")
    ap.add_argument("--out", required=True, type=Path, help="run folder; the entry lands in OUT/weights")
    ap.add_argument("--recipe", default=DEFAULT_RECIPE, choices=sorted(RECIPES),
                    help=f"the steps' settings (default {DEFAULT_RECIPE}: the shipped entry's)")
    ap.add_argument("--config", choices=sorted(CONFIGS), help="net sizes (default: paper on a GPU, else the recipe's)")
    ap.add_argument("--epochs", type=int, help="epochs of every training (smoke runs)")
    ap.add_argument("--limit", type=int, help="samples per split (smoke runs)")
    ap.add_argument("--batch-size", type=int, help="batch of both trainings (smoke runs on a few scenes)")
    ap.add_argument("--w-offset", type=float, help="the VertexNet's offset loss weight (default: the recipe's)")
    ap.add_argument("--entry-merge", action=argparse.BooleanOptionalAction, default=None,
                    help="edge patches over the fused entry's merge (predict.FUSED_MERGE) rather than the paper's "
                         "(default: the recipe's)")
    ap.add_argument("--from", dest="start", choices=STEP_NAMES, help="redo this step and the later ones")
    ap.add_argument("--workers", type=int, help="processes for patches and the sweep (default: all cores)")
    ap.add_argument("--threads", type=int, help="torch CPU threads")
    ap.add_argument("--device", help="cpu | cuda (default: cuda when available)")
    a = ap.parse_args(argv)
    rank = int(os.environ.get("RANK", "0"))
    logging.basicConfig(level=logging.INFO if rank == 0 else logging.WARNING,
                        format=f"%(asctime)s{' [rank %d]' % rank if 'RANK' in os.environ else ''} %(name)s "
                               f"%(levelname)s %(message)s")
    if a.threads:
        torch.set_num_threads(a.threads)
    cuda = (a.device or ("cuda" if torch.cuda.is_available() else "cpu")).startswith("cuda")
    config = a.config or ("paper" if cuda else None)
    sources = Sources(a.data, a.split, a.tune_data, a.tune_split, a.limit)
    try:
        settings = settings_from(RECIPES[a.recipe], sources, config, a.epochs, a.batch_size, a.w_offset,
                                 a.entry_merge)
    except ValueError as exc:
        ap.error(str(exc))
    workers = a.workers or len(os.sched_getaffinity(0))
    try:
        retrain(settings, a.out, start=a.start, workers=workers, device=a.device)
    except StepError as exc:
        log.error("%s", exc)
        return 2
    if rank == 0:
        log.info("entry ready: python script.py --weights %s", a.out / "weights")
    return 0


if __name__ == "__main__":
    sys.exit(main())
