"""The vote route's settings: ``VoteConfig`` (how candidates are drawn from the votes) and
``VoteNetConfig`` (the per-point network)."""
from __future__ import annotations

from dataclasses import dataclass

#: the vote net's stem, found by ``s23dr.entry.net_stem`` (the weights folder, then ``weights/research/``)
DEFAULT_WEIGHTS = "vote/vote_net"


@dataclass(frozen=True)
class VoteConfig:
    """Learned Stage-1 candidates (``infer.vote_candidates``); the thresholds were chosen on held-out
    training scenes (``train.py`` ``tune``: the best recall@1m of a base route + votes within 1.8x its
    candidates, docs/notes_vote.md)."""

    #: the net's stem (``.safetensors`` + ``.json``): a path, or one relative to ``weights/``
    weights: str = DEFAULT_WEIGHTS
    min_objectness: float = 0.2  # points below this objectness cast no vote
    radius: float = 0.5  # m: a cluster is the votes within this radius of a density peak
    min_score: float = 0.5  # summed objectness a cluster needs
    clearance: float = 0.8  # m: clusters this close to an existing candidate are dropped
    max_new: int = 40  # at most this many vote candidates per scene (the best scores)
    member_radius: float = 0.5  # m: a candidate's member points (the patches' candidate flag)


@dataclass(frozen=True)
class VoteNetConfig:
    """The per-point network (``model.VoteNet``)."""

    in_channels: int = 44
    width: int = 32
    rounds: tuple[str, ...] = ("near", "far", "near")  # neighbourhood of each round of message passing
    near_scale: float = 0.5  # m: relative neighbour positions are divided by this (near rounds)
    far_scale: float = 1.5  # m: ... (far rounds)
    max_offset: float = 3.0  # m: predicted offsets are clipped to this per axis
    voxel: float = 0.2  # m: the net runs on one point per voxel of this size (``features.voxel_pick``)


@dataclass(frozen=True)
class VoteTrainConfig:
    """Training of the vote net (``train.py``)."""

    obj_radius: float = 2.0  # m: objectness target: a GT vertex within this of the point
    offset_radius: float = 3.0  # m: offsets are trained on the points this close to a GT vertex
    offset_weight: float = 1.0  # smooth-L1 (metres) against the BCE
    epochs: int = 12
    lr: float = 2e-3
    weight_decay: float = 1e-4
    max_points: int = 8000  # larger scenes are cropped to the nearest this many of a random point each step
    seed: int = 0
