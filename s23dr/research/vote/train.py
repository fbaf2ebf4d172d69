"""``python -m s23dr.research.vote``: feature cache, training and threshold choice of the vote net.

    python -m s23dr.research.vote cache --data data/vtrain25 --data data/vtrain26 --out runs/vote/train
    python -m s23dr.research.vote cache --data data/vhold25 --data data/vhold26 --out runs/vote/hold \\
        --bases fused,fused-3d
    python -m s23dr.research.vote train --cache runs/vote/train --val runs/vote/hold --out weights/research/vote/vote_net
    python -m s23dr.research.vote tune --cache runs/vote/hold --weights weights/research/vote/vote_net --base fused-3d

``cache``: per scene (``NNNNN.npz``) the fused cloud's net inputs (``features.net_inputs``, the
``fused`` route's fusion), the patch frame, the GT vertices and, per ``--bases`` route, that
route's candidate centres (world). ``train``: BCE on objectness (a GT vertex within
``obj_radius``) plus smooth-L1 on the offsets of the points within ``offset_radius``, one scene a
step, AdamW with a cosine schedule; the model of the lowest ``--val`` loss is saved. ``tune``: the
pooled recall@1m of base + vote candidates on held-out scenes over a grid of ``min_objectness``,
``min_score`` and ``max_new``, with the candidate counts.
"""
from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree

from .config import VoteConfig, VoteNetConfig, VoteTrainConfig
from .features import N_CHANNELS, net_inputs, neighbours, targets
from .infer import load_vote_net, predict_points, save_vote_net, select
from .model import VoteNet

log = logging.getLogger(__name__)

Scene = dict[str, np.ndarray]  # one cached scene (``cache_scene``)


# --------------------------------------------------------------------------- cache

def cache_scene(row: dict, voxel: float, bases: Iterable[str] = ()) -> Scene:
    """The cached arrays of one dataset row (module docstring)."""
    from ...sample import Scene as SampleScene
    from ...pointnet.patches import SceneContext
    from ...pointnet.stage1 import ROUTES, find_candidates, stage_scene

    scene = SampleScene.from_row(row)
    fused = stage_scene(scene, ROUTES["fused"].fusion)
    ctx = SceneContext(fused)
    keep, feats, nb = net_inputs(ctx, voxel)
    out = {"feats": feats.astype(np.float16), "xyz": ctx.xyz_f[keep].astype(np.float32), "nb": nb.astype(np.int32),
           "R": ctx.R, "gt": np.asarray(scene.gt.vertices, np.float64).reshape(-1, 3)}
    for b in bases:
        cfg = ROUTES[b]
        s = stage_scene(scene, cfg.fusion) if cfg.fusion != ROUTES["fused"].fusion else fused
        out[f"base/{b}"] = np.asarray(find_candidates(s, cfg).centers, np.float64).reshape(-1, 3)
    return out


def build_cache(sources: list[str], out: Path, voxel: float, bases: list[str], limit: int | None) -> int:
    """Write ``out/NNNNN.npz`` for each row of ``sources`` (existing files are kept); returns the count."""
    from ...data import iter_rows

    rows = itertools.chain.from_iterable(itertools.islice(iter_rows(src), limit) for src in sources)
    return cache_rows(rows, out, voxel, bases, {"sources": sources}, progress=True)


def cache_rows(rows: Iterable[dict], out: Path, voxel: float, bases: Iterable[str] = (),
               about: dict[str, Any] | None = None, progress: bool = False) -> int:
    """``out/NNNNN.npz`` for each of ``rows`` in turn (a file already there is kept: an interrupted cache resumes)
    and ``out/cache.json``; returns the count. A row without GT vertices is skipped (nothing to learn)."""
    from tqdm.auto import tqdm

    out.mkdir(parents=True, exist_ok=True)
    bases = list(bases)
    k = skipped = 0
    for row in tqdm(rows, desc="vote cache", unit="scene", disable=not progress):
        gt = row.get("wf_vertices")
        if gt is None or len(gt) == 0:
            skipped += 1
            continue
        path = out / f"{k:05d}.npz"
        if not path.exists():
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, **cache_scene(row, voxel, bases))
            tmp.replace(path)
        k += 1
    (out / "cache.json").write_text(json.dumps({**(about or {}), "voxel": voxel, "bases": bases, "scenes": k,
                                                "skipped_without_gt": skipped}))
    return k


def load_cache(folder: Path) -> list[Scene]:
    """Every cached scene under ``folder``."""
    scenes = []
    for p in sorted(Path(folder).glob("[0-9]*.npz")):
        with np.load(p) as z:
            scenes.append({k: z[k] for k in z.files})
    return scenes


# --------------------------------------------------------------------------- training

def scene_targets(s: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Distance (N,) and offset (N, 3) to the nearest GT vertex, patch frame."""
    return targets(s["xyz"].astype(np.float64), s["gt"] @ s["R"].T)


def crop(s: Scene, max_points: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Features, xyz, neighbours and point indices of ``s``, cropped to the ``max_points`` nearest
    points of a random point when larger (neighbours recomputed)."""
    n = len(s["xyz"])
    if n <= max_points:
        return s["feats"], s["xyz"], s["nb"].astype(np.int64), np.arange(n)
    c = s["xyz"][rng.integers(n)]
    idx = np.sort(np.argpartition(((s["xyz"] - c) ** 2).sum(1), max_points)[:max_points])
    return s["feats"][idx], s["xyz"][idx], neighbours(s["xyz"][idx]), idx


def scene_loss(model: VoteNet, feats: np.ndarray, xyz: np.ndarray, nb: np.ndarray, dist: np.ndarray,
               off: np.ndarray, tc: VoteTrainConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """BCE(objectness) + ``offset_weight`` * smooth-L1(offsets within ``offset_radius``) of one scene."""
    logit, pred = model(torch.from_numpy(np.asarray(feats, np.float32)), torch.from_numpy(np.asarray(xyz, np.float32)),
                        torch.from_numpy(np.asarray(nb, np.int64)))
    d = torch.from_numpy(np.asarray(dist, np.float32))
    bce = F.binary_cross_entropy_with_logits(logit, (d <= tc.obj_radius).float())
    near = d <= tc.offset_radius
    reg = F.smooth_l1_loss(pred[near], torch.from_numpy(np.asarray(off, np.float32))[near]) if near.any() \
        else pred.sum() * 0.0
    loss = bce + tc.offset_weight * reg
    return loss, {"loss": loss.item(), "bce": bce.item(), "offset": reg.item()}


def evaluate(model: VoteNet, scenes: list[Scene], tc: VoteTrainConfig) -> dict[str, float]:
    """Mean losses over ``scenes`` (whole scenes, no crop)."""
    model.eval()
    acc: dict[str, list[float]] = {}
    with torch.no_grad():
        for s in scenes:
            d, off = scene_targets(s)
            _, m = scene_loss(model, s["feats"], s["xyz"], s["nb"], d, off, tc)
            for k, v in m.items():
                acc.setdefault(k, []).append(v)
    model.train()
    return {k: float(np.mean(v)) for k, v in acc.items()}


def train(train_scenes: list[Scene], val_scenes: list[Scene], out: Path, net: VoteNetConfig = VoteNetConfig(),
          tc: VoteTrainConfig = VoteTrainConfig()) -> dict[str, Any]:
    """Train a vote net, save the best (lowest val loss) at ``out``; returns the history."""
    torch.manual_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    model = VoteNet(net)
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    steps = max(1, tc.epochs * len(train_scenes))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.5 * (1 + math.cos(math.pi * min(k, steps) / steps)))
    tgt = [scene_targets(s) for s in train_scenes]
    best, history = math.inf, []
    t0 = time.perf_counter()
    for epoch in range(tc.epochs):
        run: list[float] = []
        for i in rng.permutation(len(train_scenes)):
            feats, xyz, nb, idx = crop(train_scenes[i], tc.max_points, rng)
            loss, m = scene_loss(model, feats, xyz, nb, tgt[i][0][idx], tgt[i][1][idx], tc)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()
            sched.step()
            run.append(m["loss"])
        val = evaluate(model, val_scenes, tc) if val_scenes else {"loss": float(np.mean(run))}
        history.append({"epoch": epoch + 1, "train_loss": float(np.mean(run)), **{f"val_{k}": v for k, v in val.items()},
                        "seconds": time.perf_counter() - t0})
        log.info("epoch %d: train %.4f val %s (%.0f s)", epoch + 1, np.mean(run),
                 " ".join(f"{k} {v:.4f}" for k, v in val.items()), time.perf_counter() - t0)
        if val["loss"] < best:
            best = val["loss"]
            save_vote_net(model, out, {"train": asdict(tc), "history": history, "train_scenes": len(train_scenes),
                                       "val_scenes": len(val_scenes)})
    return {"history": history, "best_val_loss": best, "seconds": time.perf_counter() - t0}


# --------------------------------------------------------------------------- threshold choice

def tune(scenes: list[Scene], model: VoteNet, base: str, grid: dict[str, list], radius: float = 1.0
         ) -> list[dict[str, Any]]:
    """Per setting of ``grid`` (VoteConfig fields): pooled recall@``radius`` and candidates per scene of
    the ``base`` route's candidates plus the vote candidates, over ``scenes`` (cached with that base)."""
    preds = []
    t0 = time.perf_counter()
    for s in scenes:
        obj, off = predict_points(model, s["feats"].astype(np.float32), s["xyz"], s["nb"])
        preds.append((obj, off))
    net_s = (time.perf_counter() - t0) / max(len(scenes), 1)
    keys = list(grid)
    rows = []
    base_d = np.concatenate([_nearest(s[f"base/{base}"], s["gt"]) for s in scenes])
    n_base = float(np.mean([len(s[f"base/{base}"]) for s in scenes]))
    rows.append({"setting": "base", "recall": float((base_d <= radius).mean()),
                 "recall_05m": float((base_d <= 0.5).mean()), "cands": n_base, "new": 0.0})
    for values in itertools.product(*grid.values()):
        cfg = replace(VoteConfig(), **dict(zip(keys, values)))
        ds, news = [], []
        for s, (obj, off) in zip(scenes, preds):
            existing = s[f"base/{base}"]
            new_f, _ = select(s["xyz"].astype(np.float64), obj, off, existing @ s["R"].T, cfg)
            allc = np.concatenate([existing, new_f @ s["R"]])
            ds.append(_nearest(allc, s["gt"]))
            news.append(len(new_f))
        d = np.concatenate(ds)
        rows.append({"setting": dict(zip(keys, values)), "recall": float((d <= radius).mean()),
                     "recall_05m": float((d <= 0.5).mean()), "cands": n_base + float(np.mean(news)),
                     "new": float(np.mean(news))})
    log.info("net %.3f s/scene on the cached inputs", net_s)
    return rows


def _nearest(cands: np.ndarray, gt: np.ndarray) -> np.ndarray:
    return cKDTree(cands).query(gt)[0] if len(cands) else np.full(len(gt), np.inf)


# --------------------------------------------------------------------------- command line

DEFAULT_GRID = {"min_objectness": [0.3, 0.5, 0.7], "min_score": [1.0, 2.0, 4.0, 8.0], "max_new": [10, 20, 30, 40, 60]}


def main(argv: list[str] | None = None) -> None:
    """Command line entry point (module docstring)."""
    ap = argparse.ArgumentParser(prog="python -m s23dr.research.vote", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("cache", help="cache the net inputs of scenes")
    c.add_argument("--data", action="append", required=True)
    c.add_argument("--out", type=Path, required=True)
    c.add_argument("--scenes", type=int, help="first N scenes of each --data")
    c.add_argument("--bases", default="", help="comma-separated stage1 routes whose candidates to cache")
    c.add_argument("--voxel", type=float, default=VoteNetConfig().voxel)
    t = sub.add_parser("train", help="train a vote net on a cache")
    t.add_argument("--cache", type=Path, required=True)
    t.add_argument("--val", type=Path, help="a held-out cache (lowest loss kept)")
    t.add_argument("--out", type=Path, required=True, help="weights stem")
    t.add_argument("--epochs", type=int, default=VoteTrainConfig().epochs)
    t.add_argument("--width", type=int, default=VoteNetConfig().width)
    t.add_argument("--max-points", type=int, default=VoteTrainConfig().max_points)
    u = sub.add_parser("tune", help="recall of base + vote candidates over a grid, on a held-out cache")
    u.add_argument("--cache", type=Path, required=True)
    u.add_argument("--weights", required=True)
    u.add_argument("--base", default="fused-3d")
    u.add_argument("--json", type=Path)
    u.add_argument("--grid", type=json.loads, default=DEFAULT_GRID, help="JSON: VoteConfig field -> values")
    for p in (c, t, u):
        p.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    torch.set_num_threads(args.threads)
    if args.cmd == "cache":
        n = build_cache(args.data, args.out, args.voxel, [b for b in args.bases.split(",") if b], args.scenes)
        log.info("%d scenes cached under %s", n, args.out)
    elif args.cmd == "train":
        tr, va = load_cache(args.cache), (load_cache(args.val) if args.val else [])
        log.info("training on %d scenes (%d points), validating on %d", len(tr), sum(len(s["xyz"]) for s in tr), len(va))
        voxel = json.loads((args.cache / "cache.json").read_text())["voxel"]
        res = train(tr, va, args.out, VoteNetConfig(in_channels=N_CHANNELS, width=args.width, voxel=voxel),
                    replace(VoteTrainConfig(), epochs=args.epochs, max_points=args.max_points))
        log.info("best val loss %.4f after %.0f s; saved %s", res["best_val_loss"], res["seconds"], args.out)
    else:
        rows = tune(load_cache(args.cache), load_vote_net(args.weights), args.base, args.grid)
        for r in rows:
            log.info("%s: recall@1m %.3f @0.5m %.3f, %.1f cands/scene (%.1f new)", r["setting"], r["recall"],
                     r["recall_05m"], r["cands"], r["new"])
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps({"base": args.base, "rows": rows}, indent=1))
