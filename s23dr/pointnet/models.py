"""The paper's two PointNets: ``VertexNet`` (Algorithm 1) and ``EdgeNet`` (Algorithm 2).

Both take channels-first patches ``points`` (B, C, N) and an optional ``mask`` (B, N) that is
True for real, distinct points.

Padding. A patch with fewer than N points is padded by repeating its points (``pad_points``).
Max pooling is then exactly unaffected. Average pooling (VertexNet's channel attention and its
0.3 avg term) is exactly unaffected only when every point is repeated equally often; otherwise
a repeated point weighs more. Pass ``mask`` to make the averages (and the max) run over real
points only. Then the output does not depend on how the patch was padded.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch.nn.functional as F
from torch import Tensor, nn

from .config import EdgeNetConfig, VertexNetConfig


class VertexOutput(NamedTuple):
    """VertexNet outputs: ``offset`` (B, 3) metres, ``score`` (B,) >= 0, ``logit`` (B,) is-vertex."""

    offset: Tensor
    score: Tensor
    logit: Tensor


class EdgeOutput(NamedTuple):
    """EdgeNet output: ``logit`` (B,) edge / no edge."""

    logit: Tensor


def pad_points(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Points (M, C) -> exactly (n, C): a random subset if M > n, else all M points then repeats.

    The first ``min(M, n)`` rows are distinct input points, so ``np.arange(n) < M`` is the mask.
    Repeats cycle through a random permutation, so every point appears ``n // M`` or
    ``n // M + 1`` times. An empty patch gives zeros.
    """
    m = len(points)
    if m == 0:
        return np.zeros((n, points.shape[1]), dtype=points.dtype)
    if m >= n:
        return points[np.sort(rng.choice(m, n, replace=False))]
    extra = rng.permutation(m)[np.arange(n - m) % m]
    return np.concatenate([points, points[extra]], axis=0)


def masked_mean(x: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of (B, C, N) over N, over ``mask`` (B, N) points only when given -> (B, C)."""
    if mask is None:
        return x.mean(dim=-1)
    w = mask.to(x.dtype).unsqueeze(1)
    return (x * w).sum(dim=-1) / w.sum(dim=-1).clamp_min(1.0)


def masked_max(x: Tensor, mask: Tensor | None) -> Tensor:
    """Max of (B, C, N) over N, over ``mask`` (B, N) points only when given -> (B, C)."""
    if mask is None:
        return x.amax(dim=-1)
    return x.masked_fill(~mask.unsqueeze(1), float("-inf")).amax(dim=-1)


def _clean_mask(mask: Tensor | None) -> Tensor | None:
    """Bool mask where a patch with no True entry counts as all True (avoids -inf / 0-division)."""
    if mask is None:
        return None
    mask = mask.bool()
    return mask | ~mask.any(dim=-1, keepdim=True)


class PointConv(nn.Conv1d):
    """Conv1d(cin, cout, kernel 1): the same Linear for every point, computed as a matmul.

    Same parameters and state dict as ``nn.Conv1d``; ``F.linear`` is several times faster than
    the CPU convolution kernels for these shapes (and as fast on GPU).
    """

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__(cin, cout, kernel_size=1)

    def forward(self, x: Tensor) -> Tensor:
        """(B, cin, N) -> (B, cout, N)."""
        return F.linear(x.transpose(1, 2), self.weight[..., 0], self.bias).transpose(1, 2)


def conv_bn(cin: int, cout: int, act: nn.Module) -> nn.Sequential:
    """Point-wise Conv1d(kernel 1) + BatchNorm1d + activation."""
    return nn.Sequential(PointConv(cin, cout), nn.BatchNorm1d(cout), act)


def mlp_head(widths: list[int], act: nn.Module, dropout: float) -> nn.Sequential:
    """Linear layers through ``widths`` with ``act`` + Dropout between them, none after the last."""
    layers: list[nn.Module] = []
    for i, (cin, cout) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Linear(cin, cout))
        if i < len(widths) - 2:
            layers += [act, nn.Dropout(dropout)]
    return nn.Sequential(*layers)


class ChannelAttention(nn.Module):
    """Squeeze-excitation over channels: avg pool -> Conv1d(C->h) -> ReLU -> Conv1d(h->C) -> Sigmoid."""

    def __init__(self, channels: int, hidden: int) -> None:
        super().__init__()
        self.fc = nn.Sequential(
            PointConv(channels, hidden), nn.ReLU(), PointConv(hidden, channels), nn.Sigmoid()
        )

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        """x (B, C, N) -> x * alpha, alpha (B, C, 1) from the (masked) average over points."""
        alpha = self.fc(masked_mean(x, mask).unsqueeze(-1))
        return x * alpha


class VertexNet(nn.Module):
    """Algorithm 1: refine (offset), rate (score) and classify (logit) a vertex candidate patch."""

    def __init__(self, conf: VertexNetConfig = VertexNetConfig()) -> None:
        super().__init__()
        self.conf = conf
        act = nn.LeakyReLU(conf.negative_slope)
        widths = (conf.in_channels, *conf.conv_widths)
        self.convs = nn.ModuleList(conv_bn(a, b, act) for a, b in zip(widths[:-1], widths[1:]))
        self.attention = ChannelAttention(conf.conv_widths[-1], conf.attention_hidden)
        widths = (conf.conv_widths[-1], *conf.shared_widths)
        self.shared = nn.ModuleList(
            nn.Sequential(nn.Linear(a, b), nn.GroupNorm(conf.groups, b), act, nn.Dropout(conf.dropout))
            for a, b in zip(widths[:-1], widths[1:])
        )
        head = [conf.shared_widths[-1], *conf.head_widths]
        self.position_head = mlp_head([*head, 3], act, conf.dropout)
        self.score_head = nn.Sequential(mlp_head([*head, 1], act, conf.dropout), nn.Softplus())
        self.class_head = mlp_head([*head, 1], act, conf.dropout)

    def features(self, points: Tensor, mask: Tensor | None = None) -> Tensor:
        """Patch feature (B, shared_widths[-1]) from points (B, C, N)."""
        mask = _clean_mask(mask)
        x = points
        for i, conv in enumerate(self.convs):
            x = conv(x) + x if i == self.conf.residual_conv else conv(x)  # residual after the activation
        x = self.attention(x, mask)
        w = self.conf.max_weight
        g = w * masked_max(x, mask) + (1.0 - w) * masked_mean(x, mask)
        for i, layer in enumerate(self.shared):
            g = layer(g) + g if i == self.conf.residual_shared else layer(g)
        return g

    def forward(self, points: Tensor, mask: Tensor | None = None) -> VertexOutput:
        """Points (B, C, N), optional real-point mask (B, N) -> offset, score, logit."""
        g = self.features(points, mask)
        return VertexOutput(
            offset=self.position_head(g),
            score=self.score_head(g).squeeze(-1),
            logit=self.class_head(g).squeeze(-1),
        )


class EdgeNet(nn.Module):
    """Algorithm 2: classify the cylinder patch between two vertices as edge / no edge."""

    def __init__(self, conf: EdgeNetConfig = EdgeNetConfig()) -> None:
        super().__init__()
        self.conf = conf
        widths = (conf.in_channels, *conf.conv_widths)
        self.convs = nn.Sequential(*(conv_bn(a, b, nn.ReLU()) for a, b in zip(widths[:-1], widths[1:])))
        self.mlp = mlp_head([conf.conv_widths[-1], *conf.mlp_widths, 1], nn.ReLU(), conf.dropout)

    def forward(self, points: Tensor, mask: Tensor | None = None) -> EdgeOutput:
        """Points (B, C, N), optional real-point mask (B, N) -> logit."""
        g = masked_max(self.convs(points), _clean_mask(mask))
        return EdgeOutput(logit=self.mlp(g).squeeze(-1))


MODELS: dict[str, type[nn.Module]] = {"vertex": VertexNet, "edge": EdgeNet}
CONFIG_CLASSES: dict[str, type] = {"vertex": VertexNetConfig, "edge": EdgeNetConfig}


def build_model(kind: str, conf: VertexNetConfig | EdgeNetConfig | None = None) -> nn.Module:
    """A fresh ``vertex`` or ``edge`` model (paper widths when ``conf`` is None)."""
    conf = conf if conf is not None else CONFIG_CLASSES[kind]()
    if not isinstance(conf, CONFIG_CLASSES[kind]):
        raise TypeError(f"{kind} model needs a {CONFIG_CLASSES[kind].__name__}, got {type(conf).__name__}")
    return MODELS[kind](conf)


def model_kind(model: nn.Module) -> str:
    """``vertex`` or ``edge`` for a model (unwrapping DDP)."""
    model = getattr(model, "module", model)
    for kind, cls in MODELS.items():
        if isinstance(model, cls):
            return kind
    raise TypeError(f"not a pointnet model: {type(model).__name__}")


