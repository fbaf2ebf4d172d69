"""The vote net at inference: per-point predictions of a scene and the candidates drawn from them."""
from __future__ import annotations

import functools
import json
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from ..config import from_dict, to_dict
from ..patches import SceneContext
from .cluster import cluster_votes
from .config import VoteConfig, VoteNetConfig
from .features import net_inputs
from .model import VoteNet

log = logging.getLogger(__name__)

FORMAT = "s23dr-vote/1"


def weights_stem(path: str | os.PathLike) -> Path:
    """The stem of a vote net: ``path`` as given (suffix dropped), else under ``weights_dir()`` or the
    repository's ``weights/``; ``FileNotFoundError`` naming all three when none holds it."""
    from ...methods import weights_dir
    from ..weights import WEIGHTS_DIR

    p = Path(path)
    if p.suffix in (".safetensors", ".json"):
        p = p.with_suffix("")
    tried = [p] if p.is_absolute() else [p, weights_dir() / p, WEIGHTS_DIR / p]
    for t in tried:
        if t.with_suffix(".json").exists() and t.with_suffix(".safetensors").exists():
            return t
    raise FileNotFoundError(
        f"no vote net at {' or '.join(str(t) for t in tried)} (.json + .safetensors); train one with "
        f"'python -m s23dr.pointnet.vote --data ... --out DIR' and point VoteConfig.weights at DIR/vote_net")


def save_vote_net(model: VoteNet, path: str | os.PathLike, meta: dict[str, Any] | None = None) -> Path:
    """Write ``path.safetensors`` + ``path.json`` (kind, network config, ``meta``) atomically; returns the stem."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tmp_w, tmp_j = p.with_suffix(".safetensors.tmp"), p.with_suffix(".json.tmp")
    save_file(tensors, str(tmp_w), metadata={"s23dr": f"{FORMAT} vote"})
    tmp_j.write_text(json.dumps({"format": FORMAT, "kind": "vote", "config": to_dict(model.conf), "meta": meta or {}},
                                indent=1))
    os.replace(tmp_w, p.with_suffix(".safetensors"))
    os.replace(tmp_j, p.with_suffix(".json"))
    return p


@functools.lru_cache(maxsize=4)
def _load(stem: str, mtime: int) -> VoteNet:
    header = json.loads(Path(stem).with_suffix(".json").read_text())
    if header.get("format") != FORMAT:
        raise ValueError(f"{stem}.json is not a vote net ({header.get('format')!r}, expected {FORMAT!r})")
    model = VoteNet(from_dict(VoteNetConfig, header["config"]))
    model.load_state_dict(load_file(str(Path(stem).with_suffix(".safetensors"))), strict=True)
    return model.eval()


def load_vote_net(path: str | os.PathLike) -> VoteNet:
    """The vote net at ``path`` (see ``weights_stem``), loaded once per process (again when its file changes)."""
    p = weights_stem(path)
    return _load(str(p), p.with_suffix(".safetensors").stat().st_mtime_ns)


def predict_points(model: VoteNet, feats: np.ndarray, xyz_f: np.ndarray, nb: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Objectness (N,) in [0, 1] and offsets (N, 3) (patch frame) of every point."""
    if len(feats) == 0:
        return np.zeros(0, np.float32), np.zeros((0, 3), np.float32)
    with torch.inference_mode():
        logit, off = model(torch.from_numpy(np.ascontiguousarray(feats, np.float32)),
                           torch.from_numpy(np.ascontiguousarray(xyz_f, np.float32)),
                           torch.from_numpy(np.asarray(nb, np.int64)))
    return torch.sigmoid(logit.clamp(-60, 60)).numpy(), off.numpy()


def select(xyz_f: np.ndarray, obj: np.ndarray, off: np.ndarray, existing_f: np.ndarray, cfg: VoteConfig
           ) -> tuple[np.ndarray, np.ndarray]:
    """Vote candidates (patch frame) and scores from per-point predictions: cluster the confident points'
    votes, keep clusters scoring ``min_score`` farther than ``clearance`` from ``existing_f``, the best ``max_new``."""
    keep = obj >= cfg.min_objectness
    centres, score = cluster_votes(xyz_f[keep] + off[keep], obj[keep], cfg.radius)
    ok = score >= cfg.min_score
    centres, score = centres[ok], score[ok]
    if len(existing_f) and len(centres):
        from scipy.spatial import cKDTree

        far = cKDTree(existing_f).query(centres)[0] > cfg.clearance
        centres, score = centres[far], score[far]
    return centres[: cfg.max_new], score[: cfg.max_new]


def vote_candidates(scene, existing: np.ndarray, cfg: VoteConfig = VoteConfig(),
                    ctx: SceneContext | None = None) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """World centres (K, 3), member point indices (within ``member_radius``) and scores of the vote
    candidates of ``scene`` (fused or not) away from the ``existing`` world candidate centres (K0, 3).
    The net and the clustering work in ``ctx``'s patch frame (up = +z); the centres are rotated back."""
    model = load_vote_net(cfg.weights)
    ctx = ctx if ctx is not None else SceneContext(scene)
    if len(ctx.xyz) == 0:
        return np.zeros((0, 3)), [], np.zeros(0)
    keep, feats, nb = net_inputs(ctx, model.conf.voxel)
    xyz_f = ctx.xyz_f[keep]
    obj, off = predict_points(model, feats, xyz_f, nb)
    existing_f = ctx.to_frame(np.asarray(existing, np.float64).reshape(-1, 3))
    centres_f, score = select(xyz_f, obj, off, existing_f, cfg)
    members = [np.asarray(m, np.int64) for m in ctx.tree.query_ball_point(centres_f, r=cfg.member_radius)] \
        if len(centres_f) else []
    return ctx.from_frame(centres_f), members, score
