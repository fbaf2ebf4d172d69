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
from safetensors.torch import load_file

from ...entry import NET_SUFFIXES, net_stem
from ...pointnet.config import from_dict, to_dict
from ...pointnet.patches import SceneContext
from ...pointnet.weights import save_tensors, state_dict
from .cluster import cluster_votes
from .config import VoteConfig, VoteNetConfig
from .features import net_inputs
from .model import VoteNet

log = logging.getLogger(__name__)

FORMAT = "s23dr-vote/1"


def weights_stem(path: str | os.PathLike) -> Path:
    """The stem of a vote net (``s23dr.entry.net_stem``); ``FileNotFoundError`` when no net is there."""
    p = net_stem(path)
    if not all(p.with_suffix(s).is_file() for s in NET_SUFFIXES):
        raise FileNotFoundError(
            f"no vote net at {p} (.json + .safetensors); train one with "
            f"'python -m s23dr.research.vote train --cache ... --out DIR/vote_net' and point VoteConfig.weights at it")
    return p


def save_vote_net(model: VoteNet, path: str | os.PathLike, meta: dict[str, Any] | None = None) -> Path:
    """Write ``path.safetensors`` + ``path.json`` (kind, network config, ``meta``) atomically; returns the stem."""
    header = {"format": FORMAT, "kind": "vote", "config": to_dict(model.conf), "meta": meta or {}}
    return save_tensors(state_dict(model), header, path)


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
