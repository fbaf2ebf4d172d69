"""Frozen configurations of the two PointNets and their training (paper values by default).

Paper (§III-B, Algorithms 1 and 2): VertexNet widths 11->64->...->2048, EdgeNet 6->64->...->2048,
AdamW, batch 128, no augmentation. What the paper leaves open (dropout of VertexNet, LeakyReLU
slope, GroupNorm groups, learning rate, weight decay, schedule, loss weights) is set to common
defaults here and marked "not in the paper".

Named presets live in ``CONFIGS``: ``paper`` (the paper's widths and features), ``cpu`` (an
eighth of the widths and 128 points per patch, sized to train on 2 CPU cores; no VertexNet
dropout, and the EdgeNet reads the Gestalt labels too) and ``tiny`` (smoke tests).
"""
from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class VertexNetConfig:
    """Algorithm 1: point convs -> channel attention -> 0.7 max + 0.3 avg -> shared MLP -> 3 heads."""

    in_channels: int = 11  # xyz(3) rgb(3) house(1) gestalt rgb(3) candidate flag(1)
    n_points: int = 1024  # N: points per patch fed to the net
    conv_widths: tuple[int, ...] = (64, 128, 256, 512, 1024, 1024, 2048)
    residual_conv: int = 5  # 0-based index of the conv with an identity residual (the 6th); -1: none
    attention_hidden: int = 128
    max_weight: float = 0.7  # g = max_weight * max + (1 - max_weight) * avg
    shared_widths: tuple[int, ...] = (1024, 512, 512)
    residual_shared: int = 2  # 0-based index of the shared Linear with a residual (the last); -1: none
    head_widths: tuple[int, ...] = (512, 256, 128, 64)  # hidden widths of each head
    groups: int = 32  # GroupNorm groups in the shared MLP (not in the paper)
    dropout: float = 0.3  # shared MLP and heads (not in the paper)
    negative_slope: float = 0.01  # LeakyReLU (not in the paper; PyTorch default)

    def __post_init__(self) -> None:
        """Reject widths that cannot carry the residuals or the GroupNorm groups."""
        w, s = self.conv_widths, self.shared_widths
        if self.residual_conv >= 0 and w[self.residual_conv] != w[self.residual_conv - 1]:
            raise ValueError(f"residual conv {self.residual_conv} needs equal in/out widths, got {w}")
        if self.residual_shared >= 0:
            prev = s[self.residual_shared - 1] if self.residual_shared > 0 else w[-1]
            if s[self.residual_shared] != prev:
                raise ValueError(f"residual shared layer needs equal in/out widths, got {s}")
        if any(c % self.groups for c in s):
            raise ValueError(f"shared widths {s} must be divisible by groups={self.groups}")


#: edge patch feature sets (patches.edge_patches) -> channels per point
EDGE_FEATURES: dict[str, int] = {"xyz_rgb": 6, "xyz_rgb_gestalt": 10, "xyz_rgb_gestalt_source": 11}


@dataclass(frozen=True)
class EdgeNetConfig:
    """Algorithm 2: point convs (BN + ReLU) -> global max -> MLP -> one logit."""

    in_channels: int = 6  # xyz(3) rgb(3)
    #: the patch features the net reads (a key of EDGE_FEATURES): the paper's ``xyz_rgb``, or
    #: ``xyz_rgb_gestalt`` (+ house flag and Gestalt colour per point; not in the paper)
    features: str = "xyz_rgb"
    n_points: int = 1024
    conv_widths: tuple[int, ...] = (64, 128, 256, 512, 1024, 2048)
    mlp_widths: tuple[int, ...] = (1024, 512, 256, 128, 64)  # hidden widths; final Linear -> 1
    dropout: float = 0.4  # paper: p in [0.3, 0.5]

    def __post_init__(self) -> None:
        """``in_channels`` must be the channel count of ``features``."""
        if EDGE_FEATURES.get(self.features) != self.in_channels:
            raise ValueError(f"edge features {self.features!r} have {EDGE_FEATURES.get(self.features)} channels, "
                             f"in_channels is {self.in_channels}")


@dataclass(frozen=True)
class AugmentConfig:
    """On-the-fly augmentation of training patches; all off as in the paper. Up axis is +z."""

    rotate_z: bool = False  # random angle about +z, applied to xyz and to the offset target
    scale: bool = False  # one random factor per patch on xyz and offset
    scale_range: tuple[float, float] = (0.9, 1.1)
    jitter: bool = False  # Gaussian noise on xyz only
    jitter_sigma: float = 0.01  # metres
    jitter_clip: float = 0.05  # metres
    point_dropout: bool = False  # drop a random fraction of points, replaced by duplicates of kept ones
    dropout_max: float = 0.3  # fraction drawn uniformly from [0, dropout_max] per patch

    @property
    def any(self) -> bool:
        """Whether any augmentation is on."""
        return self.rotate_z or self.scale or self.jitter or self.point_dropout


AUGMENTATIONS = ("rotate_z", "scale", "jitter", "point_dropout")


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser, schedule, losses and data handling for ``train.py``."""

    batch_size: int = 128  # global batch (split over DDP ranks), as in the paper
    balance_edges: bool = True  # EdgeNet epochs balanced between positives and negatives, as in the paper
    epochs: int = 20
    lr: float = 1e-3  # AdamW (lr, weight decay and schedule are not in the paper)
    weight_decay: float = 1e-2
    betas: tuple[float, float] = (0.9, 0.999)
    schedule: str = "cosine"  # "cosine" (per step, after warmup) | "step" | "constant"
    warmup_steps: int = 0
    step_epochs: int = 10  # "step": multiply lr by step_gamma every step_epochs
    step_gamma: float = 0.1
    grad_clip: float = 0.0  # max grad norm; 0 = off
    val_fraction: float = 0.05  # tail of the data used for validation when no --val folder
    w_class: float = 1.0  # vertex loss weights (not in the paper)
    w_offset: float = 1.0
    w_score: float = 1.0
    smooth_l1_beta: float = 1.0  # metres; PyTorch default
    threshold: float = 0.5  # for validation accuracy / precision / recall
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    num_workers: int = 0
    amp: bool = True  # autocast on CUDA where the card supports it (train.amp_policy); never on the CPU
    seed: int = 0


@dataclass(frozen=True)
class Preset:
    """A named bundle: both nets and their training."""

    vertex: VertexNetConfig
    edge: EdgeNetConfig
    train: TrainConfig


CONFIGS: dict[str, Preset] = {
    "paper": Preset(VertexNetConfig(), EdgeNetConfig(), TrainConfig()),
    "cpu": Preset(  # 1/8 of the paper's widths, 128 points: ~0.5 s per step of 128 on 2 idle cores
        VertexNetConfig(
            n_points=128,
            conv_widths=(8, 16, 32, 64, 128, 128, 256),
            attention_hidden=16,
            shared_widths=(128, 64, 64),
            head_widths=(64, 32, 16, 8),
            groups=8,
            # no dropout: at these widths (8-wide heads) 0.3 kept the offset head near a zero
            # output (val offset error 0.366 m, 0.374 m for no offset; without dropout 0.337 m)
            dropout=0.0,
        ),
        EdgeNetConfig(
            in_channels=10,
            # + house flag and Gestalt colour per point (not in the paper): best HSS 0.397 on the
            # 120 synthetic tune scenes, 0.390 for the paper's 6 channels (docs/RESULTS.md)
            features="xyz_rgb_gestalt",
            n_points=128,
            conv_widths=(8, 16, 32, 64, 128, 256),
            mlp_widths=(128, 64, 32, 16, 8),
        ),
        TrainConfig(
            epochs=10,
            lr=2e-3,
            warmup_steps=100,
            smooth_l1_beta=0.1,  # offsets are ~0.4 m: beta 1 would keep the loss quadratic and its gradient small
            augment=AugmentConfig(rotate_z=True, scale=True, jitter=True, point_dropout=True),
        ),
    ),
    "tiny": Preset(
        VertexNetConfig(
            n_points=64,
            conv_widths=(8, 8, 16, 16, 32, 32, 64),
            attention_hidden=8,
            shared_widths=(32, 16, 16),
            head_widths=(16, 16, 8, 8),
            groups=4,
            dropout=0.0,
        ),
        EdgeNetConfig(n_points=64, conv_widths=(8, 8, 16, 16, 32, 64), mlp_widths=(32, 16, 16, 8, 8), dropout=0.0),
        TrainConfig(batch_size=16, epochs=1, lr=3e-3),
    ),
}


def to_dict(conf: Any) -> dict[str, Any]:
    """A (nested) config dataclass as a JSON-ready dict."""
    return dataclasses.asdict(conf)


def _dataclass_of(hint: Any) -> type | None:
    """The dataclass a field's type hint names: itself, or the one dataclass of a union (``X | None``)."""
    if dataclasses.is_dataclass(hint):
        return hint
    found = [a for a in typing.get_args(hint) if dataclasses.is_dataclass(a)]
    return found[0] if len(found) == 1 else None


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild config ``cls`` from ``to_dict`` output (lists -> tuples, nested dataclasses); unknown keys fail."""
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {sorted(unknown)}")
    kwargs = {}
    for name, value in data.items():
        hint = _dataclass_of(hints[name])
        if hint is not None and isinstance(value, dict):
            value = from_dict(hint, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return cls(**kwargs)


def get_preset(name: str) -> Preset:
    """The named preset from ``CONFIGS``."""
    if name not in CONFIGS:
        raise KeyError(f"unknown config {name!r}; choose from {sorted(CONFIGS)}")
    return CONFIGS[name]
