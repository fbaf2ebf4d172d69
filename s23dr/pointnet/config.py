"""Frozen configurations of the two PointNets (paper values by default), and their JSON form.

Paper (§III-B, Algorithms 1 and 2): VertexNet widths 11->64->...->2048, EdgeNet 6->64->...->2048.
What the paper leaves open (dropout of VertexNet, LeakyReLU slope, GroupNorm groups) is set to
common defaults here and marked "not in the paper". A net's JSON file holds its config
(``to_dict`` / ``from_dict``); the training settings and the named presets are
``s23dr.training.config``'s.
"""
from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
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
