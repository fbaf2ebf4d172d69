"""The paper's 3D learning stage: VertexNet / EdgeNet, their losses, configs, training and weights.

Patch extraction (``candidates.py``, ``patches.py``) produces the inputs; ``train.py`` fits the
nets on patch shards; ``weights.load_model`` brings a trained net back for inference. Names
below are imported lazily, so ``import s23dr.pointnet.patches`` does not pull in torch.
"""
from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CONFIGS": "config", "AugmentConfig": "config", "EdgeNetConfig": "config", "Preset": "config",
    "TrainConfig": "config", "VertexNetConfig": "config",
    "EdgeNet": "models", "EdgeOutput": "models", "VertexNet": "models", "VertexOutput": "models",
    "build_model": "models", "pad_points": "models",
    "load_model": "weights", "save_model": "weights",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import ``name`` from its submodule on first use."""
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
