"""Retrain an entry in one resumable command: patches -> VertexNet -> patches -> EdgeNet -> thresholds.

    python -m s23dr.training.retrain --data SRC --split train --tune-split validation --out runs/NAME
    python -m s23dr.training.retrain --data SRC --split train --tune-data SRC2 --tune-split validation \\
        --out runs/NAME --config cpu --epochs 1 --limit 8          # a smoke run
    torchrun --nproc_per_node 4 -m s23dr.training.retrain ...      # DDP training, patch work split by rank
    python -m s23dr.training.retrain ... --from edge_patches       # redo from one step on
    python script.py --weights runs/NAME/weights                   # run the result as the entry

The recipe (``recipe.RECIPES``; default ``fused-3d``, the shipped entry's) names every setting of
every step:

1. ``vertex_patches``: ``dataset_gen vertex``: patches around every Stage-1 candidate of the recipe's route;
2. ``vertex_train``:   ``train vertex``, 20 epochs, the last 10 % of the patches for validation;
3. ``edge_patches``:   ``dataset_gen edge`` over *that* VertexNet's kept vertices, as the entry
   pairs them up: ``--edge-vertices pipeline --vertex-threshold 0.5 --tta-rotations 4
   --multiview`` (labels within 1 m), the kept vertices merged by the paper's merge, or with
   ``--entry-merge`` (``EdgePatchStep.entry_merge``) by the fused entry's (``variants.FUSED_MERGE``);
4. ``edge_train``:     ``train edge``, 20 epochs, 10 % validation;
5. ``package``:        ``OUT/weights/``: ``vertex_net.*``, ``edge_net.*``, ``entry.json`` (the recipe's
   method and route, ``s23dr.entry.write_entry``), the sparse-scene fallback's ``baseline_tuned.json``
   (copied from the shipped ``weights/``; the baseline is not retrained) and, for a route with the
   vote source, the vote net;
6. ``tune``:           the joint sweep of both thresholds on the tune split (``sweep.sweep_thresholds``)
   -> ``OUT/weights/pointnet_tuned.json``.

Each step calls the stage's own functions in this process and writes its output and a marker,
``OUT/steps/STEP.json``, holding the settings it was made with, its time and its headline
numbers (logged as one line). A re-run skips the steps with a marker (a step whose settings
changed since is an error naming the ``--from`` to use), resumes patch generation shard by
shard and an interrupted training from its last checkpoint; ``--from STEP`` removes that step's
and the later steps' outputs and redoes them. ``OUT/weights/recipe.json`` holds every setting,
the sources with their splits and sample counts, the code version and the timings per step; a
re-run with nothing left to do leaves ``OUT/weights/`` untouched.

Under ``torchrun`` (``WORLD_SIZE`` > 1) every rank makes its share of the patches (disjoint
input shards, ``dataset_gen --num-shards/--shard-index``) and trains under DDP; rank 0 alone
packages and tunes while the others wait at a barrier. ``--out`` must be one folder all ranks
see (a shared file system across machines).

Why one module of about 600 lines: the steps (each a short call of the stage's own code), the table
of what each reads (``STEPS``) and the resumable runner (the markers, ``--from``, the ranks'
barriers, ``recipe.json``) are one contract: a step's marker holds the very settings the runner
compares, so they are read together. The settings themselves are ``recipe.py``'s.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import shutil
import sys
import time
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any, Callable

from ..entry import RECIPE_JSON
from ..provenance import code_version, library_versions
from .recipe import DEFAULT_RECIPE, RECIPES, EdgePatchStep, Recipe, TrainStep

log = logging.getLogger(__name__)

MARKERS = "steps"
#: how long ranks wait at a barrier while rank 0 packages and tunes alone (the sweep's time grows
#: with the tune split; the process group's default, 10 min for nccl, would cut a long one off)
BARRIER_TIMEOUT = timedelta(hours=12)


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
    from ..pointnet.multiview import MultiViewConfig
    from ..pointnet.patches import EdgePatchConfig, VertexPatchConfig
    from ..pointnet.stage1 import route

    recipe = run.settings.recipe
    step = getattr(recipe, f"{kind}_patches")
    common = {"stage1": route(recipe.stage1), "vertex_patch": VertexPatchConfig(source_flag=recipe.source_flag)}
    if kind == "vertex":
        return GenConfig(n_points=_patch_points(run, kind), seed=step.seed, **common)
    threshold = step.vertex_threshold if vertex_threshold is None else vertex_threshold
    if step.entry_merge:
        from ..pointnet.variants import FUSED_MERGE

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
    from ..pointnet.config import EDGE_FEATURES
    from .train import train
    from ..pointnet.weights import load_header

    step: TrainStep = getattr(run.settings.recipe, f"{kind}_train")
    out = run.out / kind
    model_overrides = {}
    if kind == "vertex" and run.settings.recipe.source_flag:
        from ..pointnet.patches import VERTEX_CHANNELS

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
    """The entry folder: both nets, ``entry.json``, the fallback's parameters and, for a route with the vote source,
    the vote net its patches were made with."""
    from ..entry import (BASELINE_JSON, DEFAULT_WEIGHTS, EDGE_NET, VERTEX_NET, VOTE_NET, Entry, net_files, net_stem,
                         write_entry)
    from ..pointnet.stage1 import route

    folder = run.weights
    folder.mkdir(parents=True, exist_ok=True)
    copies = [(src, dst) for kind, name in (("vertex", VERTEX_NET), ("edge", EDGE_NET))
              for src, dst in zip(net_files(run.out / kind, kind), net_files(folder, name))]
    recipe = run.settings.recipe
    if "vote" in route(recipe.stage1).extra:
        copies += list(zip(net_files(net_stem(VOTE_NET).parent, net_stem(VOTE_NET).name), net_files(folder, VOTE_NET)))
    fallback = DEFAULT_WEIGHTS / BASELINE_JSON
    if fallback.is_file():
        copies.append((fallback, folder / BASELINE_JSON))
    else:
        log.warning("package: %s is missing: pointnet-tuned's sparse-scene fallback will fail", fallback)
    for src, dst in copies:
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
    write_entry(folder, Entry(
        method=recipe.entry_method, stage1=recipe.stage1 if recipe.stage1 != Recipe.stage1 else None,
        why=f"retrained by python -m s23dr.training.retrain (recipe {recipe.name}, config {recipe.config}) "
            f"on {run.settings.sources.data} (split {run.settings.sources.split}); see recipe.json"))
    return {"files": len(copies) + 1, "fallback_copied": fallback.is_file()}


def step_tune(run: Run) -> dict[str, Any]:
    """Both thresholds at once on the tune rows -> ``weights/pointnet_tuned.json``."""
    from ..entry import THRESHOLDS_JSON, weights_folder
    from ..run.sweep import best_thresholds, parse_grid, sweep_figures, sweep_thresholds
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
    (run.weights / THRESHOLDS_JSON).write_text(json.dumps(best, indent=1))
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
    if run.main and "done" in status.values():  # a run with nothing to do leaves weights/ as it is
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
    path = run.weights / RECIPE_JSON
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=str))
    os.replace(tmp, path)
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
    sources.check()
    return Settings(recipe, sources)


def retrain(settings: Settings, out: str | os.PathLike, *, start: str | None = None, workers: int = 1,
            device: str | None = None, progress: bool = True) -> dict[str, str]:
    """Run the recipe into ``out`` (see the module docstring); under torchrun on every rank."""
    import torch

    from .distributed import setup_distributed

    dev = device or ("cuda" if torch.cuda.is_available() else "cpu")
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

    ap = argparse.ArgumentParser(prog="python -m s23dr.training.retrain", description=__doc__.split("\n")[0],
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
