"""Frozen configurations of training (paper values by default) and the named presets of nets + training.

Paper (§III-B): AdamW, batch 128, no augmentation. What the paper leaves open (learning rate,
weight decay, schedule, loss weights) is set to common defaults here and marked "not in the paper".

Named presets live in ``CONFIGS``: ``paper`` (the paper's widths and features), ``cpu`` (an
eighth of the widths and 128 points per patch, sized to train on 2 CPU cores; no VertexNet
dropout, and the EdgeNet reads the Gestalt labels too) and ``tiny`` (smoke tests).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..pointnet.config import EdgeNetConfig, VertexNetConfig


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


def get_preset(name: str) -> Preset:
    """The named preset from ``CONFIGS``."""
    if name not in CONFIGS:
        raise KeyError(f"unknown config {name!r}; choose from {sorted(CONFIGS)}")
    return CONFIGS[name]
