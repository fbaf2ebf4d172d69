"""The vote net: per-point objectness and offset to the nearest vertex, over kNN neighbourhoods.

A shared MLP embeds every point's features; each round of message passing then takes, for every
point ``i``, ``max_j relu(A x_j + B (p_j - p_i) / s)`` over its neighbours ``j`` (the near or the
far list of ``features.neighbours``, ``s`` that list's scale) and updates ``x_i`` with an MLP of
``[x_i, message]`` (residual). The head gives one objectness logit and a 3D offset (patch frame,
metres, clipped to ``max_offset``). Every product is per point or per neighbour, so a scene of
25k points costs a fraction of a second on one CPU thread.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from .config import VoteNetConfig
from .features import K_NEAR


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1])


class _Round(nn.Module):
    def __init__(self, width: int, scale: float):
        super().__init__()
        self.scale = scale
        self.feat = nn.Linear(width, width)
        self.pos = nn.Linear(3, width, bias=False)
        self.update = _mlp([2 * width, width, width])

    def forward(self, x: Tensor, xyz: Tensor, nb: Tensor) -> Tensor:
        msg = self.feat(x)[nb] + self.pos((xyz[nb] - xyz[:, None]) / self.scale)  # (N, k, W)
        return x + self.update(torch.cat([x, torch.relu(msg).amax(dim=1)], dim=1))


class VoteNet(nn.Module):
    """``forward(features (N, C), xyz (N, 3) patch frame, neighbours (N, K_NEAR + K_FAR))`` ->
    objectness logits (N,), offsets (N, 3)."""

    def __init__(self, conf: VoteNetConfig = VoteNetConfig()):
        super().__init__()
        self.conf = conf
        w = conf.width
        self.embed = _mlp([conf.in_channels, w, w])
        self.rounds = nn.ModuleList(
            [_Round(w, conf.near_scale if r == "near" else conf.far_scale) for r in conf.rounds])
        self.head = _mlp([w, w, 4])

    def forward(self, feats: Tensor, xyz: Tensor, nb: Tensor) -> tuple[Tensor, Tensor]:
        near, far = nb[:, :K_NEAR], nb[:, K_NEAR:]
        x = self.embed(feats)
        for name, rnd in zip(self.conf.rounds, self.rounds):
            x = rnd(x, xyz, near if name == "near" else far)
        out = self.head(x)
        m = self.conf.max_offset
        return out[:, 0], m * torch.tanh(out[:, 1:] / m)
