"""Training patches for VertexNet and EdgeNet from GT-bearing scenes, one output shard per input shard.

    python -m s23dr.training.dataset_gen vertex --data shards/train --out patches/vertex/train
    python -m s23dr.training.dataset_gen edge --data shards/train --out patches/edge/train --workers 2
    python -m s23dr.training.dataset_gen both --data synth:256:2025 --out patches   # -> patches/{vertex,edge}

``--data`` is any source of ``s23dr.data`` (tar shards, or a hub id), restricted to
``--split`` (``s23dr.data.list_shards(source, split)``), or ``synth:N[:VARIANT[:WxH]]`` for
``N`` synthetic scenes generated on the fly (``--synth-shard-size`` scenes per virtual shard;
no splits). ``--limit N`` reads the first ``N`` samples only.

Many processes or machines share the work without overlap: ``--num-shards K --shard-index I``
(default: ``WORLD_SIZE`` / ``RANK`` of torchrun, else 1 / 0) makes this process do every
``K``-th input shard from the ``I``-th on (a hub dataset is split with
``datasets.distributed.split_dataset_by_node``). Every process writes its own output shards
into the same ``--out``; ``train.py`` reads all of them. ``summarize_folder(out)`` totals
the per-shard statistics of all parts.

Output: ``OUT/<input shard stem>.safetensors`` in the format ``train.py`` reads
(vertex: ``points`` (P, N, 11), ``is_vertex``, ``offset`` (P, 3) patch frame, ``vertex_class``,
``n_valid``; edge: ``points`` (P, N, 6), ``label``, ``n_valid``) and a ``.json`` beside it with
per-shard statistics. Shards whose output exists are skipped, so an interrupted run resumes.

Vertex patches: every Stage-1 candidate, labelled by ``patches.vertex_targets``.

Edge patches are built from pair proposals over *refined* vertices (``--edge-vertices``):

- ``pipeline`` (default): exactly what inference pairs up: the trained VertexNet
  (``--vertex-weights``, default the shipped ``weights/vertex_net``) refines and filters the
  candidates at ``--vertex-threshold``, then the inference merge (``PointNetPipeline.vertices``).
  EdgeNet then trains on the endpoint errors it will meet. Train the VertexNet first.
- ``snapped``: a stand-in that needs no VertexNet. Every GT vertex that has a candidate
  within ``positive_radius`` becomes one vertex at the GT position plus Gaussian noise
  (``--noise`` m per axis); GT vertices without a candidate are missing; each negative
  candidate survives with probability ``--keep-false`` at its own position; then the
  inference-time merge. Measured worse than ``pipeline`` (docs/RESULTS.md): its endpoints are
  more accurate than the VertexNet's, so EdgeNet learns to reject the real ones.
- ``candidates``: the merged candidate centres themselves.

A pair is a positive when both its ends lie within ``--label-radius`` (default 1.0 m, not in
the paper) of the two ends of one GT edge. 0.5 m (the metric's vertex radius) labels most of
the pipeline's true edges negative, because the refined ends are ~0.34 m off on average; the
HSS's edge IoU still counts such edges, and 1.0 m trains a better EdgeNet for it.

``--edge-features`` picks the edge patch channels (``patches.EDGE_FEATURES``; the EdgeNet
must be trained with the same ``--edge-features``).

``--edge-sampling all`` keeps every proposal (the realistic negatives the classifier will meet);
``balanced`` keeps all positives and as many random proposal negatives per scene (the paper's
balanced set). ``--add-missed`` also adds matchable GT edges the proposals missed as positives.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
from dataclasses import asdict, dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..data import add_members_arg, part_of
from ..pointnet.config import EDGE_FEATURES
from ..pointnet.merge import merge_vertices
from ..pointnet.multiview import MultiViewConfig
from ..pointnet.pairs import PairConfig, balanced_indices, match_vertices, pair_labels, proposal_recall, propose_pairs
from ..pointnet.patches import (EdgePatchConfig, SceneContext, VertexPatchConfig, edge_patches, vertex_patches,
                                vertex_targets)
from ..pointnet.predict import PipelineConfig, PointNetPipeline
from ..pointnet.stage1 import Route, find_candidates, stage_scene
from ..pointnet.stage1.candidates import Candidates
from ..sample import Scene, SceneError
from ..workers import ThreadLimit, context, init_worker

log = logging.getLogger(__name__)

KINDS = ("vertex", "edge")


@dataclass(frozen=True)
class GenConfig:
    """How training patches are made (see the module docstring)."""

    n_points: int = 1024  # points per patch written (train.py resamples to its model's n_points)
    edge_vertices: str = "pipeline"  # "pipeline" | "snapped" | "candidates"
    vertex_weights: str = "vertex_net"  # "pipeline": the VertexNet that refines the candidates
    vertex_threshold: float = PipelineConfig.vertex_threshold  # "pipeline": the VertexNet's threshold
    tta_rotations: int = PipelineConfig.tta_rotations  # "pipeline": its test-time rotations
    multiview: MultiViewConfig | None = PipelineConfig.multiview  # "pipeline": triangulate its vertices
    noise: float = 0.15  # m, per axis, on snapped vertices
    keep_false: float = 0.3  # probability a negative candidate survives as a (false) vertex
    merge_distance: float = PipelineConfig.merge_distance
    #: "pipeline": the merge's view weight and the untriangulated vertices' threshold (``PipelineConfig``; the
    #: paper's merge by default, the fused entry's with ``predict.FUSED_MERGE``)
    merge_view_weight: float = PipelineConfig.merge_view_weight
    untriangulated_threshold: float | None = PipelineConfig.untriangulated_threshold
    label_radius: float = 1.0  # m: pair end <-> GT vertex matching radius (not in the paper)
    edge_sampling: str = "all"  # "all" | "balanced"
    neg_per_pos: float = 1.0  # "balanced": negatives per positive
    add_missed: bool = False
    seed: int = 0
    #: Stage 1 (``stage1.ROUTES``; default ``colmap``): a route that fuses depth makes the patches read the fused cloud
    stage1: Route = field(default_factory=Route)
    vertex_patch: VertexPatchConfig = field(default_factory=VertexPatchConfig)
    edge_patch: EdgePatchConfig = field(default_factory=EdgePatchConfig)
    pairs: PairConfig = field(default_factory=PairConfig)


# --------------------------------------------------------------------------- one scene

_PIPELINES: dict[tuple, PointNetPipeline] = {}  # per process: one loaded VertexNet per (weights, config)


def _pipeline(cfg: GenConfig) -> PointNetPipeline:
    from ..pointnet.weights import stem

    header = stem(cfg.vertex_weights).with_suffix(".json")
    version = header.stat().st_mtime_ns if header.exists() else None  # a VertexNet retrained in place is reloaded
    key = (cfg.vertex_weights, version, cfg.vertex_threshold, cfg.tta_rotations, cfg.merge_distance, cfg.vertex_patch,
           cfg.multiview, cfg.merge_view_weight, cfg.untriangulated_threshold)
    if key not in _PIPELINES:
        _PIPELINES[key] = PointNetPipeline(PipelineConfig(
            vertex_weights=cfg.vertex_weights, vertex_threshold=cfg.vertex_threshold, use_edge_classifier=False,
            tta_rotations=cfg.tta_rotations, merge_distance=cfg.merge_distance, vertex_patch=cfg.vertex_patch,
            multiview=cfg.multiview, merge_view_weight=cfg.merge_view_weight,
            untriangulated_threshold=cfg.untriangulated_threshold, device="cpu"))
    return _PIPELINES[key]


def training_vertices(ctx: SceneContext, cands: Candidates, cfg: GenConfig, rng: np.random.Generator
                      ) -> np.ndarray:
    """The refined vertices of a scene with GT, or a stand-in for them (see ``--edge-vertices``)."""
    gt = ctx.scene.gt
    centers = cands.centers
    if cfg.edge_vertices == "pipeline":
        return _pipeline(cfg).vertices(ctx, cands, rng)
    if cfg.edge_vertices == "candidates":
        xyz, w = centers, np.ones(len(centers))
    elif cfg.edge_vertices == "snapped":
        tgt = vertex_targets(ctx, centers, gt, cfg.vertex_patch)
        hit = np.unique(tgt.gt_index[tgt.gt_index >= 0])
        snapped = gt.vertices[hit] + rng.normal(0.0, cfg.noise, (len(hit), 3)) if len(hit) else np.zeros((0, 3))
        false = centers[(tgt.is_vertex < 0.5) & (rng.random(len(centers)) < cfg.keep_false)]
        xyz = np.concatenate([snapped, false])
        w = np.concatenate([np.full(len(snapped), 2.0), np.ones(len(false))])
    else:
        raise ValueError(f"unknown edge_vertices {cfg.edge_vertices!r}")
    merged, _ = merge_vertices(xyz, w, cfg.merge_distance)
    return merged


def scene_patches(scene: Scene, kinds: tuple[str, ...], cfg: GenConfig, rng: np.random.Generator
                  ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, float]]:
    """Patch arrays per kind and statistics of one GT-bearing scene."""
    scene = stage_scene(scene, cfg.stage1.fusion)
    ctx = SceneContext(scene)
    cands = find_candidates(scene, cfg.stage1)
    gt = scene.gt
    out: dict[str, dict[str, np.ndarray]] = {}
    stats: dict[str, float] = {"n_candidates": len(cands), "n_gt_vertices": len(gt.vertices),
                               "n_gt_edges": len(gt.edges), "n_from_depth": int(cands.from_depth.sum()),
                               "n_fused_points": int(scene.extras.get("point_source", np.zeros(0)).sum())}
    if len(cands):
        d = np.linalg.norm(cands.centers[:, None] - gt.vertices[None], axis=2) if len(gt.vertices) else None
        if d is not None:
            stats["cand_recall_1m"] = float((d.min(axis=0) <= 1.0).mean())
            stats["cand_recall_05m"] = float((d.min(axis=0) <= 0.5).mean())
    if "vertex" in kinds:
        tgt = vertex_targets(ctx, cands.centers, gt, cfg.vertex_patch)
        p = vertex_patches(ctx, cands.centers, [cands.get(k) for k in range(len(cands))], cfg.vertex_patch, rng,
                           n_points=cfg.n_points)
        out["vertex"] = {"points": p.points, "is_vertex": tgt.is_vertex.astype(np.float32),
                         "offset": tgt.offset.astype(np.float32), "vertex_class": tgt.vertex_class,
                         "n_valid": p.n_valid}
        stats["n_vertex_pos"] = float(tgt.is_vertex.sum())
    if "edge" in kinds:
        verts = training_vertices(ctx, cands, cfg, rng)
        props = propose_pairs(ctx, verts, cfg.pairs)
        pairs = props.pairs
        label, _ = pair_labels(verts, pairs, gt, cfg.label_radius)
        rec = proposal_recall(verts, props, gt, cfg.label_radius)
        stats.update(n_vertices=len(verts), n_proposals=len(pairs), n_all_pairs=props.n_all,
                     n_matchable=rec.n_matchable, n_covered=rec.n_covered)
        if cfg.add_missed and len(gt.edges):
            pairs, label = _with_missed(verts, pairs, label, gt, cfg.label_radius)
        if cfg.edge_sampling == "balanced":
            sel = balanced_indices(label, rng, cfg.neg_per_pos)
            pairs, label = pairs[sel], label[sel]
        elif cfg.edge_sampling != "all":
            raise ValueError(f"unknown edge_sampling {cfg.edge_sampling!r}")
        p = edge_patches(ctx, verts[pairs[:, 0]], verts[pairs[:, 1]], cfg.edge_patch, rng, n_points=cfg.n_points)
        out["edge"] = {"points": p.points, "label": label.astype(np.float32), "n_valid": p.n_valid}
        stats["n_edge_pos"] = float(label.sum())
        stats["n_edge_patches"] = float(len(label))
    return out, stats


def _with_missed(verts: np.ndarray, pairs: np.ndarray, label: np.ndarray, gt, radius: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Append a pair for each GT edge with both ends matched that no proposal covers."""
    g = match_vertices(verts, gt.vertices, radius, "nearest")
    _, which = pair_labels(verts, pairs, gt, radius)
    covered = set(which[which >= 0].tolist())
    first = {}
    for i in np.argsort(np.linalg.norm(verts - gt.vertices[np.maximum(g, 0)], axis=1)):
        if g[i] >= 0:
            first.setdefault(int(g[i]), int(i))
    extra = [(min(first[a], first[b]), max(first[a], first[b])) for k, (a, b) in enumerate(gt.edges)
             if k not in covered and a in first and b in first and first[a] != first[b]]
    if not extra:
        return pairs, label
    return (np.concatenate([pairs, np.array(extra, dtype=np.int64)]),
            np.concatenate([label, np.ones(len(extra), dtype=bool)]))


# --------------------------------------------------------------------------- shards

@dataclass(frozen=True)
class InputShard:
    """One unit of work: a tar shard, a slice of synthetic scenes, or one node's part of a hub dataset."""

    name: str
    path: str | None = None
    synth: tuple[int, int, str, tuple[int, int] | None] | None = None  # (first, count, variant, size)
    hub: tuple[str, str | None, int, int] | None = None  # (repo id, split, part, parts)
    limit: int | None = None  # read at most this many rows


def input_shards(data: str, synth_shard_size: int = 16, split: str | None = None, limit: int | None = None,
                 part: tuple[int, int] = (0, 1), hub_parts: int = 1) -> list[InputShard]:
    """This part's work units of ``--data`` (see the module docstring): every ``part[1]``-th from ``part[0]`` on.

    A hub dataset becomes ``hub_parts`` units per part (one per worker); ``limit`` caps the
    samples of the whole source (for a hub dataset, of each part).
    """
    index, num = part
    if data.startswith("synth:"):
        if split is not None:
            raise ValueError(f"{data}: synthetic sources have no splits (drop --split, or make shards with "
                             f"python -m s23dr.synth into folders named after the splits)")
        parts = data.split(":")
        n = int(parts[1]) if limit is None else min(int(parts[1]), limit)
        variant = parts[2] if len(parts) > 2 and parts[2] else "2025"
        size = tuple(int(v) for v in parts[3].lower().split("x")) if len(parts) > 3 else None
        units = [InputShard(f"synth{variant}-{a:06d}", synth=(a, min(synth_shard_size, n - a), variant, size))
                 for a in range(0, n, synth_shard_size)]
        return units[index::num]
    from ..data import count, list_shards, resolve

    if resolve(data, split).kind == "hub":
        return [InputShard(f"hub-{k:05d}-of-{num * hub_parts:05d}", hub=(data, split, k, num * hub_parts), limit=limit)
                for k in range(index * hub_parts, (index + 1) * hub_parts)]
    shards = list_shards(data, split)
    names = [Path(s).name.split(".")[0] for s in shards]
    if len(set(names)) != len(names):  # same stem in different folders
        names = [f"{Path(s).parent.name}-{n}" for s, n in zip(shards, names)]
    units = []
    left = limit
    for n, s in zip(names, shards):
        if left is not None and left <= 0:
            break
        rows = None
        if left is not None:  # tar headers only
            rows = min(left, count(s))
            left -= rows
        units.append(InputShard(n, path=str(s), limit=rows))
    return units[index::num]


def _rows(shard: InputShard) -> Iterator[dict[str, Any]]:
    if shard.synth is not None:
        from ..synth import make_row

        first, count, variant, size = shard.synth
        for k in range(first, first + count):
            yield make_row(k, variant=variant, image_size=size)
    elif shard.hub is not None:
        from datasets.distributed import split_dataset_by_node

        from ..data import load

        repo, split, k, n = shard.hub
        yield from islice(split_dataset_by_node(load(repo, split), rank=k, world_size=n), shard.limit)
    else:
        from ..data import read_shard

        yield from islice(read_shard(shard.path), shard.limit)


def source_rows(data: str, split: str | None = None, limit: int | None = None, synth_shard_size: int = 16
                ) -> Iterator[dict[str, Any]]:
    """The rows of ``data`` (any ``--data`` form, ``synth:`` included) in order, the first ``limit`` only."""
    for shard in input_shards(data, synth_shard_size, split, limit):
        yield from _rows(shard)


def _outputs(out: Path, kinds: tuple[str, ...], name: str) -> dict[str, Path]:
    if len(kinds) == 1:
        return {kinds[0]: out / f"{name}.safetensors"}
    return {k: out / k / f"{name}.safetensors" for k in kinds}


def process_shard(shard: InputShard, kinds: tuple[str, ...], out: Path, cfg: GenConfig) -> dict[str, Any]:
    """Write the patch shards of one input shard (skipped when all exist); returns its statistics."""
    from safetensors.numpy import save_file

    paths = _outputs(out, kinds, shard.name)
    if all(p.exists() for p in paths.values()):
        return {"shard": shard.name, "skipped": True}
    seed = int(np.frombuffer(shard.name.encode(), dtype=np.uint8).astype(np.int64).sum()) + 7919 * cfg.seed
    rng = np.random.default_rng(seed)
    acc: dict[str, list[dict[str, np.ndarray]]] = {k: [] for k in kinds}
    scene_stats = []
    for row in _rows(shard):
        try:
            scene = Scene.from_row(row)
        except SceneError as exc:
            log.warning("%s: skipping a row: %s", shard.name, exc)
            continue
        if scene.gt is None or len(scene.gt.vertices) == 0:
            log.warning("%s: scene %s has no GT; skipped", shard.name, scene.order_id)
            continue
        arrays, stats = scene_patches(scene, kinds, cfg, rng)
        stats["order_id"] = scene.order_id
        scene_stats.append(stats)
        for k in kinds:
            acc[k].append(arrays[k])
    for k, p in paths.items():
        p.parent.mkdir(parents=True, exist_ok=True)
        tensors = _concat(acc[k], k, cfg.n_points, cfg.vertex_patch.channels if k == "vertex" else cfg.edge_patch.channels)
        tmp = p.with_name(p.name + ".part")
        save_file(tensors, str(tmp), metadata={"s23dr": f"{k} {shard.name}"})  # one key: a fixed byte order
        info = {"shard": shard.name, "kind": k, "n_patches": len(tensors["points"]), "scenes": scene_stats}
        p.with_suffix(".json").write_text(json.dumps(info, indent=1))  # before the shard: a shard always has its JSON
        os.replace(tmp, p)
    return {"shard": shard.name, "skipped": False, "scenes": scene_stats}


def _concat(parts: list[dict[str, np.ndarray]], kind: str, n: int, c: int) -> dict[str, np.ndarray]:
    if not parts:
        empty = {"points": np.zeros((0, n, c), np.float32), "n_valid": np.zeros(0, np.int64)}
        if kind == "vertex":
            empty.update(is_vertex=np.zeros(0, np.float32), offset=np.zeros((0, 3), np.float32),
                         vertex_class=np.zeros(0, np.int64))
        else:
            empty["label"] = np.zeros(0, np.float32)
        return empty
    return {key: np.ascontiguousarray(np.concatenate([p[key] for p in parts])) for key in parts[0]}


def _work(args: tuple[InputShard, tuple[str, ...], Path, GenConfig]) -> dict[str, Any]:
    return process_shard(*args)


def generate(data: str, out: str | os.PathLike, kinds: tuple[str, ...], cfg: GenConfig = GenConfig(),
             workers: int = 1, synth_shard_size: int = 16, progress: bool = True, *, split: str | None = None,
             limit: int | None = None, part: tuple[int, int] = (0, 1)) -> list[dict[str, Any]]:
    """Patch shards for this ``part`` of the input shards of ``data`` under ``out``; returns per-shard statistics."""
    from tqdm import tqdm

    out = Path(out)
    shards = input_shards(data, synth_shard_size, split, limit, part, hub_parts=max(1, workers))
    log.info("%d input shards from %s%s (part %d of %d) -> %s (%s)", len(shards), data,
             f" split {split}" if split else "", part[0] + 1, part[1], out, ", ".join(kinds))
    jobs = [(s, kinds, out, cfg) for s in shards]
    results = []
    bar = tqdm(total=len(jobs), desc=f"{'+'.join(kinds)} patch shards", unit="shard", disable=not progress)
    if workers <= 1:
        for j in jobs:
            results.append(_work(j))
            bar.update()
    else:
        with ThreadLimit():  # the project's worker-pool policy (s23dr.workers)
            pool = context().Pool(workers, initializer=init_worker)
        done = False
        try:
            for r in pool.imap_unordered(_work, jobs):
                results.append(r)
                bar.update()
            done = True
        finally:  # let finished workers exit: a SIGTERM makes pycolmap's signal handler print a stack trace
            if done:
                pool.close()
            else:
                pool.terminate()
            pool.join()
    bar.close()
    summary = summarize(results)
    if summary:
        log.info("summary: %s", json.dumps(summary))
    return results


def summarize_folder(out: str | os.PathLike) -> dict[str, float]:
    """``summarize`` over every shard under ``out`` (all parts, whoever wrote them), plus the patch counts."""
    infos = [json.loads(p.read_text()) for p in sorted(Path(out).rglob("*.json")) if p.with_suffix(".safetensors").exists()]
    summary = summarize([{"scenes": i["scenes"]} for i in infos])
    summary["n_shards"] = len(infos)
    summary["n_patches"] = sum(i["n_patches"] for i in infos)
    return summary


def summarize(results: list[dict[str, Any]]) -> dict[str, float]:
    """Totals over the shards written in this run (skipped ones are not re-read)."""
    scenes = [s for r in results for s in r.get("scenes", [])]
    if not scenes:
        return {}
    out: dict[str, float] = {"scenes": len(scenes)}
    for key in ("n_candidates", "n_from_depth", "n_fused_points", "n_vertex_pos", "n_proposals", "n_all_pairs", "n_edge_pos",
                "n_edge_patches"):
        vals = [s[key] for s in scenes if key in s]
        if vals:
            out[f"{key}_per_scene"] = float(np.mean(vals))
    for key in ("cand_recall_1m", "cand_recall_05m"):
        vals = [s[key] for s in scenes if key in s]
        if vals:
            out[key] = float(np.mean(vals))
    m = sum(s.get("n_matchable", 0) for s in scenes)
    if m:
        out["proposal_recall"] = sum(s.get("n_covered", 0) for s in scenes) / m
    return out


def main(argv: list[str] | None = None) -> None:
    """Command line (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("kind", choices=(*KINDS, "both"))
    ap.add_argument("--data", required=True, help="shard source (folder, glob, hub id) or synth:N[:VARIANT[:WxH]]")
    add_members_arg(ap)
    ap.add_argument("--split", help="only the shards of this split (s23dr.data.list_shards)")
    ap.add_argument("--limit", type=int, help="the first N samples only")
    ap.add_argument("--num-shards", type=int, help="processes sharing the input (default: $WORLD_SIZE, else 1)")
    ap.add_argument("--shard-index", type=int, help="this process's part (default: $RANK, else 0)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--n-points", type=int, default=GenConfig.n_points)
    ap.add_argument("--edge-vertices", choices=("pipeline", "snapped", "candidates"), default=GenConfig.edge_vertices)
    ap.add_argument("--vertex-weights", default=GenConfig.vertex_weights, help="--edge-vertices pipeline: VertexNet")
    ap.add_argument("--vertex-threshold", type=float, default=GenConfig.vertex_threshold)
    ap.add_argument("--tta-rotations", type=int, default=GenConfig.tta_rotations,
                    help="--edge-vertices pipeline: VertexNet test-time rotations (4 for pointnet-tuned's vertices)")
    ap.add_argument("--multiview", action="store_true",
                    help="--edge-vertices pipeline: triangulate the vertices from the Gestalt dots (multiview.py)")
    ap.add_argument("--merge-distance", type=float, default=GenConfig.merge_distance,
                    help="m: --edge-vertices: kept vertices closer than this are merged")
    ap.add_argument("--merge-view-weight", type=float, default=GenConfig.merge_view_weight,
                    help="--edge-vertices pipeline: merge weight = p * (1 + triangulation views) ** this")
    ap.add_argument("--untriangulated-threshold", type=float, default=GenConfig.untriangulated_threshold,
                    help="--edge-vertices pipeline: keep an untriangulated vertex only at this probability or more")
    ap.add_argument("--edge-features", choices=sorted(EDGE_FEATURES), default=EdgePatchConfig.features)
    ap.add_argument("--noise", type=float, default=GenConfig.noise)
    ap.add_argument("--keep-false", type=float, default=GenConfig.keep_false)
    ap.add_argument("--label-radius", type=float, default=GenConfig.label_radius,
                    help="m: a proposal is an edge when its ends lie this close to a GT edge's ends")
    ap.add_argument("--edge-sampling", choices=("all", "balanced"), default=GenConfig.edge_sampling)
    ap.add_argument("--add-missed", action="store_true")
    ap.add_argument("--synth-shard-size", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = GenConfig(n_points=a.n_points, edge_vertices=a.edge_vertices, noise=a.noise, keep_false=a.keep_false,
                    edge_sampling=a.edge_sampling, add_missed=a.add_missed, seed=a.seed, label_radius=a.label_radius,
                    vertex_weights=a.vertex_weights, vertex_threshold=a.vertex_threshold, tta_rotations=a.tta_rotations,
                    multiview=MultiViewConfig() if a.multiview else None, merge_distance=a.merge_distance,
                    merge_view_weight=a.merge_view_weight, untriangulated_threshold=a.untriangulated_threshold,
                    edge_patch=EdgePatchConfig(features=a.edge_features))
    kinds = KINDS if a.kind == "both" else (a.kind,)
    generate(a.data, a.out, kinds, cfg, a.workers, a.synth_shard_size, split=a.split, limit=a.limit,
             part=part_of(a.num_shards, a.shard_index))
    log.info("config: %s", json.dumps(asdict(cfg), default=str))


if __name__ == "__main__":
    main()
